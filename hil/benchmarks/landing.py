"""Landing benchmarks: a whole guided lockstep landing with both programs, and the flight software's cycle latency.

`landing.lockstep` flies the landing `avgs sil` flies with no arguments
(paper-digital, seed 0, guided, lockstep, the scenario's own surface, the
ground-station link on) with `run_sil`, pictures off, and reports its wall
time from starting the two programs to the summary (startup included) and its
real-time factor, the vehicle time flown over that wall time (aim: 10, a 30 s
descent in 3 s). `sim_run_s` is the part from the simulator's camera server up
to its end (waiting for the flight software's first heartbeat included): the
rest is the two programs starting and the world being set up. The surface is
built into the cache (AVGS_CACHE_DIR, default ~/.cache/avgs) by a first
landing that is not counted.

`landing.cycle_latency` reads the flight software's events of such landings:
for each cycle that took a scan, the wall time from the scan received to the
last command of the cycle sent (`latency_ms`), and the guidance step alone
(`step_ms`). The scan's round trip over Zenoh is `zenoh.scan_round_trip`.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.bench import Benchmark, Target
from hil.errors import HilError
from hil.sil import SilOptions, run_sil

SEED = 0


def _fly(out: Path) -> dict[str, Any]:
    summary = run_sil(SilOptions(seed=SEED, out=out, plots=False, timeout_s=300.0))
    if summary.get("touchdown") is None or summary.get("failure"):
        raise HilError(f"landing benchmark: the landing did not end in a touchdown ({summary.get('reasons')})")
    return summary


def _landings(repeats: int, root: Path) -> list[tuple[Path, dict[str, Any]]]:
    """A warm-up landing (it fills the surface cache), then `repeats` counted ones."""
    _fly(root / "warmup")
    return [(root / f"run{i}", _fly(root / f"run{i}")) for i in range(repeats)]


def _lockstep(repeats: int) -> Mapping[str, Sequence[float]]:
    with tempfile.TemporaryDirectory(prefix="avgs-bench-landing-") as tmp:
        runs = _landings(repeats, Path(tmp))
        records = [json.loads((out / "sim.json").read_text()) for out, _ in runs]
    return {
        "wall_s": [s["wall_time_s"] for _, s in runs],
        "real_time_factor": [s["sim_time_s"] / s["wall_time_s"] for _, s in runs],
        "sim_time_s": [s["sim_time_s"] for _, s in runs],
        "sim_run_s": [rec["wall_time_s"] for rec in records],
    }


def _cycle_latency(repeats: int) -> Mapping[str, Sequence[float]]:
    latency: list[float] = []
    step: list[float] = []
    with tempfile.TemporaryDirectory(prefix="avgs-bench-latency-") as tmp:
        for out, _ in _landings(repeats, Path(tmp)):
            for line in (out / "events.jsonl").read_text().splitlines():
                rec = json.loads(line)
                if rec.get("kind") != "cycle":
                    continue
                step.append(float(rec["step_ms"]))
                if rec.get("latency_ms") is not None:
                    latency.append(float(rec["latency_ms"]))
    if not latency:
        raise HilError("cycle latency benchmark: no cycle took a scan")
    return {"latency_ms": latency, "step_ms": step}


BENCHMARKS = [
    Benchmark("landing.lockstep", _lockstep,
              units={"wall_s": "s", "real_time_factor": "x", "sim_time_s": "s", "sim_run_s": "s"},
              targets={"wall_s": Target(3.0), "real_time_factor": Target(10.0, lower_is_better=False)},
              default_repeats=5, group="landing"),
    Benchmark("landing.cycle_latency", _cycle_latency,
              units={"latency_ms": "ms", "step_ms": "ms"},
              targets={"latency_ms": Target(5.0, statistic="p99")},
              default_repeats=3, group="landing"),
]
