"""The lander's own autopilot: a gravity turn on the velocity-altitude contour, plus steering.

Above the constant-velocity altitude the autopilot flies a gravity turn on the
contour velocity v_c = v - b, where b is the applied bias velocity
(horizontal): thrust opposite v_c, sized by the contour's throttle law, plus the
acceleration db/dt that carries the bias change. In a frame moving with b the
flight is the unsteered gravity turn, so the touchdown point moves by the
integral of b, and the thrust no longer points opposite the velocity (the
efficiency loss the paper names). The applied bias b is the velocity offset
actually achieved: it integrates the horizontal thrust acceleration beyond the
gravity-turn term, so attitude lag or tilt limits cannot make it drift from
what the vehicle did; a first-order law (with an acceleration limit) drives it
toward the command. Near the ground the command is clipped to an envelope
that shrinks to zero at the constant-velocity altitude, so any bias is gone
before the final phase.
Below the constant-velocity altitude the bias is dropped, the descent rate is
held at the contour's constant speed and the horizontal velocity is nulled.
The commanded thrust direction is kept within a tilt limit of the vertical.
"""

from __future__ import annotations

import math

from sim_bridge.lander.params import LanderParams


def bias_limit_mps(alt_m: float, params: LanderParams) -> float:
    """Largest bias the autopilot accepts at `alt_m`: it shrinks to zero at the constant-velocity altitude."""
    return params.bias_envelope_per_s * max(alt_m - params.contour.const_velocity_alt_m, 0.0)


def bias_accel_command(applied_ne_mps: tuple[float, float], command_ne_mps: tuple[float, float] | None,
                       alt_m: float, params: LanderParams) -> tuple[float, float]:
    """Horizontal acceleration (m/s^2) that moves the applied bias toward the command.

    The command is clipped to the altitude envelope; none steers the bias to zero.
    """
    if command_ne_mps is None:
        cn, ce = 0.0, 0.0
    else:
        cn, ce = float(command_ne_mps[0]), float(command_ne_mps[1])
        c = math.hypot(cn, ce)
        lim = bias_limit_mps(alt_m, params)
        if c > lim:
            s = lim / c
            cn, ce = cn * s, ce * s
    rn = (cn - applied_ne_mps[0]) / params.bias_time_constant_s
    re = (ce - applied_ne_mps[1]) / params.bias_time_constant_s
    r = math.hypot(rn, re)
    lim = params.bias_max_accel_mps2
    if r > lim:
        s = lim / r
        rn, re = rn * s, re * s
    return rn, re


def thrust_accel_command(alt_m: float, vel_ned_mps: tuple[float, float, float],
                         bias_ne_mps: tuple[float, float], bias_accel_ne_mps2: tuple[float, float],
                         params: LanderParams) -> tuple[float, float, float, float, float]:
    """The thrust acceleration the autopilot wants (engine specific force, NED, m/s^2).

    Returns (a_n, a_e, a_d, gt_n, gt_e): the tilt-limited command and the horizontal
    part of its gravity-turn term (the rest is the bias acceleration). Below the
    constant-velocity altitude the gravity-turn part is reported as zero.
    """
    c = params.contour
    vn, ve, vd = vel_ned_mps
    if alt_m > c.const_velocity_alt_m:
        un, ue, ud = vn - bias_ne_mps[0], ve - bias_ne_mps[1], vd
        speed = math.sqrt(un * un + ue * ue + ud * ud)
        if speed > 1e-6:
            cos_psi = max(-1.0, min(1.0, ud / speed))
            a_t = c.thrust_accel_mps2(speed, math.acos(cos_psi), alt_m)
            k = -a_t / speed
            gtn, gte, ad = k * un, k * ue, k * ud
        else:
            gtn, gte, ad = 0.0, 0.0, -c.gravity_mps2
        an, ae, ad = limit_tilt(gtn + bias_accel_ne_mps2[0], gte + bias_accel_ne_mps2[1], ad,
                                params.max_tilt_deg)
        return an, ae, ad, gtn, gte
    kv = params.constant_velocity_gain_per_s
    an, ae, ad = limit_tilt(-kv * vn, -kv * ve, kv * (c.const_speed_mps - vd) - params.gravity_mps2,
                            params.max_tilt_deg)
    return an, ae, ad, 0.0, 0.0


def limit_tilt(an: float, ae: float, ad: float, max_tilt_deg: float) -> tuple[float, float, float]:
    """Keep the vertical part and shorten the horizontal part so the tilt stays within the limit."""
    up = max(-ad, 1e-6)
    h = math.hypot(an, ae)
    h_max = up * math.tan(math.radians(max_tilt_deg))
    if h > h_max:
        s = h_max / h
        an, ae = an * s, ae * s
    return an, ae, -up
