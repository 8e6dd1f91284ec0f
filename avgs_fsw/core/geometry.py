"""Scan geometry: where the subframes of a scan fall on a level surface, and where the next scan goes.

Tangent-plane coordinates (u, v) = (x/z, y/z) of the camera frame (x right, y
down, z boresight); a ray through (u, v) has camera-frame direction (u, v, 1).
The camera pose rotates camera-frame vectors into local NED. The ground is the
level plane z = ground_z_ned_m (NED z is down, so a surface at height h above
the datum has ground_z_ned_m = -h).

The anchoring rule of the paper: the chosen subframe's ground centre stays
fixed, and the next scan is placed so that its subframe of the same index is
centred there (the scan shrinks on the ground as the lander descends, since the
scanned field of view is a fixed angle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.rotation import Mat3, Quat, quat_to_matrix
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.errors import InputError

# A ray whose NED down component is below this (per unit of tan-plane length) is taken as
# never meeting the ground; a ground point this close to the camera's focal plane has no image.
_MIN_DOWN = 1e-12


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Camera position in local NED and the attitude rotating camera-frame vectors into NED."""

    pos_ned_m: tuple[float, float, float]
    q_wxyz: Quat

    def __post_init__(self) -> None:
        if len(self.pos_ned_m) != 3 or not all(math.isfinite(x) for x in self.pos_ned_m):
            raise InputError(f"camera position {self.pos_ned_m}: need three finite numbers")
        if len(self.q_wxyz) != 4 or not all(math.isfinite(x) for x in self.q_wxyz):
            raise InputError(f"camera attitude {self.q_wxyz}: need four finite numbers")
        if sum(x * x for x in self.q_wxyz) < 1e-12:
            raise InputError(f"camera attitude {self.q_wxyz}: zero quaternion")

    def matrix(self) -> Mat3:
        """Rotation matrix camera -> NED (columns are the camera axes in NED); read-only."""
        return _rotation(self.q_wxyz)[0]


_ROTATIONS: dict[tuple[float, ...], tuple[Mat3, tuple[tuple[float, ...], ...]]] = {}
"""`quat_to_matrix` of the attitudes seen last (a cycle asks for each several times), with its rows as floats."""


def _rotation(q: Quat) -> tuple[Mat3, tuple[tuple[float, ...], ...]]:
    key = tuple(q)
    got = _ROTATIONS.get(key)
    if got is None:
        if len(_ROTATIONS) >= 32:
            _ROTATIONS.clear()
        m = quat_to_matrix(q)
        m.flags.writeable = False
        got = (m, tuple(tuple(row) for row in m.tolist()))
        _ROTATIONS[key] = got
    return got


def _check_request(request: ScanRequest) -> tuple[int, int, float]:
    rows, cols = request.grid
    h = request.half_width_tan
    if rows < 1 or cols < 1:
        raise InputError(f"scan grid {request.grid}: need at least one row and one column")
    if not (math.isfinite(h) and h > 0.0):
        raise InputError(f"scan half width {h}: must be a positive tangent")
    if not all(math.isfinite(x) for x in request.center_tan):
        raise InputError(f"scan centre {request.center_tan}: need finite tangents")
    return rows, cols, h


def half_width_tan_for(sfv_full_deg: float) -> float:
    """Tangent half width of a scanned field of view `sfv_full_deg` across (at the boresight)."""
    if not (math.isfinite(sfv_full_deg) and 0.0 < sfv_full_deg < 180.0):
        raise InputError(f"scanned field of view {sfv_full_deg} deg: must be in (0, 180)")
    return math.tan(math.radians(sfv_full_deg) / 2.0)


def _offsets(grid: tuple[int, int], half_width_tan: float) -> tuple[list[float], list[float]]:
    """The subframe centres' offsets along u (per column) and v (per row), on floats: -h + (k + 1/2) 2h / n,
    as numpy forms them from an arange (the same numbers; a 3 x 3 grid costs less without arrays)."""
    rows, cols = grid
    su = 2.0 * half_width_tan / cols
    sv = 2.0 * half_width_tan / rows
    return ([-half_width_tan + (j + 0.5) * su for j in range(cols)],
            [-half_width_tan + (i + 0.5) * sv for i in range(rows)])


