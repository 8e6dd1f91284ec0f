"""The AVGS guidance state machine: one pure step per cycle, from inputs to commands and events.

`step(state, inputs, params) -> (state, commands, events)` does, each cycle
(about 1 s of vehicle time): predict the impact point from the vehicle state
with the steering bias taken out; check the scan that answers the outstanding
request; score its subframes, choose the site (with hysteresis) and map it to
the surface with the camera pose at exposure; plan the bias toward it; place
the next scan by the anchoring rule. Modes:

- STANDBY  above the activation altitude: nothing is commanded.
- ACQUIRE  the first scan, centred on the predicted impact point (PIP).
- TRACK    a decision on each scan that passes its checks; the bias plan in between.
- LOCKED   below the lock altitude: no more steering, zero bias, no scans.
- FALLBACK stale or missing vehicle state, a late, missing or bad scan, no
           prediction: never a steering bias; back to TRACK on good inputs.
- LANDED   the vehicle reports touchdown.

No clock, no I/O: time is `inputs.now_us` (vehicle time), so the same step runs
in lockstep simulation, real-time HIL and tests, with the same results.

This module is the state machine; the rest of the step lives by concern in
`guidance_types` (parameters, inputs, commands, events, state), `site` (scoring
and site choice), `planning` (the bias plan, the reach, the bias estimate) and
`scanning` (scan placement and checks). The public names of all of them are
importable from here.
"""

from __future__ import annotations

import logging
import math

from avgs_fsw.core.guidance_types import (
    _NO_STATE,
    _US,
    Commands,
    Event,
    FootprintJudge,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Mode,
    _Cycle,
    _stale_reason,
    altitude_m,
    camera_pose,
    ground_z_ned_m,
    initial_state,
)
from avgs_fsw.core.impact import ImpactPrediction, bias_free_velocity, predict_impact
from avgs_fsw.core.planning import (
    _evolve,
    _steer,
    _track_bias,
    achieved_displacement,
    achieved_displacements,
    estimate_bias,
    extra_propellant_kg,
    extra_thrust_accel_mps2,
    reach_mask,
    reachable,
)
from avgs_fsw.core.scanning import (
    _request_default,
    _scan_problem,
    pitch_yaw_quat,
    place_for_exposure,
    pointing_deg,
)
from avgs_fsw.core.site import RELIEF_FOOTPRINT_M, _decide
from avgs_fsw.core.steering import bias_at, decay_at, remaining_displacement
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import InputError

__all__ = [
    "RELIEF_FOOTPRINT_M", "Commands", "Event", "FootprintJudge", "GuidanceInputs", "GuidanceParams", "GuidanceState",
    "Mode", "achieved_displacement", "achieved_displacements", "altitude_m", "bias_between_cycles", "camera_pose",
    "estimate_bias", "extra_propellant_kg", "extra_thrust_accel_mps2", "ground_z_ned_m", "initial_state",
    "pitch_yaw_quat", "place_for_exposure", "pointing_deg", "reach_mask", "reachable", "step",
]

log = logging.getLogger(__name__)


def bias_between_cycles(state: GuidanceState, now_us: int, params: GuidanceParams) -> tuple[float, float] | None:
    """The bias to send at `now_us` between two steps (for an executive that streams setpoints).

    TRACK: the plan's linear decay; LOCKED or FALLBACK: zero (or nothing); otherwise nothing.
    """
    if not params.steer:
        return None
    if state.mode is Mode.TRACK and state.plan is not None and state.plan_start_us is not None:
        return bias_at(state.plan, (now_us - state.plan_start_us) / _US)
    if state.mode is Mode.LOCKED or (state.mode is Mode.FALLBACK and params.fallback_zero_bias):
        return (0.0, 0.0)
    return None


def _to_mode(s: GuidanceState, mode: Mode, cyc: _Cycle, why: str) -> GuidanceState:
    if s.mode is mode:
        return s
    cyc.event("state", f"{s.mode.value} -> {mode.value}: {why}", old=s.mode.value, new=mode.value,
              reason=why)
    log.info("guidance %s -> %s: %s", s.mode.value, mode.value, why)
    if mode is not Mode.FALLBACK:
        return _evolve(s, mode=mode, mode_since_us=cyc.now_us, fallback_reason=None)
    return _evolve(s, mode=mode, mode_since_us=cyc.now_us)


