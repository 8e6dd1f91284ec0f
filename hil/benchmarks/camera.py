"""Camera benchmarks: one 3 x 3 scan of 100 x 100 subframes on a 4600 x 4600 surface, the nominal
scan of a paper-lab landing, and the pyramid build.

The surface of `camera.scan` is synthetic (random texture on smooth relief, 0.1 m grid) so the
measurement depends on the camera alone. `camera.scan.paper-lab` takes the nominal scan (3 x 3
subframes of 100 x 100 samples over a 20 degree field, `take_scan` as the simulator calls it,
with a fresh exposure's noise) over the paper-lab surface at the altitudes a landing scans from.
The radiance pyramid is built once before the scans are timed, as the simulator does once per
surface and sun.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from avgs_fsw.core.rotation import quat_from_euler
from avgs_fsw.core.scan import ScanRequest
from hil.bench import Benchmark, Target
from sim_bridge.camera import (
    CameraParams,
    GimbalParams,
    GimbalState,
    RadianceMap,
    camera_attitude,
    render_scan,
)
from sim_bridge.surface.model import Surface

GRID_N = 4600
SPACING_M = 0.1
SCAN_BUDGET_MS = 5.0

# (metric, altitude m, body roll/pitch/yaw deg, gimbal pitch/yaw deg, scan centre (u, v), half-width tan)
SCENARIOS = (
    ("scan_nadir_1000m_ms", 1000.0, (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.2),
    ("scan_tilted_300m_ms", 300.0, (5.0, 15.0, 30.0), (0.0, 0.0), (0.1, -0.05), 0.2),
    ("scan_nadir_100m_ms", 100.0, (2.0, -3.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.2),
    ("scan_gimbal_15m_ms", 15.0, (0.0, 10.0, 0.0), (20.0, 10.0), (0.05, 0.05), 0.25),
)


@functools.lru_cache(maxsize=2)
def synthetic_surface(n: int = GRID_N, seed: int = 0) -> tuple[Surface, np.ndarray]:
    """A square surface of n x n samples: smooth relief (metres) and a textured radiance (0..1)."""
    rng = np.random.default_rng(seed)
    coarse = rng.standard_normal((max(n // 64, 4), max(n // 64, 4))).astype(np.float32)
    heights = np.asarray(cv2.resize(coarse, (n, n), interpolation=cv2.INTER_CUBIC), dtype=np.float32) * 3.0
    radiance = rng.random((n, n), dtype=np.float32)
    radiance *= 0.5
    radiance += 0.25
    albedo = np.broadcast_to(np.float32(1.0), (n, n))
    return Surface(heights, albedo, SPACING_M), radiance


def _scene(n: int) -> RadianceMap:
    surface, radiance = synthetic_surface(n)
    return RadianceMap.build(surface, radiance)


def run_scans(repeats: int, n: int = GRID_N, warmup: int = 3) -> Mapping[str, Sequence[float]]:
    """Milliseconds per default-parameter scan, for each scenario over the middle of the surface."""
    scene = _scene(n)
    params = CameraParams()
    gimbal = GimbalParams()
    rng = np.random.default_rng(1)
    mid = (n - 1) * SPACING_M / 2.0
    out: dict[str, list[float]] = {}
    for metric, alt_m, (roll, pitch, yaw), (g_pitch, g_yaw), center, hw in SCENARIOS:
        body_q = quat_from_euler(math.radians(roll), math.radians(pitch), math.radians(yaw))
        cam_q = camera_attitude(body_q, GimbalState(math.radians(g_pitch), math.radians(g_yaw)), gimbal)
        pos = (mid, mid, -(alt_m + float(scene.surface.height_at(mid, mid))))
        req = ScanRequest(1, center, hw)
        for _ in range(warmup):
            render_scan(req, pos, cam_q, scene, params, rng)
        samples = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            render_scan(req, pos, cam_q, scene, params, rng)
            samples.append((time.perf_counter() - t0) * 1e3)
        out[metric] = samples
    out["scan_all_ms"] = [s for k in list(out) for s in out[k]]
    return out


NOMINAL_SCENARIO = "paper-lab"
NOMINAL_ALTS_M = (900.0, 600.0, 300.0, 100.0, 30.0)
NOMINAL_BUDGET_MS = 2.0


def run_nominal(repeats: int, scenario: str = NOMINAL_SCENARIO, warmup: int = 3) -> Mapping[str, Sequence[float]]:
    """Milliseconds per nominal scan: for each repeat a random point of the central half of the
    scenario's surface (seed 1), one nadir scan from each of `NOMINAL_ALTS_M` over it."""
    from avgs_fsw.core.geometry import CameraPose, centered_request, half_width_tan_for
    from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
    from sim_bridge.app import build_scene
    from sim_bridge.camera import take_scan
    from sim_bridge.scenario import load_scenario

    sc = load_scenario(scenario)
    scene = build_scene(sc, 1)
    surf = scene.surface
    half_m = (min(surf.shape) - 1) * surf.spacing_m / 4.0
    cen = surf.center_ne_m
    rng = np.random.default_rng(7)
    hw = half_width_tan_for(20.0)
    samples: list[float] = []
    for k in range(warmup + repeats):
        p = (cen[0] + rng.uniform(-half_m, half_m), cen[1] + rng.uniform(-half_m, half_m))
        gz = -float(surf.height_at(*p))
        for alt in NOMINAL_ALTS_M:
            pos = (p[0], p[1], gz - alt)
            req = centered_request(CameraPose(pos, NADIR_NORTH_UP_Q), p, gz, hw, k, (3, 3), (100, 100))
            noise = np.random.default_rng([k, int(alt)])
            t0 = time.perf_counter()
            take_scan(req, pos, NADIR_NORTH_UP_Q, scene, sc.camera, noise, frame_counter=k, t_exposure_us=0)
            if k >= warmup:
                samples.append((time.perf_counter() - t0) * 1e3)
    return {"nominal_scan_ms": samples}


def run_pyramid(repeats: int, n: int = GRID_N) -> Mapping[str, Sequence[float]]:
    """Seconds to build the radiance and height pyramids of an n x n surface."""
    surface, radiance = synthetic_surface(n)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        RadianceMap.build(surface, radiance)
        samples.append(time.perf_counter() - t0)
    return {"pyramid_build_s": samples}


BENCHMARKS = [
    Benchmark(
        "camera.scan",
        run_scans,
        units={name: "ms" for name in [s[0] for s in SCENARIOS] + ["scan_all_ms"]},
        targets={name: Target(SCAN_BUDGET_MS) for name in [s[0] for s in SCENARIOS] + ["scan_all_ms"]},
        default_repeats=50,
        group="camera",
    ),
    Benchmark(
        "camera.scan.paper-lab",
        run_nominal,
        units={"nominal_scan_ms": "ms"},
        targets={"nominal_scan_ms": Target(NOMINAL_BUDGET_MS)},
        default_repeats=40,
        group="camera",
    ),
    Benchmark(
        "camera.pyramid",
        run_pyramid,
        units={"pyramid_build_s": "s"},
        default_repeats=5,
        group="camera",
    ),
]
