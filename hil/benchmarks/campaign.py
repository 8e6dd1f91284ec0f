"""Campaign benchmarks: landings per second and the real-time factor of lockstep SIL landings.

`campaign.landing.paper-lab` flies landings one after the other on one worker
pair (`avgs sim --serve` + `avgs fsw --serve`) kept between them: the wall
time of each landing, its real-time factor (flight time / wall time) and the
pair's start-up. `campaign.throughput.paper-lab` runs a whole campaign (the
database, the progress, `workers` pairs in parallel, one per core) of
`repeats` guided landings and reports what the campaign itself measured.
The surface comes from the surface cache (the first run builds it).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.bench import Benchmark, Target

SCENARIO = "paper-lab"


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


STALL_MS = 5.0
"""A scan query that waits this long for the simulator to serve it is a stall (a wait that slept through it:
the lockstep wait used to serve queries only between selects of 50 ms)."""


def _landings(repeats: int) -> Mapping[str, Sequence[float]]:
    """Landings on a kept worker pair, and where their time goes.

    Per landing: wall time, real-time factor, CPU seconds of each process,
    lockstep handshakes (a cycle's wait for its answer, the scan served
    meanwhile), the scan queries that waited `STALL_MS` or more to be served
    (stalls), MAVLink messages per cycle each way; per cycle: the handshake,
    the query's wait, the guidance step and the scan render.
    """
    from hil.campaign import CampaignSpec, RunTask, WorkerPair, _context

    spec = CampaignSpec(SCENARIO, runs=repeats, modes=("guided",), seed=1)
    out: dict[str, list[float]] = {"landing_wall_s": [], "landings_per_s": [], "real_time_factor": [],
                                   "startup_s": [], "cpu_s_sim": [], "cpu_s_fsw": [], "stalls": [],
                                   "messages_per_cycle_to_fsw": [], "messages_per_cycle_from_fsw": [],
                                   "handshake_ms": [], "query_wait_ms": [], "step_ms": [], "render_ms": []}
    with tempfile.TemporaryDirectory(prefix="avgs-bench-") as tmp:
        ctx = _context(spec, Path(tmp), False)
        t0 = time.perf_counter()
        with WorkerPair(spec, Path(tmp) / "workers", "bench") as pair:
            out["startup_s"].append(time.perf_counter() - t0)
            warm = RunTask(0, "guided", spec.seed, spec.seed)
            pair.fly(warm, ctx.config_for(warm))  # builds or loads the surface
            for i in range(repeats):
                task = RunTask(i + 1, "guided", spec.seed + i + 1, spec.seed)
                assert pair.sim is not None and pair.fsw is not None
                events = Path(tmp) / f"events-{i}.jsonl"
                cpu0 = (_cpu_s(pair.sim.popen.pid), _cpu_s(pair.fsw.popen.pid))
                t = time.perf_counter()
                raw = pair.fly(task, ctx.config_for(task), events_path=events)
                wall = time.perf_counter() - t
                out["cpu_s_sim"].append(_cpu_s(pair.sim.popen.pid) - cpu0[0])
                out["cpu_s_fsw"].append(_cpu_s(pair.fsw.popen.pid) - cpu0[1])
                rec = raw["record"]
                timing = rec.get("timing") or {}
                cycles = max(1, int(rec.get("cycles") or 1))
                out["landing_wall_s"].append(wall)
                out["landings_per_s"].append(1.0 / wall)
                out["real_time_factor"].append(float(rec["sim_time_s"]) / wall)
                hs = [float(v) for v in timing.get("handshake_ms", [])]
                out["handshake_ms"].extend(hs)
                waits = [float(v) for v in timing.get("query_wait_ms", [])]
                out["query_wait_ms"].extend(waits)
                out["stalls"].append(float(sum(1 for v in waits if v >= STALL_MS)))
                out["render_ms"].extend(float(v) for v in timing.get("render_ms", []))
                out["messages_per_cycle_to_fsw"].append(float(timing.get("messages_to_fsw", 0)) / cycles)
                out["messages_per_cycle_from_fsw"].append(float(timing.get("messages_from_fsw", 0)) / cycles)
                for line in events.read_text().splitlines():
                    e = json.loads(line)
                    if e.get("kind") == "cycle":
                        out["step_ms"].append(float(e["step_ms"]))
    return out


def _throughput(repeats: int) -> Mapping[str, Sequence[float]]:
    from hil.campaign import CampaignSpec, default_workers, run_campaign

    spec = CampaignSpec(SCENARIO, runs=repeats, modes=("guided",), seed=1)
    with tempfile.TemporaryDirectory(prefix="avgs-bench-") as tmp:
        result = run_campaign(spec, Path(tmp), workers=default_workers(), progress=False, report=False)
    t = result.summary["throughput"]
    return {"landings_per_s": [float(t["landings_per_s"])], "real_time_factor": [float(t["real_time_factor"])],
            "workers": [float(t["workers"])], "campaign_wall_s": [float(t["wall_s"])]}


BENCHMARKS = [
    Benchmark(
        name=f"campaign.landing.{SCENARIO}",
        run=_landings,
        units={"landing_wall_s": "s", "landings_per_s": "1/s", "real_time_factor": "x", "startup_s": "s",
               "cpu_s_sim": "s", "cpu_s_fsw": "s", "stalls": "per landing", "messages_per_cycle_to_fsw": "",
               "messages_per_cycle_from_fsw": "", "handshake_ms": "ms", "query_wait_ms": "ms", "step_ms": "ms", "render_ms": "ms"},
        targets={"landing_wall_s": Target(0.3), "real_time_factor": Target(100.0, lower_is_better=False),
                 "stalls": Target(0.0), "handshake_ms": Target(10.0, statistic="p99"),
                 "step_ms": Target(2.0, statistic="p99"), "render_ms": Target(2.0)},
        default_repeats=10,
        group="campaign",
    ),
    Benchmark(
        name=f"campaign.throughput.{SCENARIO}",
        run=_throughput,
        units={"landings_per_s": "1/s", "real_time_factor": "x", "workers": "pairs", "campaign_wall_s": "s"},
        targets={"landings_per_s": Target(4.0, lower_is_better=False)},
        default_repeats=20,
        group="campaign",
    ),
]


def _fom_ranking(scenario: str, alts: tuple[float, ...], half_width_m: float):  # type: ignore[no-untyped-def]
    """How well each figure of merit picks the safest subframe of a nadir scan, by altitude.

    For `repeats` random scan centres over the central square of the surface
    (surface seed 1), a 3 x 3 scan of 100 x 100 samples at each altitude,
    rendered with the scenario's camera (and the lab rating with the scenario's
    calibrated constants): the true safe fraction (hazard map)
    of the subframe each figure of merit's lowest score picks, beside the best
    and the mean subframe. One sample per metric: the mean over the scans.
    """
    def run(repeats: int) -> Mapping[str, Sequence[float]]:
        import numpy as np

        from avgs_fsw.core.choice import choose
        from avgs_fsw.core.contrast import digital_foms
        from avgs_fsw.core.geometry import (
            CameraPose,
            centered_request,
            footprints,
            half_width_tan_for,
        )
        from avgs_fsw.core.labrating import LabRatingParams, lab_ratings
        from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
        from avgs_fsw.core.texture import gradient_contrast
        from avgs_fsw.params import from_mapping
        from sim_bridge.app import build_scene
        from sim_bridge.camera.render import take_scan
        from sim_bridge.scenario import load_scenario
        from sim_bridge.surface.cache import cached_unsafe

        sc = load_scenario(scenario)
        scene = build_scene(sc, 1)
        surf = scene.surface
        unsafe = np.asarray(cached_unsafe(surf, sc.surface_preset, sc.surface_params, 1, sc.hazard))
        rng = np.random.default_rng(5)
        half = half_width_tan_for(20.0)
        # the lab rating with the scenario's calibrated constants ([guidance.lab]), as its runs fly it
        lab_params = from_mapping(LabRatingParams, sc.guidance.get("lab", {}), where="[guidance.lab]")
        foms = {"digital": digital_foms, "lab": lambda v: lab_ratings(v, lab_params),
                "gradient": gradient_contrast}

        def safe_fraction(corners: Any) -> float:
            i0, j0 = surf.to_index(float(corners[:, 0].min()), float(corners[:, 1].min()))
            i1, j1 = surf.to_index(float(corners[:, 0].max()), float(corners[:, 1].max()))
            block = unsafe[max(int(i0), 0):int(i1) + 1, max(int(j0), 0):int(j1) + 1]
            return float(1.0 - block.mean()) if block.size else 0.0

        acc: dict[str, list[float]] = {}
        cen = surf.center_ne_m
        for _ in range(repeats):
            p = (cen[0] + rng.uniform(-half_width_m, half_width_m), cen[1] + rng.uniform(-half_width_m, half_width_m))
            for alt in alts:
                gz = -float(surf.height_at(*p))
                pos = (p[0], p[1], gz - alt)
                req = centered_request(CameraPose(pos, NADIR_NORTH_UP_Q), p, gz, half, 1, (3, 3), (100, 100), 0)
                scan = take_scan(req, pos, NADIR_NORTH_UP_Q, scene, sc.camera, rng, frame_counter=1,
                                 t_exposure_us=0)
                values = np.asarray(scan.subframes, dtype=np.float64)
                fp = footprints(CameraPose(pos, NADIR_NORTH_UP_Q), scan.request, gz)
                sf = np.array([[safe_fraction(fp[r, c]) for c in range(3)] for r in range(3)])
                a = int(alt)
                acc.setdefault(f"best_{a}m", []).append(float(sf.max()))
                acc.setdefault(f"mean_{a}m", []).append(float(sf.mean()))
                for name, f in foms.items():
                    fom = f(values)
                    acc.setdefault(f"{name}_min_{a}m", []).append(float(sf[choose(fom, "min")]))
                    acc.setdefault(f"{name}_rowcol_{a}m", []).append(float(sf[choose(fom, "row-column")]))
        return {k: [float(np.mean(v))] for k, v in acc.items()}

    return run


BENCHMARKS += [
    Benchmark(
        name="campaign.fom-ranking.paper-lab",
        run=_fom_ranking("paper-lab", (800.0, 600.0, 400.0, 250.0, 100.0, 40.0), 225.0),
        units={}, default_repeats=60, group="campaign",
    ),
    Benchmark(
        name="campaign.fom-ranking.paper-digital",
        run=_fom_ranking("paper-digital", (1000.0, 600.0, 300.0, 100.0, 40.0), 150.0),
        units={}, default_repeats=40, group="campaign",
    ),
]