def subframe_offsets_tan(grid: tuple[int, int], half_width_tan: float) -> npt.NDArray[np.float64]:
    """(rows, cols, 2) offsets (du, dv) of the subframe centres from the scan centre."""
    du, dv = _offsets(grid, half_width_tan)
    return np.array([[(u, v) for u in du] for v in dv], dtype=np.float64).reshape(len(dv), len(du), 2)


def subframe_centers_tan(request: ScanRequest) -> npt.NDArray[np.float64]:
    """(rows, cols, 2) tangent-plane centres (u, v) of the subframes of a scan."""
    rows, cols, h = _check_request(request)
    du, dv = _offsets((rows, cols), h)
    cu, cv = request.center_tan
    us = [u + cu for u in du]
    return np.array([[(u, v + cv) for u in us] for v in dv], dtype=np.float64).reshape(rows, cols, 2)


def subframe_corners_tan(request: ScanRequest) -> npt.NDArray[np.float64]:
    """(rows, cols, 4, 2) tangent-plane corners (u, v) of each subframe.

    Corner order: top-left, top-right, bottom-right, bottom-left (as seen in the image).
    """
    rows, cols, h = _check_request(request)
    du, dv = _offsets((rows, cols), h)
    cu, cv = request.center_tan
    hu, hv = h / cols, h / rows
    out = []
    for v in dv:
        c_v = v + cv
        for u in du:
            c_u = u + cu
            # centre + sign x half-size, the sign's product exact: c - h is c + (-h)
            out.append(((c_u + -hu, c_v + -hv), (c_u + hu, c_v + -hv), (c_u + hu, c_v + hv), (c_u + -hu, c_v + hv)))
    return np.array(out, dtype=np.float64).reshape(rows, cols, 4, 2)


def rays_to_ground(pose: CameraPose, uv: npt.ArrayLike, ground_z_ned_m: float) -> npt.NDArray[np.float64]:
    """Ground points (north, east) of rays through tangent-plane points `uv` (..., 2).

    NaN where a ray never meets the plane (level with or above the horizon, or the
    plane lies behind the camera).
    """
    pts = np.asarray(uv, dtype=np.float64)
    if pts.shape[-1:] != (2,):
        raise InputError(f"tangent-plane points of shape {pts.shape}: need (..., 2)")
    if pts.size <= _FEW_RAYS:
        return _few_rays_to_ground(pose, pts, ground_z_ned_m)
    r = pose.matrix()
    px, py, pz = pose.pos_ned_m
    d = pts[..., 0, None] * r[:, 0] + pts[..., 1, None] * r[:, 1] + r[:, 2]
    dz = d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z_ned_m - pz) / dz
    ok = (np.abs(dz) > _MIN_DOWN) & (t > 0.0) & np.isfinite(t)
    t = np.where(ok, t, np.nan)
    out = np.empty((*pts.shape[:-1], 2), dtype=np.float64)
    out[..., 0] = px + t * d[..., 0]
    out[..., 1] = py + t * d[..., 1]
    return out


_FEW_RAYS = 80
"""Up to this many coordinates `rays_to_ground` works on floats: numpy's calls cost more than the arithmetic."""


