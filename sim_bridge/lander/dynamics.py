"""Six-degree-of-freedom Viking terminal descent: engines, propellant, attitude, air, touchdown.

Body frame: x forward, y right, z down; the three engines fire along body -z
from 0, 120 and 240 deg of azimuth (engine 1 on +x) at `engine_radius_m`, so
their differential throttling gives the pitch and yaw torques; roll is held by
reaction-control thrusters. The attitude controller turns the body so its
thrust axis follows the direction the autopilot asks for, within a body-rate
limit and an angular-acceleration limit. Integration is semi-implicit Euler at
a fixed step (velocities first, then positions with the new velocities), in
plain floating point so that the same inputs give the same bits.

The step is pure: `step(state, bias, wind, params, dt, height_at)` returns the
next state; `advance` runs many steps with the gusts evolving in between.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.rotation import matrix_to_quat, quat_multiply, quat_normalize
from sim_bridge.errors import SimError
from sim_bridge.lander.autopilot import bias_accel_command, thrust_accel_command
from sim_bridge.lander.params import G0_MPS2, InitialConditions, LanderParams
from sim_bridge.lander.wind import Gusts, WindState, wind_steps

HeightFn = Callable[[float, float], float]
Vec3 = tuple[float, float, float]

_SIN120 = math.sqrt(3.0) / 2.0
_PAD_AZIMUTHS_RAD = (math.radians(60.0), math.radians(180.0), math.radians(300.0))
_PAD_CHECK_ALT_M = 10.0
"""Radar altitude below which the footpads are tested against the ground each step."""


@dataclass(frozen=True, slots=True)
class Touchdown:
    """The instant the lowest footpad reached the ground."""

    t_us: int
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    q_wxyz: tuple[float, float, float, float]
    ground_height_m: float
    propellant_kg: float

    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6

    @property
    def vertical_speed_mps(self) -> float:
        """Downward speed at touchdown."""
        return self.vel_ned_mps[2]

    @property
    def horizontal_speed_mps(self) -> float:
        return math.hypot(self.vel_ned_mps[0], self.vel_ned_mps[1])


@dataclass(frozen=True, slots=True)
class LanderState:
    """Everything that evolves: time, pose, rates, mass, engine thrusts, applied bias."""

    t_us: int
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    q_wxyz: tuple[float, float, float, float]
    omega_body_rps: Vec3
    mass_kg: float
    propellant_kg: float
    engine_thrust_n: Vec3 = (0.0, 0.0, 0.0)
    bias_applied_ne_mps: tuple[float, float] = (0.0, 0.0)
    landed: bool = False
    touchdown: Touchdown | None = None

    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6

    @property
    def thrust_n(self) -> float:
        """Total thrust of the three engines."""
        return self.engine_thrust_n[0] + self.engine_thrust_n[1] + self.engine_thrust_n[2]


def flat_ground(height_m: float = 0.0) -> HeightFn:
    """A height function for level ground at `height_m` (for tests and quick runs)."""
    def height_at(north_m: float, east_m: float) -> float:
        return height_m
    return height_at


def propellant_used_kg(state: LanderState, params: LanderParams) -> float:
    """Propellant burnt since ignition (params.propellant_kg is the load at ignition)."""
    return params.propellant_kg - state.propellant_kg


def radar_altitude_m(state: LanderState, params: LanderParams, height_at: HeightFn) -> float:
    """Height of the footpad soles' level above the ground under the centre of mass."""
    n, e, d = state.pos_ned_m
    return -d - height_at(n, e) - params.pad_below_cg_m


def footpad_positions_ned(state: LanderState, params: LanderParams) -> list[Vec3]:
    """The three footpad soles in NED."""
    return _pads(state.pos_ned_m, _matrix(state.q_wxyz), params)


def _matrix(q: tuple[float, float, float, float]) -> tuple[float, ...]:
    """Row-major body-to-NED rotation matrix of a unit quaternion, as plain floats."""
    w, x, y, z = q
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def _pads(p: Vec3, r: tuple[float, ...], params: LanderParams) -> list[Vec3]:
    out = []
    rad, dz = params.pad_radius_m, params.pad_below_cg_m
    for az in _PAD_AZIMUTHS_RAD:
        bx, by = rad * math.cos(az), rad * math.sin(az)
        out.append((p[0] + r[0] * bx + r[1] * by + r[2] * dz,
                    p[1] + r[3] * bx + r[4] * by + r[5] * dz,
                    p[2] + r[6] * bx + r[7] * by + r[8] * dz))
    return out


