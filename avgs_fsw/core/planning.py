"""The guidance's steering: the bias plan toward a site, what the vehicle can reach, and the bias estimate.

The vehicle follows a bias command with a lag, a rate limit and an altitude
envelope; the plans are sized for the displacement it will achieve
(`achieved_displacement`), the reach is worked out with the same response
(`reachable`, `reach_mask`), and the bias the vehicle has applied is tracked
from the commands (`estimate_bias`), with the extra delta-v and propellant
steering costs (`extra_thrust_accel_mps2`, `extra_propellant_kg`). When the
commands stop (a lost link) the vehicle holds the last bias for
`VEHICLE_BIAS_HOLD_S`, then flies the plan out along its decay: the estimate
follows that (`_track_bias`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.guidance_types import _US, GuidanceParams, GuidanceState, _Cycle
from avgs_fsw.core.impact import REST_SPEED_MPS, ImpactPrediction, PathSample
from avgs_fsw.core.steering import (
    STANDARD_GRAVITY_MPS2,
    VEHICLE_BIAS_HOLD_S,
    BiasPlan,
    bias_at,
    decay_at,
    delta_v_cost_mps,
    plan_bias,
    remaining_displacement,
)

_STATE_FIELDS = tuple(f.name for f in dataclasses.fields(GuidanceState))
_state_values = operator.attrgetter(*_STATE_FIELDS)
_STATE_PLAIN = all(f.init for f in dataclasses.fields(GuidanceState))


def _evolve(s: GuidanceState, **changes: Any) -> GuidanceState:
    """`dataclasses.replace(s, **changes)` of a guidance state, the same state, at half the cost: its fields
    read in one call instead of one by one with their checks (the step makes several a cycle)."""
    if not _STATE_PLAIN or type(s) is not GuidanceState:
        return replace(s, **changes)
    values = dict(zip(_STATE_FIELDS, _state_values(s), strict=True))
    values.update(changes)
    return GuidanceState(**values)


def achieved_displacement(bias0_ne_mps: tuple[float, float], v0_ne_mps: tuple[float, float],
                          duration_s: float, pred: ImpactPrediction, params: GuidanceParams,
                          step_s: float = 0.25) -> tuple[float, float]:
    """The displacement of the touchdown point the vehicle will fly for a linear-decay plan.

    The command v0 (1 - t/T) is followed by the modelled vehicle (`estimate_bias`:
    lag, rate limit, the altitude envelope along the predicted descent) from the
    bias it has applied now, until the constant-velocity phase, where the
    vehicle drops any bias. The integral of the applied bias is the displacement.
    """
    return achieved_displacements(bias0_ne_mps, (v0_ne_mps,), duration_s, pred, params, step_s)[0]


def achieved_displacements(bias0_ne_mps: tuple[float, float], v0s_ne_mps: Sequence[tuple[float, float]],
                           duration_s: float, pred: ImpactPrediction, params: GuidanceParams,
                           step_s: float = 0.25) -> list[tuple[float, float]]:
    """`achieved_displacement` of several plans of the same duration from the same applied bias."""
    t_end = pred.time_to_cv_s
    if t_end <= 0.0:
        return [(0.0, 0.0) for _ in v0s_ne_mps]
    h_cv = params.contour.const_velocity_alt_m
    env_per_s = params.bias_envelope_per_s
    h, env = _response_grid(t_end, pred.path, h_cv, env_per_s, step_s)
    decay = _decay(t_end, step_s, duration_s)
    tau = params.bias_response_s
    amax = params.bias_max_accel_mps2
    lag = tau if tau > 0.0 else h  # the command is followed over tau (0: within the step)
    return [_displacement(bias0_ne_mps, v0_ne_mps, decay, env, h, lag, amax, env_per_s > 0.0)
            for v0_ne_mps in v0s_ne_mps]


def _displacement(bias0_ne_mps: tuple[float, float], v0_ne_mps: tuple[float, float], decay: tuple[float, ...],
                  env: tuple[float, ...], h: float, lag: float, amax: float, clip_env: bool) -> tuple[float, float]:
    """The loop of `achieved_displacement` in Python: the response of `estimate_bias`, one step of h a time.

    Locals and lists, not numpy scalars (the same floats, faster).
    """
    hypot = math.hypot
    v0n, v0e = v0_ne_mps
    v0 = hypot(v0n, v0e)
    bn, be = bias0_ne_mps
    dn = de = 0.0
    for f, env_k in zip(decay, env, strict=True):
        cn = v0n * f
        ce = v0e * f
        if clip_env:
            vf = v0 * f
            if vf > env_k:
                scale = env_k / vf
                cn = cn * scale
                ce = ce * scale
        rn = (cn - bn) / lag
        re = (ce - be) / lag
        r = hypot(rn, re)
        if r > amax:
            rn = rn * amax / r
            re = re * amax / r
        n1 = bn + rn * h
        e1 = be + re * h
        dn += 0.5 * (bn + n1) * h
        de += 0.5 * (be + e1) * h
        bn = n1
        be = e1
    return (dn, de)


@functools.lru_cache(maxsize=16)
def _response_grid(t_end_s: float, path: tuple[PathSample, ...], h_cv_m: float, env_per_s: float,
                   step_s: float) -> tuple[float, tuple[float, ...]]:
    """The steps of `achieved_displacement` to `t_end_s`: their length and the bias envelope at each.

    The same for every plan tried in one cycle (one prediction), so worked out once.
    """
    n = max(1, int(math.ceil(t_end_s / step_s)))
    h = t_end_s / n
    mids = (np.arange(n) + 0.5) * h
    if len(path) > 1:
        alts = np.interp(mids, [p[0] for p in path], [p[3] for p in path])
    else:
        alts = np.full(n, h_cv_m)
    env = env_per_s * np.maximum(alts - h_cv_m, 0.0)
    return h, tuple(env.tolist())


@functools.lru_cache(maxsize=64)
def _decay(t_end_s: float, step_s: float, duration_s: float) -> tuple[float, ...]:
    """The linear decay 1 - t / T of a plan `duration_s` long at the middle of each step to `t_end_s`."""
    n = max(1, int(math.ceil(t_end_s / step_s)))
    h = t_end_s / n
    mids = (np.arange(n) + 0.5) * h
    decay = np.maximum(1.0 - mids / duration_s, 0.0) if duration_s > 0.0 else np.zeros(n)
    return tuple(decay.tolist())


def _size_plan(s: GuidanceState, disp: tuple[float, float], pred: ImpactPrediction,
               params: GuidanceParams) -> tuple[BiasPlan, tuple[float, float]]:
    """A plan whose *achieved* displacement (vehicle response included) is `disp`, and that displacement.

    The achieved displacement is affine in v0 along a direction as long as no
    limit bites, so two secant steps on the amplitude find it; the result is
    then bounded by the steering limits like any plan.
    """
    t_go = pred.time_to_cv_s
    b0 = s.bias_est_ne_mps
    free, _ = _drift(s, pred, params)
    want = (disp[0] - free[0], disp[1] - free[1])
    dist = math.hypot(*want)
    ideal = plan_bias(want, t_go, params.steering)
    if dist < 1e-6 or ideal.duration_s <= 0.0:
        return ideal, (free[0] + ideal.achievable_ne_m[0], free[1] + ideal.achievable_ne_m[1])
    u = (want[0] / dist, want[1] / dist)
    amp = math.hypot(*ideal.v0_ne_mps) or 2.0 * dist / max(t_go, 1e-6)
    cap = min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * ideal.duration_s)
    # Secant iteration on the amplitude (the rate limit makes the response a little nonlinear).
    a_prev, f_prev = 0.0, 0.0
    got_amp: float | None = None  # the amplitude `got` is the displacement of
    for _ in range(5):
        got = achieved_displacement(b0, (u[0] * amp, u[1] * amp), ideal.duration_s, pred, params)
        got_amp = amp
        along = (got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1]
        if abs(along - dist) <= 1e-3 * dist or along <= 1e-9 or amp == a_prev:
            break
        slope = (along - f_prev) / (amp - a_prev)
        a_prev, f_prev = amp, along
        if slope <= 1e-9:
            break
        amp = min(max(amp + (dist - along) / slope, 0.0), cap)
    v0 = (u[0] * amp, u[1] * amp)
    if got_amp != amp:
        got = achieved_displacement(b0, v0, ideal.duration_s, pred, params)
    short = math.hypot(disp[0] - got[0], disp[1] - got[1]) > 0.01 * max(math.hypot(*disp), 1.0)
    limited_by = ("speed" if params.steering.max_bias_speed_mps <= params.steering.max_bias_accel_mps2
                  * ideal.duration_s else "accel") if short else None
    return BiasPlan(v0, ideal.duration_s, disp, got, limited_by), got


def _drift(s: GuidanceState, pred: ImpactPrediction,
           params: GuidanceParams) -> tuple[tuple[float, float], tuple[float, float]]:
    """What the applied bias still flies with no new plan, and where the vehicle then lands (PIP + that)."""
    global _last_drift
    bias = s.bias_est_ne_mps
    last = _last_drift
    if last is not None and last[1] is pred and last[2] is params and last[0] == bias:
        return last[3]  # asked again in the same cycle: no hashing of the prediction and the parameters
    got = _drift_from(bias, pred, params)
    _last_drift = (bias, pred, params, got)
    return got


_last_drift: tuple[tuple[float, float], ImpactPrediction, GuidanceParams,
                   tuple[tuple[float, float], tuple[float, float]]] | None = None


@functools.lru_cache(maxsize=4)
def _drift_from(bias_ne_mps: tuple[float, float], pred: ImpactPrediction,
                params: GuidanceParams) -> tuple[tuple[float, float], tuple[float, float]]:
    """`_drift`, worked out once a cycle (the plan, the reach and the divert weight all ask for it)."""
    free = achieved_displacement(bias_ne_mps, (0.0, 0.0), pred.time_to_cv_s, pred, params)
    return free, (pred.impact_ne_m[0] + free[0], pred.impact_ne_m[1] + free[1])


def _column_pitch_m(centres: npt.NDArray[np.float64]) -> float:
    """Median ground distance between neighbouring subframe centres along a row (1 with one column)."""
    if centres.shape[1] < 2:
        return 1.0
    return _nanmedian(np.hypot(*np.diff(centres, axis=1).reshape(-1, 2).T))


def _nanmedian(values: npt.NDArray[np.float64]) -> float:
    """`np.nanmedian` of a few values (the same number: the median of those not NaN, NaN if none), without
    its overhead of masked arrays and partitions."""
    v = sorted(x for x in values.ravel().tolist() if not math.isnan(x))
    if not v:
        return math.nan
    mid = len(v) // 2
    return float(v[mid]) if len(v) % 2 else (v[mid - 1] + v[mid]) / 2.0


def _reach_tolerance(centres: npt.NDArray[np.float64], params: GuidanceParams, pitch: float | None = None) -> float:
    """`reachable`'s tolerance: `reach_tolerance` subframe pitches (metres); `pitch`: `_column_pitch_m(centres)`
    if known."""
    if pitch is None:
        pitch = _column_pitch_m(centres)
    return params.reach_tolerance * (pitch if math.isfinite(pitch) else 1.0)


def _shortfalls(s: GuidanceState, centres: npt.NDArray[np.float64], pred: ImpactPrediction, params: GuidanceParams,
                cells: Sequence[tuple[int, int]], tol: float) -> dict[tuple[int, int], float]:
    """What the vehicle misses each of `cells` of `centres` by with its largest plan toward it (inf where a
    centre is not finite): `reachable`'s figures, each cell's depending on that cell only."""
    t_go = pred.time_to_cv_s
    free, base = _drift(s, pred, params)
    cap = min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * max(t_go, 0.0))
    short: dict[tuple[int, int], float] = {}
    tried: list[tuple[tuple[int, int], float, tuple[float, float]]] = []  # the centres a full plan is tried toward
    for cell in cells:
        r, c = cell
        n, e = float(centres[r, c, 0]), float(centres[r, c, 1])
        if not (math.isfinite(n) and math.isfinite(e)):
            short[cell] = math.inf
            continue
        dn, de = n - base[0], e - base[1]
        dist = math.hypot(dn, de)
        if dist <= tol or cap <= 0.0 or t_go <= params.steering.min_time_to_go_s:
            short[cell] = dist
            continue
        tried.append((cell, dist, (dn / dist, de / dist)))
    gots = achieved_displacements(s.bias_est_ne_mps, [(u[0] * cap, u[1] * cap) for *_, u in tried], t_go, pred,
                                  params)
    for (cell, dist, u), got in zip(tried, gots, strict=True):
        along = (got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1]
        short[cell] = max(dist - max(along, 0.0), 0.0)
    return short


def _reach_of(short: npt.NDArray[np.float64], tol: float) -> npt.NDArray[np.bool_]:
    """`reachable` from the centres' shortfalls: those within the tolerance, else the nearest misses."""
    out = short <= tol
    if not out.any() and np.isfinite(short).any():
        out = short <= float(np.min(short)) + tol  # none in reach: the nearest misses
    return out


