"""Hazard truth for the Viking footprint, computed from the heights alone (so DEMs work too).

A lander touching down at a point stands on the ground under its footprint.
Its yaw at touchdown is not known, so the footprint is the worst case over
yaw: the disc swept by the three pads, of radius pad circumradius + pad
radius (1.276 m + 0.15 m). Over that disc:

- the ground plane is the least-squares plane z = a + b dn + c de of the
  heights; the slope is atan(hypot(b, c));
- the obstacle is the largest height of a sample in the disc above the
  ground plane, where each sample is measured against the plane of the
  footprint disc centred on it (on planar ground all these planes are one).

A point is unsafe if the slope exceeds `max_slope_deg`, the obstacle exceeds
`max_obstacle_m` (Viking's 22 cm), or its footprint is not wholly on the map.

Why each sample against its own plane: a least-squares plane is pulled toward
a large rock near its edge (the rock's volume V at the rim raises the plane
there by up to 5 V / disc area), so measured against the touchdown point's
own plane a 0.8 m rock at the rim of the footprint hides up to 0.1 m of its
height.
Against the plane around itself a rock loses only V / disc area. The plane
residual of the touchdown point's own plane is still reported by
`footprint_metrics` as `plane_residual_m`.

The map is filters: the plane coefficients of every disc are three
correlations (z with the disc, with dn and with de over the disc; the disc is
symmetric, so the normal equations are diagonal), the residual field is
z - a, and the obstacle is its grey dilation by the disc, which sees every
sample. `footprint_metrics` evaluates the same quantities at one point, so
the touchdown judge and the map agree.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from avgs_fsw.params import param
from sim_bridge.errors import SurfaceError
from sim_bridge.surface.model import Surface, reflect_indices

log = logging.getLogger(__name__)

#: Viking's footpads lie on an equilateral triangle of 2.21 m sides: circumradius 2.21 / sqrt(3).
VIKING_PAD_TRIANGLE_SIDE_M = 2.21


@dataclass(frozen=True, slots=True)
class HazardParams:
    """What makes a touchdown point unsafe for a Viking-like lander (defaults are documented assumptions)."""

    max_obstacle_m: float = param(0.22, unit="m", min=0.0, max=10.0,
                                  doc="largest height above the local ground plane (Viking: 22 cm)")
    max_slope_deg: float = param(10.0, unit="deg", min=0.0, max=89.0,
                                 doc="steepest local ground plane (assumption; Nova-C 10, ALHAT 5)")
    pad_circumradius_m: float = param(round(VIKING_PAD_TRIANGLE_SIDE_M / math.sqrt(3), 4), unit="m",
                                      min=0.0, max=50.0, doc="footpad centres from the lander axis")
    pad_radius_m: float = param(0.15, unit="m", min=0.0, max=5.0, doc="footpad radius (assumption)")
    edge_unsafe: bool = param(True, doc="points whose footprint leaves the map are unsafe")

    @property
    def footprint_radius_m(self) -> float:
        """Radius of the worst-case-over-yaw footprint disc."""
        return self.pad_circumradius_m + self.pad_radius_m


@dataclass(frozen=True, slots=True)
class HazardMap:
    """Per-sample hazard truth on the surface's grid ([i north, j east])."""

    unsafe: npt.NDArray[np.bool_]
    slope_deg: npt.NDArray[np.float32]
    obstacle_m: npt.NDArray[np.float32]
    safe_fraction: float
    params: HazardParams
    margin_samples: int

    def safe_fraction_within(self, surface: Surface, half_width_m: float,
                             center_ne_m: tuple[float, float] = (0.0, 0.0)) -> float:
        """Safe fraction over the square of half-width `half_width_m` about a point."""
        i0, j0 = surface.to_index(center_ne_m[0] - half_width_m, center_ne_m[1] - half_width_m)
        i1, j1 = surface.to_index(center_ne_m[0] + half_width_m, center_ne_m[1] + half_width_m)
        si = slice(max(int(math.ceil(i0)), 0), min(int(math.floor(i1)), self.unsafe.shape[0] - 1) + 1)
        sj = slice(max(int(math.ceil(j0)), 0), min(int(math.floor(j1)), self.unsafe.shape[1] - 1) + 1)
        block = self.unsafe[si, sj]
        if block.size == 0:
            raise SurfaceError(f"the square of half-width {half_width_m} m misses the surface")
        return float(1.0 - np.count_nonzero(block) / block.size)


