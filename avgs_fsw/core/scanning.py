"""The guidance's scans: where the next one is placed, the checks a scan must pass, its pose at exposure.

The anchoring rule (the chosen subframe's centre stays where it was) or a scan
centred on the target, kept inside the total field of view; with a pointed
gimbal the camera is pointed at each scan's ground centre first. A scan placed
in one cycle is placed again for the pose at its exposure (`place_for_exposure`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from avgs_fsw.core.geometry import (
    CameraPose,
    anchored_request,
    centered_request,
    ground_to_tan,
    half_width_tan_for,
    ray_to_ground,
    rays_to_ground,
)
from avgs_fsw.core.guidance_types import (
    _US,
    Event,
    GuidanceParams,
    GuidanceState,
    _Cycle,
    _stale_reason,
    altitude_m,
    camera_pose,
    ground_z_ned_m,
)
from avgs_fsw.core.impact import ImpactPrediction
from avgs_fsw.core.planning import _evolve
from avgs_fsw.core.rotation import Quat, matrix_to_quat
from avgs_fsw.core.scan import (
    MULTI_RASTER_FORMAT_VERSION,
    SCAN_FORMAT_VERSION,
    Raster,
    Scan,
    ScanRequest,
)
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import InputError

_NEAR_NADIR_TAN = math.tan(math.radians(0.5))


def pitch_yaw_quat(pitch_deg: float, yaw_deg: float) -> Quat:
    """Camera-to-NED attitude of a camera pointed at earth-frame (pitch, yaw) with no roll.

    Boresight f = (cos p cos y, cos p sin y, -sin p); image right is horizontal,
    (-sin y, cos y, 0). At pitch -90 and yaw 0 this is the nadir, north-up camera.
    """
    p, y = math.radians(pitch_deg), math.radians(yaw_deg)
    z0, z1, z2 = math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)
    x0, x1, x2 = -math.sin(y), math.cos(y), 0.0
    # z x x as np.cross forms it (a1 b2 - a2 b1, ...), on floats: the same numbers without its arrays
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return matrix_to_quat(((x0, y0, z0), (x1, y1, z1), (x2, y2, z2)))


def pointing_deg(from_ned_m: tuple[float, float, float], to_ned_m: tuple[float, float, float],
                 yaw_hint_deg: float | None = None) -> tuple[float, float]:
    """Earth-frame (pitch, yaw) in degrees of the line from one point to another.

    Within half a degree of the nadir the yaw is ill-defined: `yaw_hint_deg` (the yaw
    commanded last) is kept there, so the image does not spin.
    """
    dn, de, dd = (to_ned_m[i] - from_ned_m[i] for i in range(3))
    hor = math.hypot(dn, de)
    pitch = -math.degrees(math.atan2(dd, hor))
    if hor <= _NEAR_NADIR_TAN * abs(dd):
        yaw = yaw_hint_deg if yaw_hint_deg is not None else 0.0
    else:
        yaw = math.degrees(math.atan2(de, dn))
    return pitch, yaw


def _off_axis_ok(tan: tuple[float, float] | None, params: GuidanceParams) -> bool:
    if tan is None:
        return False
    return math.atan(math.hypot(tan[0], tan[1])) <= math.radians(params.tfv_full_deg) / 2.0


def _clamp_to_tfv(req: ScanRequest, params: GuidanceParams) -> ScanRequest:
    u, v = req.center_tan
    r = math.hypot(u, v)
    limit = math.tan(math.radians(params.tfv_full_deg) / 2.0)
    if r <= limit or r == 0.0:
        return req
    return replace(req, center_tan=(u * limit / r, v * limit / r))


def _place_request(s: GuidanceState, cyc: _Cycle, vehicle: VehicleState, pose: CameraPose,
                   ground_z: float, target: tuple[float, float], anchor_index: tuple[int, int] | None,
                   site_known: bool, params: GuidanceParams, *, reuse_id: int | None = None,
                   lead_s: float | None = None, repoint: bool = True) -> GuidanceState:
    """Place the next scan and record it as outstanding.

    Tries, in order: the anchoring rule (subframe `anchor_index` on `target`), then a
    scan centred on `target`. A placement whose centre lies outside the total field
    of view is refused; if none fits, the last is pulled in to the edge of the TFV.
    With `point_gimbal` and `repoint`, the camera is first pointed at the scan's
    ground centre; without `repoint` the scan is placed electronically for `pose`
    (the camera as it points now).
    """
    wide = params.first_scan_sfv_full_deg > 0.0 and s.site_ne_m is None  # no site yet: the wide view
    half = half_width_tan_for(params.first_scan_sfv_full_deg if wide else params.sfv_full_deg)
    rid = s.next_request_id if reuse_id is None else reuse_id
    if lead_s is None:
        lead_s = params.placement_lead_s
    if lead_s > 0.0:
        # The scan is exposed `lead_s` later (at the next cycle): place it for the pose then.
        v = vehicle.vel_ned_mps
        pos = pose.pos_ned_m
        pose = CameraPose((pos[0] + v[0] * lead_s, pos[1] + v[1] * lead_s, pos[2] + v[2] * lead_s),
                          pose.q_wxyz)
    centre_index = (params.grid[0] // 2, params.grid[1] // 2)

    def make(p: CameraPose, idx: tuple[int, int] | None) -> ScanRequest:
        if idx is None:
            return centered_request(p, target, ground_z, half, rid, params.grid, params.samples, cyc.now_us)
        return anchored_request(p, idx, target, ground_z, half, rid, params.grid, params.samples, cyc.now_us)

    options: list[tuple[tuple[int, int] | None, tuple[int, int] | None]] = []
    if anchor_index is not None:
        options.append((anchor_index, anchor_index))
    options.append((None, centre_index if site_known else None))

    use_pose = pose
    chosen: tuple[ScanRequest, tuple[int, int] | None] | None = None
    last: tuple[ScanRequest, tuple[int, int] | None] | None = None
    for idx, site_idx in options:
        try:
            req = make(pose, idx)
            if params.point_gimbal and repoint:
                centre = ray_to_ground(pose, req.center_tan[0], req.center_tan[1], ground_z)
                aim = centre if centre is not None else target
                pitch, yaw = pointing_deg(pose.pos_ned_m, (aim[0], aim[1], ground_z), s.gimbal_yaw_deg)
                use_pose = CameraPose(pose.pos_ned_m, pitch_yaw_quat(pitch, yaw))
                cyc.gimbal = (pitch, yaw)
                req = make(use_pose, idx)
        except InputError as exc:
            cyc.event("request", f"scan placement refused: {exc}", reason=str(exc))
            continue
        last = (req, site_idx)
        if (params.point_gimbal and repoint) or _off_axis_ok(req.center_tan, params):
            chosen = last
            break
    if chosen is None:
        if last is None:
            cyc.event("request", "no scan could be placed", target_n_m=target[0], target_e_m=target[1])
            return _evolve(s, outstanding=None, outstanding_t_us=None)
        req = _clamp_to_tfv(last[0], params)
        cyc.event("request", "scan centre outside the total field of view: pulled in to its edge",
                  request_id=rid)
        chosen = (req, last[1])
    req, site_idx = chosen
    req = _adaptive_exposure(req, s, vehicle, use_pose, ground_z, site_known, params)
    cyc.request = req
    gimbal_yaw = cyc.gimbal[1] if cyc.gimbal is not None else s.gimbal_yaw_deg
    return _evolve(
        s, outstanding=req, outstanding_t_us=cyc.now_us, outstanding_pose=use_pose,
        outstanding_vel_ned_mps=vehicle.vel_ned_mps,
        outstanding_state_t_us=vehicle.t_us + int(round(lead_s * _US)),
        outstanding_site_index=site_idx,
        next_request_id=rid + 1 if reuse_id is None else s.next_request_id,
        scans_requested=s.scans_requested + (1 if reuse_id is None else 0), gimbal_yaw_deg=gimbal_yaw,
        outstanding_target_ne_m=target, outstanding_anchor_index=anchor_index,
        outstanding_site_known=site_known,
    )


def _half_width_on_ground(pose: CameraPose, uv: tuple[float, float], ground_z: float, width_m: float) -> float | None:
    """Tangent half-width of a square that covers `width_m` of ground at `uv` both ways, or None."""
    d = 1e-4
    g = rays_to_ground(pose, np.array([uv, (uv[0] + d, uv[1]), (uv[0], uv[1] + d)]), ground_z)
    if not np.isfinite(g).all():
        return None
    scale = min(float(np.hypot(*(g[1] - g[0]))), float(np.hypot(*(g[2] - g[0])))) / d  # m per unit tan
    if not scale > 0.0:
        return None
    return 0.5 * width_m / scale


def adaptive_active(s: GuidanceState, vehicle: VehicleState, site_known: bool, params: GuidanceParams) -> bool:
    """Whether the next exposure is an adaptive one (survey and fine rasters): below `adaptive_alt_m`
    and above where the survey's own samples (at the nadir) are as fine as the fine rasters'."""
    if not (params.adaptive_scan and site_known and bool(s.fine_candidates_ne_m)):
        return False
    alt = altitude_m(vehicle)
    survey_m = alt * 2.0 * half_width_tan_for(params.sfv_full_deg) / (params.grid[1] * params.adaptive_survey_samples[1])
    return alt <= params.adaptive_alt_m and survey_m > params.adaptive_fine_m / params.adaptive_fine_samples


def _adaptive_exposure(req: ScanRequest, s: GuidanceState, vehicle: VehicleState, pose: CameraPose,
                       ground_z: float, site_known: bool, params: GuidanceParams) -> ScanRequest:
    """`req` as an adaptive exposure (survey samples, fine rasters, zoom) when adaptive scanning applies."""
    if not adaptive_active(s, vehicle, site_known, params):
        return req
    survey = replace(req, samples=params.adaptive_survey_samples)
    n = params.adaptive_fine_samples
    budget = params.adaptive_sample_budget - survey.raster0.sample_count
    fine: list[Raster] = []
    for c in s.fine_candidates_ne_m[:params.adaptive_fine_count]:
        if budget < n * n:
            break
        uv = ground_to_tan(pose, c[0], c[1], ground_z)
        hw = None if uv is None else _half_width_on_ground(pose, uv, ground_z, params.adaptive_fine_m)
        if uv is None or hw is None:
            continue
        fine.append(Raster(uv, hw, (1, 1), (n, n)))
        budget -= n * n
    if not fine:
        return req
    t = math.tan(math.radians(params.tfv_full_deg) / 2.0)
    reach = max(math.hypot(abs(r.center_tan[0]) + r.half_width_tan, abs(r.center_tan[1]) + r.half_width_tan)
                for r in (survey.raster0, *fine))
    zoom = max(1.0, min(params.adaptive_zoom, t / reach * (1.0 - 1e-9)))
    return replace(survey, zoom=zoom, extra_rasters=tuple(replace(r, zoom=zoom) for r in fine))


def place_for_exposure(state: GuidanceState, vehicle: VehicleState | None, now_us: int,
                       params: GuidanceParams) -> tuple[GuidanceState, ScanRequest | None, tuple[Event, ...]]:
    """The outstanding request placed again for the pose the camera has now, just before exposure.

    A scan is placed in one cycle and exposed at the start of the next; in
    between the vehicle moves and, while steering, tilts by up to tens of
    degrees, which would throw an electronically placed scan hundreds of
    metres off its anchor. Calling this right before the exposure, with the
    vehicle state of that instant, keeps the anchoring rule exact. The request
    keeps its id (the scan still answers it) and its time (for the timeout).
    With a pointed gimbal (`point_gimbal`) the gimbal is not pointed again: the
    scan is placed electronically for the camera's attitude as the gimbal
    reports it, which takes up what the gimbal has not yet followed.
    With no fresh state or no outstanding request, the request is returned unchanged.
    """
    out = state.outstanding
    if (out is None or vehicle is None or state.outstanding_target_ne_m is None
            or _stale_reason(vehicle, now_us, params) is not None):
        return state, out, ()
    cyc = _Cycle(now_us)
    pose = camera_pose(vehicle, params)
    s = _place_request(state, cyc, vehicle, pose, ground_z_ned_m(vehicle), state.outstanding_target_ne_m,
                       state.outstanding_anchor_index, state.outstanding_site_known, params,
                       reuse_id=out.request_id, lead_s=0.0, repoint=False)
    if s.outstanding is None:  # cannot be placed from here: keep the one placed last cycle
        return state, out, tuple(cyc.events)
    s = _evolve(s, outstanding_t_us=state.outstanding_t_us,
                outstanding=replace(s.outstanding, t_request_us=out.t_request_us))
    return s, s.outstanding, tuple(cyc.events)


def _request_default(s: GuidanceState, cyc: _Cycle, vehicle: VehicleState, pose: CameraPose,
                     ground_z: float, pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """A scan centred on the current site if there is one, else on the PIP."""
    if s.site_ne_m is not None:
        return _place_request(s, cyc, vehicle, pose, ground_z, s.site_ne_m, None, True, params)
    return _place_request(s, cyc, vehicle, pose, ground_z, pred.impact_ne_m, None, False, params)


def _scan_problem(scan: Scan, s: GuidanceState, now_us: int, params: GuidanceParams) -> str | None:
    """Why a new scan cannot be used, or None if it passes the checks."""
    out = s.outstanding
    want_version = out.format_version if out is not None else SCAN_FORMAT_VERSION
    if scan.format_version not in (SCAN_FORMAT_VERSION, MULTI_RASTER_FORMAT_VERSION) or (
            scan.format_version != want_version and out is not None):
        return f"format version {scan.format_version}, expected {want_version}"
    rid = scan.request.request_id
    if out is None:
        return f"answers request {rid}, none outstanding"
    if rid != out.request_id:
        return f"answers request {rid}, waiting for {out.request_id}"
    if tuple(scan.request.grid) != tuple(out.grid) or tuple(scan.request.samples) != tuple(out.samples):
        return f"grid {scan.request.grid} x {scan.request.samples}, asked {out.grid} x {out.samples}"
    arr = scan.subframes
    want = (*out.grid, *out.samples)
    if not isinstance(arr, np.ndarray) or tuple(arr.shape) != want:
        shape = getattr(arr, "shape", None)
        return f"subframes of shape {shape}, expected {want}"
    if arr.dtype.kind not in "uif":
        return f"samples of type {arr.dtype}, expected integers or floats"
    wanted = tuple((*r.grid, *r.samples) for r in out.extra_rasters)
    got = tuple(tuple(getattr(a, "shape", ())) for a in scan.extra_subframes)
    if got != wanted or len(scan.request.extra_rasters) != len(wanted):
        return f"extra rasters of shapes {got}, expected {wanted}"
    for a in scan.extra_subframes:
        if not isinstance(a, np.ndarray) or a.dtype != arr.dtype:
            return "extra rasters of another sample type than raster 0"
        if a.dtype.kind == "f" and not bool(np.isfinite(a).all()):
            return "extra raster samples hold NaN or infinite values"
    age_s = (now_us - scan.t_exposure_us) / _US
    if age_s > params.scan_max_age_s:
        return f"late: exposed {age_s:.2f} s ago (limit {params.scan_max_age_s:g} s)"
    if arr.dtype.kind == "f" and not bool(np.isfinite(arr).all()):
        return "samples hold NaN or infinite values"
    return None


def _exposure_pose(scan: Scan, s: GuidanceState) -> CameraPose:
    """The camera pose at exposure: the scan's own, else the request's pose moved on to the exposure."""
    if scan.camera_pos_ned_m is not None and scan.camera_q_wxyz is not None:
        return CameraPose(scan.camera_pos_ned_m, scan.camera_q_wxyz)
    pose = s.outstanding_pose
    if pose is None:
        raise InputError("no camera pose for the scan")
    vel = s.outstanding_vel_ned_mps
    t0 = s.outstanding_state_t_us
    if vel is None or t0 is None:
        return pose
    dt = (scan.t_exposure_us - t0) / _US
    pos = (pose.pos_ned_m[0] + vel[0] * dt, pose.pos_ned_m[1] + vel[1] * dt, pose.pos_ned_m[2] + vel[2] * dt)
    return CameraPose(pos, pose.q_wxyz)