@dataclass(frozen=True, slots=True)
class _Consts:
    """Numbers derived from LanderParams once per run, for the inner loop."""

    ix: float
    iy: float
    iz: float
    fmin: float
    fmax: float
    radius: float
    alloc: float
    wmax: float
    amax: float
    katt: float
    tau_r: float
    rcs: float
    tau_e: float
    exhaust_mps: float
    g: float
    half_rho_cda: float
    scale_h: float


@functools.lru_cache(maxsize=32)
def _consts(params: LanderParams) -> _Consts:
    ix, iy, iz = params.inertia_kgm2
    return _Consts(
        ix=ix, iy=iy, iz=iz,
        fmin=params.engine_min_thrust_n, fmax=params.engine_max_thrust_n,
        radius=params.engine_radius_m, alloc=2.0 / (3.0 * params.engine_radius_m),
        wmax=math.radians(params.max_rate_dps), amax=math.radians(params.max_angular_accel_dps2),
        katt=params.attitude_gain_per_s, tau_r=params.rate_time_constant_s,
        rcs=params.rcs_max_torque_nm, tau_e=params.engine_time_constant_s,
        exhaust_mps=params.isp_s * G0_MPS2, g=params.gravity_mps2,
        half_rho_cda=0.5 * params.air_density_kgm3 * params.drag_area_m2,
        scale_h=params.scale_height_m,
    )


def step(state: LanderState, bias_ne_mps: tuple[float, float] | None, wind: WindState,
         params: LanderParams, dt_s: float, height_at: HeightFn) -> LanderState:
    """The state `dt_s` later, with the bias command and the wind held over the step."""
    return _run(state, bias_ne_mps, wind, params, dt_s, height_at, 1, None)[0]


def advance(state: LanderState, wind: WindState, t_end_s: float,
            bias_ne_mps: tuple[float, float] | None, params: LanderParams, height_at: HeightFn,
            rng: np.random.Generator | None) -> tuple[LanderState, WindState]:
    """Fixed steps of params.dt_s up to vehicle time `t_end_s` (a shorter last step if needed).

    The gusts advance after every step with one draw from `rng` (None: frozen gusts).
    """
    dt_us = max(1, round(params.dt_s * 1e6))
    end_us = round(t_end_s * 1e6)
    remaining = end_us - state.t_us
    if remaining <= 0:
        return state, wind
    n_full, rest_us = divmod(remaining, dt_us)
    if n_full:
        state, wind = _run(state, bias_ne_mps, wind, params, dt_us * 1e-6, height_at, n_full, rng)
    if rest_us:
        state, wind = _run(state, bias_ne_mps, wind, params, rest_us * 1e-6, height_at, 1, rng)
    return state, wind


