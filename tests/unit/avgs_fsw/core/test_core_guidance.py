"""The guidance state machine: every transition, the fallbacks, and the steering it produces."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from paper_params import paper_digital_params

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.geometry import (
    CameraPose,
    footprint_centers,
    ray_to_ground,
    subframe_centers_tan,
)
from avgs_fsw.core.guidance import (
    Commands,
    Event,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Mode,
    bias_between_cycles,
    camera_pose,
    initial_state,
    pitch_yaw_quat,
    pointing_deg,
    step,
)
from avgs_fsw.core.impact import predict_impact
from avgs_fsw.core.rotation import (
    NADIR_NORTH_UP_MATRIX,
    NADIR_NORTH_UP_Q,
    matrix_to_quat,
    quat_from_euler,
    quat_to_matrix,
)
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.steering import bias_at
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import ParamError
from avgs_fsw.params import from_mapping, with_overrides

S = 1_000_000
CONTOUR = DescentContour()
PARAMS = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False)


def vehicle(t_s: float, alt_m: float, *, ne: tuple[float, float] = (0.0, 0.0),
            vel: tuple[float, float, float] | None = None, landed: bool = False,
            gimbal: tuple[float, float, float, float] | None = NADIR_NORTH_UP_Q,
            att: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> VehicleState:
    """A vehicle descending vertically on the contour (nadir camera on a gimbal by default)."""
    if vel is None:
        vel = (0.0, 0.0, CONTOUR.reference_speed_mps(alt_m))
    return VehicleState(int(round(t_s * S)), (ne[0], ne[1], -alt_m), vel, att_q_wxyz=att,
                        alt_agl_m=alt_m, landed=landed, gimbal_q_wxyz=gimbal)


def scan_for(req: ScanRequest, frame: int, t_s: float, *, smooth: tuple[int, int] | None = None,
             seed: int = 0, pose: CameraPose | None = None, fom: dict[tuple[int, int], float] | None = None,
             **changes: object) -> Scan:
    """A scan answering `req`: rough random subframes, `smooth` one constant; or given roughness."""
    rng = np.random.default_rng(seed)
    rows, cols = req.grid
    sub = np.full((rows, cols, *req.samples), 0.5, dtype=np.float32)
    noise = rng.random((rows, cols, *req.samples), dtype=np.float32) - 0.5
    for r in range(rows):
        for c in range(cols):
            amp = 1.0
            if fom is not None:
                amp = fom.get((r, c), 1.0)
            elif (r, c) == smooth:
                amp = 0.0
            sub[r, c] += amp * noise[r, c] * 0.5
    kw: dict[str, object] = dict(request=req, frame_counter=frame, t_exposure_us=int(round(t_s * S)),
                                 subframes=sub)
    if pose is not None:
        kw.update(camera_pos_ned_m=pose.pos_ned_m, camera_q_wxyz=pose.q_wxyz)
    kw.update(changes)
    return Scan(**kw)  # type: ignore[arg-type]


def run(state: GuidanceState, t_s: float, veh: VehicleState | None, scan: Scan | None = None,
        params: GuidanceParams = PARAMS) -> tuple[GuidanceState, Commands, tuple[Event, ...]]:
    return step(state, GuidanceInputs(int(round(t_s * S)), veh, scan), params)


def kinds(events: tuple[Event, ...]) -> list[str]:
    return [e.kind for e in events]


def is_steering(cmd: Commands) -> bool:
    b = cmd.bias_vel_ne_mps
    return b is not None and b != (0.0, 0.0)


def acquired(alt: float = 600.0, params: GuidanceParams = PARAMS) -> tuple[GuidanceState, Commands]:
    """Step once from STANDBY into ACQUIRE at `alt` (t = 0)."""
    s, cmd, ev = run(initial_state(), 0.0, vehicle(0.0, alt), params=params)
    assert s.mode is Mode.ACQUIRE
    return s, cmd


def tracking(params: GuidanceParams = PARAMS, smooth: tuple[int, int] = (0, 2)) -> tuple[GuidanceState, Commands]:
    """ACQUIRE at 600 m, then the first scan (answered at t = 1 s, 550 m) puts it in TRACK."""
    s, cmd = acquired(params=params)
    assert cmd.scan_request is not None
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    scan = scan_for(cmd.scan_request, 1, 0.05, smooth=smooth, pose=pose)
    s, cmd, ev = run(s, 1.0, vehicle(1.0, 550.0), scan, params=params)
    assert s.mode is Mode.TRACK, ev
    return s, cmd


# ----------------------------------------------------------------------------- standby / acquire


def test_standby_above_the_activation_altitude() -> None:
    s, cmd, ev = run(initial_state(), 0.0, vehicle(0.0, 1400.0))
    assert s.mode is Mode.STANDBY
    assert cmd == Commands()
    assert ev == ()
    s, cmd, ev = run(s, 1.0, None)  # no state in standby: nothing to do, nothing said
    assert s.mode is Mode.STANDBY and cmd == Commands() and ev == ()


def test_standby_to_acquire_at_the_activation_altitude() -> None:
    s, _, _ = run(initial_state(), 0.0, vehicle(0.0, 1001.0))
    assert s.mode is Mode.STANDBY
    veh = vehicle(1.0, 999.0, ne=(10.0, 20.0), vel=(15.0, -5.0, 55.0))
    s, cmd, ev = run(s, 1.0, veh)
    assert s.mode is Mode.ACQUIRE
    assert "state" in kinds(ev)
    assert not is_steering(cmd) and cmd.bias_vel_ne_mps is None
    # The first scan is centred on the predicted impact point.
    pip = predict_impact(veh.pos_ned_m, veh.vel_ned_mps, 999.0, CONTOUR).impact_ne_m
    assert cmd.pip_ne_m == pytest.approx(pip)
    req = cmd.scan_request
    assert req is not None and req.request_id == 1 and req.t_request_us == 1 * S
    assert req.grid == (3, 3) and req.samples == (100, 100)
    assert req.half_width_tan == pytest.approx(math.tan(math.radians(10.0)))
    centre = ray_to_ground(camera_pose(veh, PARAMS), *req.center_tan, 0.0)
    assert centre is not None and centre == pytest.approx(pip, abs=1e-6)
    assert s.outstanding == req


def test_acquire_to_track_chooses_the_smooth_subframe_and_steers_toward_it() -> None:
    s, cmd0 = acquired()
    req = cmd0.scan_request
    assert req is not None
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    scan = scan_for(req, 1, 0.05, smooth=(0, 2), pose=pose)
    veh = vehicle(1.0, 550.0)
    s, cmd, ev = run(s, 1.0, veh, scan)
    assert s.mode is Mode.TRACK
    assert "decision" in kinds(ev)
    assert cmd.chosen_index == (0, 2)
    assert cmd.foms is not None and cmd.foms[0][2] == 0.0 and min(min(r) for r in cmd.foms) == 0.0
    # The site is the ground centre of subframe (0, 2) at exposure: top right = north-east.
    site = footprint_centers(pose, req, 0.0)[0, 2]
    assert cmd.landing_target_ne_m == pytest.approx(tuple(site))
    assert site[0] > 50.0 and site[1] > 50.0
    # The bias points from the PIP (right below: vertical descent) to the site, sized 2 D / T.
    pred = predict_impact(veh.pos_ned_m, veh.vel_ned_mps, 550.0, CONTOUR)
    bias = cmd.bias_vel_ne_mps
    assert bias is not None
    d = np.asarray(site) - np.asarray(pred.impact_ne_m)
    assert np.asarray(bias) == pytest.approx(2.0 * d / pred.time_to_cv_s, rel=1e-9)
    assert cmd.predicted_impact_ne_m == pytest.approx(tuple(site))
    # The next scan follows the anchoring rule: its (0, 2) subframe is centred on the site.
    nxt = cmd.scan_request
    assert nxt is not None and nxt.request_id == 2
    uv = subframe_centers_tan(nxt)[0, 2]
    got = ray_to_ground(camera_pose(veh, PARAMS), float(uv[0]), float(uv[1]), 0.0)
    assert got == pytest.approx(tuple(site), abs=1e-6)
    assert s.outstanding_site_index == (0, 2)


def test_lab_figure_of_merit_and_min_rule() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="lab", rule="min")
    s, cmd = tracking(params, smooth=(2, 0))
    assert cmd.chosen_index == (2, 0)
    assert cmd.bias_vel_ne_mps is not None
    assert cmd.bias_vel_ne_mps[0] < 0.0 and cmd.bias_vel_ne_mps[1] < 0.0  # south-west


def test_row_column_rule_passes_over_a_smooth_cell_in_rough_surroundings() -> None:
    # (0, 0) is smoothest alone, but row 2 and column 2 are the smoothest lines.
    rough = {(0, 0): 0.0, (0, 1): 1.0, (0, 2): 0.4, (1, 0): 1.0, (1, 1): 1.0, (1, 2): 0.4,
             (2, 0): 0.4, (2, 1): 0.4, (2, 2): 0.4}
    for rule, want in (("row-column", (2, 2)), ("min", (0, 0))):
        params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, rule=rule)
        s, cmd = acquired(params=params)
        assert cmd.scan_request is not None
        scan = scan_for(cmd.scan_request, 1, 0.05, fom=rough,
                        pose=CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q))
        s, cmd, _ = run(s, 1.0, vehicle(1.0, 550.0), scan, params=params)
        assert cmd.chosen_index == want, rule


def test_scan_without_a_pose_uses_the_pose_it_was_requested_with() -> None:
    s, cmd0 = acquired()
    assert cmd0.scan_request is not None
    scan = scan_for(cmd0.scan_request, 1, 0.0, smooth=(1, 0))  # no camera pose in the scan
    s, cmd, _ = run(s, 1.0, vehicle(1.0, 550.0), scan)
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    assert cmd.landing_target_ne_m == pytest.approx(tuple(footprint_centers(pose, cmd0.scan_request, 0.0)[1, 0]))


# ----------------------------------------------------------------------------- track


def test_track_holds_the_plan_between_scans() -> None:
    s, cmd1 = tracking()
    plan = s.plan
    assert plan is not None
    s, cmd, ev = run(s, 2.0, vehicle(2.0, 500.0))  # the answer to request 2 is not in yet
    assert s.mode is Mode.TRACK and ev == ()
    assert cmd.scan_request is None  # still waiting for request 2
    assert cmd.bias_vel_ne_mps == pytest.approx(bias_at(plan, 1.0))
    assert cmd.landing_target_ne_m == cmd1.landing_target_ne_m
    assert bias_between_cycles(s, int(1.5 * S), PARAMS) == pytest.approx(bias_at(plan, 0.5))


def test_track_next_decision_uses_the_next_scan() -> None:
    s, cmd1 = tracking()
    req = cmd1.scan_request
    assert req is not None
    pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
    scan = scan_for(req, 2, 1.05, smooth=(1, 1), pose=pose, seed=3)
    s, cmd, ev = run(s, 2.0, vehicle(2.0, 500.0), scan)
    assert s.mode is Mode.TRACK and "decision" in kinds(ev)
    assert cmd.chosen_index == (1, 1)
    assert cmd.landing_target_ne_m == pytest.approx(tuple(footprint_centers(pose, req, 0.0)[1, 1]))
    assert cmd.scan_request is not None and cmd.scan_request.request_id == 3
    assert s.decisions == 2 and s.scans_accepted == 2


def test_hysteresis_keeps_the_current_site() -> None:
    # After choosing (0, 2), the next scan has the current site in its (0, 2) subframe.
    # Subframe (1, 1) is a little smoother: margin 0 moves there, margin 0.5 stays.
    for margin, want in ((0.0, (1, 1)), (0.5, (0, 2))):
        params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, rule="min", hysteresis_margin=margin)
        s, cmd1 = tracking(params)
        assert cmd1.scan_request is not None
        scan = scan_for(cmd1.scan_request, 2, 1.05, fom={(0, 2): 0.5, (1, 1): 0.4}, seed=5,
                        pose=CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q))
        s, cmd, _ = run(s, 2.0, vehicle(2.0, 500.0), scan, params=params)
        assert cmd.chosen_index == want, margin


def test_unguided_observes_but_never_steers() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, steer=False)
    s, cmd = tracking(params)
    assert cmd.chosen_index == (0, 2) and cmd.foms is not None
    assert cmd.bias_vel_ne_mps is None and cmd.landing_target_ne_m is None
    assert cmd.scan_request is not None  # it still looks
    s, cmd, _ = run(s, 2.0, vehicle(2.0, 500.0), params=params)
    assert cmd.bias_vel_ne_mps is None
    assert bias_between_cycles(s, 2 * S, params) is None


def test_site_outside_the_total_field_of_view_is_refused() -> None:
    s, cmd0 = acquired()
    assert cmd0.scan_request is not None
    # Exposed looking straight down, but by the decision the camera has swung 40 deg away
    # (a TFV of 60 deg full): the site would be outside what it can see.
    scan = scan_for(cmd0.scan_request, 1, 0.05, smooth=(2, 0),
                    pose=CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q))
    tilted = quat_to_matrix(quat_from_euler(0.0, math.radians(40.0), 0.0)) @ NADIR_NORTH_UP_MATRIX
    veh = vehicle(1.0, 550.0, gimbal=matrix_to_quat(tilted))
    s, cmd, ev = run(s, 1.0, veh, scan)
    assert "site_refused" in kinds(ev) and "decision" not in kinds(ev)
    assert s.site_ne_m is None and s.mode is Mode.ACQUIRE
    assert cmd.chosen_index is None and not is_steering(cmd)
    assert cmd.scan_request is not None  # looks again, at the PIP (pulled into the TFV)
    u, v = cmd.scan_request.center_tan
    assert math.atan(math.hypot(u, v)) <= math.radians(30.0) + 1e-9


# ----------------------------------------------------------------------------- fallback


def test_stale_vehicle_state_never_steers() -> None:
    s, _ = tracking()
    old = vehicle(1.3, 520.0)  # 0.7 s old at t = 2 s; the timeout is 0.5 s
    s, cmd, ev = run(s, 2.0, old)
    assert s.mode is Mode.FALLBACK
    assert not is_steering(cmd) and cmd.bias_vel_ne_mps == (0.0, 0.0)
    assert cmd.scan_request is None and cmd.landing_target_ne_m is None
    fb = [e for e in ev if e.kind == "fallback"]
    assert len(fb) == 1 and "old" in fb[0].text
    assert s.plan is None and s.fallbacks == 1
    # No state at all: the same; the reason changes, so it is said again.
    s, cmd, ev = run(s, 3.0, None)
    assert s.mode is Mode.FALLBACK and not is_steering(cmd)
    assert [e.text for e in ev if e.kind == "fallback"] == ["no vehicle state"]
    # Same reason again: nothing new is said.
    s, cmd, ev = run(s, 4.0, None)
    assert ev == () and s.fallbacks == 1


def test_fallback_can_send_nothing_instead_of_zero() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fallback_zero_bias=False)
    s, _ = tracking(params)
    s, cmd, _ = run(s, 2.0, None, params=params)
    assert s.mode is Mode.FALLBACK and cmd.bias_vel_ne_mps is None


def test_missing_scan_times_out_into_fallback_and_asks_again() -> None:
    s, cmd1 = tracking()
    assert cmd1.scan_request is not None and cmd1.scan_request.request_id == 2
    s, cmd, ev = run(s, 2.0, vehicle(2.0, 500.0))
    assert s.mode is Mode.TRACK  # 1 s without an answer is normal
    s, cmd, ev = run(s, 3.0, vehicle(3.0, 450.0))
    assert s.mode is Mode.TRACK  # 2 s: still within the 2.5 s timeout
    s, cmd, ev = run(s, 4.0, vehicle(4.0, 400.0))
    assert s.mode is Mode.FALLBACK
    assert "scan late" in " ".join(e.text for e in ev if e.kind == "fallback")
    assert not is_steering(cmd) and cmd.landing_target_ne_m is None
    assert cmd.scan_request is not None and cmd.scan_request.request_id == 3  # asked again
    s, cmd, ev = run(s, 5.0, vehicle(5.0, 350.0))
    assert s.mode is Mode.FALLBACK and not is_steering(cmd) and cmd.scan_request is None


@pytest.mark.parametrize("fault", ["shape", "version", "request_id", "late", "nan", "dtype"])
def test_bad_scan_is_rejected_and_never_steers(fault: str) -> None:
    s, cmd1 = tracking()
    req = cmd1.scan_request
    assert req is not None
    pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
    good = scan_for(req, 2, 1.05, smooth=(1, 1), pose=pose)
    sub = good.subframes
    bad = {
        "shape": dataclasses.replace(good, subframes=sub[:, :, :50, :]),
        "version": dataclasses.replace(good, format_version=99),
        "request_id": dataclasses.replace(good, request=dataclasses.replace(req, request_id=7)),
        "late": dataclasses.replace(good, t_exposure_us=int(-2.0 * S)),
        "nan": dataclasses.replace(good, subframes=np.where(np.arange(100) == 3, np.nan, sub)),
        "dtype": dataclasses.replace(good, subframes=sub.astype(np.complex64)),
    }[fault]
    s, cmd, ev = run(s, 2.0, vehicle(2.0, 500.0), bad)
    assert "scan_rejected" in kinds(ev) and "decision" not in kinds(ev)
    assert s.mode is Mode.FALLBACK and s.scans_rejected == 1
    assert not is_steering(cmd) and cmd.chosen_index is None and cmd.landing_target_ne_m is None
    # The same bad scan handed in again is not judged (or counted) twice.
    s, cmd, ev = run(s, 3.0, vehicle(3.0, 450.0), bad)
    assert "scan_rejected" not in kinds(ev) and s.scans_rejected == 1 and not is_steering(cmd)


def test_recovery_after_fallback() -> None:
    s, cmd1 = tracking()
    s, cmd, _ = run(s, 2.0, None)
    assert s.mode is Mode.FALLBACK
    # Good state again; the answer to request 2 (exposed at 1.05 s) is in and still fresh.
    req = cmd1.scan_request
    assert req is not None
    scan = scan_for(req, 2, 1.05, smooth=(2, 2), pose=CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q))
    s, cmd, ev = run(s, 3.0, vehicle(3.0, 450.0), scan)
    assert s.mode is Mode.TRACK
    assert [e.text for e in ev if e.kind == "state"] == ["fallback -> track: vehicle state back: the plan it flew "
                                                         "on is taken up"]
    assert cmd.chosen_index == (2, 2) and is_steering(cmd)


def test_a_state_with_a_part_older_than_the_timeout_is_stale() -> None:
    """A state put together with an attitude or height kept from an earlier set (its new one lost) is as
    old as that part: no steering on it."""
    s, cmd1 = tracking()
    assert is_steering(cmd1)
    fresh = vehicle(2.0, 500.0)
    s2, cmd, ev = run(s, 2.0, dataclasses.replace(fresh, oldest_part_t_us=int(1.0 * S)))
    assert s2.mode is Mode.FALLBACK and not is_steering(cmd)
    assert any(e.kind == "fallback" and "part of the vehicle state 1.00 s old" in e.text for e in ev)
    s3, cmd, _ = run(s, 2.0, dataclasses.replace(fresh, oldest_part_t_us=int(1.8 * S)))  # 0.2 s: fresh enough
    assert s3.mode is Mode.TRACK and is_steering(cmd)


def test_a_lost_vehicle_is_sent_nothing_and_its_plan_is_kept() -> None:
    """No state at all (the link lost): nothing commanded (a zero would stop the plan the vehicle flies out
    if it arrived, and it cannot be known to arrive); the plan is kept for the model of the vehicle."""
    s, cmd1 = tracking()
    plan, start = s.plan, s.plan_start_us
    assert plan is not None and cmd1.bias_decay_ne_mps2 is not None
    assert cmd1.bias_decay_ne_mps2 == pytest.approx((-plan.v0_ne_mps[0] / plan.duration_s,
                                                     -plan.v0_ne_mps[1] / plan.duration_s))
    for t in (2.0, 3.0):
        s, cmd, _ = run(s, t, None)
        assert s.mode is Mode.FALLBACK and cmd.bias_vel_ne_mps is None and cmd.landing_target_ne_m is None
        assert (s.plan, s.plan_start_us) == (plan, start)
    # a stale state is another matter: the vehicle hears the flight software, so it is told zero
    s2, cmd, _ = run(tracking()[0], 2.0, vehicle(0.5, 560.0))
    assert s2.mode is Mode.FALLBACK and cmd.bias_vel_ne_mps == (0.0, 0.0) and s2.plan is None


def test_the_bias_estimate_follows_the_plan_the_vehicle_flew_out_while_unheard() -> None:
    from avgs_fsw.core.guidance import estimate_bias
    from avgs_fsw.core.steering import VEHICLE_BIAS_HOLD_S, bias_at

    s, cmd1 = tracking()
    assert s.plan is not None and s.plan_start_us is not None and is_steering(cmd1)
    gap = run(s, 2.0, None)[0]
    back, _, _ = run(gap, 7.0, vehicle(7.0, 300.0))  # 6 s without a state
    est = back.bias_est_ne_mps
    # the vehicle's bias: the last command held, then the plan's decay; close to the plan at 7 s
    on_plan = bias_at(s.plan, (7 * S - s.plan_start_us) / S)
    frozen = estimate_bias(s.bias_est_ne_mps, cmd1.bias_vel_ne_mps, 6.0, 300.0, PARAMS)  # the old model
    assert math.dist(est, on_plan) < 0.3 * math.hypot(*cmd1.bias_vel_ne_mps)
    assert math.dist(est, on_plan) < 0.5 * math.dist(frozen, on_plan)
    assert VEHICLE_BIAS_HOLD_S > 1.0  # a 1 s cycle never looks like a lost link


def test_recovery_after_a_stale_spell_that_outlived_the_request() -> None:
    s, _ = tracking()
    for t in (2.0, 3.0, 4.0):
        s, cmd, _ = run(s, t, None)
        assert cmd.scan_request is None
    # State back at 5 s; request 2 is 4 s old: asked again, still in fallback, no steering.
    s, cmd, ev = run(s, 5.0, vehicle(5.0, 350.0))
    assert s.mode is Mode.FALLBACK and not is_steering(cmd)
    req = cmd.scan_request
    assert req is not None and req.request_id == 3
    # The site is known, so the new scan is centred on it.
    site = s.site_ne_m
    assert site is not None
    centre = ray_to_ground(camera_pose(vehicle(5.0, 350.0), PARAMS), *req.center_tan, 0.0)
    assert centre == pytest.approx(site, abs=1e-6)
    scan = scan_for(req, 9, 5.1, smooth=(0, 0), pose=CameraPose((0.0, 0.0, -350.0), NADIR_NORTH_UP_Q))
    s, cmd, _ = run(s, 6.0, vehicle(6.0, 300.0), scan)
    assert s.mode is Mode.TRACK and cmd.chosen_index == (0, 0) and is_steering(cmd)


def test_climbing_vehicle_falls_back() -> None:
    s, _ = tracking()
    s, cmd, ev = run(s, 2.0, vehicle(2.0, 500.0, vel=(10.0, 0.0, -5.0)))
    assert s.mode is Mode.FALLBACK and not is_steering(cmd)
    assert any("no impact prediction" in e.text for e in ev)


# ----------------------------------------------------------------------------- lock / landed


def test_lock_below_the_lock_altitude() -> None:
    s, _ = tracking()
    s, cmd, ev = run(s, 2.0, vehicle(2.0, 14.0))
    assert s.mode is Mode.LOCKED and "state" in kinds(ev)
    assert cmd.bias_vel_ne_mps == (0.0, 0.0) and cmd.scan_request is None
    assert cmd.landing_target_ne_m is None
    # Stays locked: scans are ignored, and a bounce above the lock altitude changes nothing.
    s, cmd, ev = run(s, 3.0, vehicle(3.0, 16.0))
    assert s.mode is Mode.LOCKED and ev == () and not is_steering(cmd)
    s, cmd, ev = run(s, 4.0, None)
    assert s.mode is Mode.LOCKED and not is_steering(cmd)
    assert bias_between_cycles(s, 4 * S, PARAMS) == (0.0, 0.0)


def test_lock_straight_from_standby() -> None:
    s, cmd, _ = run(initial_state(), 0.0, vehicle(0.0, 10.0))
    assert s.mode is Mode.LOCKED and not is_steering(cmd)


def test_landed() -> None:
    s, _ = tracking()
    s, cmd, _ = run(s, 2.0, vehicle(2.0, 10.0))
    s, cmd, ev = run(s, 9.0, vehicle(9.0, 0.0, landed=True))
    assert s.mode is Mode.LANDED and kinds(ev) == ["state"]
    assert cmd == Commands()
    s, cmd, ev = run(s, 10.0, None)
    assert s.mode is Mode.LANDED and cmd == Commands() and ev == ()


def test_landed_by_altitude_when_configured() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, landed_alt_m=0.2)
    s, _, _ = run(initial_state(), 0.0, vehicle(0.0, 5.0), params=params)
    s, _, _ = run(s, 1.0, vehicle(1.0, 0.1), params=params)
    assert s.mode is Mode.LANDED
    s, _, _ = run(initial_state(), 0.0, vehicle(0.0, 0.1))
    assert s.mode is Mode.LOCKED  # default: only the landed flag


# ----------------------------------------------------------------------------- pose and pointing


def test_camera_pose_from_the_body_and_mount() -> None:
    up = vehicle(0.0, 500.0, gimbal=None)
    assert camera_pose(up, PARAMS).matrix() == pytest.approx(NADIR_NORTH_UP_MATRIX)
    # Body yawed 90 deg (nose east): image up is east, the boresight still straight down.
    east = vehicle(0.0, 500.0, gimbal=None, att=quat_from_euler(0.0, 0.0, math.radians(90.0)))
    m = camera_pose(east, PARAMS).matrix()
    assert m[:, 2] == pytest.approx([0.0, 0.0, 1.0])
    assert -m[:, 1] == pytest.approx([0.0, 1.0, 0.0])  # camera -y (image up) along body x = east
    # A reported gimbal attitude wins.
    g = pitch_yaw_quat(-60.0, 30.0)
    assert camera_pose(vehicle(0.0, 500.0, gimbal=g), PARAMS).q_wxyz == g


def test_pointing() -> None:
    assert quat_to_matrix(pitch_yaw_quat(-90.0, 0.0)) == pytest.approx(NADIR_NORTH_UP_MATRIX)
    pitch, yaw = pointing_deg((0.0, 0.0, -100.0), (0.0, 100.0, 0.0))
    assert (pitch, yaw) == pytest.approx((-45.0, 90.0))
    z = quat_to_matrix(pitch_yaw_quat(pitch, yaw))[:, 2]
    assert z == pytest.approx(np.array([0.0, 1.0, 1.0]) / math.sqrt(2.0))
    # Near the nadir the yaw is held, so the image does not spin.
    assert pointing_deg((0.0, 0.0, -100.0), (1e-4, -1e-4, 0.0), yaw_hint_deg=42.0) == pytest.approx((-90.0, 42.0),
                                                                                                   abs=1e-4)


def test_point_gimbal_mode_commands_the_gimbal_at_the_next_scan() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, point_gimbal=True)
    veh = vehicle(0.0, 600.0, vel=(20.0, 10.0, 55.0))
    s, cmd, _ = run(initial_state(), 0.0, veh, params=params)
    assert cmd.gimbal_pitch_yaw_deg is not None and cmd.scan_request is not None
    # The gimbal points at the PIP and the scan is centred in the view it will have.
    assert cmd.scan_request.center_tan == pytest.approx((0.0, 0.0), abs=1e-9)
    pose = CameraPose(veh.pos_ned_m, pitch_yaw_quat(*cmd.gimbal_pitch_yaw_deg))
    assert ray_to_ground(pose, 0.0, 0.0, 0.0) == pytest.approx(cmd.pip_ne_m, abs=1e-6)


# ----------------------------------------------------------------------------- params, determinism


def test_params_are_checked() -> None:
    with pytest.raises(ParamError, match="lock_alt_m"):
        GuidanceParams(placement_lead_s=0.0, response_aware_steering=False, lock_alt_m=2000.0)
    with pytest.raises(ParamError, match="fom"):
        from_mapping(GuidanceParams, {"fom": "fancy"})
    p = with_overrides(PARAMS, ["rule=min", "steering.max_bias_speed_mps=5", "steer=false"])
    assert p.rule == "min" and p.steering.max_bias_speed_mps == 5.0 and p.steer is False


#: Settings that were measured to give nothing, off by default, and removed (docs/validation-history.md).
REMOVED = ("survey_search_scans", "spot_window_fraction", "spot_level_weight", "spot_neighbourhood",
           "shadow_threshold", "shadow_min_area_m2", "shadow_texture_weight", "relief_footprint_m")


@pytest.mark.parametrize("key", REMOVED)
def test_a_removed_setting_is_refused_by_name(key: str) -> None:
    with pytest.raises(ParamError, match=f"guidance.{key}: unknown parameter"):
        from_mapping(GuidanceParams, {key: 1}, where="guidance")
    with pytest.raises(ParamError, match=f"{key}: unknown parameter"):
        with_overrides(PARAMS, [f"{key}=1"])


def test_step_is_deterministic() -> None:
    a = tracking()
    b = tracking()
    assert a == b
    s, cmd = a
    assert cmd.scan_request is not None
    scan = scan_for(cmd.scan_request, 2, 1.05, smooth=(1, 2), pose=CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q))
    one = run(s, 2.0, vehicle(2.0, 500.0), scan)
    two = run(s, 2.0, vehicle(2.0, 500.0), scan)
    assert one == two


def test_placement_lead_places_the_scan_for_the_pose_at_exposure() -> None:
    """With a lead, the first scan is centred on the PIP as seen from where the camera will be."""
    params = paper_digital_params(placement_lead_s=1.0, response_aware_steering=False)
    s, _, _ = run(initial_state(), 0.0, vehicle(0.0, 1001.0), None, params)
    veh = vehicle(1.0, 999.0, ne=(10.0, 20.0), vel=(15.0, -5.0, 55.0))
    s, cmd, _ = run(s, 1.0, veh, None, params)
    req = cmd.scan_request
    assert req is not None and cmd.pip_ne_m is not None
    ahead = (veh.pos_ned_m[0] + 15.0, veh.pos_ned_m[1] - 5.0, veh.pos_ned_m[2] + 55.0)
    pose_then = CameraPose(ahead, camera_pose(veh, params).q_wxyz)
    centre = ray_to_ground(pose_then, *req.center_tan, 0.0)
    assert centre is not None and centre == pytest.approx(cmd.pip_ne_m, abs=1e-6)
    now_centre = ray_to_ground(camera_pose(veh, params), *req.center_tan, 0.0)
    assert now_centre is not None and abs(now_centre[0] - cmd.pip_ne_m[0]) > 1.0


def test_bias_estimate_follows_the_command_with_lag_rate_limit_and_envelope() -> None:
    from avgs_fsw.core.guidance import estimate_bias

    p = GuidanceParams(bias_response_s=1.5, bias_max_accel_mps2=2.0, bias_envelope_per_s=0.1)
    # rate limited: 1 s toward 20 m/s moves at most 2 m/s
    b = estimate_bias((0.0, 0.0), (20.0, 0.0), 1.0, 900.0, p)
    assert 1.9 < b[0] <= 2.0 + 1e-9 and b[1] == 0.0
    # lag: a small step decays as exp(-t/tau)
    b = estimate_bias((0.0, 0.0), (1.0, 0.0), 1.5, 900.0, p)
    assert b[0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.02)
    # converges, and the envelope near the ground caps the command (0.1/s x (35 - 15) m = 2 m/s)
    b = estimate_bias((0.0, 0.0), (10.0, 0.0), 30.0, 35.0, p)
    assert b[0] == pytest.approx(2.0, abs=1e-3)
    # no command: the bias decays to zero
    b = estimate_bias((3.0, -4.0), None, 30.0, 900.0, p)
    assert math.hypot(*b) < 1e-3


def test_pip_is_predicted_with_the_estimated_not_the_commanded_bias() -> None:
    """Right after a big command the vehicle has hardly any bias yet: the PIP must not jump."""
    s, _, _ = run(initial_state(), 0.0, vehicle(0.0, 1001.0))
    s = dataclasses.replace(s, bias_cmd_ne_mps=(20.0, 0.0), bias_est_ne_mps=(0.0, 0.0), bias_est_t_us=0)
    veh = vehicle(1.0, 999.0, ne=(10.0, 20.0), vel=(15.0, -5.0, 55.0))
    s2, cmd, _ = run(s, 1.0, veh)
    assert s2.bias_est_ne_mps[0] == pytest.approx(2.0, abs=0.05)
    expected = predict_impact(veh.pos_ned_m, (15.0 - s2.bias_est_ne_mps[0], -5.0, 55.0), 999.0, CONTOUR,
                              step_s=PARAMS.predict_step_s).impact_ne_m
    assert cmd.pip_ne_m == pytest.approx(expected)


def test_place_for_exposure_keeps_the_anchor_under_a_tilted_moved_camera() -> None:
    """Between placement and exposure the vehicle moves and tilts: the scan is placed again for it."""
    from avgs_fsw.core.guidance import place_for_exposure
    from avgs_fsw.core.rotation import quat_from_euler

    s, cmd0 = acquired()
    req = cmd0.scan_request
    assert req is not None
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    s, cmd, _ = run(s, 1.0, vehicle(1.0, 550.0), scan_for(req, 1, 0.05, smooth=(0, 2), pose=pose))
    site = cmd.landing_target_ne_m
    nxt = cmd.scan_request
    assert site is not None and nxt is not None and s.outstanding_anchor_index == (0, 2)
    # one second later: moved 12 m north and 40 m down, body pitched 15 deg and rolled 5 deg
    tilt = quat_from_euler(math.radians(5.0), math.radians(15.0), 0.0)
    later = vehicle(2.0, 510.0, ne=(12.0, 0.0), gimbal=None, att=tilt)
    s2, again, events = place_for_exposure(s, later, 2 * S, PARAMS)
    assert again is not None and again.request_id == nxt.request_id and again.t_request_us == nxt.t_request_us
    uv = subframe_centers_tan(again)[0, 2]
    got = ray_to_ground(camera_pose(later, PARAMS), float(uv[0]), float(uv[1]), 0.0)
    assert got == pytest.approx(tuple(site), abs=1e-6)
    # the old placement, seen from the new pose, misses the site by tens of metres
    uv_old = subframe_centers_tan(nxt)[0, 2]
    old = ray_to_ground(camera_pose(later, PARAMS), float(uv_old[0]), float(uv_old[1]), 0.0)
    assert old is not None and math.dist(old, site) > 50.0
    assert s2.scans_requested == s.scans_requested and s2.next_request_id == s.next_request_id
    # a stale state changes nothing
    s3, same, _ = place_for_exposure(s, vehicle(0.5, 510.0), 2 * S, PARAMS)
    assert same == nxt and s3 == s


def test_place_for_exposure_with_a_pointed_gimbal_takes_up_what_the_gimbal_has_not_followed() -> None:
    """A pointed gimbal is not pointed again at exposure: the scan is placed for where it looks."""
    from avgs_fsw.core.guidance import place_for_exposure

    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, point_gimbal=True)
    veh = vehicle(0.0, 600.0, vel=(20.0, 10.0, 55.0))
    s, cmd, _ = run(initial_state(), 0.0, veh, params=params)
    assert cmd.gimbal_pitch_yaw_deg is not None and cmd.scan_request is not None
    pitch, yaw = cmd.gimbal_pitch_yaw_deg
    # at exposure the gimbal is still 3 deg short in pitch and 2 deg off in yaw
    lagging = pitch_yaw_quat(pitch + 3.0, yaw - 2.0)
    later = dataclasses.replace(veh, t_us=S // 2, gimbal_q_wxyz=lagging)
    s2, again, _ = place_for_exposure(s, later, S // 2, params)
    assert again is not None and again.request_id == cmd.scan_request.request_id
    assert again.center_tan != pytest.approx(cmd.scan_request.center_tan, abs=1e-3)
    got = ray_to_ground(CameraPose(veh.pos_ned_m, lagging), again.center_tan[0], again.center_tan[1], 0.0)
    assert got == pytest.approx(cmd.pip_ne_m, abs=1e-6)
    assert s2.gimbal_yaw_deg == s.gimbal_yaw_deg  # no new pointing


def test_response_aware_plan_achieves_the_displacement_through_the_vehicle_lag() -> None:
    """Sized for the modelled vehicle, the plan's flown displacement is the one asked for."""
    from avgs_fsw.core.guidance import achieved_displacement

    params = paper_digital_params(placement_lead_s=0.0)
    assert params.response_aware_steering
    s, cmd0 = acquired(params=params)
    req = cmd0.scan_request
    assert req is not None
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    veh = vehicle(1.0, 550.0)
    s, cmd, _ = run(s, 1.0, veh, scan_for(req, 1, 0.05, smooth=(0, 2), pose=pose), params)
    assert cmd.chosen_index == (0, 2) and s.plan is not None and cmd.bias_vel_ne_mps is not None
    pred = predict_impact(veh.pos_ned_m, veh.vel_ned_mps, 550.0, CONTOUR, step_s=params.predict_step_s,
                          keep_path=True)
    site = cmd.landing_target_ne_m
    assert site is not None
    want = (site[0] - pred.impact_ne_m[0], site[1] - pred.impact_ne_m[1])
    got = achieved_displacement((0.0, 0.0), s.plan.v0_ne_mps, s.plan.duration_s, pred, params)
    assert got == pytest.approx(want, rel=0.01)
    assert cmd.predicted_impact_ne_m == pytest.approx(site, abs=0.02 * math.hypot(*want))
    # the lag and the rate limit cost displacement: the command is larger than the ideal 2 D / T
    ideal = 2.0 * math.hypot(*want) / pred.time_to_cv_s
    assert math.hypot(*cmd.bias_vel_ne_mps) > 1.05 * ideal


