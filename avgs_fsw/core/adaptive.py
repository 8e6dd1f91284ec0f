"""Adaptive scanning: footprints judged on fine rasters, and where the next fine rasters go.

With `adaptive_scan`, below `adaptive_alt_m` and with a site chosen, each
exposure is a survey raster (the scan as placed, fewer samples per subframe)
and fine rasters, each one subframe of `adaptive_fine_samples` squared over
`adaptive_fine_m` of ground around a candidate footprint (placed by
`avgs_fsw.core.scanning`). The choice is then made on the fine samples:
every footprint-sized window of every fine raster is scored by its fine
texture (`avgs_fsw.core.spot`), as the footprint-scale choice scores the
survey's, or with `adaptive_fine_score = "peak"` by its strongest local
feature (`peak_scores`), and the best reachable one wins, the current site's own window
keeping it unless another is better by the hysteresis margin. All fine
rasters share one sampling, so their scores compare. The candidates for
the next exposure are the site and the best windows of the survey, apart
from each other by at least half a fine raster.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.geometry import (
    CameraPose,
    ground_to_tan,
    rays_to_ground,
    scan_ground_width_m,
    subframe_at_tan,
)
from avgs_fsw.core.guidance_types import GuidanceParams, GuidanceState
from avgs_fsw.core.impact import ImpactPrediction
from avgs_fsw.core.planning import reach_mask
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.spot import SpotMap, _ndi, best_spot, spot_map, window_samples_for
from avgs_fsw.errors import InputError

Refuse = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.bool_] | None]
"""Given the windows' mean levels, which of them to refuse (e.g. too steep), or None for none."""


def _windows(samples: npt.ArrayLike, req: ScanRequest, pose: CameraPose, ground_z: float,
             params: GuidanceParams) -> tuple[SpotMap, npt.NDArray[np.float64]] | None:
    """The footprint windows of one raster and their ground points, or None if it cannot hold one."""
    width_m = scan_ground_width_m(pose, req, ground_z)
    if width_m is None:
        return None
    across = req.grid[1] * req.samples[1]
    try:
        win = window_samples_for(params.spot_window_m, width_m, across)
        if win >= min(req.grid[0] * req.samples[0], across):
            return None
        sm = spot_map(samples, req, win)
    except InputError:
        return None
    return sm, rays_to_ground(pose, sm.center_tan, ground_z)


def peak_scores(samples: npt.ArrayLike, sm: SpotMap) -> npt.NDArray[np.float64]:
    """Per window of `sm`: the largest 3x3-smoothed departure from the 7x7 local level in the window, over
    the window's mean level (with a tenth of its texture score to order windows of equal peaks)."""
    from avgs_fsw.core.spot import mosaic

    m = mosaic(samples)
    ndi = _ndi()
    dev = ndi.uniform_filter(np.abs(m - ndi.uniform_filter(m, size=7, mode="reflect")), size=3, mode="reflect")
    win, step = sm.window_samples, sm.stride
    n, k = sm.score.shape
    out = np.empty((n, k), dtype=np.float64)
    for i in range(n):
        for j in range(k):
            out[i, j] = float(dev[i * step:i * step + win, j * step:j * step + win].max())
    level = np.maximum(np.asarray(sm.level, dtype=np.float64), 1e-6)
    res: npt.NDArray[np.float64] = out / level + 0.1 * np.asarray(sm.score, dtype=np.float64)
    return res


def _allowed(ground: npt.NDArray[np.float64], s: GuidanceState, pred: ImpactPrediction,
             params: GuidanceParams, sm: SpotMap, refuse: Refuse | None) -> npt.NDArray[np.bool_]:
    """Windows seen, reachable, inside the bound (if any is), and not refused (unless every one would be)."""
    ok: npt.NDArray[np.bool_] = np.isfinite(ground[..., 0])
    if params.reachability:
        ok &= reach_mask(s, ground, pred, params, tolerance_m=0.25 * params.spot_window_m)
    if params.site_bound != "none" and s.site_bound_ne_m is not None:
        n0, n1, e0, e1 = s.site_bound_ne_m
        inside = (ground[..., 0] >= n0) & (ground[..., 0] <= n1) & (ground[..., 1] >= e0) & (ground[..., 1] <= e1)
        if inside.any():
            ok &= inside
    if refuse is not None:
        bad = refuse(np.asarray(sm.level, dtype=np.float64))
        if bad is not None and (ok & ~bad).any():
            ok &= ~bad
    return ok


