"""Rendering a dissector scan from a surface: perspective rays onto the heights, prefiltered.

For each sample centre (u, v) of the scan the ray d = R_cam->ned (u, v, 1)
leaves the camera; it is intersected with the horizontal plane at the local
mean ground height, then refined by fixed-point iterations on the height field
(z_ground = -h(north, east) at the current point), so relief shows parallax.
The sample's ground footprint (distance between neighbouring samples' ground
points) picks the level of the radiance pyramid whose texels are that size;
the two nearest levels are sampled bilinearly (cv2.remap) and blended. The
mosaic is then blurred by the optics, and the detector adds gain, photon and
electronic noise. One pose is used for the whole scan (the pose at exposure).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from avgs_fsw.core.rotation import Quat, quat_to_matrix
from avgs_fsw.core.scan import Raster, Scan, ScanRequest
from sim_bridge.camera.fov import ScanPlacement, place_scan, raster_start_times_s, sample_tan_axes
from sim_bridge.camera.params import CameraParams
from sim_bridge.camera.radiance_map import RadianceMap
from sim_bridge.camera.sensor import (
    apply_psf,
    apply_sensor,
    blur_sigma_samples,
    detect,
    draw_normals,
    psf_margin,
)
from sim_bridge.camera.workspace import Workspace, workspace
from sim_bridge.errors import SimError

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
_OFF = np.float32(-1.0e5)  # a map coordinate far off the grid: the border value is sampled
_MIN_DD = 1e-6  # rays this close to horizontal (or pointing up) never meet the ground
_COARSE = 12  # footprints are computed on a coarse grid of this many points per axis and resized


@dataclass(frozen=True, slots=True)
class RenderInfo:
    """How a scan was rendered: placement, ground plane, pyramid levels and coverage."""

    placement: ScanPlacement
    ground_height_m: float
    footprint_m: float
    lod_min: float
    lod_max: float
    outside_fraction: float
    render_s: float


def _pose(camera_pos_ned_m: Sequence[float], camera_q_wxyz: Quat) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    p = np.asarray(camera_pos_ned_m, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise SimError(f"camera position must be 3 finite numbers (NED, m), got {camera_pos_ned_m}")
    q = tuple(float(c) for c in camera_q_wxyz)
    if len(q) != 4 or not all(math.isfinite(c) for c in q):
        raise SimError(f"camera quaternion must be 4 finite numbers (w, x, y, z), got {camera_q_wxyz}")
    return p, quat_to_matrix((q[0], q[1], q[2], q[3]))


_BORDERS = {"replicate": cv2.BORDER_REPLICATE, "mirror": cv2.BORDER_REFLECT_101}


def _sample_level(level: F32, i0: F32, j0: F32, lev: int, border: str, value: float = 0.0, *,
                  ws: Workspace | None = None, out: F32 | None = None) -> F32:
    """Bilinear samples of pyramid `level` (number `lev`) at level-0 fractional indices (i0, j0)."""
    if lev == 0:
        mi, mj = i0, j0
    else:
        k = np.float32(1.0 / (1 << lev))
        off = np.float32(0.5 / (1 << lev) - 0.5)  # texel m of level L is centred on 2^L m + (2^L - 1)/2
        if ws is not None:
            mi, mj = ws.array("map_i", i0.shape), ws.array("map_j", i0.shape)
        else:
            mi, mj = np.empty_like(i0), np.empty_like(j0)
        np.multiply(i0, k, out=mi)
        mi += off
        np.multiply(j0, k, out=mj)
        mj += off
    res = cv2.remap(level, mj, mi, interpolation=cv2.INTER_LINEAR, dst=out,
                    borderMode=_BORDERS.get(border, cv2.BORDER_CONSTANT), borderValue=value)
    return np.asarray(res, dtype=np.float32)


def _sample_ij(level: F32, ij: F32, lev: int, border: str, value: float, out: F32 | None,
               maps: F32 | None) -> F32:
    """`_sample_level` at the level-0 indices ij = (i, j) (a (2, rows, cols) array), with the level's
    indices worked out in `maps` (the same shape, or a new array), into `out` (or a new array)."""
    if lev == 0:
        mi, mj = ij[0], ij[1]
    else:
        maps = np.multiply(ij, np.float32(1.0 / (1 << lev)), out=maps)
        maps += np.float32(0.5 / (1 << lev) - 0.5)
        mi, mj = maps[0], maps[1]
    res = cv2.remap(level, mj, mi, interpolation=cv2.INTER_LINEAR, dst=out,
                    borderMode=_BORDERS.get(border, cv2.BORDER_CONSTANT), borderValue=value)
    return np.asarray(res, dtype=np.float32)


def _ray_parts(u: npt.NDArray[np.float64], v: npt.NDArray[np.float64], r: npt.NDArray[np.float64]
               ) -> tuple[F32, F32]:
    """Row (v) and column (u) parts of the ray directions d = R (u, v, 1), (3, v.size) and (3, u.size):
    component k of the ray of row a, column b is rows[k, a] + cols[k, b] (float32)."""
    r32 = r.astype(np.float32)
    rows = r32[:, 1:2] * v.astype(np.float32)
    rows += r32[:, 2:3]
    return rows, r32[:, 0:1] * u.astype(np.float32)


class _Rays:
    """Sample rays of a scan mosaic, as grid-index offsets per metre of depth below the camera."""

    def __init__(self, u: npt.NDArray[np.float64], v: npt.NDArray[np.float64], p: npt.NDArray[np.float64],
                 r: npt.NDArray[np.float64], scene: RadianceMap, ws: Workspace | None = None) -> None:
        s = scene.surface
        f = np.float32
        row, col = _ray_parts(u, v, r)
        shape = (3, v.size, u.size)
        # Ray direction (unnormalised) d = R (u, v, 1), per component, as outer sums over rows and columns.
        d = ws.array("rays", shape) if ws is not None else np.empty(shape, np.float32)
        for k in range(3):
            np.add.outer(row[k], col[k], out=d[k])
        d_d = d[2]
        self.valid: npt.NDArray[np.bool_] | None = None
        # The least outer sum is the float32 sum of the least row and column parts (rounding is
        # monotonic), so d_d.min() needs no pass over the mosaic.
        if not float(row[2].min() + col[2].min()) > _MIN_DD:
            self.valid = d_d > _MIN_DD
            d_d[~self.valid] = 1.0
        np.divide(f(1.0 / s.spacing_m), d_d, out=d_d)
        a = d[:2]
        a *= d_d
        self.a = a  # (north, east) grid-index offsets per metre of depth, (2, rows, columns)
        self.a_n, self.a_e = a[0], a[1]
        self.p_i = f((p[0] - s.origin_ne_m[0]) / s.spacing_m)
        self.p_j = f((p[1] - s.origin_ne_m[1]) / s.spacing_m)
        self.p_ij = np.array([self.p_i, self.p_j], np.float32).reshape(2, 1, 1)
        self.p_d = float(p[2])

    def at_heights(self, h: F32 | float, out: F32 | None = None, consume: bool = False,
                   h_max: float = math.nan) -> tuple[F32, F32]:
        """Grid indices (i, j) where each ray meets the level z_ned = -h (h per ray or one value).

        Rays that do not reach that level in front of the camera get a far-off index.
        `out` (a (2, rows, columns) array) receives (i, j); `consume=True` lets an array `h` be
        overwritten. `h_max`: no h is above it (bar rounding), so a camera well above it needs
        no look for rays that do not reach their level.
        """
        ij = out if out is not None else np.empty(self.a.shape, np.float32)
        bad: npt.NDArray[np.bool_] | None = None
        if isinstance(h, np.ndarray):
            depth = h if consume else h.copy()
            np.subtract(np.float32(-self.p_d), depth, out=depth)  # depth below the camera, m
            np.multiply(depth, self.a, out=ij)
            clear_m = -self.p_d - h_max  # NaN (not known) is not clear
            if not clear_m > 1.0 + 1e-5 * (abs(h_max) + abs(self.p_d)) and not float(depth.min()) > 0.0:
                bad = depth <= 0.0
        else:
            d = np.float32(-self.p_d - h)
            np.multiply(self.a, d, out=ij)
            if not d > 0.0:
                bad = np.full(ij.shape[1:], True)
        ij += self.p_ij
        if self.valid is not None:
            bad = ~self.valid if bad is None else (bad | ~self.valid)
        if bad is not None:
            ij[:, bad] = _OFF
        return ij[0], ij[1]


_PLANE = 5  # the ground plane is the mean height under this many rays per axis across the scan


class _Probes:
    """The few rays the ground plane and the footprints are worked out from, as one small set.

    Columns (u) are the plane's `_PLANE`, then `cu` coarse footprint points, then those one
    sample step along u; rows (v) likewise. Each ray's numbers do not depend on its neighbours,
    so every block of this set is what a set of its own would give.
    """

    def __init__(self, u: npt.NDArray[np.float64], v: npt.NDArray[np.float64], p: npt.NDArray[np.float64],
                 r: npt.NDArray[np.float64], scene: RadianceMap) -> None:
        nu, nv = u.size, v.size
        self.du = u[1] - u[0] if nu > 1 else 1e-3
        self.dv = v[1] - v[0] if nv > 1 else 1e-3
        self.cu, self.cv = min(_COARSE, nu), min(_COARSE, nv)
        # The mosaic positions that cv2.resize (INTER_LINEAR) maps the coarse texel centres to.
        uc = u[0] + ((np.arange(self.cu) + 0.5) * nu / self.cu - 0.5) * self.du
        vc = v[0] + ((np.arange(self.cv) + 0.5) * nv / self.cv - 0.5) * self.dv
        uu = np.concatenate((np.linspace(u[0], u[-1], _PLANE), uc, uc + self.du))
        vv = np.concatenate((np.linspace(v[0], v[-1], _PLANE), vc, vc + self.dv))
        self.rays = _Rays(uu, vv, p, r, scene)

    def plane(self, h: float) -> tuple[F32, F32]:
        """Grid indices of the plane rays on the level z_ned = -h."""
        ij = self.plane_ij(h)
        return ij[0], ij[1]

    def plane_ij(self, h: float) -> F32:
        """`plane` as one (2, _PLANE, _PLANE) array."""
        ij = np.empty(self.rays.a.shape, np.float32)
        self.rays.at_heights(h, out=ij)
        return ij[:, :_PLANE, :_PLANE]

    def footprint(self, h: float) -> tuple[tuple[F32, F32], tuple[F32, F32], tuple[F32, F32]]:
        """Grid indices on the level z_ned = -h of the coarse points and of their steps along u and v."""
        i, j = self.rays.at_heights(h)
        c0, c1, c2 = _PLANE, _PLANE + self.cu, _PLANE + 2 * self.cu
        r0, r1, r2 = _PLANE, _PLANE + self.cv, _PLANE + 2 * self.cv
        return ((i[r0:r1, c0:c1], j[r0:r1, c0:c1]), (i[r0:r1, c1:c2], j[r0:r1, c1:c2]),
                (i[r1:r2, c0:c1], j[r1:r2, c0:c1]))


def _ground_plane_height(probes: _Probes, scene: RadianceMap) -> float:
    """Mean ground height under a 5 x 5 set of rays across the scan, from a coarse pyramid level."""
    h0 = scene.mean_height_m
    n = scene.surface.shape
    lim = np.array(n, np.float32).reshape(2, 1, 1)
    for _ in range(2):
        ij = probes.plane_ij(h0)
        ok = np.logical_and.reduce((ij > -1.0) & (ij < lim), axis=0)  # -1 < i < n[0] and -1 < j < n[1]
        ij_ok = ij[:, ok]
        if not ij_ok.shape[1]:
            break
        ptp = np.maximum.reduce(ij_ok, axis=1) - np.minimum.reduce(ij_ok, axis=1)  # float32, as np.ptp
        extent = max(float(ptp[0]), float(ptp[1]), 1.0)
        lev = int(min(max(math.floor(math.log2(extent / 5.0)), 0), len(scene.height_levels) - 1))
        h = _sample_ij(scene.height_levels[lev], ij, lev, "replicate", 0.0, None, None)
        h0 = float(h[ok].mean())
    return h0


def _footprint_lod(u: npt.NDArray[np.float64], v: npt.NDArray[np.float64], probes: _Probes,
                   scene: RadianceMap, h0: float, params: CameraParams,
                   ws: Workspace | None = None) -> tuple[F32, float]:
    """Pyramid level (fractional) per mosaic sample from its footprint on the plane at h0.

    Footprint = the larger of the ground distances to the next sample along u
    and along v (so that no direction aliases); evaluated on a coarse grid and
    resized to the mosaic. Also returns the median footprint in metres.
    """
    nu, nv = u.size, v.size
    base, step_u, step_v = probes.footprint(h0)
    foot = np.maximum(np.hypot(step_u[0] - base[0], step_u[1] - base[1]),
                      np.hypot(step_v[0] - base[0], step_v[1] - base[1]))  # in grid spacings
    off = (base[0] == _OFF) | (step_u[0] == _OFF) | (step_v[0] == _OFF) | ~np.isfinite(foot)
    top = float(len(scene.radiance_levels) - 1)
    lod = np.where(off, top, np.log2(np.maximum(foot, 1e-6)) + params.lod_bias).astype(np.float32)
    np.clip(lod, 0.0, top, out=lod)
    on = foot[~off]
    foot_m = _median(on) * scene.surface.spacing_m if on.size else float("inf")
    if (probes.cu, probes.cv) != (nu, nv):
        dst = ws.array("lod", (nv, nu)) if ws is not None else None
        lod = np.asarray(cv2.resize(lod, (nu, nv), dst=dst, interpolation=cv2.INTER_LINEAR), dtype=np.float32)
    return lod, foot_m


def _median(a: F32) -> float:
    """np.median of a 1-D float32 array without NaN, as numpy makes it: the middle value, or the
    mean of the middle two (numpy halves their float32 sum in float64 and rounds back to float32,
    which is halving it in float32)."""
    s = np.sort(a)
    k = s.size // 2
    return float(s[k]) if s.size % 2 else float((s[k - 1] + s[k]) / 2)


def _on_grid(i: F32, j: F32, n: tuple[int, int]) -> bool:
    """Every (i, j) on the grid (False where there is a NaN: the caller counts the samples then)."""
    return (float(i.min()) >= 0.0 and float(j.min()) >= 0.0 and float(i.max()) <= n[0] - 1
            and float(j.max()) <= n[1] - 1)


def raster_blur_samples(raster: Raster, params: CameraParams) -> tuple[float, float]:
    """The blur of a raster in its sample pitches, (along the elements, down the lines)."""
    rows, cols = raster.grid
    lines, elements = raster.samples
    pu = 2.0 * raster.half_width_tan / (cols * elements)
    pv = 2.0 * raster.half_width_tan / (rows * lines)
    return blur_sigma_samples(params, pu, raster.zoom), blur_sigma_samples(params, pv, raster.zoom)


@dataclass(frozen=True, slots=True)
class _RasterImage:
    footprint_m: float
    lod_min: float
    lod_max: float
    outside_fraction: float
    ground_height_m: float


def _render(request: ScanRequest, camera_pos_ned_m: Sequence[float], camera_q_wxyz: Quat,
            scene: RadianceMap, params: CameraParams, rng: np.random.Generator, ws: Workspace
            ) -> tuple[F32, RenderInfo]:
    """Raster 0's mosaic in workspace memory (valid until the next render on this thread)."""
    t0 = time.perf_counter()
    placement = place_scan(request, params)
    p, r = _pose(camera_pos_ned_m, camera_q_wxyz)
    signal, ri = _render_raster(placement.request.raster0, p, r, scene, params, rng, ws)
    info = RenderInfo(placement, ri.ground_height_m, ri.footprint_m, ri.lod_min, ri.lod_max,
                      ri.outside_fraction, time.perf_counter() - t0)
    return signal, info