@pytest.mark.parametrize("rule", ["row-column"])
def test_reachability_passes_over_a_smooth_site_the_vehicle_can_no_longer_reach(rule: str) -> None:
    """Sliding east at 8 m/s at 100 m: the smoothest subframe, west, is out of reach, a nearly as
    smooth one east is chosen instead; without reachability the paper's rules take the west one."""
    results = {}
    for reach in (False, True):
        params = paper_digital_params(placement_lead_s=0.0, rule=rule, reachability=reach)
        s, cmd = tracking(params, smooth=(1, 1))
        s = dataclasses.replace(s, bias_est_ne_mps=(0.0, 8.0))  # the vehicle is sliding east
        veh = vehicle(2.0, 110.0, ne=s.site_ne_m or (0.0, 0.0))
        s, cmd, _ = run(s, 2.0, veh, None, params)
        req = cmd.scan_request or s.outstanding
        assert req is not None
        pose = CameraPose(veh.pos_ned_m, NADIR_NORTH_UP_Q)
        rough = {(r, c): 1.0 for r in range(3) for c in range(3)}
        rough[(1, 0)] = 0.0   # the smoothest, west
        rough[(1, 2)] = 0.05  # nearly as smooth, east
        rough[(0, 2)] = rough[(2, 2)] = 0.3
        rough[(0, 0)] = rough[(2, 0)] = 0.3
        scan = scan_for(req, 9, 2.05, fom=rough, pose=pose)
        s, cmd, _ = run(s, 3.0, vehicle(3.0, 100.0, ne=veh.pos_ned_m[:2]), scan, params)
        results[reach] = cmd.chosen_index
    assert results[False] == (1, 0)
    assert results[True] == (1, 2)


