"""The oracle: a site designator that knows the true hazard map (the upper bound of any site selection).

A campaign's `oracle` mode flies the same flight software with this in place
of the camera's judgement. At activation (the first cycle with a predicted
impact point) it looks up the true map of unsafe ground, keeps only safe
points at least `margin_m` from any unsafe sample (the touchdown scatters by
a metre or two), and designates the one nearest the PIP that the steering
can reach; it keeps that site to the ground. No camera is used for the
choice: what it shows is how good site selection could be at best with this
vehicle, its navigation and its steering. In the `judge` role it designates
nothing: the camera's guidance flies the landing, and below its
footprint-scale altitude scores the windows of each scan by their true
clearance (`footprint_judge`) instead of by the image: how good that choice
could be at best, with everything else as flown.

The map is an `.npz` with `unsafe` (bool, grid order [i north, j east]),
`origin_ne_m` (2,) and `spacing_m`, as `save_hazard_mask` writes it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.guidance import FootprintJudge
from avgs_fsw.core.steering import SteeringLimits
from avgs_fsw.errors import InputError, ParamError
from avgs_fsw.params import param

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class OracleParams:
    """The `[oracle]` table of the flight software's configuration (off unless `mask` is set)."""

    mask: str = param("", doc="hazard-mask .npz (unsafe, origin_ne_m, spacing_m); empty: no oracle")
    margin_m: float = param(2.0, unit="m", min=0.0, max=100.0,
                            doc="clearance from the nearest unsafe sample that a designated site must have")
    reach_fraction: float = param(0.8, unit="1", min=0.05, max=1.0,
                                  doc="fraction of the steering's largest divert that a site may need")
    role: str = param("designate", choices=("designate", "judge"),
                      doc="designate: choose the site at activation and keep it; judge: designate nothing, "
                          "tell the camera's footprint-scale choice the true clearance of its windows")


