"""The camera benchmark runs (on a small surface here) and reports every metric it names."""

import numpy as np

from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import ScanRequest
from hil.benchmarks.camera import BENCHMARKS, run_pyramid, run_scans, synthetic_surface
from sim_bridge.camera import CameraParams, RadianceMap, render_scan


def test_benchmark_metrics_are_reported() -> None:
    scans = run_scans(2, n=600, warmup=0)
    bench = next(b for b in BENCHMARKS if b.name == "camera.scan")
    assert set(scans) == set(bench.targets)
    assert all(len(v) == 2 and min(v) > 0.0 for k, v in scans.items() if k != "scan_all_ms")
    assert len(run_pyramid(1, n=600)["pyramid_build_s"]) == 1


def test_consecutive_scans_do_not_share_memory() -> None:
    surface, radiance = synthetic_surface(600)
    scene = RadianceMap.build(surface, radiance)
    req = ScanRequest(1, (0.0, 0.0), 0.2)
    rng = np.random.default_rng(0)
    a = render_scan(req, (30.0, 30.0, -50.0), NADIR_NORTH_UP_Q, scene, CameraParams(), rng)
    a_copy = a.copy()
    b = render_scan(req, (20.0, 25.0, -80.0), NADIR_NORTH_UP_Q, scene, CameraParams(), rng)
    assert np.array_equal(a, a_copy) and not np.shares_memory(a, b)