def _fallback(s: GuidanceState, cyc: _Cycle, reason: str, params: GuidanceParams) -> GuidanceState:
    """Enter (or stay in) FALLBACK: drop the plan, zero bias or nothing, and say why once.

    With no vehicle state at all (the link lost) nothing is commanded and the
    plan is kept: the vehicle, hearing nothing, flies it out (its bias hold),
    and the guidance takes it up again with the first state back.
    """
    if s.mode is not Mode.FALLBACK:
        s = _evolve(s, fallbacks=s.fallbacks + 1)
    s = _to_mode(s, Mode.FALLBACK, cyc, reason)
    if reason != s.fallback_reason:
        cyc.event("fallback", reason, reason=reason)
    if reason == _NO_STATE:
        cyc.target = None
        return _evolve(s, fallback_reason=reason)
    zero = (0.0, 0.0) if params.steer and params.fallback_zero_bias else None
    cyc.bias = zero
    cyc.target = None
    return _evolve(s, fallback_reason=reason, plan=None, plan_start_us=None, bias_cmd_ne_mps=zero)


def _designated(s: GuidanceState, cyc: _Cycle, site: tuple[float, float], alt: float,
                pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """Steer to a designated site: a new bias plan from the current PIP every cycle, no scans."""
    site = (float(site[0]), float(site[1]))
    if not (math.isfinite(site[0]) and math.isfinite(site[1])):
        return _fallback(s, cyc, "designated site not finite", params)
    new = s.site_ne_m != site
    s = _evolve(s, site_ne_m=site, site_index=None, outstanding=None, outstanding_t_us=None,
                outstanding_site_index=None)
    s = _steer(s, cyc, pred, params)
    if new:
        plan = s.plan
        v0 = plan.v0_ne_mps if plan is not None else (0.0, 0.0)
        s = _evolve(s, decisions=s.decisions + 1)
        cyc.event("decision", f"alt {alt:.0f} m: designated site at N {site[0]:.1f} E {site[1]:.1f}, "
                              f"bias {math.hypot(*v0):.1f} m/s",
                  alt_m=alt, index=None, site_n_m=site[0], site_e_m=site[1], designated=True,
                  pip_n_m=pred.impact_ne_m[0], pip_e_m=pred.impact_ne_m[1], time_to_go_s=pred.time_to_go_s,
                  bias_n_mps=v0[0], bias_e_mps=v0[1], limited_by=plan.limited_by if plan is not None else None)
    return _to_mode(s, Mode.TRACK, cyc, "site designated")


def _active(s: GuidanceState, cyc: _Cycle, inputs: GuidanceInputs, vehicle: VehicleState,
            params: GuidanceParams) -> GuidanceState:
    """ACQUIRE, TRACK or FALLBACK with a fresh vehicle state above the lock altitude."""
    ground_z = ground_z_ned_m(vehicle)
    cyc.ground_z = ground_z
    alt = altitude_m(vehicle)
    try:
        pose_now = camera_pose(vehicle, params)
        vel = bias_free_velocity(vehicle.vel_ned_mps, s.bias_est_ne_mps)
        pred = predict_impact(vehicle.pos_ned_m, vel, alt, params.contour, step_s=params.predict_step_s,
                              accel_limits_mps2=(params.thrust_accel_min_mps2, params.thrust_accel_max_mps2),
                              keep_path=params.response_aware_steering, path_spacing_s=1.0)
    except InputError as exc:
        return _fallback(s, cyc, f"no impact prediction: {exc}", params)
    cyc.pip = pred.impact_ne_m
    cyc.t_go = pred.time_to_go_s
    if inputs.designated_site_ne_m is not None:
        return _designated(s, cyc, inputs.designated_site_ne_m, alt, pred, params)

    scan = inputs.scan
    if scan is not None:
        key = (int(scan.request.request_id), int(scan.frame_counter))
        if key != s.last_scan_key:
            s = _evolve(s, last_scan_key=key)
            problem = _scan_problem(scan, s, cyc.now_us, params)
            if problem is None:
                try:
                    s, mode, why = _decide(s, cyc, scan, vehicle, pose_now, ground_z, pred, params,
                                           inputs.footprint_judge)
                    return _to_mode(s, mode, cyc, why)
                except InputError as exc:
                    problem = str(exc)
            cyc.event("scan_rejected", f"scan {key[1]} refused: {problem}", request_id=key[0],
                      frame_counter=key[1], reason=problem)
            s = _evolve(s, scans_rejected=s.scans_rejected + 1)
            answered = s.outstanding is not None and key[0] == s.outstanding.request_id
            s = _fallback(s, cyc, f"bad scan: {problem}", params)
            if answered or s.outstanding is None:
                s = _request_default(s, cyc, vehicle, pose_now, ground_z, pred, params)
            return s

    # No new scan this cycle.
    if s.outstanding is None or s.outstanding_t_us is None:
        s = _request_default(s, cyc, vehicle, pose_now, ground_z, pred, params)
    else:
        waited_s = (cyc.now_us - s.outstanding_t_us) / _US
        if waited_s > params.scan_timeout_s:
            rid = s.outstanding.request_id
            s = _fallback(s, cyc, f"scan late: request {rid} unanswered for {waited_s:.1f} s", params)
            return _request_default(s, cyc, vehicle, pose_now, ground_z, pred, params)
    if s.mode is Mode.FALLBACK:
        zero = (0.0, 0.0) if params.steer and params.fallback_zero_bias else None
        cyc.bias = zero
        return _evolve(s, bias_cmd_ne_mps=zero)
    if s.mode is Mode.TRACK and s.plan is not None and s.plan_start_us is not None:
        # Waiting for the answer: hold the plan made on the last good scan.
        t = (cyc.now_us - s.plan_start_us) / _US
        rem = remaining_displacement(s.plan, t)
        cyc.predicted = (pred.impact_ne_m[0] + rem[0], pred.impact_ne_m[1] + rem[1])
        if params.steer:
            cyc.bias = bias_at(s.plan, t)
            cyc.decay = decay_at(s.plan, t)
            cyc.target = s.site_ne_m
            return _evolve(s, bias_cmd_ne_mps=cyc.bias)
    return s


def step(state: GuidanceState, inputs: GuidanceInputs,
         params: GuidanceParams) -> tuple[GuidanceState, Commands, tuple[Event, ...]]:
    """One guidance cycle at vehicle time `inputs.now_us`: the new state, the commands, the events."""
    cyc = _Cycle(inputs.now_us)
    if state.mode is Mode.LANDED:
        return _evolve(state, t_us=inputs.now_us, cycles=state.cycles + 1), cyc.commands(), ()
    vehicle = inputs.vehicle
    stale = _stale_reason(vehicle, inputs.now_us, params)
    if stale is None and vehicle is not None:
        s = _evolve(state, t_us=inputs.now_us, cycles=state.cycles + 1, last_state_t_us=vehicle.t_us)
        alt = altitude_m(vehicle)
        s = _track_bias(s, inputs.now_us, alt, params, vehicle.vel_ned_mps)
        if s.mode is Mode.FALLBACK and s.fallback_reason == _NO_STATE and s.plan is not None:
            s = _to_mode(s, Mode.TRACK, cyc, "vehicle state back: the plan it flew on is taken up")
        if vehicle.landed or (params.landed_alt_m is not None and alt <= params.landed_alt_m):
            s = _to_mode(s, Mode.LANDED, cyc, "touchdown")
            s = _evolve(s, outstanding=None, outstanding_t_us=None, plan=None, plan_start_us=None,
                        bias_cmd_ne_mps=None)
            return s, cyc.commands(), tuple(cyc.events)
        if s.mode is not Mode.LOCKED and alt <= params.lock_alt_m:
            s = _to_mode(s, Mode.LOCKED, cyc, f"below the lock altitude ({alt:.1f} m)")
            s = _evolve(s, outstanding=None, outstanding_t_us=None, plan=None, plan_start_us=None)
        elif s.mode is Mode.STANDBY and alt <= params.activation_alt_m:
            s = _to_mode(s, Mode.ACQUIRE, cyc, f"activation altitude reached ({alt:.0f} m)")
    else:
        s = _evolve(state, t_us=inputs.now_us, cycles=state.cycles + 1)
    if s.mode is Mode.STANDBY:
        return s, cyc.commands(), tuple(cyc.events)
    if s.mode is Mode.LOCKED:
        zero = (0.0, 0.0) if params.steer else None
        cyc.bias = zero
        s = _evolve(s, bias_cmd_ne_mps=zero)
        return s, cyc.commands(), tuple(cyc.events)
    if stale is not None or vehicle is None:
        s = _fallback(s, cyc, stale or _NO_STATE, params)
        return s, cyc.commands(), tuple(cyc.events)
    s = _active(s, cyc, inputs, vehicle, params)
    return s, cyc.commands(), tuple(cyc.events)
