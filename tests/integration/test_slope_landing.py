"""A smooth tilted plane beside smooth level ground: `guided` refuses the slope and lands on the level.

The surface is the synthetic `tilted` elevation model (sim_bridge.surface.dem):
an 80 m wide plane tilted 15 deg toward a 30 deg sun in the west, level ground
on both sides, the same fine granularity and albedo everywhere and no rocks,
so the plane's only hazard is its slope (the limit is 10 deg). The lander is
aimed at the plane. Texture cannot tell the plane from the level ground, and
the plane is the brighter, so it reads the smoother: without the slope
estimate `guided` lands on it (the control landing, which shows the test can
fail); with it, the plane's subframes are refused and it lands level and safe.
Both are real lockstep landings (`run_sil`: the two programs, MAVLink and
Zenoh on loopback).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.sil import SilOptions, run_sil

pytestmark = pytest.mark.timeout(240)

TILT_DEG = 15.0
EDGE_EAST_M, WIDTH_M = 0.0, 80.0
SCENARIO = f"""
name = "tilted-plane"
description = "a smooth plane tilted {TILT_DEG} deg toward the sun between level ground"

[surface]
seed = 1
preset = "dem"
path = "synthetic:tilted,size_m=600,spacing_m=0.5,tilt_deg={TILT_DEG},width_m={WIDTH_M},edge_east_m={EDGE_EAST_M}"

[sun]
elevation_deg = 30.0
azimuth_deg = 270.0

[initial]
on_contour = true
alt_m = 700.0
flight_path_angle_deg = 10.0
heading_deg = 0.0
aim_north_m = 0.0
aim_east_m = -40.0

[guidance]
activation_alt_m = 1000.0
"""


@pytest.fixture(scope="module")
def fly(tmp_path_factory: pytest.TempPathFactory, avgs_cache_dir: Path) -> Callable[..., dict[str, Any]]:
    root = tmp_path_factory.mktemp("tilted")
    scenario = root / "tilted-plane.toml"
    scenario.write_text(SCENARIO)

    def run(name: str, *overrides: str) -> dict[str, Any]:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
            out = root / name
            run_sil(SilOptions(scenario=str(scenario), seed=1, mode="guided", out=out, gcs_url=None,
                               overrides=overrides, timeout_s=200.0, plots=False))
        summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
        summary["events"] = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
        return summary

    return run


def _on_plane(touchdown: dict[str, Any]) -> bool:
    return EDGE_EAST_M - WIDTH_M <= touchdown["y_m"] < EDGE_EAST_M


def test_without_the_slope_estimate_guided_lands_on_the_bright_plane(fly: Callable[..., dict[str, Any]]) -> None:
    run = fly("no-refusal", "guidance.slope_refusal=false")
    td = run["touchdown"]
    assert _on_plane(td) and td["slope_deg"] > 10.0 and run["verdict"] == "unsafe"


def test_guided_refuses_the_plane_and_lands_on_level_ground(fly: Callable[..., dict[str, Any]]) -> None:
    run = fly("guided")
    td = run["touchdown"]
    refused = [e for e in run["events"] if e.get("kind") == "event" and e.get("event") == "slope_refused"]
    assert refused  # the plane's subframes were seen and refused
    assert not _on_plane(td) and td["slope_deg"] < 10.0 and run["verdict"] == "safe"