def _run(state: LanderState, bias: tuple[float, float] | None, wind: WindState,
         params: LanderParams, dt: float, height_at: HeightFn, n_steps: int,
         rng: np.random.Generator | None) -> tuple[LanderState, WindState]:
    """The inner loop on plain floats; `rng` None holds the wind over all the steps."""
    k = _consts(params)
    dt_us = round(dt * 1e6)
    t_us = state.t_us
    pn, pe, pd = state.pos_ned_m
    vn, ve, vd = state.vel_ned_mps
    qw, qx, qy, qz = state.q_wxyz
    wx, wy, wz = state.omega_body_rps
    mass, prop = state.mass_kg, state.propellant_kg
    f1, f2, f3 = state.engine_thrust_n
    bn, be = state.bias_applied_ne_mps
    touchdown = state.touchdown
    if state.landed:
        return _landed_copy(state, t_us + n_steps * dt_us), wind_steps(wind, params.wind, dt, rng, n_steps)
    lag = 1.0 if k.tau_e <= 0.0 else 1.0 - math.exp(-dt / k.tau_e)
    gusts = Gusts(wind, params.wind, dt, rng, n_steps)
    steady_n, steady_e = params.wind.steady_ne_mps
    g = gusts.gust
    wnd = (steady_n + g[0], steady_e + g[1], g[2])  # wind_ned_mps
    pad_dz = params.pad_below_cg_m
    cv_alt = params.contour.const_velocity_alt_m
    landed = False
    taken = 0
    while taken < n_steps:
        taken += 1
        ground = height_at(pn, pe)
        alt = -pd - ground - pad_dz
        # Rotation body -> NED and the thrust axis (body -z) in NED.
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        tx, ty, tz = -r02, -r12, -r22
        # Autopilot: wanted thrust acceleration.
        if alt > cv_alt:
            hn, he = bias_accel_command((bn, be), bias, alt, params)
        else:
            hn = he = bn = be = 0.0
        an, ae, ad, gtn, gte = thrust_accel_command(alt, (vn, ve, vd), (bn, be), (hn, he), params)
        amag = math.sqrt(an * an + ae * ae + ad * ad)
        dx, dy, dz = an / amag, ae / amag, ad / amag
        # Attitude controller: rotate the thrust axis toward d.
        ex = ty * dz - tz * dy
        ey = tz * dx - tx * dz
        ez = tx * dy - ty * dx
        s_err = math.sqrt(ex * ex + ey * ey + ez * ez)
        c_err = tx * dx + ty * dy + tz * dz
        if s_err > 1e-12:
            theta = math.atan2(s_err, c_err)
            rate = min(k.wmax, k.katt * theta, math.sqrt(k.amax * theta)) / s_err
            wdx = (r00 * ex + r10 * ey + r20 * ez) * rate
            wdy = (r01 * ex + r11 * ey + r21 * ez) * rate
        else:
            wdx = wdy = 0.0
        ax_c = (wdx - wx) / k.tau_r
        ay_c = (wdy - wy) / k.tau_r
        a_xy = math.sqrt(ax_c * ax_c + ay_c * ay_c)
        if a_xy > k.amax:
            s = k.amax / a_xy
            ax_c, ay_c = ax_c * s, ay_c * s
        gx = (k.iz - k.iy) * wy * wz
        gy = (k.ix - k.iz) * wz * wx
        gz = (k.iy - k.ix) * wx * wy
        tq_x = k.ix * ax_c + gx
        tq_y = k.iy * ay_c + gy
        tq_z = min(max(-k.iz * wz / k.tau_r + gz, -k.rcs), k.rcs)
        # Engine allocation: total thrust along the axis, differential for the torque.
        if prop > 0.0:
            t_cmd = mass * amag * c_err
            d1 = k.alloc * tq_y
            d2 = k.alloc * (-_SIN120 * tq_x - 0.5 * tq_y)
            d3 = k.alloc * (_SIN120 * tq_x - 0.5 * tq_y)
            dmax, dmin = max(d1, d2, d3), min(d1, d2, d3)
            span = dmax - dmin
            room = k.fmax - k.fmin
            if span > room:
                s = room / span
                d1, d2, d3, dmax, dmin = d1 * s, d2 * s, d3 * s, dmax * s, dmin * s
            base = min(max(t_cmd / 3.0, k.fmin), k.fmax)
            if base + dmax > k.fmax:
                base = k.fmax - dmax
            if base + dmin < k.fmin:
                base = k.fmin - dmin
            f1 += (base + d1 - f1) * lag
            f2 += (base + d2 - f2) * lag
            f3 += (base + d3 - f3) * lag
            burn = (f1 + f2 + f3) / k.exhaust_mps * dt
            if burn > prop:
                s = prop / burn
                f1, f2, f3, burn = f1 * s, f2 * s, f3 * s, prop
        else:
            f1 = f2 = f3 = burn = 0.0
            tq_z = 0.0
        # Forces.
        thrust = f1 + f2 + f3
        rho_k = k.half_rho_cda * math.exp(pd / k.scale_h) if k.half_rho_cda > 0.0 else 0.0
        van, vae, vad = vn - wnd[0], ve - wnd[1], vd - wnd[2]
        drag_k = rho_k * math.sqrt(van * van + vae * vae + vad * vad)
        inv_m = 1.0 / mass
        acc_n = (thrust * tx - drag_k * van) * inv_m
        acc_e = (thrust * ty - drag_k * vae) * inv_m
        acc_d = (thrust * tz - drag_k * vad) * inv_m + k.g
        # The applied bias: horizontal thrust acceleration beyond the gravity turn.
        if alt > cv_alt:
            bn += (thrust * tx * inv_m - gtn) * dt
            be += (thrust * ty * inv_m - gte) * dt
        # Body torques actually produced.
        trq_x = -k.radius * _SIN120 * (f2 - f3)
        trq_y = k.radius * (f1 - 0.5 * f2 - 0.5 * f3)
        # Integrate (semi-implicit Euler).
        vn += acc_n * dt
        ve += acc_e * dt
        vd += acc_d * dt
        pn += vn * dt
        pe += ve * dt
        pd += vd * dt
        wx += (trq_x - gx) / k.ix * dt
        wy += (trq_y - gy) / k.iy * dt
        wz += (tq_z - gz) / k.iz * dt
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 0.0:
            half = 0.5 * wn * dt
            sh = math.sin(half) / wn
            qw, qx, qy, qz = quat_normalize(quat_multiply((qw, qx, qy, qz),
                                                          (math.cos(half), wx * sh, wy * sh, wz * sh)))
        mass -= burn
        prop -= burn
        if prop < 0.0:
            prop = 0.0
        t_us += dt_us
        # Touchdown: the lowest footpad at or below the ground under it.
        if -pd - ground - pad_dz < _PAD_CHECK_ALT_M:
            touchdown = _touchdown_check((pn, pe, pd), (vn, ve, vd), (qw, qx, qy, qz),
                                         t_us, dt, prop, params, height_at)
            if touchdown is not None:
                landed = True
        if rng is not None:
            g = gusts.step()
            wnd = (steady_n + g[0], steady_e + g[1], g[2])
        if landed:
            break
    new = LanderState(
        t_us=t_us, pos_ned_m=(pn, pe, pd), vel_ned_mps=(vn, ve, vd), q_wxyz=(qw, qx, qy, qz),
        omega_body_rps=(wx, wy, wz), mass_kg=mass, propellant_kg=prop,
        engine_thrust_n=(f1, f2, f3), bias_applied_ne_mps=(bn, be), landed=False,
        touchdown=touchdown,
    )
    if landed:  # the gusts still step through the rest of the steps
        for _ in range(n_steps - taken if rng is not None else 0):
            gusts.step()
    if rng is not None:
        wind = gusts.state()
    if landed:
        return _landed_copy(new, t_us + (n_steps - taken) * dt_us), wind
    return new, wind