def _few_rays_to_ground(pose: CameraPose, pts: npt.NDArray[np.float64],
                        ground_z_ned_m: float) -> npt.NDArray[np.float64]:
    """`rays_to_ground` point by point on Python floats: the same operations in the same order, the same numbers."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _rotation(pose.q_wxyz)[1]
    px, py, pz = pose.pos_ned_m
    drop = ground_z_ned_m - pz
    nan = math.nan
    out: list[float] = []
    for u, v in pts.reshape(-1, 2).tolist():
        dz = u * r20 + v * r21 + r22
        t = drop / dz if abs(dz) > _MIN_DOWN else nan
        if not (t > 0.0 and math.isfinite(t)):
            t = nan
        out.append(px + t * (u * r00 + v * r01 + r02))
        out.append(py + t * (u * r10 + v * r11 + r12))
    return np.array(out, dtype=np.float64).reshape(*pts.shape[:-1], 2)


def rays_to_ground_grid(pose: CameraPose, u: npt.NDArray[np.float64], v: npt.NDArray[np.float64],
                        ground_z_ned_m: float) -> npt.NDArray[np.float64]:
    """`rays_to_ground` of the grid of tangent-plane points (u[j], v[i]): (len(v), len(u), 2), the same numbers.

    Each camera-frame component's products are taken once per column and per row instead of once per
    point, and the arithmetic runs on whole planes (a point's three components side by side cost an inner
    loop of three each).
    """
    r = pose.matrix()
    px, py, pz = pose.pos_ned_m
    uu = np.asarray(u, dtype=np.float64)[None, :]
    vv = np.asarray(v, dtype=np.float64)[:, None]
    d0 = uu * r[0, 0] + vv * r[0, 1] + r[0, 2]
    d1 = uu * r[1, 0] + vv * r[1, 1] + r[1, 2]
    dz = uu * r[2, 0] + vv * r[2, 1] + r[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z_ned_m - pz) / dz
    ok = (np.abs(dz) > _MIN_DOWN) & (t > 0.0) & np.isfinite(t)
    t = np.where(ok, t, np.nan)
    out = np.empty((*dz.shape, 2), dtype=np.float64)
    out[..., 0] = px + t * d0
    out[..., 1] = py + t * d1
    return out


def scan_ground_width_m(pose: CameraPose, request: ScanRequest, ground_z_ned_m: float) -> float | None:
    """Ground distance across the scan's middle line, edge to edge; None if either edge ray misses the ground."""
    h = request.half_width_tan
    cu, cv = request.center_tan
    edges = rays_to_ground(pose, np.array([[cu - h, cv], [cu + h, cv]]), ground_z_ned_m)
    if not np.isfinite(edges).all():
        return None
    return float(np.hypot(*(edges[1] - edges[0])))


def subframe_at_tan(request: ScanRequest, uv: tuple[float, float]) -> tuple[int, int]:
    """The (row, col) of the subframe a tangent-plane point falls in, clamped to the grid."""
    rows, cols = request.grid
    h = request.half_width_tan
    cu, cv = request.center_tan
    col = int(min(max((uv[0] - (cu - h)) / (2 * h) * cols, 0), cols - 1))
    row = int(min(max((uv[1] - (cv - h)) / (2 * h) * rows, 0), rows - 1))
    return row, col


def ray_to_ground(pose: CameraPose, u: float, v: float, ground_z_ned_m: float) -> tuple[float, float] | None:
    """(north, east) where the ray through (u, v) meets the plane z = ground_z_ned_m, or None."""
    ne = rays_to_ground(pose, (u, v), ground_z_ned_m)
    if not np.isfinite(ne).all():
        return None
    return float(ne[0]), float(ne[1])


def ground_to_tan(pose: CameraPose, north_m: float, east_m: float,
                  ground_z_ned_m: float) -> tuple[float, float] | None:
    """Tangent-plane point (u, v) of a ground point, or None if it is not in front of the camera."""
    px, py, pz = pose.pos_ned_m
    w = np.array([north_m - px, east_m - py, ground_z_ned_m - pz], dtype=np.float64)
    x, y, z = pose.matrix().T @ w
    # in front of the camera beyond a hair of |w|: certain when z clears it for an upper bound of |w| (its sum
    # of magnitudes, a little more than numpy's norm can round to), else decided on the norm itself
    bound = (abs(float(w[0])) + abs(float(w[1])) + abs(float(w[2]))) * (1.0 + 1e-9)
    if not z > _MIN_DOWN * max(1.0, bound) and not z > _MIN_DOWN * max(1.0, float(np.linalg.norm(w))):
        return None
    return float(x / z), float(y / z)


