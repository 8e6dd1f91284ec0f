"""Steering: the bias velocity that moves the impact point to the chosen site.

The paper steers by adding a horizontal bias velocity to the contour's gravity
turn, "decreasing linearly to zero", sized from the maneuver distance and the
time remaining. With b(t) = v0 (1 - t/T) for 0 <= t <= T the displacement is
the integral v0 T / 2, so v0 = 2 D / T. The bias is bounded by a maximum speed
|v0| and a maximum rate of change |v0| / T; when a bound bites, the plan keeps
the direction of D and reports the displacement it can achieve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from avgs_fsw.errors import InputError
from avgs_fsw.params import param

STANDARD_GRAVITY_MPS2 = 9.80665

VEHICLE_BIAS_HOLD_S = 1.25
"""The vehicle's bias hold (docs/icd-mavlink.md): a bias sent with its decay is held as sent this long,
then flown on along the decay to zero. The guidance's model of a vehicle it cannot hear."""


@dataclass(frozen=True, slots=True)
class SteeringLimits:
    """Bounds on the steering bias velocity."""

    max_bias_speed_mps: float = param(25.0, unit="m/s", min=0.0, max=200.0,
                                      doc="largest horizontal bias speed commanded")
    max_bias_accel_mps2: float = param(1.5, unit="m/s^2", min=0.0, max=50.0,
                                       doc="largest decay rate |v0|/T of the bias")
    min_time_to_go_s: float = param(1.0, unit="s", min=0.0, max=60.0,
                                    doc="no new bias plan with less time than this to the constant-velocity phase")


@dataclass(frozen=True, slots=True)
class BiasPlan:
    """A bias velocity decaying linearly from `v0_ne_mps` to zero over `duration_s`."""

    v0_ne_mps: tuple[float, float]
    duration_s: float
    requested_ne_m: tuple[float, float]
    """The displacement asked for."""
    achievable_ne_m: tuple[float, float]
    """The displacement this plan gives: v0 * duration / 2."""
    limited_by: str | None = None
    """None, or what bounded it: "speed", "accel" or "time" (too little time left to plan)."""

    @property
    def limited(self) -> bool:
        """True if the plan falls short of the requested displacement."""
        return self.limited_by is not None


def plan_bias(displacement_ne_m: tuple[float, float], time_to_go_s: float,
              limits: SteeringLimits) -> BiasPlan:
    """The linearly decaying bias that moves the impact point by `displacement_ne_m` in `time_to_go_s`."""
    dn, de = float(displacement_ne_m[0]), float(displacement_ne_m[1])
    if not (math.isfinite(dn) and math.isfinite(de)):
        raise InputError(f"displacement {displacement_ne_m}: need finite numbers")
    if math.isnan(time_to_go_s):
        raise InputError("time to go is NaN")
    dist = math.hypot(dn, de)
    if time_to_go_s < max(limits.min_time_to_go_s, 1e-9) or not math.isfinite(time_to_go_s):
        limited = "time" if dist > 0.0 else None
        return BiasPlan((0.0, 0.0), 0.0, (dn, de), (0.0, 0.0), limited)
    t = float(time_to_go_s)
    speed = 2.0 * dist / t
    cap_speed = limits.max_bias_speed_mps
    cap_accel = limits.max_bias_accel_mps2 * t
    limited_by: str | None = None
    if speed > min(cap_speed, cap_accel):
        limited_by = "speed" if cap_speed <= cap_accel else "accel"
        speed = min(cap_speed, cap_accel)
    if dist > 0.0:
        v0 = (speed * dn / dist, speed * de / dist)
    else:
        v0 = (0.0, 0.0)
    achievable = (0.5 * v0[0] * t, 0.5 * v0[1] * t)
    if limited_by is None:
        achievable = (dn, de)
    return BiasPlan(v0, t, (dn, de), achievable, limited_by)


