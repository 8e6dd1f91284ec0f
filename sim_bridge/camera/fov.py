"""The total field of view (TFV) and the electronically placed scanned field (SFV) inside it.

A scan request names a square in the camera's tangent plane (u = x/z right,
v = y/z down): centre `center_tan`, half-width `half_width_tan`. The dissector
can deflect its beam only over the photocathode, so the square must lie inside
the TFV: |u|, |v| <= tan(TFV/2) for a square TFV, u^2 + v^2 <= tan^2(TFV/2)
for a circular one. Under the "clip" policy an oversized square is first shrunk
to the largest that fits, then its centre is moved towards the boresight until
it fits; under "refuse" the request is refused with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.scan import ScanRequest
from sim_bridge.camera.params import CameraParams
from sim_bridge.errors import SimError


class ScanRefused(SimError, ValueError):
    """The camera cannot take the scan asked for; the message says why."""


@dataclass(frozen=True, slots=True)
class ScanPlacement:
    """Where the scan is actually taken, and whether (and why) it differs from the request."""

    request: ScanRequest
    clipped: bool = False
    reason: str | None = None


def tfv_half_tan(params: CameraParams) -> float:
    """tan of half the total field of view."""
    return math.tan(math.radians(params.tfv_full_deg) / 2.0)


def _fits(cu: float, cv: float, hw: float, t: float, shape: str) -> bool:
    eps = 1e-12
    if shape == "square":
        return abs(cu) + hw <= t + eps and abs(cv) + hw <= t + eps
    return math.hypot(abs(cu) + hw, abs(cv) + hw) <= t + eps


def _check_format(req: ScanRequest, params: CameraParams) -> str | None:
    rows, cols = req.grid
    lines, elements = req.samples
    if min(rows, cols, lines, elements) < 1:
        return f"grid {req.grid} and samples {req.samples} must be positive"
    total = rows * cols * lines * elements
    if total > params.max_scan_samples:
        return f"scan of {total} samples exceeds max_scan_samples {params.max_scan_samples}"
    cu, cv = req.center_tan
    if not (math.isfinite(cu) and math.isfinite(cv) and math.isfinite(req.half_width_tan)):
        return f"centre {req.center_tan} and half-width {req.half_width_tan} must be finite"
    if not req.half_width_tan > 0.0:
        return f"half_width_tan {req.half_width_tan} must be positive"
    return None


def place_scan(request: ScanRequest, params: CameraParams) -> ScanPlacement:
    """The scan the camera will take for `request`, clipped into the TFV (or ScanRefused)."""
    bad = _check_format(request, params)
    if bad is not None:
        raise ScanRefused(f"scan request {request.request_id}: {bad}")
    t = tfv_half_tan(params)
    cu, cv = request.center_tan
    hw = request.half_width_tan
    shape = params.tfv_shape
    if _fits(cu, cv, hw, t, shape):
        return ScanPlacement(request)
    where = (f"scan request {request.request_id}: centre ({cu:.4g}, {cv:.4g}) half-width {hw:.4g} "
             f"reaches outside the {shape} TFV of {params.tfv_full_deg:g} deg (half-width tan {t:.4g})")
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
    placed = replace(request, center_tan=(cu2, cv2), half_width_tan=hw2)
    return ScanPlacement(placed, clipped=True,
                         reason=f"{where}; clipped to centre ({cu2:.4g}, {cv2:.4g}) half-width {hw2:.4g}")


def sample_tan_axes(request: ScanRequest, margin: int = 0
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