def _touchdown_check(p: Vec3, v: Vec3, q: tuple[float, float, float, float], t_us: int, dt: float,
                     prop: float, params: LanderParams, height_at: HeightFn) -> Touchdown | None:
    """A Touchdown (interpolated within the last step) if a footpad is at or below the ground."""
    depth = -math.inf
    ground = 0.0
    for pad in _pads(p, _matrix(q), params):
        h = height_at(pad[0], pad[1])
        d = pad[2] + h  # how far the pad is below the ground (NED z of the ground is -h)
        if d > depth:
            depth, ground = d, h
    if depth < 0.0:
        return None
    travel = v[2] * dt
    back = min(1.0, depth / travel) if travel > 1e-12 else 0.0
    pos = (p[0] - v[0] * dt * back, p[1] - v[1] * dt * back, p[2] - v[2] * dt * back)
    return Touchdown(
        t_us=t_us - round(back * dt * 1e6), pos_ned_m=pos, vel_ned_mps=v, q_wxyz=q,
        ground_height_m=ground, propellant_kg=prop,
    )


def _landed_copy(state: LanderState, t_us: int) -> LanderState:
    """The lander at rest where it touched down, engines off, at time `t_us`."""
    td = state.touchdown
    pos = td.pos_ned_m if td is not None else state.pos_ned_m
    q = td.q_wxyz if td is not None else state.q_wxyz
    return LanderState(
        t_us=t_us, pos_ned_m=pos, vel_ned_mps=(0.0, 0.0, 0.0), q_wxyz=q,
        omega_body_rps=(0.0, 0.0, 0.0), mass_kg=state.mass_kg, propellant_kg=state.propellant_kg,
        engine_thrust_n=(0.0, 0.0, 0.0), bias_applied_ne_mps=(0.0, 0.0), landed=True, touchdown=td,
    )


def _attitude_along(vel: Vec3, heading_rad: float) -> tuple[float, float, float, float]:
    """Body-to-NED quaternion with the thrust axis opposite `vel` and body x toward the heading."""
    z = np.asarray(vel, dtype=np.float64)
    n = float(np.linalg.norm(z))
    z = z / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
    if z[2] < 0.0:  # climbing: keep the engines pointing down
        z = np.array([0.0, 0.0, 1.0])
    x = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    x = x - z * float(x @ z)
    if float(np.linalg.norm(x)) < 1e-9:
        x = np.array([1.0, 0.0, 0.0]) - z * float(z[0])
    x = x / float(np.linalg.norm(x))
    y = np.cross(z, x)
    return matrix_to_quat(np.column_stack([x, y, z]))