def test_reachable_subframes_against_the_drift() -> None:
    """At 100 m sliding east at 8 m/s, only the eastern centres are in reach; with 4 m/s the
    centre is too; high up, with time left, all of them."""
    from avgs_fsw.core.guidance import reachable

    params = paper_digital_params(placement_lead_s=0.0, reachability=True)
    s, _ = tracking(params, smooth=(1, 1))
    req = s.outstanding
    assert req is not None
    masks = {}
    for alt, b in ((100.0, 8.0), (100.0, 4.0), (500.0, 8.0)):
        st = dataclasses.replace(s, bias_est_ne_mps=(0.0, b))
        veh = vehicle(2.0, alt)
        pred = predict_impact(veh.pos_ned_m, veh.vel_ned_mps, alt, CONTOUR, keep_path=True)
        cen = footprint_centers(CameraPose(veh.pos_ned_m, NADIR_NORTH_UP_Q), req, 0.0)
        masks[(alt, b)] = reachable(st, cen, pred, params)[1].tolist()
    assert masks[(100.0, 8.0)] == [False, False, True]
    assert masks[(100.0, 4.0)] == [False, True, True]
    assert masks[(500.0, 8.0)] == [True, True, True]


def test_reach_mask_agrees_with_reachable_on_the_subframe_centres() -> None:
    """The many-point reach (16 headings, interpolated) gives the per-centre answers."""
    from avgs_fsw.core.guidance import reach_mask, reachable

    params = paper_digital_params(placement_lead_s=0.0, reachability=True)
    s, _ = tracking(params, smooth=(1, 1))
    req = s.outstanding
    assert req is not None
    compared = 0
    for alt, b in ((100.0, 8.0), (100.0, 4.0), (500.0, 8.0)):
        st = dataclasses.replace(s, bias_est_ne_mps=(0.0, b))
        veh = vehicle(2.0, alt)
        pred = predict_impact(veh.pos_ned_m, veh.vel_ned_mps, alt, CONTOUR, keep_path=True)
        cen = footprint_centers(CameraPose(veh.pos_ned_m, NADIR_NORTH_UP_Q), req, 0.0)
        pitch = float(np.hypot(*(cen[0, 1] - cen[0, 0])))
        want = reachable(st, cen, pred, params)  # falls back to the nearest when none is in reach
        got = reach_mask(st, cen, pred, params, tolerance_m=params.reach_tolerance * pitch)
        if got.any():
            assert got.tolist() == want.tolist(), (alt, b)
            compared += 1
        else:
            assert want.sum() < want.size, (alt, b)
    assert compared >= 2
    # far beyond any reach: nothing
    far = np.array([[[5000.0, 5000.0]]])
    assert not reach_mask(st, far, pred, params, tolerance_m=1.0).any()