def reachable(s: GuidanceState, centres: npt.NDArray[np.float64], pred: ImpactPrediction,
              params: GuidanceParams) -> npt.NDArray[np.bool_]:
    """Which subframe centres the vehicle can still reach (within `reach_tolerance`).

    From the bias it has applied now, the vehicle drifts to PIP + free; with
    the largest plan the limits allow toward a centre it gets `reach` further
    along that direction (its lag, rate limit and envelope included). A centre
    is reachable if what is missing is within the tolerance (a fraction of the
    distance between subframe centres).
    """
    rows, cols = centres.shape[:2]
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    tol = _reach_tolerance(centres, params)
    found = _shortfalls(s, centres, pred, params, cells, tol)
    return _reach_of(np.array([found[cell] for cell in cells], dtype=np.float64).reshape(rows, cols), tol)


def reachable_at(s: GuidanceState, centres: npt.NDArray[np.float64], pred: ImpactPrediction,
                 params: GuidanceParams, cell: tuple[int, int], pitch: float | None = None) -> tuple[bool, bool]:
    """(`reachable(...).any()`, `reachable(...)[cell]`), flying as few plans as that takes: `cell`'s, then
    the other centres' nearest first, up to the first in reach. `pitch`: `_column_pitch_m(centres)` if known."""
    rows, cols = centres.shape[:2]
    tol = _reach_tolerance(centres, params, pitch)
    _, base = _drift(s, pred, params)

    def far(c: tuple[int, int]) -> float:
        d = math.hypot(float(centres[c[0], c[1], 0]) - base[0], float(centres[c[0], c[1], 1]) - base[1])
        return d if math.isfinite(d) else math.inf

    cells = [(r, c) for r in range(rows) for c in range(cols)]
    found: dict[tuple[int, int], float] = {}
    for c in [cell, *sorted((c for c in cells if c != cell), key=far)]:
        found.update(_shortfalls(s, centres, pred, params, [c], tol))
        if found[c] <= tol:
            return True, c == cell
    reach = _reach_of(np.array([found[c] for c in cells], dtype=np.float64).reshape(rows, cols), tol)
    return bool(reach.any()), bool(reach[cell])