def footprints(pose: CameraPose, request: ScanRequest, ground_z_ned_m: float) -> npt.NDArray[np.float64]:
    """(rows, cols, 4, 2) ground corners (north, east) of each subframe; NaN where a corner ray misses."""
    return rays_to_ground(pose, subframe_corners_tan(request), ground_z_ned_m)


def footprint_centers(pose: CameraPose, request: ScanRequest, ground_z_ned_m: float) -> npt.NDArray[np.float64]:
    """(rows, cols, 2) ground points (north, east) of the subframe centre rays; NaN where one misses.

    This is the surface point a chosen subframe stands for (the ray through its
    tangent-plane centre, which on a tilted view is not the centroid of its footprint).
    """
    return rays_to_ground(pose, subframe_centers_tan(request), ground_z_ned_m)


def subframe_ground_center(pose: CameraPose, request: ScanRequest, index: tuple[int, int],
                           ground_z_ned_m: float) -> tuple[float, float] | None:
    """(north, east) of the centre of subframe `index` (row, col), or None if its ray misses."""
    rows, cols, _ = _check_request(request)
    r, c = index
    if not (0 <= r < rows and 0 <= c < cols):
        raise InputError(f"subframe {index} is outside the {rows} x {cols} grid")
    u, v = subframe_centers_tan(request)[r, c]
    return ray_to_ground(pose, float(u), float(v), ground_z_ned_m)


def _request(center: tuple[float, float], half_width_tan: float, request_id: int,
             grid: tuple[int, int], samples: tuple[int, int], t_request_us: int) -> ScanRequest:
    req = ScanRequest(request_id=request_id, center_tan=center, half_width_tan=half_width_tan,
                      grid=(int(grid[0]), int(grid[1])), samples=(int(samples[0]), int(samples[1])),
                      t_request_us=t_request_us)
    _check_request(req)
    if samples[0] < 1 or samples[1] < 1:
        raise InputError(f"samples {samples}: need at least one line and one element")
    return req


def centered_request(pose: CameraPose, target_ne_m: tuple[float, float], ground_z_ned_m: float,
                     half_width_tan: float, request_id: int, grid: tuple[int, int] = (3, 3),
                     samples: tuple[int, int] = (100, 100), t_request_us: int = 0) -> ScanRequest:
    """A scan centred on the ray to a ground point (the predicted impact point, say)."""
    tan = ground_to_tan(pose, target_ne_m[0], target_ne_m[1], ground_z_ned_m)
    if tan is None:
        raise InputError(f"ground point {target_ne_m} is not in front of the camera")
    return _request(tan, half_width_tan, request_id, grid, samples, t_request_us)


def anchored_request(pose: CameraPose, chosen: tuple[int, int], anchor_ne_m: tuple[float, float],
                     ground_z_ned_m: float, half_width_tan: float, request_id: int,
                     grid: tuple[int, int] = (3, 3), samples: tuple[int, int] = (100, 100),
                     t_request_us: int = 0) -> ScanRequest:
    """The next scan by the paper's rule: subframe `chosen` of the new scan is centred on `anchor_ne_m`.

    `anchor_ne_m` is the ground centre of the subframe chosen last (same index);
    center_tan = tan(anchor) - offset of that index in the tangent plane.
    """
    rows, cols = grid
    r, c = chosen
    if not (0 <= r < rows and 0 <= c < cols):
        raise InputError(f"chosen subframe {chosen} is outside the {rows} x {cols} grid")
    tan = ground_to_tan(pose, anchor_ne_m[0], anchor_ne_m[1], ground_z_ned_m)
    if tan is None:
        raise InputError(f"anchor {anchor_ne_m} is not in front of the camera")
    if not (math.isfinite(half_width_tan) and half_width_tan > 0.0):
        raise InputError(f"scan half width {half_width_tan}: must be a positive tangent")
    du, dv = subframe_offsets_tan((rows, cols), half_width_tan)[r, c]
    return _request((tan[0] - float(du), tan[1] - float(dv)), half_width_tan, request_id,
                    grid, samples, t_request_us)