def _make_state(alt_m: float, north_m: float, east_m: float, speed_mps: float, heading_deg: float,
                flight_path_angle_deg: float, params: LanderParams, ground_height_m: float,
                propellant_kg: float, t_us: int, contour: DescentContour) -> LanderState:
    psi = math.radians(flight_path_angle_deg)
    hdg = math.radians(heading_deg)
    vel = (speed_mps * math.sin(psi) * math.cos(hdg), speed_mps * math.sin(psi) * math.sin(hdg),
           speed_mps * math.cos(psi))
    mass = params.dry_mass_kg + propellant_kg
    a_t = contour.thrust_accel_mps2(speed_mps, psi, alt_m)
    f = min(max(mass * a_t / 3.0, params.engine_min_thrust_n), params.engine_max_thrust_n)
    if propellant_kg <= 0.0:
        f = 0.0
    pd = -(ground_height_m + alt_m + params.pad_below_cg_m)
    return LanderState(
        t_us=t_us, pos_ned_m=(north_m, east_m, pd), vel_ned_mps=vel,
        q_wxyz=_attitude_along(vel, hdg), omega_body_rps=(0.0, 0.0, 0.0),
        mass_kg=mass, propellant_kg=propellant_kg, engine_thrust_n=(f, f, f),
    )


def initial_state(params: LanderParams, conditions: InitialConditions | None = None,
                  ground_height_m: float = 0.0, t_s: float = 0.0) -> LanderState:
    """The lander at engine ignition: full propellant, thrust axis opposite the velocity."""
    c = conditions if conditions is not None else InitialConditions()
    return _make_state(c.alt_m, c.north_m, c.east_m, c.speed_mps, c.heading_deg,
                       c.flight_path_angle_deg, params, ground_height_m, params.propellant_kg,
                       round(t_s * 1e6), params.contour)


def state_on_contour(alt_m: float, north_east_m: tuple[float, float] = (0.0, 0.0),
                     heading_deg: float = 0.0, flight_path_angle_deg: float = 10.0,
                     contour: DescentContour | None = None, params: LanderParams | None = None,
                     *, ground_height_m: float = 0.0, propellant_kg: float | None = None,
                     t_s: float = 0.0) -> LanderState:
    """The lander at radar altitude `alt_m`, moving at the contour's speed for that altitude.

    `propellant_kg` None takes what a calm nominal descent from ignition (with `params`)
    still has at that altitude, so a start at 500-900 m has a realistic mass.
    """
    p = params if params is not None else LanderParams()
    c = contour if contour is not None else p.contour
    if not alt_m > 0.0:
        raise SimError(f"state_on_contour: altitude {alt_m} m must be above the ground")
    if propellant_kg is None:
        propellant_kg = nominal_propellant_at(alt_m, p)
    if not 0.0 <= propellant_kg <= p.propellant_kg:
        raise SimError(f"state_on_contour: propellant {propellant_kg} kg outside 0..{p.propellant_kg} kg")
    return _make_state(alt_m, north_east_m[0], north_east_m[1], c.reference_speed_mps(alt_m),
                       heading_deg, flight_path_angle_deg, p, ground_height_m, propellant_kg,
                       round(t_s * 1e6), c)


def nominal_propellant_at(alt_m: float, params: LanderParams) -> float:
    """Propellant left at radar altitude `alt_m` on the calm nominal descent from ignition."""
    alts, props = _nominal_profile(params)
    if alt_m >= alts[0]:
        return params.propellant_kg
    # alts decrease along the descent; np.interp needs increasing abscissae.
    return float(np.interp(alt_m, alts[::-1], props[::-1]))


@functools.lru_cache(maxsize=8)
def _nominal_profile(params: LanderParams) -> tuple[np.ndarray, np.ndarray]:
    """(radar altitude, propellant) every 0.1 s of the calm, unguided nominal descent."""
    ground = flat_ground(0.0)
    state = initial_state(params)
    wind = WindState()
    alts, props = [], []
    t_s = 0.0
    while not state.landed and t_s < 300.0:
        alts.append(radar_altitude_m(state, params, ground))
        props.append(state.propellant_kg)
        t_s += 0.1
        state, wind = advance(state, wind, t_s, None, params, ground, None)
    return np.asarray(alts), np.asarray(props)