def save_hazard_mask(path: Path, unsafe: npt.ArrayLike, origin_ne_m: tuple[float, float],
                     spacing_m: float) -> Path:
    """Write a hazard mask for the oracle (written to a temporary name, then renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, unsafe=np.asarray(unsafe, dtype=bool),
                                origin_ne_m=np.asarray(origin_ne_m, dtype=np.float64), spacing_m=float(spacing_m))
        os.replace(name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name)
        raise
    return path


def max_divert_m(time_to_cv_s: float, limits: SteeringLimits) -> float:
    """The largest impact-point shift a linearly decaying bias can make in `time_to_cv_s`."""
    t = max(float(time_to_cv_s), 0.0)
    if t < limits.min_time_to_go_s:
        return 0.0
    return 0.5 * min(limits.max_bias_speed_mps, limits.max_bias_accel_mps2 * t) * t


class HazardOracle:
    """Designates the nearest well-clear safe site to the PIP at activation, and keeps it."""

    def __init__(self, unsafe: npt.ArrayLike, origin_ne_m: tuple[float, float], spacing_m: float,
                 params: OracleParams | None = None) -> None:
        self.params = params or OracleParams()
        mask = np.asarray(unsafe, dtype=bool)
        if mask.ndim != 2 or min(mask.shape) < 2:
            raise InputError(f"hazard mask of shape {mask.shape}: need a 2-D grid")
        if not (math.isfinite(spacing_m) and spacing_m > 0.0):
            raise InputError(f"hazard mask spacing {spacing_m}: need a positive number")
        self.origin_ne_m = (float(origin_ne_m[0]), float(origin_ne_m[1]))
        self.spacing_m = float(spacing_m)
        self.shape = mask.shape
        safe = np.ascontiguousarray(~mask, dtype=np.uint8)
        # metres from each safe sample to the nearest unsafe one (0 on unsafe ground)
        import cv2  # only an oracle run needs it

        self.clearance_m = cv2.distanceTransform(safe, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * np.float32(spacing_m)
        self.site_ne_m: tuple[float, float] | None = None

    @classmethod
    def from_file(cls, params: OracleParams) -> HazardOracle:
        path = Path(params.mask)
        try:
            with np.load(path) as z:
                unsafe, origin, spacing = z["unsafe"], z["origin_ne_m"], float(z["spacing_m"])
        except FileNotFoundError:
            raise ParamError(f"oracle.mask: {path}: no such file") from None
        except (OSError, KeyError, ValueError) as exc:
            raise ParamError(f"oracle.mask: {path}: not a hazard mask ({exc})") from None
        return cls(unsafe, (float(origin[0]), float(origin[1])), spacing, params)

    def choose(self, pip_ne_m: tuple[float, float], reach_m: float) -> tuple[float, float]:
        """The safe point nearest `pip_ne_m` with the margin's clearance within `reach_m`.

        If no point within reach has the full margin, the one with the most
        clearance within reach (nearest first among equals); if the reach
        holds no grid point at all, the PIP itself.
        """
        s = self.spacing_m
        ci = (pip_ne_m[0] - self.origin_ne_m[0]) / s
        cj = (pip_ne_m[1] - self.origin_ne_m[1]) / s
        r = max(reach_m, 0.0) / s
        i0, i1 = max(int(math.floor(ci - r)), 0), min(int(math.ceil(ci + r)), self.shape[0] - 1)
        j0, j1 = max(int(math.floor(cj - r)), 0), min(int(math.ceil(cj + r)), self.shape[1] - 1)
        if i1 < i0 or j1 < j0:
            return (float(pip_ne_m[0]), float(pip_ne_m[1]))
        clear = self.clearance_m[i0:i1 + 1, j0:j1 + 1]
        ii = np.arange(i0, i1 + 1, dtype=np.float64)[:, None]
        jj = np.arange(j0, j1 + 1, dtype=np.float64)[None, :]
        d2 = (ii - ci) ** 2 + (jj - cj) ** 2
        inside = d2 <= r * r
        if not inside.any():
            return (float(pip_ne_m[0]), float(pip_ne_m[1]))
        ok = inside & (clear > 0.0) & (clear >= np.float32(self.params.margin_m))
        if ok.any():
            k = int(np.argmin(np.where(ok, d2, np.inf)))
        else:
            best = float(np.max(np.where(inside, clear, -1.0)))
            k = int(np.argmin(np.where(inside & (clear >= best), d2, np.inf)))
            log.info("oracle: no site within %.0f m has %.1f m clearance; best has %.2f m",
                     reach_m, self.params.margin_m, best)
        a, b = np.unravel_index(k, clear.shape)
        return (self.origin_ne_m[0] + (i0 + int(a)) * s, self.origin_ne_m[1] + (j0 + int(b)) * s)

    def clearance_at(self, ne_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Metres from each ground point (..., 2) to the nearest unsafe sample (0 on or off the map)."""
        p = np.asarray(ne_m, dtype=np.float64)
        i = np.rint((p[..., 0] - self.origin_ne_m[0]) / self.spacing_m)
        j = np.rint((p[..., 1] - self.origin_ne_m[1]) / self.spacing_m)
        ok = np.isfinite(i) & np.isfinite(j) & (i >= 0) & (j >= 0) & (i < self.shape[0]) & (j < self.shape[1])
        ii = np.where(ok, i, 0).astype(np.intp)
        jj = np.where(ok, j, 0).astype(np.intp)
        out: npt.NDArray[np.float64] = np.where(ok, self.clearance_m[ii, jj], 0.0).astype(np.float64)
        return out

    @property
    def footprint_judge(self) -> FootprintJudge | None:
        """`clearance_at` in the judge role, else None."""
        return self.clearance_at if self.params.role == "judge" else None

    def reset(self) -> None:
        """Forget the designated site (a new landing)."""
        self.site_ne_m = None

    def designate(self, pip_ne_m: tuple[float, float] | None, time_to_go_s: float | None,
                  contour: DescentContour, limits: SteeringLimits) -> tuple[float, float] | None:
        """The site to steer to: chosen once, from the first PIP offered, then kept (none as a judge)."""
        if self.params.role == "judge":
            return None
        if self.site_ne_m is not None:
            return self.site_ne_m
        if pip_ne_m is None or time_to_go_s is None:
            return None
        t_cv = time_to_go_s - contour.const_velocity_alt_m / contour.const_speed_mps
        reach = self.params.reach_fraction * max_divert_m(t_cv, limits)
        self.site_ne_m = self.choose(pip_ne_m, reach)
        log.info("oracle: PIP (%.1f, %.1f) m, reach %.0f m: site (%.1f, %.1f) m", pip_ne_m[0], pip_ne_m[1],
                 reach, *self.site_ne_m)
        return self.site_ne_m