class _Reach:
    """`reach_mask` for one cycle's prediction and tolerance, each heading's plan flown only when a point
    asked about lies next to it (the plans are the cycle's costliest part). The answer for a point is the
    same whatever else is asked: np.interp reads only the two headings around it."""

    __slots__ = ("_along", "_angles", "_base", "_bias", "_cap", "_flown", "_free", "_pred", "_params",
                 "_t_go", "_tol", "_trivial")

    def __init__(self, s: GuidanceState, pred: ImpactPrediction, params: GuidanceParams, tolerance_m: float,
                 directions: int = 16) -> None:
        self._t_go = t_go = pred.time_to_cv_s
        self._free, self._base = _drift(s, pred, params)
        self._cap = cap = min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * max(t_go, 0.0))
        self._trivial = cap <= 0.0 or t_go <= params.steering.min_time_to_go_s
        self._tol = tolerance_m
        self._bias = s.bias_est_ne_mps
        self._pred = pred
        self._params = params
        self._angles = np.arange(directions + 1) * (2.0 * math.pi / directions)
        self._along = np.zeros(directions + 1)
        self._flown = [False] * directions

    def _fly(self, headings: Sequence[int]) -> None:
        """The reach along each of `headings` (indices of `_angles`; the last is the first again)."""
        n = len(self._flown)
        todo = sorted({k % n for k in headings if not self._flown[k % n]})
        if not todo:
            return
        cap = self._cap
        angles = self._angles.tolist()
        heads = [(math.cos(angles[k]), math.sin(angles[k])) for k in todo]
        gots = achieved_displacements(self._bias, [(u[0] * cap, u[1] * cap) for u in heads], self._t_go, self._pred,
                                      self._params)
        free = self._free
        along = self._along
        for k, u, got in zip(todo, heads, gots, strict=True):
            along[k] = max((got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1], 0.0)
            self._flown[k] = True
        along[-1] = along[0]

    def mask(self, points_ne_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Which of the points (..., 2) the vehicle can reach: `reach_mask` of them."""
        pts = np.asarray(points_ne_m, dtype=np.float64)
        base = self._base
        dn, de = pts[..., 0] - base[0], pts[..., 1] - base[1]
        dist = np.hypot(dn, de)
        if self._trivial:
            return _within(dist, self._tol)
        angle = np.mod(np.arctan2(de, dn), 2.0 * math.pi)
        ok = angle[np.isfinite(angle)]
        if ok.size:
            j = np.searchsorted(self._angles, ok, side="right") - 1  # np.interp's interval: angles[j] <= angle
            self._fly(sorted({*j.tolist(), *(j + 1).tolist()}))
        reach = np.interp(angle, self._angles, self._along)
        return _within(dist, reach + self._tol)


_BIGGEST = float(np.finfo(np.float64).max)


def _within(dist: npt.NDArray[np.float64], limit: float | npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """`np.nan_to_num(dist, nan=np.inf) <= limit` for distances (not negative, NaN where unknown): the
    same as `dist <= limit` unless a limit is at least the largest float (then nan_to_num's way)."""
    out: npt.NDArray[np.bool_] = dist <= limit
    if bool((np.asarray(limit) >= _BIGGEST).any()):
        out = np.nan_to_num(dist, nan=np.inf) <= limit
    return out


def reach_mask(s: GuidanceState, points_ne_m: npt.ArrayLike, pred: ImpactPrediction, params: GuidanceParams,
               tolerance_m: float, directions: int = 16) -> npt.NDArray[np.bool_]:
    """Which ground points (..., 2) the vehicle can still reach to within `tolerance_m`.

    As `reachable`, for many points: the furthest the vehicle gets along each of
    `directions` headings from where it drifts to is worked out once, and a
    point is reachable if its distance from there is within that reach
    (interpolated between headings) and the tolerance.
    """
    return _Reach(s, pred, params, tolerance_m, directions).mask(points_ne_m)


def _steer(s: GuidanceState, cyc: _Cycle, pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """Plan the bias from now toward the current site and command its first value."""
    if s.site_ne_m is None:
        return s
    disp = (s.site_ne_m[0] - pred.impact_ne_m[0], s.site_ne_m[1] - pred.impact_ne_m[1])
    if params.response_aware_steering:
        plan, got = _size_plan(s, disp, pred, params)
        cyc.predicted = (pred.impact_ne_m[0] + got[0], pred.impact_ne_m[1] + got[1])
    else:
        plan = plan_bias(disp, pred.time_to_cv_s, params.steering)
        rem = remaining_displacement(plan, 0.0)
        cyc.predicted = (pred.impact_ne_m[0] + rem[0], pred.impact_ne_m[1] + rem[1])
    if not params.steer:
        return _evolve(s, plan=plan, plan_start_us=cyc.now_us)
    cyc.bias = plan.v0_ne_mps
    cyc.decay = decay_at(plan, 0.0)
    cyc.target = s.site_ne_m
    return _evolve(s, plan=plan, plan_start_us=cyc.now_us, bias_cmd_ne_mps=plan.v0_ne_mps)


def estimate_bias(bias_ne_mps: tuple[float, float], command_ne_mps: tuple[float, float] | None,
                  dt_s: float, alt_m: float, params: GuidanceParams) -> tuple[float, float]:
    """The vehicle's applied bias `dt_s` later, holding `command_ne_mps` (None: zero).

    The vehicle's response as the flight software models it: the command is
    clipped to the altitude envelope, and the applied bias follows it with a
    first-order lag `bias_response_s`, its rate limited to `bias_max_accel_mps2`.
    Predicting from the measured velocity minus this estimate (not minus the
    command) keeps the PIP steady while the vehicle is still building the bias.
    """
    cn, ce = command_ne_mps if command_ne_mps is not None else (0.0, 0.0)
    if params.bias_envelope_per_s > 0.0:
        lim = params.bias_envelope_per_s * max(alt_m - params.contour.const_velocity_alt_m, 0.0)
        mag = math.hypot(cn, ce)
        if mag > lim:
            k = lim / mag if mag > 0.0 else 0.0
            cn, ce = cn * k, ce * k
    bn, be = bias_ne_mps
    n = max(1, int(math.ceil(dt_s / 0.05)))
    h = dt_s / n
    for _ in range(n):
        if params.bias_response_s > 0.0:
            rn, re = (cn - bn) / params.bias_response_s, (ce - be) / params.bias_response_s
        else:
            rn, re = (cn - bn) / h, (ce - be) / h
        r = math.hypot(rn, re)
        if r > params.bias_max_accel_mps2:
            rn, re = rn * params.bias_max_accel_mps2 / r, re * params.bias_max_accel_mps2 / r
        bn, be = bn + rn * h, be + re * h
    return (bn, be)


def extra_thrust_accel_mps2(vel_ned_mps: tuple[float, float, float] | None, bias_ne_mps: tuple[float, float],
                            bias_accel_ne_mps2: tuple[float, float], alt_m: float, params: GuidanceParams) -> float:
    """How much more thrust acceleration the vehicle needs while its bias changes at `bias_accel_ne_mps2`.

    The gravity turn is flown on the velocity less the bias, u = v - b, with the
    thrust a_T opposite u; the bias acceleration a_b adds to it, so the engines
    deliver |a_b - a_T u/|u|| = sqrt(a_T^2 - 2 a_T (u/|u|).a_b + a_b^2) instead of
    a_T. Braking the motion (a_b against u) costs to first order, speeding it up
    saves as much; across a bias plan the two cancel only where the flight path
    keeps its angle, and it steepens on the way down. a_T is the contour's throttle
    law at the present state (`nominal_thrust_accel_mps2` when the velocity is not
    known or too slow to have a direction); without a velocity the direction term
    is left out.
    """
    abn, abe = bias_accel_ne_mps2
    a_b2 = abn * abn + abe * abe
    a_t = params.nominal_thrust_accel_mps2
    dot = 0.0
    if vel_ned_mps is not None:
        un, ue, ud = vel_ned_mps[0] - bias_ne_mps[0], vel_ned_mps[1] - bias_ne_mps[1], vel_ned_mps[2]
        speed = math.sqrt(un * un + ue * ue + ud * ud)
        if speed > REST_SPEED_MPS and alt_m > params.contour.const_velocity_alt_m:
            psi = math.acos(max(-1.0, min(1.0, ud / speed)))
            a_t = params.contour.thrust_accel_mps2(speed, psi, alt_m)
            dot = (un * abn + ue * abe) / speed
    return math.sqrt(max(a_t * a_t - 2.0 * a_t * dot + a_b2, 0.0)) - a_t


def _track_bias(s: GuidanceState, now_us: int, alt_m: float, params: GuidanceParams,
                vel_ned_mps: tuple[float, float, float] | None = None) -> GuidanceState:
    """Move the applied-bias estimate on to `now_us` under the command in force since the last cycle,
    and the estimate of the steering's extra delta-v with it (`extra_thrust_accel_mps2`)."""
    if s.bias_est_t_us is None or now_us <= s.bias_est_t_us:
        return _evolve(s, bias_est_t_us=now_us if s.bias_est_t_us is None else s.bias_est_t_us)
    dt = (now_us - s.bias_est_t_us) / _US
    cmd = s.bias_cmd_ne_mps if params.steer else None
    if cmd is not None and s.plan is not None and s.plan_start_us is not None and dt > VEHICLE_BIAS_HOLD_S:
        # No command for longer than the vehicle's bias hold (a lost link): it held the last one, then
        # flew the plan on along its decay. Followed in steps, the first the hold.
        t_us, est, spent = s.bias_est_t_us, s.bias_est_ne_mps, s.extra_dv_mps
        while t_us < now_us:
            held = t_us == s.bias_est_t_us
            t_next = min(now_us, t_us + int((VEHICLE_BIAS_HOLD_S if held else _FLOWN_STEP_S) * _US))
            c = cmd if held else bias_at(s.plan, (0.5 * (t_us + t_next) - s.plan_start_us) / _US)
            est, spent = _bias_step(est, spent, c, (t_next - t_us) / _US, alt_m, params, vel_ned_mps)
            t_us = t_next
        return _evolve(s, bias_est_ne_mps=est, bias_est_t_us=now_us, extra_dv_mps=spent)
    est, spent = _bias_step(s.bias_est_ne_mps, s.extra_dv_mps, cmd, dt, alt_m, params, vel_ned_mps)
    return _evolve(s, bias_est_ne_mps=est, bias_est_t_us=now_us, extra_dv_mps=spent)


_FLOWN_STEP_S = 0.25
"""Step of following a plan the vehicle flies out on its own."""


def _bias_step(est0: tuple[float, float], spent: float, cmd: tuple[float, float] | None, dt: float, alt_m: float,
               params: GuidanceParams, vel_ned_mps: tuple[float, float, float] | None
               ) -> tuple[tuple[float, float], float]:
    """The applied-bias estimate and the steering's delta-v `dt` later under `cmd`."""
    est = estimate_bias(est0, cmd, dt, alt_m, params)
    a_b = ((est[0] - est0[0]) / dt, (est[1] - est0[1]) / dt)
    mid = (0.5 * (est[0] + est0[0]), 0.5 * (est[1] + est0[1]))
    return est, spent + dt * extra_thrust_accel_mps2(vel_ned_mps, mid, a_b, alt_m, params)


def extra_propellant_kg(dv_mps: float, params: GuidanceParams) -> float:
    """Propellant for an extra delta-v `dv_mps` (rocket equation at `vehicle_mass_kg`, `isp_s`)."""
    return params.vehicle_mass_kg * (1.0 - math.exp(-max(dv_mps, 0.0) / (params.isp_s * STANDARD_GRAVITY_MPS2)))


def _plan_cost_mps(s: GuidanceState, site: tuple[float, float], pred: ImpactPrediction,
                   params: GuidanceParams) -> float:
    """Estimated extra delta-v of flying from the bias applied now to `site`."""
    disp = (site[0] - pred.impact_ne_m[0], site[1] - pred.impact_ne_m[1])
    if params.response_aware_steering:
        plan, _ = _size_plan(s, disp, pred, params)
    else:
        plan = plan_bias(disp, pred.time_to_cv_s, params.steering)
    return delta_v_cost_mps(plan, thrust_accel_mps2=params.nominal_thrust_accel_mps2,
                            ramp_accel_mps2=params.bias_max_accel_mps2, from_bias_ne_mps=s.bias_est_ne_mps)


def _over_budget(s: GuidanceState, cand: tuple[float, float], pred: ImpactPrediction,
                 params: GuidanceParams) -> tuple[float, float] | None:
    """(estimated kg with the new site, budget) if moving to `cand` breaks the budget, else None."""
    if params.divert_budget_kg <= 0.0 or s.site_ne_m is None or cand == s.site_ne_m:
        return None
    new = _plan_cost_mps(s, cand, pred, params)
    keep = _plan_cost_mps(s, s.site_ne_m, pred, params)
    total = extra_propellant_kg(s.extra_dv_mps + new, params)
    if total > params.divert_budget_kg and new > keep:
        return total, params.divert_budget_kg
    return None