def _render_raster(req: Raster, p: npt.NDArray[np.float64], r: npt.NDArray[np.float64], scene: RadianceMap,
                   params: CameraParams, rng: np.random.Generator, ws: Workspace) -> tuple[F32, _RasterImage]:
    """One placed raster's mosaic in workspace memory (valid until the next render on this thread)."""
    sigma_u, sigma_v = raster_blur_samples(req, params)
    margin = max(psf_margin(params, sigma_u), psf_margin(params, sigma_v))
    u, v = sample_tan_axes(req, margin)
    shape = (v.size, u.size)
    probes = _Probes(u, v, p, r, scene)
    h0 = _ground_plane_height(probes, scene)
    rays = _Rays(u, v, p, r, scene, ws)
    n_top = len(scene.radiance_levels) - 1
    if params.prefilter:
        lod, foot_m = _footprint_lod(u, v, probes, scene, h0, params, ws)
        lod_min, lod_max = float(lod.min()), float(lod.max())
    else:
        lod, foot_m = None, float("nan")
        lod_min = lod_max = 0.0
    # Ray-height intersection: the plane at h0, then fixed-point steps on the height field
    # (heights averaged to the finest footprint in the scan). (i, j) and the pyramid level's
    # indices are (2, rows, columns) arrays.
    ij, maps = ws.array("ij", (2, *shape)), ws.array("maps", (2, *shape))
    rays.at_heights(h0, out=ij)
    lev_h = min(max(int(math.floor(lod_min)), 0), n_top)
    h = ws.array("h", shape)
    hborder = "mirror" if params.outside == "mirror" else "replicate"
    for _ in range(params.refine_iterations):
        _sample_ij(scene.height_levels[lev_h], ij, lev_h, hborder, 0.0, h, maps)
        rays.at_heights(h, out=ij, consume=True, h_max=scene.max_height_m)
    # Prefiltered radiance from two neighbouring pyramid levels, the upper one at or above every
    # sample's level: exact trilinear where the scan spans at most one level, otherwise the
    # finer-footprint samples are blurred a little more than they need (never aliased).
    bg = params.outside_radiance
    rborder = "mirror" if params.outside == "mirror" else "constant"
    image = ws.array("image", shape)
    if lod is None:
        _sample_ij(scene.radiance_levels[0], ij, 0, rborder, bg, image, maps)
    elif not params.trilinear:
        lev = min(int(math.ceil(lod_max - 0.5)), n_top)
        _sample_ij(scene.radiance_levels[lev], ij, lev, rborder, bg, image, maps)
    else:
        hi = min(int(math.ceil(lod_max)), n_top)
        lo = max(hi - 1, 0)
        _sample_ij(scene.radiance_levels[lo], ij, lo, rborder, bg, image, maps)
        if hi > lo:
            upper = _sample_ij(scene.radiance_levels[hi], ij, hi, rborder, bg, h, maps)
            upper -= image
            w = ws.array("weight", shape)
            np.subtract(lod, np.float32(lo), out=w)
            if not (lod_min >= lo and lod_max <= lo + 1):  # else every weight is in 0..1 already
                np.clip(w, 0.0, 1.0, out=w)
            upper *= w
            image += upper
    n = scene.surface.shape
    i, j = ij[0], ij[1]
    inside = _on_grid(i, j, n)  # the whole mosaic (contiguous, so quicker) on the grid: so is the scan
    if margin:
        i, j = i[margin:-margin, margin:-margin], j[margin:-margin, margin:-margin]
    if inside or (margin and _on_grid(i, j, n)):
        outside_fraction = 0.0
    else:
        outside = (i < 0.0) | (j < 0.0) | (i > n[0] - 1) | (j > n[1] - 1)
        outside_fraction = float(np.count_nonzero(outside)) / outside.size
    if margin:
        image = apply_psf(image, sigma_u, out=ws.array("blurred", shape),
                          sigma_y_samples=None if sigma_v == sigma_u else sigma_v)
        image = image[margin:-margin, margin:-margin]
    out_shape = (shape[0] - 2 * margin, shape[1] - 2 * margin)
    signal = ws.array("signal", out_shape)
    if params.shot_noise == "poisson":
        signal = apply_sensor(image, params, rng, out=signal, ws=ws)
    else:
        z = draw_normals(params, rng, out_shape, out=ws.array("sensor_b", out_shape))
        detect(image, params, z, signal, ws.array("sensor_a", out_shape), computed=True)
    return signal, _RasterImage(foot_m, lod_min, lod_max, outside_fraction, h0)


