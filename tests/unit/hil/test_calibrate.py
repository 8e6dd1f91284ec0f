"""`avgs calibrate`: the lab rating's constants from the camera and the hazard map, on a small surface."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from avgs_fsw.core.labrating import LabRatingParams
from avgs_fsw.params import from_mapping
from hil.calibrate import calibrate_lab
from hil.cli import main
from hil.errors import UsageError
from sim_bridge.scenario import load_scenario

#: A small paper-digital surface (60 m at 0.25 m), scanned from low enough that the scans lie on it.
SURFACE = {"size_m": 60.0, "spacing_m": 0.25, "rock_count": 300, "boulder_count": 12, "rill_count": 0,
           "large_crater_count": 0}
SETS = [f"surface.{k}={v}" for k, v in SURFACE.items()]
ALTITUDES = (60.0, 30.0)
WEIGHTS = (0.0, 1.0, 4.0)


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "avgs-cache"))


def _scenario(camera: dict[str, str] | None = None):  # type: ignore[no-untyped-def]
    return load_scenario("paper-digital", {"surface": dict(SURFACE), "camera": dict(camera or {})})


def test_the_offsets_are_what_the_camera_reads_with_nothing_to_see() -> None:
    quiet = calibrate_lab(_scenario({"shot_noise": "off", "electronic_noise_fs": "0", "dark_level_fs": "0.05"}),
                          surface_seed=1, points=2, altitudes_m=ALTITUDES, weights=WEIGHTS)
    assert quiet.c == quiet.e == pytest.approx(0.05)  # the video of no light
    assert abs(quiet.b) < 1e-9 and abs(quiet.d) < 1e-9  # a noiseless featureless scene: no AC at all
    assert quiet.featureless_channels[0] == pytest.approx(quiet.median_level_fs, rel=1e-3)
    noisy = calibrate_lab(_scenario(), surface_seed=1, points=2, altitudes_m=ALTITUDES, weights=WEIGHTS)
    noisier = calibrate_lab(_scenario({"electronic_noise_fs": "0.012"}), surface_seed=1, points=2,
                            altitudes_m=ALTITUDES, weights=WEIGHTS)
    assert 0.0 < noisy.b < noisier.b and 0.0 < noisy.d < noisier.d
    assert noisy.c == 0.0


def test_the_weight_chosen_is_the_one_that_agrees_best_with_the_hazard_map() -> None:
    cal = calibrate_lab(_scenario(), surface_seed=1, points=4, altitudes_m=ALTITUDES, weights=WEIGHTS)
    assert set(cal.picked_safe) == set(WEIGHTS)
    assert cal.score(cal.a) == max(cal.score(a) for a in WEIGHTS)
    for values in (*cal.picked_safe.values(), cal.picked_safe_printed):
        assert len(values) == len(ALTITUDES)
        assert all(0.0 <= v <= best + 1e-12 for v, best in zip(values, cal.best_safe, strict=True))
    assert all(0.0 <= m <= b <= 1.0 for m, b in zip(cal.mean_safe, cal.best_safe, strict=True))
    table = from_mapping(LabRatingParams, tomllib.loads(cal.to_toml())["guidance"]["lab"])
    assert (table.a, table.b, table.d) == (cal.a, round(cal.b, 5), round(cal.d, 5))
    again = calibrate_lab(_scenario(), surface_seed=1, points=4, altitudes_m=ALTITUDES, weights=WEIGHTS)
    assert again.to_json() == cal.to_json()  # seeded: the same calibration every time


def test_the_command_prints_the_table_and_what_to_put_in_the_scenario(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_json = tmp_path / "cal.json"
    args = ["calibrate", "--scenario", "paper-digital", "--surface-seed", "1", "--points", "2",
            "--altitude", "60", "--altitude", "30", "--no-progress", "--json", str(out_json)]
    for s in SETS:
        args += ["--set", s]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "true safe fraction of the subframe picked" in out and "<- chosen" in out
    lab = tomllib.loads(out[out.index("[guidance.lab]"):])["guidance"]["lab"]
    data = json.loads(out_json.read_text())
    assert lab["a"] == data["constants"]["a"] and data["altitudes_m"] == [60.0, 30.0]


def test_bad_input_is_named() -> None:
    with pytest.raises(UsageError, match="--points 0"):
        calibrate_lab(_scenario(), surface_seed=1, points=0, altitudes_m=ALTITUDES)
    with pytest.raises(UsageError, match="altitudes"):
        calibrate_lab(_scenario(), surface_seed=1, points=1, altitudes_m=(-5.0,))
    assert main(["calibrate", "--scenario", "no-such-scenario", "--no-progress"]) != 0
