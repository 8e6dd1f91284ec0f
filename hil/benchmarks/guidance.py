"""Guidance benchmarks: the guidance step over the cycles of real landings, and the per-scan cost of its parts.

`guidance.step` flies one lockstep landing of each mode on paper-lab (seed 3)
in this process: the simulator's world (`sim_bridge.app.World`: the
scenario's surface, lander, gimbal and rendered camera) and the guidance step,
cycle by cycle as the executive runs it (the outstanding request placed again
for the pose at exposure, the scan taken, the step, its gimbal pointing and
bias flown to the next boundary). Each cycle's state and inputs are kept, and
the step is then timed on every one of them, the least of `repeats` runs each: `step_ms` for
the default mode (guided), `lab_step_ms` and `digital_step_ms` for the paper's
modes, every cycle of the landing counted (standby, track, locked), with the
aim at the 99th percentile. `guidance.per_scan` times the figures of merit and
the footprint-scale scores on random 3 x 3 x 100 x 100 scans.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from functools import cache

import numpy as np

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.contrast import digital_foms
from avgs_fsw.core.guidance import (
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Mode,
    initial_state,
    place_for_exposure,
    step,
)
from avgs_fsw.core.impact import predict_impact
from avgs_fsw.core.labrating import LabRatingParams, lab_ratings
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.core.spot import (
    best_spot,
    relief_heights,
    relief_score,
    shadow_clearance,
    shadow_score,
    spot_map,
)
from avgs_fsw.core.texture import gradient_contrast
from avgs_fsw.executive import pose_at_exposure
from avgs_fsw.params import from_mapping
from hil.bench import Benchmark, Target
from hil.errors import HilError
from hil.sil import guidance_for_mode
from sim_bridge.app import World
from sim_bridge.scenario import load_scenario

SCENARIO = "paper-lab"
SEED = 3
MODES = {"step_ms": "guided", "lab_step_ms": "guided-lab", "digital_step_ms": "guided-digital"}
_US = 1_000_000
_MAX_CYCLES = 400


@cache
def landing_cycles(scenario_name: str = SCENARIO, seed: int = SEED, mode: str = "guided",
                   guidance: tuple[tuple[str, object], ...] = (),
                   ) -> tuple[GuidanceParams, tuple[tuple[GuidanceState, GuidanceInputs], ...]]:
    """The parameters and every cycle's (state, inputs) of one lockstep landing flown in this process
    (`guidance`: settings over the mode's, as `--set guidance.KEY=VALUE` gives them)."""
    scenario = load_scenario(scenario_name)
    params = from_mapping(GuidanceParams, {**guidance_for_mode(scenario, mode), **dict(guidance)}, where="guidance")
    world = World(scenario, seed)
    cycle_us = int(round(scenario.run.cycle_s * _US))
    k = -(-world.t_us // cycle_us)
    state = initial_state()
    bias: tuple[float, float] | None = None
    cycles: list[tuple[GuidanceState, GuidanceInputs]] = []
    for _ in range(_MAX_CYCLES):
        t_us = k * cycle_us
        world.advance_to(t_us / _US, bias, 0.05)
        vehicle = world.vehicle_state()
        scan = None
        if state.outstanding is not None:
            state, request, _ = place_for_exposure(state, vehicle, t_us, params)
            if request is not None:
                scan = pose_at_exposure(world.render(request), vehicle, params)
        inputs = GuidanceInputs(t_us, vehicle, scan)
        cycles.append((state, inputs))
        state, cmds, _ = step(state, inputs, params)
        if cmds.gimbal_pitch_yaw_deg is not None:
            world.point_gimbal(math.radians(cmds.gimbal_pitch_yaw_deg[0]), math.radians(cmds.gimbal_pitch_yaw_deg[1]))
        if cmds.bias_vel_ne_mps is not None:  # else the bias in force is held, as the vehicle does
            bias = cmds.bias_vel_ne_mps
        if state.mode is Mode.LANDED:
            return params, tuple(cycles)
        k += 1
    raise HilError(f"guidance benchmark: the {mode} landing on {scenario_name} (seed {seed}) did not touch down "
                   f"in {_MAX_CYCLES} cycles")


def _step(repeats: int) -> Mapping[str, Sequence[float]]:
    """Wall time of `guidance.step` on each cycle of a landing of each mode, the least of `repeats` runs
    (the step's own cost, not the machine's other work)."""
    out: dict[str, list[float]] = {}
    for metric, mode in MODES.items():
        params, cycles = landing_cycles(mode=mode)
        for s, inputs in cycles[:3]:  # warm: first-use imports and caches are not a cycle's cost
            step(s, inputs, params)
        best = [math.inf] * len(cycles)
        for _ in range(max(repeats, 1)):
            for k, (s, inputs) in enumerate(cycles):
                t0 = time.perf_counter()
                step(s, inputs, params)
                best[k] = min(best[k], (time.perf_counter() - t0) * 1e3)
        out[metric] = best
    return out


def _per_scan(repeats: int) -> Mapping[str, Sequence[float]]:
    """Wall time per 3 x 3 scan of 100 x 100 samples: digital, texture and laboratory FOMs, the spot map
    (40-sample windows) scored by texture, by shadows (random samples: the most shadows a scan can hold),
    and by the relief from the shading (sun along a diagonal of the mosaic, the largest frame it is
    integrated in); and one impact prediction from 1000 m on the contour (`predict_ms`), the cycle's other
    fixed cost."""
    rng = np.random.default_rng(0)
    req = ScanRequest(request_id=1, center_tan=(0.0, 0.0), half_width_tan=0.17, grid=(3, 3), samples=(100, 100))
    out: dict[str, list[float]] = {"digital_ms": [], "gradient_ms": [], "lab_ms": [], "spot_ms": [],
                                 "spot_shadow_ms": [], "spot_relief_ms": [], "predict_ms": []}
    lab = LabRatingParams()
    contour = DescentContour()
    lab_ratings(rng.random((3, 3, 100, 100), dtype=np.float32), lab)  # the filter design, once a process
    for _ in range(repeats):
        t = time.perf_counter()
        predict_impact((0.0, 0.0, -1000.0), (26.0, 15.0, 52.0), 1000.0, contour)
        out["predict_ms"].append((time.perf_counter() - t) * 1e3)
        sub = rng.random((3, 3, 100, 100), dtype=np.float32)
        t = time.perf_counter()
        lab_ratings(sub, lab)
        out["lab_ms"].append((time.perf_counter() - t) * 1e3)
    for _ in range(repeats):
        sub = rng.random((3, 3, 100, 100), dtype=np.float32)
        t0 = time.perf_counter()
        digital_foms(sub)
        t1 = time.perf_counter()
        gradient_contrast(sub)
        t2 = time.perf_counter()
        sm = spot_map(sub, req, 40)
        best_spot(sm.score, np.ones(sm.score.shape, dtype=bool))
        t3 = time.perf_counter()
        score = shadow_score(shadow_clearance(sub, 0.1), sm, 2.0)
        best_spot(score, np.ones(score.shape, dtype=bool))
        t4 = time.perf_counter()
        z = relief_heights(sub, 0.1, (0.6, 0.8), 30.0)
        score = relief_score(z, sm, 29)
        best_spot(score, np.ones(score.shape, dtype=bool))
        t5 = time.perf_counter()
        out["digital_ms"].append((t1 - t0) * 1e3)
        out["gradient_ms"].append((t2 - t1) * 1e3)
        out["spot_ms"].append((t3 - t2) * 1e3)
        out["spot_shadow_ms"].append((t4 - t2) * 1e3)
        out["spot_relief_ms"].append((t5 - t4 + t3 - t2) * 1e3)
    return out


BENCHMARKS = [
    Benchmark(
        name="guidance.step",
        run=_step,
        units={metric: "ms" for metric in MODES},
        targets={metric: Target(2.0, statistic="p99") for metric in MODES},
        default_repeats=5,
        group="guidance",
    ),
    Benchmark(
        name="guidance.per_scan",
        run=_per_scan,
        units={"digital_ms": "ms", "gradient_ms": "ms", "lab_ms": "ms", "spot_ms": "ms", "spot_shadow_ms": "ms",
               "spot_relief_ms": "ms", "predict_ms": "ms"},
        targets={"spot_ms": Target(10.0), "spot_shadow_ms": Target(20.0), "spot_relief_ms": Target(40.0),
                 "lab_ms": Target(10.0), "predict_ms": Target(2.0)},
        default_repeats=30,
        group="guidance",
    ),
]
