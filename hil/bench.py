"""Benchmarks: named measurements reported as medians (and spreads) over repeats.

Each module in `hil/benchmarks/` defines `BENCHMARKS`, a list of `Benchmark`.
A benchmark's `run(repeats)` returns a mapping from metric name to the list of
samples it took (one per repeat, or more); the harness reports median, p10,
p90 and, for latency metrics, p99. Targets are stated beside each metric so a
report says whether the aim was met, as a ratio, not as a pass/fail test.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

import hil.benchmarks


@dataclass(frozen=True, slots=True)
class Target:
    """An aim for a metric: `value` in the metric's unit, met when below (or above) it."""

    value: float
    lower_is_better: bool = True
    statistic: str = "median"


@dataclass(frozen=True, slots=True)
class Benchmark:
    """A named measurement. `run(repeats)` returns samples per metric (name -> list)."""

    name: str
    run: Callable[[int], Mapping[str, Sequence[float]]]
    units: Mapping[str, str] = field(default_factory=dict)
    targets: Mapping[str, Target] = field(default_factory=dict)
    default_repeats: int = 20
    group: str = "misc"


def discover() -> list[Benchmark]:
    """Every benchmark that ships, in module order."""
    out: list[Benchmark] = []
    for mod in sorted(pkgutil.iter_modules(hil.benchmarks.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"hil.benchmarks.{mod.name}")
        out.extend(getattr(module, "BENCHMARKS", []))
    return out


def summarize(samples: Sequence[float]) -> dict[str, float]:
    """Median, p10, p90, p99, min, max and count of a list of samples."""
    a = np.asarray(samples, dtype=float)
    if a.size == 0:
        return {"n": 0.0}
    return {
        "n": float(a.size),
        "median": float(np.median(a)),
        "p10": float(np.percentile(a, 10)),
        "p90": float(np.percentile(a, 90)),
        "p99": float(np.percentile(a, 99)),
        "min": float(a.min()),
        "max": float(a.max()),
    }