def render_mosaic(request: ScanRequest, camera_pos_ned_m: Sequence[float], camera_q_wxyz: Quat,
                  scene: RadianceMap, params: CameraParams, rng: np.random.Generator
                  ) -> tuple[F32, RenderInfo]:
    """The scan as one image (grid[0]*lines rows, grid[1]*elements columns) and how it was made."""
    mosaic, info = _render(request, camera_pos_ned_m, camera_q_wxyz, scene, params, rng, workspace())
    return mosaic.copy(), info


def mosaic_to_subframes(mosaic: npt.NDArray[np.generic], grid: tuple[int, int],
                        samples: tuple[int, int]) -> npt.NDArray[np.generic]:
    """(rows*lines, cols*elements) image -> a new (rows, cols, lines, elements) array of subframes."""
    rows, cols = grid
    lines, elements = samples
    out = np.empty((rows, cols, lines, elements), dtype=mosaic.dtype)
    out[...] = mosaic.reshape(rows, lines, cols, elements).transpose(0, 2, 1, 3)
    return out


def subframes_to_mosaic(subframes: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
    """(rows, cols, lines, elements) subframes -> the scan as one image."""
    rows, cols, lines, elements = subframes.shape
    return np.ascontiguousarray(subframes.transpose(0, 2, 1, 3).reshape(rows * lines, cols * elements))


def render_scan(request: ScanRequest, camera_pos_ned_m: Sequence[float], camera_q_wxyz: Quat,
                scene: RadianceMap, params: CameraParams, rng: np.random.Generator) -> F32:
    """Subframes (rows, cols, lines, elements) float32, 0..1 of full scale, for a camera pose.

    `camera_q_wxyz` rotates camera-frame vectors into NED. A request outside
    the TFV is clipped or refused (ScanRefused) per `params.tfv_policy`.
    """
    mosaic, info = _render(request, camera_pos_ned_m, camera_q_wxyz, scene, params, rng, workspace())
    req = info.placement.request
    return np.asarray(mosaic_to_subframes(mosaic, req.grid, req.samples), dtype=np.float32)


def take_scan(request: ScanRequest, camera_pos_ned_m: Sequence[float], camera_q_wxyz: Quat,
              scene: RadianceMap, params: CameraParams, rng: np.random.Generator, *,
              frame_counter: int, t_exposure_us: int) -> Scan:
    """A complete scan frame: samples, the request as taken (clipped if it had to be) and the pose.

    Every raster of the request is rendered, raster 0 first (so a single-raster
    scan draws its noise exactly as before), the extra ones into `extra_subframes`.
    `extra` carries: clipped (0/1, any raster), requested_center_u/v and
    requested_half_width (raster 0, when clipped), ground_height_m, footprint_m
    (median sample footprint), lod_min/lod_max (pyramid levels),
    outside_fraction (raster 0), exposure_s (what the exposure was charged),
    render_ms; with extra rasters, rasters (their number) and per extra raster k:
    footprint_m_k, clipped_k, t_start_s_k (its start in the exposure).
    """
    t0 = time.perf_counter()
    ws = workspace()
    placement = place_scan(request, params)
    req = placement.request
    p, r = _pose(camera_pos_ned_m, camera_q_wxyz)
    mosaic, ri = _render_raster(req.raster0, p, r, scene, params, rng, ws)
    subframes = mosaic_to_subframes(mosaic, req.grid, req.samples)
    extra = {
        "clipped": 1.0 if placement.clipped else 0.0,
        "ground_height_m": ri.ground_height_m,
        "footprint_m": ri.footprint_m,
        "lod_min": ri.lod_min,
        "lod_max": ri.lod_max,
        "outside_fraction": ri.outside_fraction,
        "exposure_s": placement.exposure_s,
    }
    more: list[npt.NDArray[np.generic]] = []
    if req.extra_rasters:
        starts = raster_start_times_s(req, params)
        extra["rasters"] = float(1 + len(req.extra_rasters))
        for k, raster in enumerate(req.extra_rasters, start=1):
            m, rk = _render_raster(raster, p, r, scene, params, rng, ws)
            more.append(mosaic_to_subframes(m, raster.grid, raster.samples))
            extra[f"footprint_m_{k}"] = rk.footprint_m
            extra[f"clipped_{k}"] = 1.0 if placement.raster_clipped[k] else 0.0
            extra[f"t_start_s_{k}"] = starts[k]
    extra["render_ms"] = (time.perf_counter() - t0) * 1e3
    if placement.raster_clipped[0]:
        extra.update(requested_center_u=request.center_tan[0], requested_center_v=request.center_tan[1],
                     requested_half_width=request.half_width_tan)
    if placement.clipped:
        log.debug("%s", placement.reason)
    pos = tuple(float(c) for c in camera_pos_ned_m)
    q = tuple(float(c) for c in camera_q_wxyz)
    return Scan(
        request=req,
        frame_counter=frame_counter,
        t_exposure_us=t_exposure_us,
        subframes=subframes,
        camera_pos_ned_m=(pos[0], pos[1], pos[2]),
        camera_q_wxyz=(q[0], q[1], q[2], q[3]),
        pixel_clock_hz=params.pixel_clock_hz,
        format_version=req.format_version,
        extra=extra,
        extra_subframes=tuple(more),
    )


def ground_points(request: ScanRequest, camera_pos_ned_m: Sequence[float], camera_q_wxyz: Quat,
                  scene: RadianceMap, params: CameraParams
                  ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """North and east (m) where each mosaic sample's ray meets the ground (NaN where it does not).

    Uses the full-resolution heights for the fixed-point refinement.
    """
    placement = place_scan(request, params)
    p, r = _pose(camera_pos_ned_m, camera_q_wxyz)
    u, v = sample_tan_axes(placement.request)
    h0 = _ground_plane_height(_Probes(u, v, p, r, scene), scene)
    rays = _Rays(u, v, p, r, scene)
    i, j = rays.at_heights(h0)
    for _ in range(params.refine_iterations):
        h = _sample_level(scene.height_levels[0], i, j, 0, "replicate")
        i, j = rays.at_heights(h, consume=True)
    s = scene.surface
    off = i == _OFF
    north = np.where(off, np.nan, s.origin_ne_m[0] + i.astype(np.float64) * s.spacing_m)
    east = np.where(off, np.nan, s.origin_ne_m[1] + j.astype(np.float64) * s.spacing_m)
    return north, east