@dataclass(frozen=True, slots=True)
class FootprintMetrics:
    """The ground under one footprint: slope of its plane and the highest obstacle on it (see footprint_metrics)."""

    slope_deg: float
    max_obstacle_m: float
    samples: int = 0
    complete: bool = True
    plane_residual_m: float | None = None

    def reasons(self, params: HazardParams) -> tuple[str, ...]:
        """Why this footprint is unsafe (empty when safe)."""
        out = []
        if self.max_obstacle_m > params.max_obstacle_m:
            out.append(f"obstacle {self.max_obstacle_m:.3f} m above the ground plane "
                       f"(limit {params.max_obstacle_m:g} m)")
        if self.slope_deg > params.max_slope_deg:
            out.append(f"slope {self.slope_deg:.1f} deg (limit {params.max_slope_deg:g} deg)")
        if not self.complete and params.edge_unsafe:
            out.append("footprint not wholly on the map")
        return tuple(out)

    def safe(self, params: HazardParams) -> bool:
        return not self.reasons(params)


def _disc(radius_samples: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64],
                                          npt.NDArray[np.bool_], int]:
    k = int(math.floor(radius_samples + 1e-9))
    d = np.arange(-k, k + 1, dtype=np.float64)
    u, v = np.meshgrid(d, d, indexing="ij")
    mask = u * u + v * v <= radius_samples * radius_samples * (1 + 1e-9)
    return u, v, mask, k


