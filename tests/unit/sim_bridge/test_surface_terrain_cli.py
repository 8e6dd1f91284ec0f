"""`avgs terrain` end to end on small surfaces, and its one-line errors."""

import json

import cv2
import numpy as np
import pytest

from hil.cli import main
from sim_bridge.surface.hazard import HazardParams, hazard_map
from sim_bridge.surface.presets import build_surface
from sim_bridge.surface.shading import Sun, shade, to_gray8


def test_terrain_writes_every_file(tmp_path, capsys) -> None:
    out = tmp_path / "t"
    rc = main(["terrain", "--preset", "rock-field", "--seed", "4", "--out", str(out),
               "--set", "size_m=30", "--set", "sun_azimuth_deg=45", "--set", "hazard.max_slope_deg=12"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "building rock-field" in err and "hazard map" in err
    for name in ("heights.npy", "shaded.png", "hazard.png", "hazard.npy", "manifest.json", "preview.png"):
        assert (out / name).is_file(), name
    m = json.loads((out / "manifest.json").read_text())
    assert m["preset"] == "rock-field" and m["seed"] == 4
    assert m["size_m"] == [30.0, 30.0] and m["spacing_m"] == 0.1 and m["grid"] == [301, 301]
    assert m["sun"] == {"elevation_deg": 30.0, "azimuth_deg": 45.0}
    assert m["hazard"]["max_slope_deg"] == 12.0
    assert m["feature_counts"]["rock"] > 100
    s = build_surface("rock-field", 4, {"size_m": 30.0, "sun_azimuth_deg": 45.0})
    assert np.array_equal(np.load(out / "heights.npy"), s.heights_m)
    unsafe = np.load(out / "hazard.npy")
    assert unsafe.dtype == bool and unsafe.shape == s.shape
    assert m["safe_fraction"] == pytest.approx(1 - unsafe[14:-14, 14:-14].mean())
    assert np.array_equal(unsafe, hazard_map(s, HazardParams(max_slope_deg=12.0)).unsafe)
    # pictures are north up: the first image row is the northern edge (the last grid row)
    shaded = cv2.imread(str(out / "shaded.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(shaded, to_gray8(shade(s, Sun(30.0, 45.0)))[::-1])
    hz = cv2.imread(str(out / "hazard.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(hz == 255, unsafe[::-1])
    preview = cv2.imread(str(out / "preview.png"))
    assert preview.shape == (301, 301, 3)


def test_paper_classic_is_written_in_eight_gray_levels(tmp_path) -> None:
    out = tmp_path / "c"
    assert main(["terrain", "--preset", "paper-classic", "--out", str(out), "--preview-px", "100",
                 "--set", "rock_count=100"]) == 0
    shaded = cv2.imread(str(out / "shaded.png"), cv2.IMREAD_UNCHANGED)
    assert shaded.shape == (500, 500) and len(np.unique(shaded)) <= 8
    assert max(cv2.imread(str(out / "preview.png")).shape[:2]) == 100
    assert json.loads((out / "manifest.json").read_text())["gray_levels"] == 8


@pytest.mark.parametrize(("args", "message"), [
    (["--preset", "moon"], "unknown preset 'moon'"),
    (["--preset", "rock-field", "--set", "colour=red"], "rock-field.colour: unknown parameter"),
    (["--preset", "rock-field", "--set", "rock_abundance=0.9"], "rock-field.rock_abundance: 0.9 is above the maximum 0.4"),
    (["--preset", "rock-field", "--set", "size_m=big"], "rock-field.size_m: expected a number"),
    (["--preset", "rock-field", "--set", "hazard.max_slope_deg=95"], "hazard.max_slope_deg: 95.0 deg is above"),
    (["--preset", "rock-field", "--set", "nonsense"], "expected key=value"),
    (["--preset", "dem", "--set", "path=/no/such/dem.npy"], "/no/such/dem.npy: no such file"),
    (["--preset", "dem"], "path parameter is required"),
])
def test_errors_are_one_line_naming_the_problem(tmp_path, capsys, args: list[str], message: str) -> None:
    rc = main(["terrain", "--out", str(tmp_path / "x"), *args])
    assert rc == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and message in err[0], err


def test_unreadable_dem_is_a_one_line_error(tmp_path, capsys) -> None:
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip at all")
    rc = main(["terrain", "--preset", "dem", "--out", str(tmp_path / "x"), "--set", f"path={bad}"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "broken.npz: cannot read" in err


def test_params_lists_the_preset_and_hazard_keys(capsys) -> None:
    assert main(["terrain", "--preset", "paper-digital", "--params"]) == 0
    out = capsys.readouterr().out
    assert "rock_height_m" in out and "hazard.max_obstacle_m" in out and "[10.0..5000.0]" in out
