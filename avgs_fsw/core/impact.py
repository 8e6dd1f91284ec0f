"""Impact prediction: where the gravity turn along the descent contour meets the ground.

The paper's simplified equations of motion for the gravity turn (thrust opposite
the velocity, psi measured from the local vertical, H above the ground, R downrange):

    dV/dt = -a_T + g cos(psi)      V dpsi/dt = -g sin(psi)
    dH/dt = -V cos(psi)            dR/dt = V sin(psi)

with a_T the throttle law of the descent contour. They are integrated with a
fixed-step fourth-order Runge-Kutta scheme down to the altitude where the
constant-velocity phase starts; that phase is vertical and adds no downrange
(paper), only time. The motion stays in the vertical plane of the initial
horizontal velocity, so the downrange distance along the heading gives the
impact point.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.errors import InputError

DEFAULT_STEP_S = 0.5
"""Integration step: about 0.1 m of impact error from 1000 m against a tight reference."""

REST_SPEED_MPS = 0.5
"""Below this speed the direction of flight means nothing: the vehicle is taken to fall straight down."""

MAX_TIME_S = 3600.0
"""A prediction that has not reached the constant-velocity phase after this long is refused."""

PathSample = tuple[float, float, float, float]
"""(t_s from now, north_m, east_m, alt_agl_m) of the predicted path."""


@dataclass(frozen=True, slots=True)
class ImpactPrediction:
    """The predicted impact point (PIP) and the timing of the rest of the descent."""

    impact_ne_m: tuple[float, float]
    """Ground point (north, east) in local NED where the vehicle is predicted to touch down."""
    time_to_go_s: float
    """Time to touchdown, including the constant-velocity phase."""
    time_to_cv_s: float
    """Time to the start of the constant-velocity phase (zero if already in it)."""
    downrange_m: float
    """Horizontal distance from the current position to the impact point along `heading_rad`."""
    heading_rad: float
    """Direction of the horizontal velocity, clockwise from north (0 when there is none)."""
    speed_at_cv_mps: float
    """Speed on reaching the constant-velocity altitude (the current speed if already below it)."""
    path: tuple[PathSample, ...] = ()
    """Coarse samples of the predicted path, when asked for (for plots)."""


def bias_free_velocity(vel_ned_mps: tuple[float, float, float],
                       bias_ne_mps: tuple[float, float] | None) -> tuple[float, float, float]:
    """The measured velocity minus the horizontal bias currently commanded.

    The vehicle flies the contour's gravity turn plus the steering bias; the
    nominal PIP is predicted from the gravity-turn part alone, and the bias's
    remaining displacement is added separately (see steering.remaining_displacement).
    """
    if bias_ne_mps is None:
        return (float(vel_ned_mps[0]), float(vel_ned_mps[1]), float(vel_ned_mps[2]))
    return (float(vel_ned_mps[0]) - float(bias_ne_mps[0]),
            float(vel_ned_mps[1]) - float(bias_ne_mps[1]),
            float(vel_ned_mps[2]))


def _finite(values: tuple[float, ...], what: str) -> None:
    if not all(math.isfinite(float(x)) for x in values):
        raise InputError(f"{what} {values}: need finite numbers")


def _law_constants(contour: DescentContour) -> tuple[float, float, float, float, float, float, float]:
    """The throttle law's constants: gravity, the constant-velocity altitude, the top speed, the
    deceleration, the constant speed squared, twice the deceleration and the speed gain."""
    decel = contour.decel_mps2
    return (contour.gravity_mps2, contour.const_velocity_alt_m, contour.top_speed_mps, decel,
            contour.const_speed_mps**2, 2.0 * decel, contour.speed_gain_per_s)


def throttle_law(contour: DescentContour, accel_min_mps2: float = 0.0,
                 accel_max_mps2: float = math.inf) -> Callable[[float, float, float], float]:
    """`contour.thrust_accel_mps2` as a function of (speed, cos psi, altitude), its constants taken out.

    The same operations in the same order (the same numbers); for the prediction's loop, which
    calls it four times a step and has the cosine already.
    """
    g, h_cv, top, decel, cs2, two_decel, gain = _law_constants(contour)
    sqrt = math.sqrt

    def thrust(v: float, c: float, h: float) -> float:
        above = h - h_cv
        if above <= 0.0:
            v_ref = min(top, sqrt(cs2 + two_decel * 0.0))
            slope = 0.0
        else:
            v_dec = sqrt(cs2 + two_decel * above)
            v_ref = min(top, v_dec)
            slope = 0.0 if v_dec >= top else decel / v_dec
        wanted = -slope * v * c - gain * (v - v_ref)
        return min(max(g * c - wanted, accel_min_mps2), accel_max_mps2)

    return thrust


def _rk4_step(contour: DescentContour, accel_min_mps2: float, accel_max_mps2: float,
              ) -> Callable[[float, float, float, float, float], tuple[float, float, float, float]]:
    """One RK4 step of the gravity turn, (V, psi, H, R) over dt, with the throttle law written into the
    derivative: the operations of `throttle_law` in the same order (the same numbers), a call less each."""
    g, h_cv, top, decel, cs2, two_decel, gain = _law_constants(contour)
    v_ref_low = min(top, math.sqrt(cs2 + two_decel * 0.0))  # at and below the constant-velocity altitude
    sqrt, sin, cos = math.sqrt, math.sin, math.cos

    def deriv(v: float, p: float, h: float) -> tuple[float, float, float, float]:
        c = cos(p)
        above = h - h_cv
        if above <= 0.0:
            v_ref = v_ref_low
            slope = 0.0
        else:
            v_dec = sqrt(cs2 + two_decel * above)
            v_ref = v_dec if v_dec < top else top  # min(top, v_dec)
            slope = 0.0 if v_dec >= top else decel / v_dec
        wanted = -slope * v * c - gain * (v - v_ref)
        a_t = g * c - wanted
        a_t = accel_min_mps2 if accel_min_mps2 > a_t else a_t  # max(a_t, min), then min(that, max)
        a_t = accel_max_mps2 if accel_max_mps2 < a_t else a_t
        s = sin(p)
        dpsi = -g * s / v if v > 1e-9 else 0.0
        return -a_t + g * c, dpsi, -v * c, v * s

    def rk4(v: float, p: float, h: float, r: float, dt: float) -> tuple[float, float, float, float]:
        k1v, k1p, k1h, k1r = deriv(v, p, h)
        hdt = 0.5 * dt
        k2v, k2p, k2h, k2r = deriv(v + hdt * k1v, p + hdt * k1p, h + hdt * k1h)
        k3v, k3p, k3h, k3r = deriv(v + hdt * k2v, p + hdt * k2p, h + hdt * k2h)
        k4v, k4p, k4h, k4r = deriv(v + dt * k3v, p + dt * k3p, h + dt * k3h)
        w = dt / 6.0
        return (v + w * (k1v + 2.0 * (k2v + k3v) + k4v),
                p + w * (k1p + 2.0 * (k2p + k3p) + k4p),
                h + w * (k1h + 2.0 * (k2h + k3h) + k4h),
                r + w * (k1r + 2.0 * (k2r + k3r) + k4r))

    return rk4


def predict_impact(
    pos_ned_m: tuple[float, float, float],
    vel_ned_mps: tuple[float, float, float],
    alt_agl_m: float,
    contour: DescentContour,
    *,
    step_s: float = DEFAULT_STEP_S,
    accel_limits_mps2: tuple[float, float] = (0.0, math.inf),
    keep_path: bool = False,
    path_spacing_s: float = 1.0,
) -> ImpactPrediction:
    """Predict the impact point by integrating the gravity turn down to the constant-velocity phase.

    `alt_agl_m` is the height above the (level) ground under the vehicle; the contour
    and its throttle law are functions of it. `accel_limits_mps2` clips the thrust
    acceleration as the engines would. A climbing vehicle (upward speed with more
    than REST_SPEED_MPS of total speed) is refused with InputError: the gravity turn
    describes a descent.
    """
    if len(pos_ned_m) != 3 or len(vel_ned_mps) != 3:
        raise InputError("position and velocity need three components each")
    _finite(tuple(pos_ned_m), "position")
    _finite(tuple(vel_ned_mps), "velocity")
    if not math.isfinite(alt_agl_m):
        raise InputError(f"altitude {alt_agl_m}: need a finite number")
    if not (math.isfinite(step_s) and step_s > 0.0):
        raise InputError(f"integration step {step_s} s: must be positive")
    a_min, a_max = float(accel_limits_mps2[0]), float(accel_limits_mps2[1])
    if not (a_min <= a_max) or math.isnan(a_min) or math.isnan(a_max):
        raise InputError(f"thrust acceleration limits {accel_limits_mps2}: need min <= max")

    n0, e0 = float(pos_ned_m[0]), float(pos_ned_m[1])
    vn, ve, vd = (float(v) for v in vel_ned_mps)
    v_h = math.hypot(vn, ve)
    speed = math.sqrt(v_h * v_h + vd * vd)
    heading = math.atan2(ve, vn) if v_h > 0.0 else 0.0
    if speed < REST_SPEED_MPS:
        psi = 0.0
    elif vd < 0.0:
        raise InputError(f"climbing at {-vd:.2f} m/s: the gravity-turn prediction needs a descending vehicle")
    else:
        psi = math.atan2(v_h, vd)

    h_cv = contour.const_velocity_alt_m
    v_cv = contour.const_speed_mps
    ch, sh = math.cos(heading), math.sin(heading)
    if alt_agl_m <= h_cv:
        t_go = max(alt_agl_m, 0.0) / v_cv
        path = ((0.0, n0, e0, alt_agl_m), (t_go, n0, e0, 0.0)) if keep_path else ()
        return ImpactPrediction((n0, e0), t_go, 0.0, 0.0, heading, speed, path)

    g = contour.gravity_mps2
    rk4 = _rk4_step(contour, a_min, a_max)

    t, v, p, h, r = 0.0, speed, psi, float(alt_agl_m), 0.0
    samples = [(0.0, n0, e0, h)] if keep_path else []
    next_sample = path_spacing_s
    while True:
        # Shorter steps while the speed is low: V dpsi/dt = -g sin psi is stiff as V -> 0.
        dt = min(step_s, max(v / g, 1e-3))
        nv, np_, nh, nr = rk4(v, p, h, r, dt)
        if nh <= h_cv:
            break
        t, v, p, h, r = t + dt, nv, np_, nh, nr
        if keep_path and t >= next_sample:
            samples.append((t, n0 + r * ch, e0 + r * sh, h))
            next_sample += path_spacing_s
        if t > MAX_TIME_S:
            raise InputError(f"no constant-velocity phase within {MAX_TIME_S:.0f} s of flight")

    # The last step crosses the constant-velocity altitude: find its length by a
    # Newton iteration on the step (dH/dt = -V cos psi), each try one RK4 step.
    dt_cross = dt
    for _ in range(8):
        err = nh - h_cv
        rate = -nv * math.cos(np_)
        if rate >= -1e-9:
            break
        dt_cross = min(max(dt_cross - err / rate, 0.0), dt)
        nv, np_, nh, nr = rk4(v, p, h, r, dt_cross)
        if abs(nh - h_cv) < 1e-7:
            break
    t, v, r = t + dt_cross, nv, nr
    return _prediction(n0, e0, ch, sh, heading, h_cv, v_cv, t, v, r, samples, keep_path)


def _prediction(n0: float, e0: float, ch: float, sh: float, heading: float, h_cv: float, v_cv: float, t: float,
                v: float, r: float, samples: list[PathSample], keep_path: bool) -> ImpactPrediction:
    """The prediction from the integration's end at the constant-velocity altitude (time t, speed v, downrange r)."""
    t_go = t + h_cv / v_cv
    impact = (n0 + r * ch, e0 + r * sh)
    if keep_path:
        samples.append((t, impact[0], impact[1], h_cv))
        samples.append((t_go, impact[0], impact[1], 0.0))
    return ImpactPrediction(impact, t_go, t, r, heading, v, tuple(samples))