def bias_at(plan: BiasPlan, t_since_plan_s: float) -> tuple[float, float]:
    """The bias velocity (north, east) `t_since_plan_s` after the plan started (clamped to [0, T])."""
    if plan.duration_s <= 0.0:
        return (0.0, 0.0)
    tau = min(max(float(t_since_plan_s), 0.0), plan.duration_s)
    f = 1.0 - tau / plan.duration_s
    return (plan.v0_ne_mps[0] * f, plan.v0_ne_mps[1] * f)


def decay_at(plan: BiasPlan, t_since_plan_s: float) -> tuple[float, float]:
    """The bias's rate of change `t_since_plan_s` after the plan started: -v0 / T until T, then zero."""
    if plan.duration_s <= 0.0 or t_since_plan_s >= plan.duration_s:
        return (0.0, 0.0)
    return (-plan.v0_ne_mps[0] / plan.duration_s, -plan.v0_ne_mps[1] / plan.duration_s)


def remaining_displacement(plan: BiasPlan, t_since_plan_s: float) -> tuple[float, float]:
    """The displacement the plan still adds from `t_since_plan_s` on: v0 (T - t)^2 / (2 T)."""
    if plan.duration_s <= 0.0:
        return (0.0, 0.0)
    tau = min(max(float(t_since_plan_s), 0.0), plan.duration_s)
    f = (plan.duration_s - tau) ** 2 / (2.0 * plan.duration_s)
    return (plan.v0_ne_mps[0] * f, plan.v0_ne_mps[1] * f)


def delta_v_cost_mps(
    plan: BiasPlan,
    *,
    thrust_accel_mps2: float = 7.0,
    ramp_accel_mps2: float = 2.0,
    from_bias_ne_mps: tuple[float, float] = (0.0, 0.0),
) -> float:
    """Extra delta-v (beyond the nominal gravity turn) of flying a bias plan.

    The bias is set up by a lateral acceleration `ramp_accel_mps2` (from the bias
    flown before), then decays at |v0|/T. Either lateral acceleration a_b is added
    to the nominal thrust acceleration a_T (mostly vertical in the terminal
    descent), so the engines deliver sqrt(a_T^2 + a_b^2) instead of a_T: the
    departure from the gravity turn costs sqrt(a_T^2 + a_b^2) - a_T per second.
    The first-order terms of the set-up and of the decay cancel (they are equal
    and opposite impulses), which is why the cost is small.
    """
    if not (thrust_accel_mps2 > 0.0 and ramp_accel_mps2 > 0.0):
        raise InputError("thrust and ramp accelerations must be positive")
    jump = math.hypot(plan.v0_ne_mps[0] - from_bias_ne_mps[0], plan.v0_ne_mps[1] - from_bias_ne_mps[1])
    a_t = thrust_accel_mps2
    ramp = (jump / ramp_accel_mps2) * (math.hypot(a_t, ramp_accel_mps2) - a_t)
    decay = 0.0
    if plan.duration_s > 0.0:
        a_b = math.hypot(*plan.v0_ne_mps) / plan.duration_s
        decay = plan.duration_s * (math.hypot(a_t, a_b) - a_t)
    return ramp + decay


def propellant_cost_kg(
    plan: BiasPlan,
    mass_kg: float,
    isp_s: float,
    *,
    thrust_accel_mps2: float = 7.0,
    ramp_accel_mps2: float = 2.0,
    from_bias_ne_mps: tuple[float, float] = (0.0, 0.0),
    g0_mps2: float = STANDARD_GRAVITY_MPS2,
) -> float:
    """Propellant for the extra delta-v of `delta_v_cost_mps` (rocket equation at mass `mass_kg`)."""
    if not (mass_kg > 0.0 and isp_s > 0.0):
        raise InputError("mass and specific impulse must be positive")
    dv = delta_v_cost_mps(plan, thrust_accel_mps2=thrust_accel_mps2, ramp_accel_mps2=ramp_accel_mps2,
                          from_bias_ne_mps=from_bias_ne_mps)
    return mass_kg * (1.0 - math.exp(-dv / (isp_s * g0_mps2)))
