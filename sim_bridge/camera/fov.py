"""The total field of view (TFV) and the electronically placed scanned field (SFV) inside it.

A scan request names a square in the camera's tangent plane (u = x/z right,
v = y/z down): centre `center_tan`, half-width `half_width_tan`. The dissector
can deflect its beam only over the photocathode, so the square must lie inside
the TFV: |u|, |v| <= tan(TFV/2) for a square TFV, u^2 + v^2 <= tan^2(TFV/2)
for a circular one. Under the "clip" policy an oversized square is first shrunk
to the largest that fits, then its centre is moved towards the boresight until
it fits; under "refuse" the request is refused with the reason.

An exposure may hold several rasters (`ScanRequest.extra_rasters`), each
placed the same way inside the total field of view at its own zoom (zoom z
narrows it by z). The exposure is charged its time at the pixel clock
(`exposure_time_s`: samples, retraces, a settle before each raster after the
first, zoom changes); one longer than `max_exposure_s`, with more than
`max_rasters` rasters or more than `max_scan_samples` samples in all, is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.scan import Raster, ScanRequest
from sim_bridge.camera.params import CameraParams
from sim_bridge.camera.raster import raster_length
from sim_bridge.errors import SimError


class ScanRefused(SimError, ValueError):
    """The camera cannot take the scan asked for; the message says why."""


@dataclass(frozen=True, slots=True)
class ScanPlacement:
    """Where the scan is actually taken, and whether (and why) it differs from the request.

    `raster_clipped` says, per raster (raster 0 first), whether that raster was moved or shrunk.
    """

    request: ScanRequest
    clipped: bool = False
    reason: str | None = None
    raster_clipped: tuple[bool, ...] = (False,)
    exposure_s: float = 0.0


def tfv_half_tan(params: CameraParams, zoom: float = 1.0) -> float:
    """tan of half the total field of view (at `zoom`: narrowed by the zoom)."""
    return math.tan(math.radians(params.tfv_full_deg) / 2.0) / zoom


def _fits(cu: float, cv: float, hw: float, t: float, shape: str) -> bool:
    eps = 1e-12
    if shape == "square":
        return abs(cu) + hw <= t + eps and abs(cv) + hw <= t + eps
    return math.hypot(abs(cu) + hw, abs(cv) + hw) <= t + eps


def _check_raster(r: Raster, params: CameraParams) -> str | None:
    rows, cols = r.grid
    lines, elements = r.samples
    if min(rows, cols, lines, elements) < 1:
        return f"grid {r.grid} and samples {r.samples} must be positive"
    cu, cv = r.center_tan
    if not (math.isfinite(cu) and math.isfinite(cv) and math.isfinite(r.half_width_tan)):
        return f"centre {r.center_tan} and half-width {r.half_width_tan} must be finite"
    if not r.half_width_tan > 0.0:
        return f"half_width_tan {r.half_width_tan} must be positive"
    if not (math.isfinite(r.zoom) and 1.0 <= r.zoom <= params.zoom_max):
        return f"zoom {r.zoom} is outside 1..{params.zoom_max:g}"
    return None


def _check_format(req: ScanRequest, params: CameraParams) -> tuple[str | None, float]:
    """Why the request cannot be taken (None: it can), and its exposure time (NaN if not worked out)."""
    n = 1 + len(req.extra_rasters)
    if n > params.max_rasters:
        return f"{n} rasters exceed max_rasters {params.max_rasters}", math.nan
    total = 0
    for k, r in enumerate(req.rasters):
        bad = _check_raster(r, params)
        if bad is not None:
            return (bad if n == 1 else f"raster {k}: {bad}"), math.nan
        total += r.sample_count
    if total > params.max_scan_samples:
        return f"scan of {total} samples exceeds max_scan_samples {params.max_scan_samples}", math.nan
    t = exposure_time_s(req, params)
    if t > params.max_exposure_s:
        return (f"exposure of {t:.4g} s ({n} raster{'s' if n > 1 else ''}, {total} samples at "
                f"{params.pixel_clock_hz:g} Hz) exceeds max_exposure_s {params.max_exposure_s:g}"), t
    return None, t


def raster_time_s(raster: Raster, params: CameraParams) -> float:
    """How long one raster takes at the pixel clock, its line and subframe retraces included."""
    shape = (*raster.grid, *raster.samples)
    n = raster_length(shape, params.pixel_clock_hz, line_retrace_s=params.line_retrace_s,
                      subframe_retrace_s=params.subframe_retrace_s)
    return n / params.pixel_clock_hz


def raster_start_times_s(request: ScanRequest, params: CameraParams) -> tuple[float, ...]:
    """When each raster starts, seconds from the start of the exposure (raster 0 at 0)."""
    starts = []
    t = 0.0
    prev: Raster | None = None
    for r in request.rasters:
        if prev is not None:
            t += raster_time_s(prev, params) + params.raster_settle_s
            if r.zoom != prev.zoom:
                t += params.zoom_change_s
        starts.append(t)
        prev = r
    return tuple(starts)


def exposure_time_s(request: ScanRequest, params: CameraParams) -> float:
    """What the exposure takes: every raster at the pixel clock (with its retraces), a settle before
    each raster after the first, and `zoom_change_s` for every change of zoom between consecutive
    rasters and from the last raster back to the first (the next exposure starts as this one did)."""
    rasters = request.rasters
    t = raster_start_times_s(request, params)[-1] + raster_time_s(rasters[-1], params)
    if rasters[-1].zoom != rasters[0].zoom:
        t += params.zoom_change_s
    return t


def _place_raster(r: Raster, params: CameraParams, where: str) -> tuple[Raster, bool, str | None]:
    t = tfv_half_tan(params, r.zoom)
    cu, cv = r.center_tan
    hw = r.half_width_tan
    shape = params.tfv_shape
    if _fits(cu, cv, hw, t, shape):
        return r, False, None
    at_zoom = f" at zoom {r.zoom:g}" if r.zoom != 1.0 else ""
    where = (f"{where}: centre ({cu:.4g}, {cv:.4g}) half-width {hw:.4g} "
             f"reaches outside the {shape} TFV of {params.tfv_full_deg:g} deg{at_zoom} (half-width tan {t:.4g})")
    if params.tfv_policy == "refuse":
        raise ScanRefused(where)
    hw_max = t if shape == "square" else t / math.sqrt(2.0)
    hw2 = min(hw, hw_max)
    if shape == "square":
        lim = t - hw2
        cu2, cv2 = min(max(cu, -lim), lim), min(max(cv, -lim), lim)
    else:
        # Largest s in [0, 1] with (s|cu| + hw)^2 + (s|cv| + hw)^2 <= t^2 (centre moved towards 0).
        a, b = abs(cu), abs(cv)
        qa, qb, qc = a * a + b * b, 2.0 * hw2 * (a + b), 2.0 * hw2 * hw2 - t * t
        s = 1.0
        if not _fits(cu, cv, hw2, t, shape) and qa > 0.0:
            s = max(0.0, (-qb + math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa))
            s = min(s, 1.0) * (1.0 - 1e-12)
        cu2, cv2 = cu * s, cv * s
    placed = replace(r, center_tan=(cu2, cv2), half_width_tan=hw2)
    return placed, True, f"{where}; clipped to centre ({cu2:.4g}, {cv2:.4g}) half-width {hw2:.4g}"


def place_scan(request: ScanRequest, params: CameraParams) -> ScanPlacement:
    """The scan the camera will take for `request`, each raster clipped into the TFV (or ScanRefused)."""
    bad, t_exp = _check_format(request, params)
    if bad is not None:
        raise ScanRefused(f"scan request {request.request_id}: {bad}")
    where = f"scan request {request.request_id}"
    multi = bool(request.extra_rasters)
    placed: list[Raster] = []
    flags: list[bool] = []
    reasons: list[str] = []
    for k, r in enumerate(request.rasters):
        p, clipped, reason = _place_raster(r, params, f"{where} raster {k}" if multi else where)
        placed.append(p)
        flags.append(clipped)
        if reason is not None:
            reasons.append(reason)
    if not any(flags):
        return ScanPlacement(request, raster_clipped=tuple(flags), exposure_s=t_exp)
    r0 = placed[0]
    taken = replace(request, center_tan=r0.center_tan, half_width_tan=r0.half_width_tan,
                    extra_rasters=tuple(placed[1:]))
    return ScanPlacement(taken, clipped=True, reason="; ".join(reasons), raster_clipped=tuple(flags),
                         exposure_s=t_exp)


def sample_tan_axes(request: ScanRequest | Raster, margin: int = 0
                    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Tangent coordinates of the sample centres: (u of each column, v of each row) of the mosaic.

    The mosaic is the whole scan as one image, `grid[0] * samples[0]` rows by
    `grid[1] * samples[1]` columns, extended by `margin` samples on every side.
    """
    rows, cols = request.grid
    lines, elements = request.samples
    cu, cv = request.center_tan
    hw = request.half_width_tan
    n_u, n_v = cols * elements, rows * lines
    du, dv = 2.0 * hw / n_u, 2.0 * hw / n_v
    u = cu - hw + (np.arange(-margin, n_u + margin, dtype=np.float64) + 0.5) * du
    v = cv - hw + (np.arange(-margin, n_v + margin, dtype=np.float64) + 0.5) * dv
    return u, v
