"""Guidance benchmarks: the per-scan cost of the figures of merit and of the footprint-scale choice."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import numpy as np

from avgs_fsw.core.contrast import digital_foms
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
from hil.bench import Benchmark, Target


def _per_scan(repeats: int) -> Mapping[str, Sequence[float]]:
    """Wall time per 3 x 3 scan of 100 x 100 samples: digital and texture FOMs, the spot map (40-sample
    windows) scored by texture, by shadows (random samples: the most shadows a scan can hold), and by the
    relief from the shading (sun along a diagonal of the mosaic, the largest frame it is integrated in)."""
    rng = np.random.default_rng(0)
    req = ScanRequest(request_id=1, center_tan=(0.0, 0.0), half_width_tan=0.17, grid=(3, 3), samples=(100, 100))
    out: dict[str, list[float]] = {"digital_ms": [], "gradient_ms": [], "spot_ms": [], "spot_shadow_ms": [],
                                 "spot_relief_ms": []}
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
        name="guidance.per_scan",
        run=_per_scan,
        units={"digital_ms": "ms", "gradient_ms": "ms", "spot_ms": "ms", "spot_shadow_ms": "ms",
               "spot_relief_ms": "ms"},
        targets={"spot_ms": Target(10.0), "spot_shadow_ms": Target(20.0), "spot_relief_ms": Target(40.0)},
        default_repeats=30,
        group="guidance",
    ),
]
