"""The guidance's site choice: score a scan's subframes, choose (with hysteresis), map to the ground.

`_decide` takes a scan that passed its checks: the figure of merit of each
subframe (two scales with `low_alt_m`), the rule (`avgs_fsw.core.choice`)
among the subframes the vehicle can reach, inside the site bound and near the
current site; the survey of the first view and, below `spot_alt_m`, the
footprint-scale window of the whole scan (`avgs_fsw.core.spot`); the
propellant budget; then the bias plan and the next scan.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.adaptive import Refuse, fine_candidates, fine_choice
from avgs_fsw.core.choice import choose
from avgs_fsw.core.contrast import _digital_foms, digital_foms
from avgs_fsw.core.geometry import (
    CameraPose,
    footprint_centers,
    footprints,
    ground_to_tan,
    rays_to_ground,
    rays_to_ground_grid,
    scan_ground_width_m,
    subframe_at_tan,
)
from avgs_fsw.core.guidance_types import (
    FootprintJudge,
    GuidanceParams,
    GuidanceState,
    Mode,
    _Cycle,
    altitude_m,
)
from avgs_fsw.core.impact import ImpactPrediction
from avgs_fsw.core.labrating import _lab_ratings, lab_ratings
from avgs_fsw.core.planning import (
    _column_pitch_m,
    _drift,
    _evolve,
    _nanmedian,
    _over_budget,
    _Reach,
    _steer,
    extra_propellant_kg,
    reachable,
    reachable_at,
)
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.scanning import _exposure_pose, _off_axis_ok, _place_request
from avgs_fsw.core.slope import (
    level_reference,
    steep_footprints,
    subframe_slopes_deg,
    too_steep,
)
from avgs_fsw.core.spot import (
    _spot_map,
    relative_texture,
    relief_heights,
    relief_score,
    shadow_clearance,
    shadow_score,
    window_samples_for,
)
from avgs_fsw.core.texture import _gradient_contrast, gradient_contrast
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.core.workspace import median, work_f64
from avgs_fsw.errors import InputError

RELIEF_FOOTPRINT_M = 2.85
"""With `spot_score = relief`: the width over which the highest ground counts (the lander's footprint)."""


def _slope_threshold_deg(params: GuidanceParams) -> float | None:
    """The estimated slope above which a candidate is refused, or None when the refusal is off or the sun unknown."""
    if not (params.slope_refusal and 0.0 < params.sun_elevation_deg < 90.0):
        return None
    return params.slope_limit_deg - min(params.slope_margin_deg, 0.5 * params.slope_limit_deg)


def _steep(levels: npt.NDArray[np.float64] | None, scan: Scan, params: GuidanceParams, window_samples: int = 0,
           reference: float | None = None) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64]] | None:
    """Which candidates are too steep along the sun, and their estimated slopes (deg, + toward the sun;
    for windows, only those of the steep ones: NaN elsewhere).

    `levels`: the candidates' mean brightness (windows of the scan mosaic); None: the central
    `window_samples` of each subframe. `reference`: the level ground's brightness (None: this
    scan's median). None when the refusal is off or there is no level-ground reference (a black scan).
    """
    limit = _slope_threshold_deg(params)
    if limit is None:
        return None
    try:
        ref = level_reference(scan.subframes) if reference is None else reference
        if levels is None:
            slopes = subframe_slopes_deg(scan.subframes, params.sun_elevation_deg, window_samples, ref)
        else:  # the slopes of the steep windows only (the others' are not read)
            return steep_footprints(levels, ref, params.sun_elevation_deg, limit)
    except InputError:
        return None
    return too_steep(slopes, limit), slopes


def _slope_event(cyc: _Cycle | None, steep: npt.NDArray[np.bool_], slopes: npt.NDArray[np.float64],
                 what: str, params: GuidanceParams) -> None:
    if cyc is None or not steep.any():
        return
    worst = float(slopes[steep][np.argmax(np.abs(slopes[steep]))])
    limit = _slope_threshold_deg(params)
    cyc.event("slope_refused", f"{int(steep.sum())} of {steep.size} {what} refused: slope along the sun "
                               f"up to {worst:+.1f} deg (refused over {limit:.1f} deg)",
              count=int(steep.sum()), of=int(steep.size), candidates=what, steepest_deg=worst,
              refuse_over_deg=limit, limit_deg=params.slope_limit_deg,
              refused=tuple((int(i), int(j)) for i, j in zip(*np.nonzero(steep), strict=True))
              if what == "subframes" else ())