def test_a_divert_budget_refuses_a_site_change_that_would_break_it() -> None:
    """With a budget already spent, a new site is refused (event `budget`) and the site kept."""
    for budget, changes in ((0.0, True), (0.001, False)):
        params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, rule="min",
                                      scan_placement="centre", divert_budget_kg=budget)
        s, cmd = tracking(params, smooth=(0, 2))
        first = s.site_ne_m
        req = cmd.scan_request
        assert first is not None and req is not None
        s = dataclasses.replace(s, extra_dv_mps=0.01)  # a little already spent
        pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
        # the next scan is centred on the site; its far corner lies further out: a dearer site
        s2, _, ev = run(s, 2.0, vehicle(2.0, 500.0), scan_for(req, 2, 1.05, smooth=(0, 2), pose=pose), params)
        assert (s2.site_ne_m != first) is changes, budget
        assert ("budget" in kinds(ev)) is not changes
    from avgs_fsw.core.guidance import extra_propellant_kg
    assert extra_propellant_kg(0.0, params) == 0.0
    assert extra_propellant_kg(5.0, params) == pytest.approx(661.0 * (1 - math.exp(-5.0 / (225.0 * 9.80665))))


def test_the_steering_delta_v_estimate_grows_only_while_the_bias_changes() -> None:
    params = paper_digital_params(placement_lead_s=0.0)
    s, _ = tracking(params, smooth=(0, 2))
    spent = s.extra_dv_mps
    assert spent >= 0.0
    steady = dataclasses.replace(s, bias_cmd_ne_mps=s.bias_est_ne_mps)
    s2, _, _ = run(steady, 2.0, vehicle(2.0, 500.0), None, params)
    assert s2.extra_dv_mps == pytest.approx(spent, abs=1e-9)
    turning = dataclasses.replace(s, bias_cmd_ne_mps=(20.0, 0.0))
    s3, _, _ = run(turning, 2.0, vehicle(2.0, 500.0), None, params)
    assert s3.extra_dv_mps > spent + 0.05