def fine_choice(s: GuidanceState, scan: Scan, pose: CameraPose, ground_z: float, pred: ImpactPrediction,
                params: GuidanceParams, refuse: Refuse | None = None
                ) -> tuple[tuple[float, float], tuple[int, int], float] | None:
    """The best reachable footprint window of the scan's fine rasters: (ground point, survey subframe
    holding it, score); None if there is none, or none beats the current site's by the margin."""
    scores: list[npt.NDArray[np.float64]] = []
    grounds: list[npt.NDArray[np.float64]] = []
    oks: list[npt.NDArray[np.bool_]] = []
    rid = scan.request.request_id
    for r, samples in zip(scan.request.extra_rasters, scan.extra_subframes, strict=False):
        req = ScanRequest(rid, r.center_tan, r.half_width_tan, r.grid, r.samples)
        got = _windows(samples, req, pose, ground_z, params)
        if got is None:
            continue
        sm, ground = got
        ok = _allowed(ground, s, pred, params, sm, refuse)
        sc = peak_scores(samples, sm) if params.adaptive_fine_score == "peak" else sm.score
        scores.append(np.asarray(sc, dtype=np.float64).ravel())
        grounds.append(ground.reshape(-1, 2))
        oks.append(ok.ravel())
    if not scores:
        return None
    score = np.concatenate(scores)
    ground = np.concatenate(grounds)
    ok = np.concatenate(oks)
    current: float | None = None
    if s.site_ne_m is not None:
        d = np.nan_to_num(np.hypot(ground[:, 0] - s.site_ne_m[0], ground[:, 1] - s.site_ne_m[1]), nan=np.inf)
        k = int(np.argmin(d))
        if float(d[k]) <= 0.5 * params.spot_window_m and bool(ok[k]):
            current = float(score[k])
    pick = best_spot(score[None, :], ok[None, :], current, params.hysteresis_margin)
    if pick is None:
        return None
    g = (float(ground[pick[1]][0]), float(ground[pick[1]][1]))
    return g, _subframe_of(scan.request, pose, g, ground_z), float(score[pick[1]])


def _subframe_of(req: ScanRequest, pose: CameraPose, g: tuple[float, float], ground_z: float) -> tuple[int, int]:
    """The survey subframe a ground point falls in (clamped to the grid; the centre one if it is not seen)."""
    uv = ground_to_tan(pose, g[0], g[1], ground_z)
    if uv is None:
        return req.grid[0] // 2, req.grid[1] // 2
    return subframe_at_tan(req, uv)


def fine_candidates(s: GuidanceState, scan: Scan, pose: CameraPose, ground_z: float, pred: ImpactPrediction,
                    params: GuidanceParams, refuse: Refuse | None = None) -> tuple[tuple[float, float], ...]:
    """Where the next exposure's fine rasters go: the site, then the best reachable windows of the survey
    (raster 0), each at least half a fine raster from those before it."""
    if s.site_ne_m is None:
        return ()
    out: list[tuple[float, float]] = [s.site_ne_m]
    got = _windows(scan.subframes, scan.request, pose, ground_z, params)
    if got is None or params.adaptive_fine_count < 2:
        return tuple(out)
    sm, ground = got
    ok = _allowed(ground, s, pred, params, sm, refuse)
    score = np.where(ok & np.isfinite(sm.score), sm.score, np.inf).ravel()
    pts = ground.reshape(-1, 2)
    apart = 0.5 * params.adaptive_fine_m
    for k in np.argsort(score, kind="stable"):
        if not math.isfinite(float(score[k])) or len(out) >= params.adaptive_fine_count:
            break
        p = (float(pts[k][0]), float(pts[k][1]))
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) >= apart for q in out):
            out.append(p)
    return tuple(out)