def _slope_window_samples(centres: npt.NDArray[np.float64], scan: Scan, params: GuidanceParams,
                          column_pitch_m: float | None = None) -> int:
    """Samples across `slope_window_m` at the subframe centres (at least 3); `column_pitch_m`:
    `_column_pitch_m(centres)` if known."""
    if column_pitch_m is None:
        column_pitch_m = _column_pitch_m(centres)
    pitch = column_pitch_m if centres.shape[1] > 1 else math.nan
    elems = scan.request.samples[1]
    if not (math.isfinite(pitch) and pitch > 0.0):
        return max(3, elems // 10)
    return int(min(max(round(params.slope_window_m / (pitch / elems)), 3), elems))


def _slope_refuser(scan: Scan, s: GuidanceState, params: GuidanceParams) -> Refuse:
    """The slope refusal for windows of adaptive scanning's rasters, from their mean levels."""
    def refuse(levels: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_] | None:
        steep = _steep(levels, scan, params, reference=s.slope_reference_fs)
        return None if steep is None else steep[0]
    return refuse


def _low(params: GuidanceParams, alt_m: float) -> bool:
    """True below the altitude where the low-altitude figure of merit and rule take over."""
    return params.low_alt_m > 0.0 and alt_m <= params.low_alt_m


def _score(scan: Scan, params: GuidanceParams, alt_m: float | None = None) -> npt.NDArray[np.float64]:
    raw = np.asarray(scan.subframes)
    kind = params.fom
    if alt_m is not None and _low(params, alt_m) and params.fom_low != "same":
        kind = params.fom_low
    # the samples are finite (the scan passed `_scan_problem`): the figures of merit need not look again,
    # except at shapes they refuse (then they say why)
    if kind == "digital" and raw.dtype == np.float32 and raw.flags.c_contiguous and raw.ndim == 4 and raw.size:
        # from the float32 samples: its first subtraction takes them to float64, the copy's numbers
        fom = _digital_foms(raw, params.normalized_fom)
    else:
        if raw.dtype == np.float64 or not raw.flags.c_contiguous:
            values = np.asarray(raw, dtype=np.float64)
        else:  # the float64 copy in a work array (a fresh one costs more than the scoring)
            values = work_f64("guidance.samples", raw.shape)
            np.copyto(values, raw, casting="unsafe")
        if kind == "lab":
            fom = lab_ratings(values, params.lab) if values.size == 0 else _lab_ratings(values, params.lab)
        elif kind == "gradient":
            fom = (gradient_contrast(values) if values.ndim != 4 or min(values.shape[2:]) < 2
                   else _gradient_contrast(values))
        else:
            fom = (digital_foms(values, normalized=params.normalized_fom) if values.ndim != 4 or values.size == 0
                   else _digital_foms(values, params.normalized_fom))
    if np.isnan(fom).any() or not np.isfinite(fom).any():
        raise InputError("no subframe could be scored")
    return np.asarray(fom, dtype=np.float64)


def _divert_factor(points: npt.NDArray[np.float64], s: GuidanceState, pred: ImpactPrediction, pitch_m: float,
                   params: GuidanceParams) -> npt.NDArray[np.float64]:
    """1 + divert_weight x (distance from the drift point in subframe pitches), for points (..., 2)."""
    _, base = _drift(s, pred, params)
    d = np.hypot(points[..., 0] - base[0], points[..., 1] - base[1])
    out: npt.NDArray[np.float64] = 1.0 + params.divert_weight * np.nan_to_num(d, nan=0.0) / max(pitch_m, 1e-6)
    return out


def _spot_choice(s: GuidanceState, scan: Scan, pose: CameraPose, ground_z: float, pred: ImpactPrediction,
                 params: GuidanceParams, window_fraction: float = 0.0, distinct_ratio: float = 0.0,
                 max_level: float = 0.0, judge: FootprintJudge | None = None, cyc: _Cycle | None = None,
                 ) -> tuple[tuple[float, float], tuple[int, int], float] | None:
    """The best-scoring reachable window of the scan: (ground point, subframe holding it, score).

    The window is `spot_window_m` wide, or `window_fraction` of the scan's
    width if that is more (the survey's). With `distinct_ratio`, the best window counts only if
    its score is at most that fraction of the median window's; with `max_level`, no
    window brighter than that many times the median window's counts. With `judge`, the
    windows are scored by the true clearance at their ground points instead of by the
    image. None: no window can be placed or reached, none is distinct enough, or none
    beats the current site by the hysteresis margin (the site is then kept).
    """
    req = scan.request
    width_m = scan_ground_width_m(pose, req, ground_z)
    if width_m is None:
        return None
    across = req.grid[1] * req.samples[1]
    window_m = max(params.spot_window_m, window_fraction * width_m)
    win = window_samples_for(window_m, width_m, across)
    if win >= min(req.grid[0] * req.samples[0], across):
        return None
    sm = _spot_map(scan.subframes, req, win, finite=True)  # the scan passed `_scan_problem`
    sample_m = width_m / across
    ground = rays_to_ground_grid(pose, sm.center_tan[0, :, 0], sm.center_tan[:, 0, 1], ground_z)
    if judge is not None:
        # the ground's truth in place of the image: 1 - clearance / 3 m, then the texture orders the clear ones
        clear = np.minimum(np.nan_to_num(np.asarray(judge(ground), dtype=np.float64), nan=0.0), 3.0)
        score = 1.0 - clear / 3.0 + 0.01 * relative_texture(sm)
    else:
        score = sm.score
        if params.spot_score == "shadow":
            clearance = shadow_clearance(scan.subframes, sample_m)
            score = shadow_score(clearance, sm, params.shadow_cap_m)
        elif params.spot_score == "relief":
            toward_sun = _sun_in_mosaic(pose, req, ground_z, params)
            if toward_sun is None:
                return None
            heights = relief_heights(scan.subframes, sample_m, toward_sun, params.sun_elevation_deg,
                                     params.relief_level_m, params.relief_highpass_m)
            score = relief_score(heights, sm, max(1, int(round(RELIEF_FOOTPRINT_M / sample_m))))
    if params.divert_weight > 0.0:
        score = np.asarray(score * _divert_factor(ground, s, pred, width_m / req.grid[1], params))
    base = np.isfinite(ground[..., 0])  # the windows seen, inside the bound, not too bright: all but the reach
    inside = _inside_bound(ground, s, params)
    if inside is not None and inside.any():
        base &= inside
    if max_level > 0.0:
        level = np.asarray(sm.level, dtype=np.float64)
        base &= level <= max_level * median(level)
    steep = _steep(np.asarray(sm.level, dtype=np.float64), scan, params, reference=s.slope_reference_fs)
    k: tuple[np.intp, ...] | None = None
    near_site = False
    if s.site_ne_m is not None:
        d = np.hypot(ground[..., 0] - s.site_ne_m[0], ground[..., 1] - s.site_ne_m[1])
        seen = np.where(np.isnan(d), np.inf, d)  # np.nan_to_num(d, nan=np.inf) wherever a distance is finite
        k = np.unravel_index(int(np.argmin(seen)), d.shape)
        if not float(seen[k]) < _BIGGEST:  # none finite: nan_to_num's order of the rest
            seen = np.nan_to_num(d, nan=np.inf)
            k = np.unravel_index(int(np.argmin(seen)), d.shape)
        near_site = float(seen[k]) <= 0.5 * window_m
    reach = _Reach(s, pred, params, 0.25 * window_m) if params.reachability else None
    found = _best_allowed(np.asarray(score, dtype=np.float64), base, None if steep is None else steep[0], reach,
                          ground, k)
    flat, unsteep, allowed_k = found
    if steep is not None and unsteep:
        # too steep along the sun: refused (none refused when every allowed window would be)
        _slope_event(cyc, steep[0] & np.isfinite(ground[..., 0]), steep[1], "windows", params)
    current: float | None = None
    if k is not None:
        still = not params.reachability or allowed_k
        if near_site and still:
            current = float(score[k])
        if steep is not None and bool(steep[0][k]) and unsteep:
            current = None  # the site is too steep: any allowed window may take over
    if flat is None:
        return None
    pick = (flat // score.shape[1], flat % score.shape[1])
    if current is not None and math.isfinite(current) and not score[pick] < current * (1.0 - params.hysteresis_margin):
        return None  # the hysteresis of `best_spot`: the current site is kept
    if distinct_ratio > 0.0:
        finite = np.asarray(score)[np.isfinite(score)]
        if finite.size == 0 or not float(score[pick]) <= distinct_ratio * median(finite):
            return None
    uv = sm.center_tan[pick]
    return ((float(ground[pick][0]), float(ground[pick][1])), subframe_at_tan(req, (float(uv[0]), float(uv[1]))),
            float(score[pick]))


_BIGGEST = float(np.finfo(np.float64).max)

_PROBES = (1, 8, 64)
"""How many of the best windows `_best_allowed` asks the reach of, in turn, before it works out the reach of all."""


def _best_allowed(score: npt.NDArray[np.float64], base: npt.NDArray[np.bool_], steep: npt.NDArray[np.bool_] | None,
                  reach: _Reach | None, ground: npt.NDArray[np.float64], k: tuple[np.intp, ...] | None,
                  ) -> tuple[int | None, bool, bool]:
    """The lowest-scoring allowed window (flat index, the first of equal ones; None if none), whether a window
    that is not too steep is allowed (then the steep ones are refused), and whether window `k` is allowed.

    Allowed: in `base`, reachable (`reach`; None: all are) and, when some allowed window is not too steep,
    not too steep. The reach is asked of the best windows first: when one of them is reachable, that is
    the answer, the same as from the reach of every window (each window's reach is its own), for the
    plans of the headings next to those windows only.
    """
    sc = score.ravel()
    kflat = None if k is None else int(np.ravel_multi_index(k, score.shape))
    pts = ground.reshape(-1, 2)
    if reach is not None:
        cand = base if steep is None else base & ~steep
        cand = cand.ravel() & np.isfinite(sc)
        count = int(np.count_nonzero(cand))
        if count:
            masked = np.where(cand, sc, np.inf)
            for size in _PROBES:  # the best window alone, then the best few, by score, then index: argmin's order
                if size == 1:
                    probe = np.array([int(np.argmin(masked))])
                    strict = math.inf
                elif count <= size:
                    probe = np.flatnonzero(cand)
                    strict = math.inf  # every candidate is asked
                else:
                    probe = np.argpartition(masked, size - 1)[:size]
                    strict = float(masked[probe].max())  # any candidate left out scores at least this
                if size > 1:
                    probe = probe[np.lexsort((probe, masked[probe]))]
                ok = reach.mask(pts[probe if kflat is None else np.concatenate((probe, [kflat]))])
                hits = np.flatnonzero(ok[:probe.size])
                if hits.size:
                    flat = int(probe[hits[0]])
                    if not float(sc[flat]) < strict:
                        break  # a candidate left out may score the same and come first
                    allowed_k = False
                    if kflat is not None:
                        allowed_k = bool(base.flat[kflat]) and bool(ok[-1])
                        if steep is not None:
                            allowed_k = allowed_k and not bool(steep.flat[kflat])
                    return flat, steep is not None, allowed_k
                if count <= size:
                    break  # every candidate asked, none reachable
        allowed = base & reach.mask(ground)
    else:
        allowed = base.copy()
    unsteep = steep is not None and bool((allowed & ~steep).any())
    if steep is not None and unsteep:
        allowed &= ~steep
    ok_all = allowed.ravel() & np.isfinite(sc)
    flat_best = int(np.argmin(np.where(ok_all, sc, np.inf))) if ok_all.any() else None
    return flat_best, unsteep, kflat is not None and bool(allowed.flat[kflat])


def _sun_in_mosaic(pose: CameraPose, request: ScanRequest, ground_z: float,
                   params: GuidanceParams) -> tuple[float, float] | None:
    """The direction toward the sun on the ground, in the scan mosaic (x along the elements, y down the lines).

    From the ground points of the mosaic's centre and of a step along each of its
    axes: the 2 x 2 map from mosaic to ground, inverted. None if a ray misses the ground.
    """
    cu, cv = request.center_tan
    step = 0.01 * request.half_width_tan
    g = rays_to_ground(pose, np.array([[cu, cv], [cu + step, cv], [cu, cv + step]]), ground_z)
    if not np.isfinite(g).all():
        return None
    jac = np.column_stack([g[1] - g[0], g[2] - g[0]])  # (north, east) per unit step along x and y
    az = math.radians(params.sun_azimuth_deg)
    try:
        xy = np.linalg.solve(jac, np.array([math.cos(az), math.sin(az)]))
    except np.linalg.LinAlgError:
        return None
    return float(xy[0]), float(xy[1])


def _scan_bounds(pose: CameraPose, request: ScanRequest, ground_z: float) -> tuple[float, float, float, float] | None:
    """The north/east box of the ground a scan covers, or None if a corner ray misses the ground."""
    corners = footprints(pose, request, ground_z).reshape(-1, 2)
    if not np.isfinite(corners).all():
        return None
    return (float(corners[:, 0].min()), float(corners[:, 0].max()),
            float(corners[:, 1].min()), float(corners[:, 1].max()))


def _near_site(centres: npt.NDArray[np.float64], s: GuidanceState,
               params: GuidanceParams) -> npt.NDArray[np.bool_] | None:
    """Which subframe sites lie within `site_step_max` pitches of the current site (None: no limit)."""
    if params.site_step_max <= 0.0 or s.site_ne_m is None:
        return None
    rows, cols = centres.shape[:2]
    steps = []
    if cols > 1:
        steps.append(np.hypot(*np.diff(centres, axis=1).reshape(-1, 2).T))
    if rows > 1:
        steps.append(np.hypot(*np.diff(centres, axis=0).reshape(-1, 2).T))
    pitch = _nanmedian(np.concatenate(steps)) if steps else math.nan
    if not math.isfinite(pitch):
        return None
    d = np.hypot(centres[..., 0] - s.site_ne_m[0], centres[..., 1] - s.site_ne_m[1])
    near: npt.NDArray[np.bool_] = np.nan_to_num(d, nan=np.inf) <= params.site_step_max * pitch * (1 + 1e-9)
    return near


def _inside_bound(centres: npt.NDArray[np.float64], s: GuidanceState,
                  params: GuidanceParams) -> npt.NDArray[np.bool_] | None:
    """Which subframe sites lie inside the site bound, or None when there is no bound."""
    if params.site_bound == "none" or s.site_bound_ne_m is None:
        return None
    n0, n1, e0, e1 = s.site_bound_ne_m
    n = centres[..., 0]
    e = centres[..., 1]
    inside: npt.NDArray[np.bool_] = (n >= n0) & (n <= n1) & (e >= e0) & (e <= e1)  # NaN: outside
    return inside


def _best_inside(fom: npt.NDArray[np.float64], inside: npt.NDArray[np.bool_], current: tuple[int, int] | None,
                 centres: npt.NDArray[np.float64], pred: ImpactPrediction) -> tuple[int, int]:
    """The lowest-scoring subframe inside the bound; none inside: the current site, else the one nearest the PIP."""
    if inside.any():
        return choose(np.where(inside, fom, np.inf), "min")
    if current is not None:
        return current
    d = np.hypot(centres[..., 0] - pred.impact_ne_m[0], centres[..., 1] - pred.impact_ne_m[1])
    return choose(np.nan_to_num(d, nan=np.inf), "min")


def _subframe_choice(s: GuidanceState, choice_fom: npt.NDArray[np.float64], current: tuple[int, int] | None,
                     centres: npt.NDArray[np.float64],
                     refused_mask: npt.NDArray[np.bool_] | None, rule: str, holding: bool, pred: ImpactPrediction,
                     params: GuidanceParams) -> tuple[tuple[int, int], bool]:
    """The subframe the rule chooses (reach, slope, bound, step and hold applied), and whether no subframe
    is near the site (then the site is kept)."""
    if params.divert_weight > 0.0 and np.isfinite(centres).all():
        choice_fom = choice_fom * _divert_factor(centres, s, pred, _column_pitch_m(centres) or 1.0, params)
    unrefused = choice_fom
    if refused_mask is not None:
        # too steep along the sun: worse than any other subframe, in order of their scores
        finite = np.isfinite(choice_fom)
        worst = float(np.max(np.abs(choice_fom[finite]))) if finite.any() else 1.0
        choice_fom = np.where(refused_mask, 2.0 * worst + 1.0 + choice_fom, choice_fom)
    # a rule over rows and columns must not let a refused subframe spoil its row and column: it chooses
    # on the scores as they are, and a refused choice gives way to the lowest other subframe
    idx = choose(choice_fom if rule == "min" else unrefused, rule, current, params.hysteresis_margin)
    if refused_mask is not None and refused_mask[idx]:
        idx = choose(choice_fom, "min", current, params.hysteresis_margin)
    inside = _inside_bound(centres, s, params)
    if inside is not None and not inside[idx]:
        idx = _best_inside(choice_fom, inside, current, centres, pred)
    near = _near_site(centres, s, params)
    keep = near is not None and not bool(near.any())
    if near is not None and near.any() and not near[idx]:
        idx = _best_inside(choice_fom, near, current, centres, pred)
    if holding and current is not None:
        idx = current
    return idx, keep


def _decide(s: GuidanceState, cyc: _Cycle, scan: Scan, vehicle: VehicleState, pose_now: CameraPose,
            ground_z: float, pred: ImpactPrediction, params: GuidanceParams,
            judge: FootprintJudge | None = None) -> tuple[GuidanceState, Mode, str]:
    """Use a scan that passed its checks: score, choose, map, plan, and place the next scan.

    Returns the state, the mode to go to (TRACK with a site, else ACQUIRE) and why.
    """
    fom = _score(scan, params, altitude_m(vehicle))
    pose_exp = _exposure_pose(scan, s)
    centres = footprint_centers(pose_exp, scan.request, ground_z)
    current = s.outstanding_site_index if s.site_ne_m is not None else None
    holding = s.site_ne_m is not None and params.hold_alt_m > 0.0 and altitude_m(vehicle) <= params.hold_alt_m
    survey = params.survey_window_fraction > 0.0 and s.site_ne_m is None
    spot = (params.spot_alt_m > 0.0 and altitude_m(vehicle) <= params.spot_alt_m and s.site_ne_m is not None
            and not holding)
    fine = params.adaptive_scan and bool(scan.extra_subframes) and s.site_ne_m is not None and not holding
    # below the spot altitude (and on fine rasters) a window's choice, or the site kept, replaces the
    # subframe's: of the subframe choice only which subframe is current (kept with the site) counts then
    by_window = spot or fine
    pitch = _column_pitch_m(centres)  # asked by the reach and the slope window
    choice_fom = fom
    if params.reachability and s.site_ne_m is not None and by_window:
        if current is not None:
            any_reach, at_current = reachable_at(s, centres, pred, params, current, pitch)
            if any_reach and not at_current:
                current = None
    elif params.reachability and s.site_ne_m is not None:
        reach = reachable(s, centres, pred, params)
        if reach.any():
            # unreachable subframes cannot win: worse than any reachable one, in order of their scores
            worst = float(np.nanmax(np.where(np.isfinite(fom), fom, np.nan))) if np.isfinite(fom).any() else 1.0
            choice_fom = np.where(reach, fom, 2.0 * abs(worst) + 1.0 + fom)
            choice_fom = np.where(np.isfinite(choice_fom), choice_fom, np.inf)
            if current is not None and not reach[current]:
                current = None
    if s.slope_reference_fs is None and _slope_threshold_deg(params) is not None:
        try:  # the first scan's median: the widest view of the level ground, kept for the landing
            s = _evolve(s, slope_reference_fs=level_reference(scan.subframes))
        except InputError:
            pass
    steep = _steep(None, scan, params, _slope_window_samples(centres, scan, params, pitch), s.slope_reference_fs)
    refused_mask = steep[0] if steep is not None and steep[0].any() and not steep[0].all() else None
    if steep is not None and refused_mask is not None:
        if current is not None and refused_mask[current]:
            current = None
        _slope_event(cyc, refused_mask, steep[1], "subframes", params)
    rule = params.rule_low if _low(params, altitude_m(vehicle)) and params.rule_low != "same" else params.rule
    if params.site_bound == "first-scan" and s.site_bound_ne_m is None:
        s = _evolve(s, site_bound_ne_m=_scan_bounds(pose_exp, scan.request, ground_z))
    keep = False
    kept_idx = current if current is not None else (params.grid[0] // 2, params.grid[1] // 2)
    # the subframe the rule chooses, worked out only where a window's choice does not replace it (below the
    # spot altitude the site kept does; the survey's window may, so it waits for the window)
    idx = kept_idx
    if not (survey or spot or fine):
        idx, keep = _subframe_choice(s, choice_fom, current, centres, refused_mask, rule, holding, pred, params)
    cyc.foms = tuple(tuple(float(x) for x in row) for row in fom)
    # the counts of an accepted scan: set with the site below (nothing in between reads them)
    accepted = {"scans_accepted": s.scans_accepted + 1, "last_scan_t_us": scan.t_exposure_us,
                "decisions": s.decisions + 1}
    cand = (float(centres[idx][0]), float(centres[idx][1]))
    if survey or spot or fine:
        if fine:  # adaptive scanning: the footprints judged on the fine rasters
            got = fine_choice(s, scan, pose_exp, ground_z, pred, params, _slope_refuser(scan, s, params))
        elif survey:
            got = _spot_choice(s, scan, pose_exp, ground_z, pred, params, params.survey_window_fraction,
                               params.survey_distinct_ratio, params.survey_max_level, cyc=cyc)
        else:
            got = _spot_choice(s, scan, pose_exp, ground_z, pred, params, judge=judge, cyc=cyc)
        if got is not None:
            cand, idx, _ = got
        elif s.site_ne_m is not None:
            cand, idx = s.site_ne_m, kept_idx  # nothing reachable beats it: keep the site
        else:  # no window of the survey: the subframe the rule chooses
            idx, _ = _subframe_choice(s, choice_fom, current, centres, refused_mask, rule, holding, pred, params)
            cand = (float(centres[idx][0]), float(centres[idx][1]))
        keep = False
    if (keep or holding) and s.site_ne_m is not None:
        # no subframe near the site, or below the hold altitude: keep it (and look at it again next cycle)
        cand, idx = s.site_ne_m, kept_idx
    alt = altitude_m(vehicle)
    if math.isfinite(cand[0]) and math.isfinite(cand[1]) and s.site_ne_m is not None:
        over = _over_budget(s, cand, pred, params)
        if over is not None:
            cyc.event("budget", f"site change refused: {over[0]:.2f} kg of steering propellant "
                                f"estimated, budget {over[1]:.2f} kg", estimated_kg=over[0], budget_kg=over[1],
                      site_n_m=cand[0], site_e_m=cand[1])
            cand, idx = s.site_ne_m, kept_idx
    refused: str | None = None
    if not (math.isfinite(cand[0]) and math.isfinite(cand[1])):
        refused = "its centre ray misses the ground"
    elif not params.point_gimbal and not _off_axis_ok(ground_to_tan(pose_now, cand[0], cand[1], ground_z), params):
        refused = "outside the total field of view"
    flat = [float(x) for x in fom.ravel()]
    if refused is None:
        s = _evolve(s, site_index=idx, site_ne_m=cand, **accepted)
        cyc.chosen = idx
        anchor: tuple[int, int] | None = idx if params.scan_placement == "anchor" and not keep else None
    else:
        cyc.event("site_refused", f"subframe {idx} refused: {refused}", index=idx, reason=refused,
                  site_n_m=cand[0], site_e_m=cand[1])
        s = _evolve(s, sites_refused=s.sites_refused + 1, **accepted)
        anchor = None
    s = _steer(s, cyc, pred, params)
    if refused is None:
        plan = s.plan
        v0 = plan.v0_ne_mps if plan is not None else (0.0, 0.0)
        cyc.event(
            "decision",
            f"alt {alt:.0f} m: site {idx[0]},{idx[1]} at N {cand[0]:.1f} E {cand[1]:.1f}, "
            f"bias {math.hypot(*v0):.1f} m/s",
            alt_m=alt, index=idx, site_n_m=cand[0], site_e_m=cand[1], foms=tuple(flat),
            fom_kind=params.fom_low if _low(params, alt) and params.fom_low != "same" else params.fom,
            rule=rule, pip_n_m=pred.impact_ne_m[0], pip_e_m=pred.impact_ne_m[1],
            time_to_go_s=pred.time_to_go_s, bias_n_mps=v0[0], bias_e_mps=v0[1],
            limited_by=plan.limited_by if plan is not None else None, request_id=scan.request.request_id,
            centres_ne_m=tuple(float(x) for x in centres.ravel()),
            steering_kg_est=extra_propellant_kg(s.extra_dv_mps, params),
        )
    if params.adaptive_scan and s.site_ne_m is not None:  # where the next fine rasters go
        s = _evolve(s, fine_candidates_ne_m=fine_candidates(s, scan, pose_exp, ground_z, pred, params,
                                                            _slope_refuser(scan, s, params)))
    if s.site_ne_m is not None:
        s = _place_request(s, cyc, vehicle, pose_now, ground_z, s.site_ne_m, anchor, True, params)
        return s, Mode.TRACK, "site chosen"
    s = _place_request(s, cyc, vehicle, pose_now, ground_z, pred.impact_ne_m, None, False, params)
    return s, Mode.ACQUIRE, "no site yet"