def test_braking_the_motion_costs_thrust_and_speeding_it_up_saves_it() -> None:
    """The extra thrust of a bias acceleration depends on its direction against the flight (first order)."""
    from avgs_fsw.core.guidance import extra_thrust_accel_mps2

    params = GuidanceParams()
    v_ref = params.contour.reference_speed_mps(800.0)
    vh, vd = v_ref * math.sin(math.radians(15.0)), v_ref * math.cos(math.radians(15.0))
    vel = (vh, 0.0, vd)  # on the contour 800 m up, moving north 15 deg from the vertical
    against = extra_thrust_accel_mps2(vel, (0.0, 0.0), (-1.5, 0.0), 800.0, params)
    along = extra_thrust_accel_mps2(vel, (0.0, 0.0), (1.5, 0.0), 800.0, params)
    across = extra_thrust_accel_mps2(vel, (0.0, 0.0), (0.0, 1.5), 800.0, params)
    assert against > across > along
    # the contour's throttle law there (near Mars gravity at the top of the descent, not the nominal 7 m/s^2)
    a_t = params.contour.thrust_accel_mps2(v_ref, math.radians(15.0), 800.0)
    assert 2.0 < a_t < 6.0
    x = 1.5 * math.sin(math.radians(15.0))  # the bias acceleration along the flight path
    assert against == pytest.approx(math.sqrt(a_t**2 + 2 * a_t * x + 1.5**2) - a_t, rel=1e-9)
    assert along == pytest.approx(math.sqrt(a_t**2 - 2 * a_t * x + 1.5**2) - a_t, rel=1e-9)
    assert across == pytest.approx(math.hypot(a_t, 1.5) - a_t, rel=1e-9)  # only the second-order term
    # speeding the motion up with a small bias acceleration needs less thrust than the gravity turn alone
    assert extra_thrust_accel_mps2(vel, (0.0, 0.0), (0.3, 0.0), 800.0, params) < 0.0
    # the bias is taken out of the velocity: a vehicle moving north only by its bias flies straight down
    assert extra_thrust_accel_mps2((vh, 0.0, vd), (vh, 0.0), (-1.5, 0.0), 800.0, params) == \
        pytest.approx(extra_thrust_accel_mps2((0.0, 0.0, vd), (0.0, 0.0), (-1.5, 0.0), 800.0, params))
    # no velocity known: the nominal thrust, no direction term
    nominal = params.nominal_thrust_accel_mps2
    assert extra_thrust_accel_mps2(None, (0.0, 0.0), (-1.5, 0.0), 800.0, params) == \
        pytest.approx(math.hypot(nominal, 1.5) - nominal)


def test_divert_weight_prefers_the_nearer_of_two_equal_sites() -> None:
    """A corner a little smoother than an edge wins without a weight; with one, the nearer edge does."""
    picks = {}
    for w in (0.0, 1.0):
        params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, rule="min", divert_weight=w)
        s, cmd = acquired(params=params)
        req = cmd.scan_request
        assert req is not None
        pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
        scan = scan_for(req, 1, 0.05, fom={(0, 0): 0.3, (1, 2): 0.35}, pose=pose)
        s, cmd, _ = run(s, 1.0, vehicle(1.0, 550.0), scan, params=params)
        picks[w] = cmd.chosen_index
    assert picks[0.0] == (0, 0)   # a corner, two pitches out
    assert picks[1.0] == (1, 2)   # an edge, one pitch out
