"""`avgs score`: the real command (subprocess) and in-process through hil.cli.main."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from avgs_fsw.core.choice import choose
from avgs_fsw.core.contrast import digital_foms
from hil.cli import main
from hil.commands.score import example_path, split_grid

KEYS = ["grid", "fom", "choice", "fom_kind", "rule"]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil", "score", *args], capture_output=True,
                          text=True, timeout=120, check=False)


def test_shipped_example_through_the_real_command() -> None:
    res = run_cli("example")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert list(out) == KEYS
    assert out["grid"] == [3, 3] and out["fom_kind"] == "digital" and out["rule"] == "row-column"
    assert np.array(out["fom"]).shape == (3, 3)
    # The example is built so that the rules disagree: the smoothest subframe (upper right)
    # lies among rough ones; the row-and-column rule prefers the smooth lower-left corner.
    assert out["choice"] == [2, 0]
    res_min = run_cli("example", "--rule", "min")
    assert json.loads(res_min.stdout)["choice"] == [0, 2]


def test_example_ships_with_the_package_and_its_path_is_in_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert example_path().is_file()
    with pytest.raises(SystemExit):
        main(["score", "--help"])
    assert str(example_path()) in capsys.readouterr().out


def test_lab_rating_on_the_example(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["score", "example", "--fom", "lab", "--rule", "min"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fom_kind"] == "lab" and out["rule"] == "min"
    assert out["choice"] == [0, 2]
    assert all(v > 0 for row in out["fom"] for v in row)


def test_any_image_and_npy_give_the_same_scores(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(8)
    img = np.full((61, 92), 120, dtype=np.uint8)  # does not divide evenly by 2 x 4
    img[:30, :23] = rng.integers(0, 255, size=(30, 23))  # rough top-left quarter of a column
    png = tmp_path / "scene.png"
    assert cv2.imwrite(str(png), img)
    npy = tmp_path / "scene.npy"
    np.save(npy, img.astype(np.float64))
    results = []
    for path in (png, npy):
        assert main(["score", str(path), "--grid", "2x4", "--rule", "min"]) == 0
        results.append(json.loads(capsys.readouterr().out))
    assert results[0] == results[1]
    out = results[0]
    assert out["grid"] == [2, 4]
    fom = np.array(out["fom"])
    assert fom.shape == (2, 4)
    expected = digital_foms(split_grid(img.astype(np.float64), (2, 4)))
    np.testing.assert_allclose(fom, expected)
    assert fom[0, 0] > 10.0 and out["choice"] != [0, 0]
    assert tuple(out["choice"]) == choose(expected, "min")


def test_grid_split_crops_the_remainder_evenly() -> None:
    img = np.arange(7 * 10, dtype=np.float64).reshape(7, 10)
    subs = split_grid(img, (2, 3))
    assert subs.shape == (2, 3, 3, 3)
    # 7 rows -> 6 used, the odd one cropped at the bottom; 10 columns -> 9, cropped at the right.
    np.testing.assert_array_equal(subs[0, 0], img[0:3, 0:3])
    np.testing.assert_array_equal(subs[1, 2], img[3:6, 6:9])
    img2 = np.arange(11 * 11, dtype=np.float64).reshape(11, 11)
    subs2 = split_grid(img2, (3, 3))  # 2 rows and 2 columns of remainder: one from each side
    np.testing.assert_array_equal(subs2[0, 0], img2[1:4, 1:4])
    np.testing.assert_array_equal(subs2[2, 2], img2[7:10, 7:10])


def _bad_files(tmp_path: Path) -> dict[str, Path]:
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"this is not an image")
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((2, 2), np.uint8))
    bad_npy = tmp_path / "bad.npy"
    bad_npy.write_bytes(b"\x93NUMPY broken")
    cube = tmp_path / "cube.npy"
    np.save(cube, np.zeros((4, 4, 4)))
    return {"garbage": garbage, "tiny": tiny, "bad_npy": bad_npy, "cube": cube}


@pytest.mark.parametrize(
    ("case", "extra", "needle"),
    [
        ("missing", [], "no such file"),
        ("dir", [], "not a file"),
        ("garbage", [], "not an image"),
        ("tiny", [], "smaller than the 3 x 3 grid"),
        ("bad_npy", [], ".npy"),
        ("cube", [], "2-D"),
        ("example", ["--grid", "3by3"], "--grid"),
        ("example", ["--grid", "0x3"], "--grid"),
        ("example", ["--fom", "lab", "--lab-param", "nope=1"], "nope"),
        ("example", ["--fom", "lab", "--lab-param", "a=-2"], "minimum"),
    ],
)
def test_bad_input_is_one_line_and_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            case: str, extra: list[str], needle: str) -> None:
    files = _bad_files(tmp_path)
    target = {"missing": str(tmp_path / "nope.png"), "dir": str(tmp_path),
              "example": "example"}.get(case) or str(files[case])
    rc = main(["score", target, *extra])
    captured = capsys.readouterr()
    assert rc != 0
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("avgs score: error:") and needle in lines[0]


def test_bad_input_through_the_real_command_has_no_traceback(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.jpg"
    garbage.write_bytes(b"\xff\xd8 not really a jpeg")
    for args in ([str(tmp_path / "missing.png")], [str(garbage)], ["example", "--grid", "x"]):
        res = run_cli(*args)
        assert res.returncode != 0
        assert "Traceback" not in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_shipped_example_is_what_its_script_makes() -> None:
    import importlib.util

    script = example_path().with_name("make_example.py")
    spec = importlib.util.spec_from_file_location("make_example", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    made = mod.shade(mod.heights(np.random.default_rng(mod.SEED)))
    shipped = cv2.imread(str(example_path()), cv2.IMREAD_GRAYSCALE)
    assert shipped.shape == (300, 300)
    # Same bits here; elsewhere a libm may round a few gray levels the other way.
    diff = np.abs(made.astype(int) - shipped.astype(int))
    assert diff.max() <= 1 and np.count_nonzero(diff) < 100