def _fields(heights: npt.NDArray[np.float32], s: float, mask: npt.NDArray[np.bool_], u: npt.NDArray[np.float64],
            v: npt.NDArray[np.float64], k: int
            ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Residual of every sample above its own footprint's plane, and the plane's two gradients.

    A sample whose footprint leaves the grid is measured against the plane of
    the nearest footprint that does not.
    """
    ni, nj = heights.shape
    if ni <= 2 * k or nj <= 2 * k:
        raise SurfaceError(f"the surface ({ni} x {nj} samples) is no wider than the footprint "
                           f"({2 * k + 1} samples)")
    m = mask.astype(np.float64)
    n = float(m.sum())
    su2 = float((m * (u * s) ** 2).sum())
    z = heights.astype(np.float32, copy=True)
    z -= np.float32(np.median(z[:: max(1, ni // 512), :: max(1, nj // 512)]))
    import cv2  # here: a scenario's [hazard] settings are read without OpenCV

    border = cv2.BORDER_REFLECT
    mean = cv2.filter2D(z, cv2.CV_32F, (m / n).astype(np.float32), borderType=border)
    bn = cv2.filter2D(z, cv2.CV_32F, (m * u * s / su2).astype(np.float32), borderType=border)
    be = cv2.filter2D(z, cv2.CV_32F, (m * v * s / su2).astype(np.float32), borderType=border)
    residual = z.copy()
    residual -= mean
    for si, sj in ((slice(0, k), slice(None)), (slice(ni - k, ni), slice(None)),
                   (slice(k, ni - k), slice(0, k)), (slice(k, ni - k), slice(nj - k, nj))):
        ii = np.arange(ni)[si]
        jj = np.arange(nj)[sj]
        ci = np.clip(ii, k, ni - 1 - k)[:, None]
        cj = np.clip(jj, k, nj - 1 - k)[None, :]
        plane = (mean[ci, cj] + bn[ci, cj] * np.float32(s) * (ii[:, None] - ci)
                 + be[ci, cj] * np.float32(s) * (jj[None, :] - cj))
        residual[si, sj] = z[si, sj] - plane
    return residual, bn, be


def _slope_deg(bn: npt.NDArray[np.float32], be: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    slope = np.hypot(bn, be, out=bn)
    np.arctan(slope, out=slope)
    slope *= np.float32(180.0 / math.pi)
    return slope


def hazard_map(surface: Surface, params: HazardParams | None = None) -> HazardMap:
    """The hazard map of a surface: slope, obstacle and the unsafe verdict at every sample."""
    p = params or HazardParams()
    t0 = time.perf_counter()
    s = surface.spacing_m
    u, v, mask, k = _disc(p.footprint_radius_m / s)
    if k < 1:
        raise SurfaceError(f"the footprint (radius {p.footprint_radius_m:g} m) is smaller than one grid "
                           f"spacing ({s:g} m): the surface is too coarse for hazard mapping")
    residual, bn, be = _fields(surface.heights_m, s, mask, u, v, k)
    slope = _slope_deg(bn, be)
    del be
    import cv2

    obstacle = cv2.dilate(residual, mask.astype(np.uint8), borderType=cv2.BORDER_CONSTANT,
                          borderValue=-np.inf)
    del residual
    unsafe = (obstacle > np.float32(p.max_obstacle_m)) | (slope > np.float32(p.max_slope_deg))
    if p.edge_unsafe:
        unsafe[:k, :] = True
        unsafe[-k:, :] = True
        unsafe[:, :k] = True
        unsafe[:, -k:] = True
    inner = unsafe[k:-k, k:-k]
    safe_fraction = float(1.0 - np.count_nonzero(inner) / inner.size) if inner.size else 0.0
    log.info("hazard map %d x %d (disc of %d samples) in %.2f s: safe %.3f", *unsafe.shape, int(mask.sum()),
             time.perf_counter() - t0, safe_fraction)
    return HazardMap(unsafe, slope, obstacle, safe_fraction, p, k)


def footprint_metrics(surface: Surface, north_m: float, east_m: float,
                      params: HazardParams | None = None, *, mirror: bool = False) -> FootprintMetrics:
    """Slope and largest obstacle under a footprint centred at a point (which need not be a grid node).

    The slope is that of the least-squares plane of the samples within the
    footprint radius of the point. The obstacle is the largest residual of
    those samples, each above its own footprint's plane: the quantity
    `hazard_map` computes, here evaluated exactly at one point. The residual
    above the point's own plane is reported too (`plane_residual_m`).

    With `mirror`, the ground beyond the grid is the terrain mirrored at its
    edges (`Surface.fold`, the world the camera renders with
    ``camera.outside = "mirror"``): a point anywhere has a complete footprint.
    """
    p = params or HazardParams()
    s = surface.spacing_m
    r = p.footprint_radius_m
    u, v, mask, k = _disc(r / s)
    if k < 1:
        raise SurfaceError(f"the footprint (radius {r:g} m) is smaller than one grid spacing ({s:g} m)")
    ni, nj = surface.shape
    ci, cj = surface.to_index(*(surface.fold(north_m, east_m) if mirror else (north_m, east_m)))
    rs = r / s
    i0, i1 = int(math.ceil(ci - rs - 1e-9)), int(math.floor(ci + rs + 1e-9))
    j0, j1 = int(math.ceil(cj - rs - 1e-9)), int(math.floor(cj + rs + 1e-9))
    # every sample's own footprint lies within 2k of the point; a window of 3k keeps the grid's own
    # edges where they are (and so their treatment) and puts any other window edge out of reach
    if mirror:  # the heights around the point gathered by reflection: the footprint is always whole
        complete = True
        w0, x0 = i0 - 3 * k, j0 - 3 * k
        rows = reflect_indices(np.arange(w0, i1 + 3 * k + 1), ni)
        cols = reflect_indices(np.arange(x0, j1 + 3 * k + 1), nj)
    else:
        complete = i0 >= 0 and j0 >= 0 and i1 <= ni - 1 and j1 <= nj - 1
        i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1, ni - 1), min(j1, nj - 1)
        if i1 < i0 or j1 < j0:
            raise SurfaceError(f"point ({north_m:.2f}, {east_m:.2f}) m lies off the surface")
        w0, x0 = max(i0 - 3 * k, 0), max(j0 - 3 * k, 0)
        rows = np.arange(w0, min(i1 + 3 * k, ni - 1) + 1)
        cols = np.arange(x0, min(j1 + 3 * k, nj - 1) + 1)
    patch = np.ascontiguousarray(surface.heights_m[np.ix_(rows, cols)])
    ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
    dn = (ii - ci) * s
    de = (jj - cj) * s
    inside = dn * dn + de * de <= r * r * (1 + 1e-9)
    z = patch[ii[inside] - w0, jj[inside] - x0].astype(np.float64)
    if z.size < 3:
        raise SurfaceError(f"only {z.size} samples under the footprint at ({north_m:.2f}, {east_m:.2f}) m")
    a = np.column_stack([np.ones(z.size), dn[inside], de[inside]])
    coef, *_ = np.linalg.lstsq(a, z, rcond=None)
    plane_residual = float((z - a @ coef).max())
    slope = math.degrees(math.atan(math.hypot(coef[1], coef[2])))
    residual, _, _ = _fields(patch, s, mask, u, v, k)
    obstacle = float(residual[ii[inside] - w0, jj[inside] - x0].max())
    return FootprintMetrics(slope, obstacle, int(z.size), bool(complete), plane_residual)
