"""The guidance step's fast paths of its fourth round give what they shortcut, to the bit (45c3e29).

Each is compared, over seeded random inputs and the cases it handles specially, with the computation it
replaced, restated here as it was (the same operations in the same order), or with the public function
it stands in for: the lazy reach (`_Reach`, each heading's plan flown only next to a point asked about)
with the eager mask of every heading; `reachable_at` with the whole `reachable`; the best-first window
choice (`site._best_allowed`) with the mask of every window's reach; `slope.steep_footprints` (arcsin
only near the limit) with `too_steep(footprint_slopes_deg(...))`; the level reference's faster order
with numpy's mean when its sums are exact, and numpy's mean where they are not; `workspace.median` with
`np.median`; window rays as a grid and the rays of a few points on floats with the rays of numpy; the
texture and level sums of a pair in one pass with the sums row by row; and the smaller cuts (the
digital and texture figures of merit, subframe offsets, `ground_to_tan`'s bound, `pitch_yaw_quat`, the
prediction's RK4 step, `_evolve`, the cached camera matrix). Floats are compared as their bit patterns
(a `same bits` claim), masks and indices exactly.

Two inputs on which `workspace.median` is not `np.median` to the bit are pinned as strict xfails: a
middle value of -0.0 (numpy's mean gives +0.0) and an even count of float32 values (numpy's mean is
taken in float32). Neither reaches the guidance: it asks medians of float64 only and compares them
with > 0 or as a product's bound, where a zero's sign does not count.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from avgs_fsw.core import contrast, geometry, planning, site, slope, spot, texture, workspace
from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.geometry import CameraPose
from avgs_fsw.core.guidance_types import GuidanceParams, GuidanceState, Mode
from avgs_fsw.core.impact import ImpactPrediction, _rk4_step, predict_impact, throttle_law
from avgs_fsw.core.planning import achieved_displacements
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q, matrix_to_quat, quat_multiply, quat_to_matrix
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.core.scanning import pitch_yaw_quat
from avgs_fsw.errors import InputError

F64 = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]
CONTOUR = DescentContour()
PARAMS = GuidanceParams()


def _bits(a: npt.ArrayLike) -> npt.NDArray[np.uint64]:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    out: npt.NDArray[np.uint64] = arr.view(np.uint64)
    return out


def assert_same_bits(got: npt.ArrayLike, want: npt.ArrayLike) -> None:
    g, w = np.asarray(got), np.asarray(want)
    assert g.shape == w.shape
    assert g.dtype == w.dtype == np.float64
    assert np.array_equal(_bits(g), _bits(w)), np.flatnonzero(_bits(g) != _bits(w))[:5]


def assert_same_mask(got: npt.ArrayLike, want: npt.ArrayLike) -> None:
    g, w = np.asarray(got), np.asarray(want)
    assert g.dtype == w.dtype == np.bool_
    assert g.shape == w.shape
    assert np.array_equal(g, w), np.flatnonzero(g != w)[:5]


def _float_bits(x: float) -> int:
    return int(np.float64(x).view(np.uint64))


# --- the reach -------------------------------------------------------------------------------------------

CYCLES = {  # altitude (m), lateral velocity (m/s), applied bias (m/s)
    "high": (500.0, (3.0, 1.0), (0.0, 8.0)),
    "spot": (100.0, (2.0, -1.0), (1.0, -2.0)),
    "low": (40.0, (0.0, 0.0), (-3.0, 0.5)),
    "short": (20.0, (1.0, 1.0), (0.0, 0.0)),  # a little over min_time_to_go_s left
    "no-time": (17.0, (1.0, 1.0), (0.5, 0.0)),  # under min_time_to_go_s: the distance alone
    "on-cv": (15.0, (1.0, 1.0), (0.5, 0.0)),  # at the constant-velocity altitude: nothing left to fly
}


def _cycle(name: str) -> tuple[GuidanceState, ImpactPrediction]:
    alt, (vn, ve), bias = CYCLES[name]
    pred = predict_impact((0.0, 0.0, -alt), (vn, ve, CONTOUR.reference_speed_mps(alt)), alt, CONTOUR,
                          keep_path=True)
    return GuidanceState(bias_est_ne_mps=bias), pred


def _cap(pred: ImpactPrediction, params: GuidanceParams) -> float:
    return min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * max(pred.time_to_cv_s, 0.0))


def _eager_reach_mask(s: GuidanceState, points_ne_m: npt.ArrayLike, pred: ImpactPrediction, params: GuidanceParams,
                      tolerance_m: float, directions: int = 16) -> Mask:
    """`planning.reach_mask` before 45c3e29: every heading's plan flown."""
    pts = np.asarray(points_ne_m, dtype=np.float64)
    t_go = pred.time_to_cv_s
    free, base = planning._drift_from(s.bias_est_ne_mps, pred, params)
    dn, de = pts[..., 0] - base[0], pts[..., 1] - base[1]
    dist = np.hypot(dn, de)
    cap = _cap(pred, params)
    if cap <= 0.0 or t_go <= params.steering.min_time_to_go_s:
        out0: Mask = np.nan_to_num(dist, nan=np.inf) <= tolerance_m
        return out0
    angles = np.arange(directions + 1) * (2.0 * math.pi / directions)
    along = np.empty(directions + 1)
    heads = [(math.cos(a), math.sin(a)) for a in angles[:-1]]
    gots = achieved_displacements(s.bias_est_ne_mps, [(u[0] * cap, u[1] * cap) for u in heads], t_go, pred, params)
    for k, (u, got) in enumerate(zip(heads, gots, strict=True)):
        along[k] = max((got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1], 0.0)
    along[-1] = along[0]
    reach = np.interp(np.mod(np.arctan2(de, dn), 2.0 * math.pi), angles, along)
    out: Mask = np.nan_to_num(dist, nan=np.inf) <= reach + tolerance_m
    return out


def _eager_reachable(s: GuidanceState, centres: F64, pred: ImpactPrediction, params: GuidanceParams) -> Mask:
    """`planning.reachable` before 45c3e29: every centre's plan flown."""
    rows, cols = centres.shape[:2]
    short = np.full((rows, cols), np.inf)
    t_go = pred.time_to_cv_s
    free, base = planning._drift_from(s.bias_est_ne_mps, pred, params)
    pitch = planning._column_pitch_m(centres)
    tol = params.reach_tolerance * (pitch if math.isfinite(pitch) else 1.0)
    cap = _cap(pred, params)
    tried: list[tuple[int, int, float, tuple[float, float]]] = []
    for r in range(rows):
        for c in range(cols):
            n, e = float(centres[r, c, 0]), float(centres[r, c, 1])
            if not (math.isfinite(n) and math.isfinite(e)):
                continue
            dn, de = n - base[0], e - base[1]
            dist = math.hypot(dn, de)
            if dist <= tol or cap <= 0.0 or t_go <= params.steering.min_time_to_go_s:
                short[r, c] = dist
                continue
            tried.append((r, c, dist, (dn / dist, de / dist)))
    gots = achieved_displacements(s.bias_est_ne_mps, [(u[0] * cap, u[1] * cap) for *_, u in tried], t_go, pred,
                                  params)
    for (r, c, dist, u), got in zip(tried, gots, strict=True):
        along = (got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1]
        short[r, c] = max(dist - max(along, 0.0), 0.0)
    out = short <= tol
    if not out.any() and np.isfinite(short).any():
        out = short <= float(np.min(short)) + tol
    return out


def _reach_scale(s: GuidanceState, pred: ImpactPrediction) -> float:
    """About the farthest reach of the cycle (m), to spread points across its edge."""
    r = planning._Reach(s, pred, PARAMS, 0.0)
    r._fly(range(16))
    return max(float(r._along.max()), 1.0)


def _points_around(s: GuidanceState, pred: ImpactPrediction, n: int, seed: int) -> F64:
    """Points spread across the edge of the reach, with the ones the reach treats apart: unknown (NaN),
    infinitely far, the drift's landing point itself, points on the headings (exactly at 0, pi/2, pi)
    and one a float step west of heading 0 (north: its angle rounds to 2 pi, the last heading)."""
    rng = np.random.default_rng(seed)
    _, base = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    scale = 1.3 * _reach_scale(s, pred)
    pts = np.array(base) + rng.normal(scale=scale, size=(n, 2))
    pts[rng.random(n) < 0.05, rng.integers(0, 2)] = np.nan
    d = 0.9 * scale
    special = [(base[0], base[1]), (base[0] + d, base[1]), (base[0], base[1] + d), (base[0] - d, base[1]),
               (base[0] + d, float(np.nextafter(base[1], -np.inf))), (math.inf, base[1]), (math.inf, -math.inf),
               (math.nan, math.nan)]
    angles = np.arange(16) * (2.0 * math.pi / 16)
    for a in angles:  # close to every heading, both sides of the reach
        for f in (0.5, 0.99, 1.01, 2.0):
            special.append((base[0] + f * scale / 1.3 * math.cos(a), base[1] + f * scale / 1.3 * math.sin(a)))
    return np.concatenate([pts, np.array(special)])


@pytest.mark.parametrize("name", list(CYCLES))
def test_the_lazy_reach_is_the_mask_of_every_heading(name: str) -> None:
    s, pred = _cycle(name)
    pts = _points_around(s, pred, 400, seed=len(name))
    for tol in (0.0, 2.0, 7.5):
        want = _eager_reach_mask(s, pts, pred, PARAMS, tol)
        assert_same_mask(planning.reach_mask(s, pts, pred, PARAMS, tolerance_m=tol), want)
        assert_same_mask(planning._Reach(s, pred, PARAMS, tol).mask(pts), want)
        if name not in ("no-time", "on-cv"):
            assert want.any() and not want.all()  # the points straddle the edge: the test can tell
    # other shapes: a grid of windows, one point, none
    grid = pts[:399].reshape(21, 19, 2)
    assert_same_mask(planning._Reach(s, pred, PARAMS, 2.0).mask(grid), _eager_reach_mask(s, grid, pred, PARAMS, 2.0))
    one = pts[-9]
    assert_same_mask(planning._Reach(s, pred, PARAMS, 2.0).mask(one), _eager_reach_mask(s, one, pred, PARAMS, 2.0))
    none = np.empty((0, 2))
    assert_same_mask(planning._Reach(s, pred, PARAMS, 2.0).mask(none), _eager_reach_mask(s, none, pred, PARAMS, 2.0))


@pytest.mark.parametrize("name", ["high", "spot", "low"])
def test_a_points_reach_does_not_depend_on_what_else_is_asked(name: str) -> None:
    """One `_Reach` asked point by point, in a random order and in random batches, gives each point its
    eager answer; a single point flies at most its two neighbouring headings."""
    s, pred = _cycle(name)
    pts = _points_around(s, pred, 150, seed=7)
    want = _eager_reach_mask(s, pts, pred, PARAMS, 2.0)
    rng = np.random.default_rng(3)
    reach = planning._Reach(s, pred, PARAMS, 2.0)
    got = np.zeros(len(pts), dtype=np.bool_)
    order = rng.permutation(len(pts))
    for batch in np.array_split(order, 25):
        got[batch] = reach.mask(pts[batch])
    assert_same_mask(got, want)
    for i in rng.choice(150, 20, replace=False):  # the random points, asked alone
        alone = planning._Reach(s, pred, PARAMS, 2.0)
        assert bool(alone.mask(pts[i])) == bool(want[i])
        assert sum(alone._flown) <= 2


@pytest.mark.parametrize("name", ["spot", "no-time"])
@pytest.mark.parametrize("tol", [math.inf, float(np.finfo(np.float64).max), 1e300])
def test_the_reach_at_the_largest_tolerances_is_nan_to_nums(name: str, tol: float) -> None:
    """Distances unknown (NaN) or infinite against a tolerance at or past the largest float: the old
    mask's nan_to_num (NaN -> inf -> the largest float) decides, as `_within` restates."""
    s, pred = _cycle(name)
    _, base = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    pts = np.array([[math.nan, 0.0], [math.inf, base[1]], [-math.inf, math.inf], [base[0] + 1.0, base[1]],
                    [1e308, -1e308]])
    want = _eager_reach_mask(s, pts, pred, PARAMS, tol)
    assert_same_mask(planning._Reach(s, pred, PARAMS, tol).mask(pts), want)


def _outward(base: tuple[float, float], d: float, axis: int,
             sign: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """A point about `d` from `base` along north or east (`sign` the way), and the nearest float beyond it
    whose distance from `base`, as the reach works it out, is larger."""
    def at(x: float) -> tuple[float, float]:
        return (x, base[1]) if axis == 0 else (base[0], x)

    def dist(p: tuple[float, float]) -> float:
        return float(np.hypot(p[0] - base[0], p[1] - base[1]))

    x = base[axis] + sign * d
    y = x
    while dist(at(y)) <= dist(at(x)):
        y = float(np.nextafter(y, sign * math.inf))
    return at(x), at(y)


def _tolerance_to(edge_m: float, reach_m: float) -> float:
    """A tolerance t with reach + t exactly `edge_m`, as the mask adds them."""
    t = edge_m - reach_m
    for _ in range(100):
        if reach_m + t == edge_m:
            return t
        t = float(np.nextafter(t, math.inf if reach_m + t < edge_m else -math.inf))
    raise AssertionError(f"no tolerance takes {reach_m} to {edge_m}")


@pytest.mark.parametrize("name", list(CYCLES))
def test_points_exactly_at_the_edge_of_the_reach(name: str) -> None:
    """On headings 0, pi/2 and pi (angles the reach meets exactly), the tolerance set so that a point is
    at exactly the reach plus the tolerance: that point is in reach (`<=`), the next float out is not."""
    s, pred = _cycle(name)
    r = planning._Reach(s, pred, PARAMS, 0.0)
    r._fly(range(16))
    _, base = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    for k, axis, sign in ((0, 0, 1.0), (4, 1, 1.0), (8, 0, -1.0)):
        p, beyond = _outward(base, float(r._along[k]) + 3.0, axis, sign)
        dist = float(np.hypot(p[0] - base[0], p[1] - base[1]))
        tol = dist if r._trivial else _tolerance_to(dist, float(r._along[k]))
        want = _eager_reach_mask(s, [p, beyond], pred, PARAMS, tol)
        assert want.tolist() == [True, False], k
        assert_same_mask(planning._Reach(s, pred, PARAMS, tol).mask([p, beyond]), want)
        assert bool(planning._Reach(s, pred, PARAMS, tol).mask(p))


def _centres_near(s: GuidanceState, pred: ImpactPrediction, rng: np.random.Generator, pitch_m: float,
                  shift_m: tuple[float, float]) -> F64:
    _, base = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    i, j = np.meshgrid(np.arange(3) - 1.0, np.arange(3) - 1.0, indexing="ij")
    c = np.stack([base[0] + shift_m[0] + pitch_m * i, base[1] + shift_m[1] + pitch_m * j], axis=-1)
    out: F64 = c + rng.normal(scale=0.05 * pitch_m, size=c.shape)
    return out


@pytest.mark.parametrize("name", ["high", "spot", "low", "no-time", "on-cv"])
def test_reachable_at_is_the_whole_reachable(name: str) -> None:
    """(`reachable(...).any()`, `reachable(...)[cell]`) of every cell, and `reachable` itself, against the
    eager loop: centres in reach, out of it (the nearest misses then), partly unknown, all unknown."""
    s, pred = _cycle(name)
    scale = _reach_scale(s, pred)
    rng = np.random.default_rng(11)
    seen: set[tuple[bool, bool]] = set()
    for trial in range(12):
        pitch = scale * rng.uniform(0.2, 1.2)
        shift = tuple(rng.normal(scale=scale * (0.3 + 0.4 * trial), size=2).tolist())
        centres = _centres_near(s, pred, rng, pitch, (shift[0], shift[1]))
        if trial % 4 == 3:
            centres[rng.integers(0, 3), rng.integers(0, 3)] = np.nan
        if trial == 11:
            centres[:] = np.nan
        want = _eager_reachable(s, centres, pred, PARAMS)
        assert_same_mask(planning.reachable(s, centres, pred, PARAMS), want)
        for cell in [(r, c) for r in range(3) for c in range(3)]:
            got = planning.reachable_at(s, centres, pred, PARAMS, cell)
            assert got == (bool(want.any()), bool(want[cell])), (trial, cell)
            seen.add(got)
            with_pitch = planning.reachable_at(s, centres, pred, PARAMS, cell, planning._column_pitch_m(centres))
            assert with_pitch == got
    if name not in ("no-time", "on-cv"):
        assert seen >= {(True, True), (True, False)}


@pytest.mark.parametrize("name", ["spot", "low", "no-time"])
def test_reachable_at_with_a_centre_exactly_at_the_tolerance(name: str) -> None:
    """A column of three centres (tolerance 0.25 m): the cell asked about, at exactly the tolerance from
    the drift's landing point, is in reach (`<=`) and answered so before the nearer centre in reach is."""
    s, pred = _cycle(name)
    _, base = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    tol = planning._reach_tolerance(np.zeros((3, 1, 2)), PARAMS)
    assert tol == 0.25
    edge = (base[0] + tol, base[1])
    assert float(np.hypot(edge[0] - base[0], edge[1] - base[1])) == tol  # a quarter: a whole number of float steps
    centres = np.array([[edge], [(base[0] - 0.1, base[1])], [(base[0] + 400.0, base[1] + 400.0)]])
    want = _eager_reachable(s, centres, pred, PARAMS)
    assert want.tolist() == [[True], [True], [False]]
    for cell in ((0, 0), (1, 0), (2, 0)):
        assert planning.reachable_at(s, centres, pred, PARAMS, cell) == (True, bool(want[cell]))


def _old_window_choice(score: F64, base: Mask, steep: Mask | None, reach: Mask | None,
                       kflat: int | None) -> tuple[int | None, bool, bool]:
    """The window choice of `site._spot_choice` before 45c3e29 (hysteresis apart): the reach of every
    window, the steep ones refused when some allowed window is not, `best_spot` of the rest."""
    allowed = base.copy()
    if reach is not None:
        allowed &= reach
    unsteep = steep is not None and bool((allowed & ~steep).any())
    if steep is not None and unsteep:
        allowed &= ~steep
    pick = spot.best_spot(score, allowed)
    flat = None if pick is None else pick[0] * score.shape[1] + pick[1]
    return flat, unsteep, kflat is not None and bool(allowed.flat[kflat])


@pytest.mark.parametrize("name", ["high", "spot", "low", "no-time"])
def test_the_best_window_first_is_the_choice_from_every_windows_reach(name: str) -> None:
    """`_best_allowed` asks the reach of the best 1, 8, 64 windows before all: the same window (the
    first of equal scores), the same 'some window not steep' and the same answer for the site's window,
    with scores tied (signed zeros too), unknown, infinite; the reach reached at every probe size."""
    s, pred = _cycle(name)
    _, base_ne = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    scale = _reach_scale(s, pred)
    rng = np.random.default_rng(5)
    rows, cols = 12, 15
    ranks: list[int] = []
    for trial in range(40):
        spread = scale * (0.3, 1.0, 2.5, 6.0, 30.0)[trial % 5]
        ground = np.array(base_ne) + rng.normal(scale=spread, size=(rows, cols, 2))
        ground[rng.random((rows, cols)) < 0.05] = np.nan
        if trial % 3 == 0:
            score = rng.integers(0, 4, size=(rows, cols)).astype(np.float64) * 0.5  # many ties
            score[score == 0.0] = np.where(rng.random(int((score == 0.0).sum())) < 0.5, -0.0, 0.0)
        else:
            score = rng.random((rows, cols))
        score[rng.random((rows, cols)) < 0.04] = np.nan
        score[rng.random((rows, cols)) < 0.02] = np.inf
        base = np.isfinite(ground[..., 0]) & (rng.random((rows, cols)) < 0.9)
        steep_choices: list[Mask | None] = [None, rng.random((rows, cols)) < 0.15, np.ones((rows, cols), np.bool_),
                                            np.zeros((rows, cols), np.bool_)]
        steep = steep_choices[trial % 4]
        k_choices = [None, (np.intp(rng.integers(rows)), np.intp(rng.integers(cols)))]
        k = k_choices[trial % 2]
        kflat = None if k is None else int(np.ravel_multi_index(k, score.shape))
        tol = 0.25 * scale
        eager = _eager_reach_mask(s, ground, pred, PARAMS, tol)
        assert site._best_allowed(score, base, steep, None, ground, k) == _old_window_choice(score, base, steep, None,
                                                                                            kflat)
        want = _old_window_choice(score, base, steep, eager, kflat)
        assert site._best_allowed(score, base, steep, planning._Reach(s, pred, PARAMS, tol), ground, k) == want, trial
        # how far down the scores the chosen window lay (the probe that found it)
        cand = (base if steep is None else base & ~steep) & np.isfinite(score)
        flat = want[0]
        if flat is not None and bool(cand.flat[flat]):
            order = np.lexsort((np.arange(score.size), np.where(cand, score, np.inf).ravel()))
            ranks.append(int(np.flatnonzero(order == flat)[0]))
    if name != "no-time":
        assert min(ranks) == 0 and any(1 <= r < 8 for r in ranks) and any(8 <= r < 64 for r in ranks)
        assert any(r >= 64 for r in ranks)


@pytest.mark.parametrize("pattern", ["1", "2", "3", "6", "below-a-tie"])
def test_the_best_window_first_among_tied_scores(pattern: str) -> None:
    """Scores of a few values only (many windows tie, +0.0 and -0.0 among them), or all tied but a few
    lower ones out of reach (fewer than 8, or than 64, so a probe holds them and part of the tie): the
    first window of the lowest reachable score, as the mask of every window gives it, though a probe of
    the best 8 or 64 may hold later windows of a tie and leave earlier ones out."""
    s, pred = _cycle("spot")
    _, base_ne = planning._drift_from(s.bias_est_ne_mps, pred, PARAMS)
    scale = _reach_scale(s, pred)
    rng = np.random.default_rng(len(pattern) + int(pattern[0] == "b"))
    rows, cols = 14, 14
    tol = 0.25 * scale
    for trial in range(30):
        ground = np.array(base_ne) + rng.normal(scale=scale * rng.uniform(0.8, 3.0), size=(rows, cols, 2))
        eager = _eager_reach_mask(s, ground, pred, PARAMS, tol)
        if pattern == "below-a-tie":
            score = np.ones((rows, cols))
            out = np.flatnonzero(~eager)
            low = rng.choice(out, min(out.size, int(rng.integers(1, 8) if trial % 2 else rng.integers(9, 64))),
                             replace=False)
            score.flat[low] = 0.5
        else:
            score = rng.integers(0, int(pattern), size=(rows, cols)).astype(np.float64)
            zeros = score == 0.0
            score[zeros] = np.where(rng.random(int(zeros.sum())) < 0.5, -0.0, 0.0)
        base = np.isfinite(ground[..., 0])
        steep = None if trial % 3 else rng.random((rows, cols)) < 0.1
        want = _old_window_choice(score, base, steep, eager, None)
        got = site._best_allowed(score, base, steep, planning._Reach(s, pred, PARAMS, tol), ground, None)
        assert got == want, trial


# --- slopes ----------------------------------------------------------------------------------------------

def _slopes_ref(levels: F64, reference: float, sun_deg: float, limit_deg: float) -> tuple[Mask, F64]:
    slopes = slope.footprint_slopes_deg(levels, reference, sun_deg)
    return slope.too_steep(slopes, limit_deg), slopes


def _assert_steep_matches(levels: F64, reference: float, sun_deg: float, limit_deg: float) -> tuple[Mask, F64]:
    steep, slopes = slope.steep_footprints(levels, reference, sun_deg, limit_deg)
    want_steep, want_slopes = _slopes_ref(levels, reference, sun_deg, limit_deg)
    assert_same_mask(steep, want_steep)
    known = ~np.isnan(slopes)
    assert known[want_steep].all()  # every steep window's slope is given ...
    assert_same_bits(slopes[known], want_slopes[known])  # ... as footprint_slopes_deg gives it
    return steep, slopes


@pytest.mark.parametrize("sun_deg, limit_deg", [(30.0, 10.0), (12.0, 8.0), (45.0, 15.0), (8.0, 12.0),
                                                (70.0, 25.0), (30.0, 30.0), (60.0, 1e-3)])
@pytest.mark.parametrize("n", [0, 1, 63, 64, 2000])
def test_steep_footprints_are_too_steep_of_the_slopes(sun_deg: float, limit_deg: float, n: int) -> None:
    """Random windows (shadowed, saturated, most of them level-ish), fewer than 64 (every slope worked
    out) and more, limits inside the fast path's range and past it (below the sun's elevation: at or
    under the horizon; above it: at or past the zenith)."""
    rng = np.random.default_rng(n + int(10 * sun_deg))
    ref = 0.37
    levels = ref * rng.lognormal(0.0, 0.4, size=n)
    levels[rng.random(n) < 0.03] = 0.0
    levels[rng.random(n) < 0.03] = -0.1
    levels[rng.random(n) < 0.03] = 50.0
    levels[:n // 50] = ref  # level: within any limit
    steep, slopes = _assert_steep_matches(levels, ref, sun_deg, limit_deg)
    _assert_steep_matches(levels.reshape(1, n), ref, sun_deg, limit_deg)
    if n == 2000:
        assert steep.any() and not steep.all()
        fast = 1e-6 < math.radians(sun_deg - limit_deg) and math.radians(sun_deg + limit_deg) < 0.5 * math.pi - 1e-6
        assert np.isnan(slopes).any() == fast  # the fast path leaves the slopes of most windows out


@pytest.mark.parametrize("sun_deg, limit_deg", [(30.0, 10.0), (45.0, 5.0), (12.0, 11.0)])
@pytest.mark.parametrize("side", [1, -1])
def test_windows_exactly_at_the_steep_limit(sun_deg: float, limit_deg: float, side: int) -> None:
    """The limit set to a window's own slope: that window is not too steep (the test is `>`), its
    neighbours a few ulps brighter (darker on the shadow side) are; 700 windows, so the fast path runs."""
    e = math.radians(sun_deg)
    x0 = math.sin(e + side * math.radians(limit_deg))
    ref = 0.42
    centre = ref * x0 / math.sin(e)
    # 600 windows a few ulps apart across the limit, then 100 level ones the fast path leaves out
    levels = np.concatenate([centre + np.arange(-300, 300) * (2.0 * np.spacing(centre)), np.full(100, ref)])
    slopes = slope.footprint_slopes_deg(levels, ref, sun_deg)
    limit = abs(float(slopes[300]))  # the limit at this window's slope exactly
    steep, got = _assert_steep_matches(levels, ref, sun_deg, limit)
    assert np.isnan(got).any()  # the fast path
    assert not steep[300]
    assert steep.any() and not steep.all()
    assert (np.abs(slopes) == limit).any()


def test_steep_footprints_refuse_what_the_slopes_refuse() -> None:
    levels = np.full(100, 0.4)
    levels[17] = np.nan
    for call in (lambda: slope.steep_footprints(levels, 0.4, 30.0, 10.0),
                 lambda: slope.footprint_slopes_deg(levels, 0.4, 30.0)):
        with pytest.raises(InputError, match="NaN or infinite"):
            call()
    for ref in (0.0, -1.0, math.nan):
        with pytest.raises(InputError, match="level-ground reference"):
            slope.steep_footprints(np.full(100, 0.4), ref, 30.0, 10.0)


# --- the level reference ---------------------------------------------------------------------------------

def _old_level_reference(subframes: npt.ArrayLike, block_samples: int = 10) -> float:
    """`slope.level_reference` before 45c3e29: numpy's mean over both axes of each block, numpy's median."""
    v = np.asarray(subframes)
    rows, cols, lines, elems = v.shape
    bl, be = max(1, min(int(block_samples), lines)), max(1, min(int(block_samples), elems))
    nl, ne = lines // bl, elems // be
    blocks = v[:, :, :nl * bl, :ne * be].reshape(rows, cols, nl, bl, ne, be)
    ref = float(np.median(blocks.mean(axis=(3, 5), dtype=np.float64)))
    if not (math.isfinite(ref) and ref > 0.0):
        raise InputError(f"the scan's median brightness is {ref}: no level-ground reference")
    return ref


def _faster_order(v: npt.NDArray[np.float32], block_samples: int = 10) -> float:
    """The fast path's block means forced on any samples (what `level_reference` does when exact)."""
    rows, cols, lines, elems = v.shape
    bl, be = max(1, min(block_samples, lines)), max(1, min(block_samples, elems))
    nl, ne = lines // bl, elems // be
    sums = v[:, :, :nl * bl, :ne * be].reshape(rows, cols, nl, bl, ne * be).sum(axis=3, dtype=np.float64)
    return float(np.median(sums.reshape(rows, cols, nl, ne, be).sum(axis=4) / (bl * be)))


def _scan_samples(kind: str, shape: tuple[int, int, int, int], seed: int) -> npt.NDArray[np.generic]:
    rng = np.random.default_rng(seed)
    if kind == "camera":  # float32 in [2^-12, 1): exact sums
        return rng.uniform(2.0**-12, 1.0, size=shape).astype(np.float32)
    if kind == "float32":  # down to 2^-24 and below: the sums are not known exact
        return rng.random(shape, dtype=np.float32)
    if kind == "wide":  # 2^-40 .. 1: inexact
        return (2.0 ** rng.uniform(-40.0, 0.0, size=shape)).astype(np.float32)
    if kind == "float64":
        return rng.uniform(0.01, 1.0, size=shape)
    if kind == "uint16":
        return rng.integers(0, 4096, size=shape).astype(np.uint16)
    if kind == "strided":  # float32 but not C-ordered
        return np.asarray(rng.uniform(0.01, 1.0, size=shape[:2] + shape[:1:-1]).astype(np.float32)).swapaxes(2, 3)
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["camera", "float32", "wide", "float64", "uint16", "strided"])
@pytest.mark.parametrize("shape, block", [((3, 3, 100, 100), 10), ((3, 3, 37, 41), 10), ((1, 2, 7, 5), 10),
                                          ((2, 2, 30, 30), 1), ((1, 1, 1, 1), 10), ((3, 1, 64, 48), 16)])
def test_the_level_reference_is_numpys_mean_and_median(kind: str, shape: tuple[int, int, int, int],
                                                       block: int) -> None:
    v = _scan_samples(kind, shape, seed=sum(shape) + block)
    if kind == "camera":  # the faster order
        bl, be = min(block, shape[2]), min(block, shape[3])
        assert slope._block_sums_exact(v, bl * be)
    assert _float_bits(slope.level_reference(v, block)) == _float_bits(_old_level_reference(v, block))


def test_the_faster_order_of_the_level_reference_over_many_scans() -> None:
    """Camera-like scans of many shapes and block sizes (sums exact): the faster order, to the bit."""
    rng = np.random.default_rng(12)
    for _ in range(60):
        shape = (int(rng.integers(1, 4)), int(rng.integers(1, 4)), int(rng.integers(3, 60)), int(rng.integers(3, 60)))
        block = int(rng.integers(2, 14))
        v = rng.uniform(2.0**-12, 1.0, size=shape).astype(np.float32)
        assert slope._block_sums_exact(v, min(block, shape[2]) * min(block, shape[3]))
        assert _float_bits(slope.level_reference(v, block)) == _float_bits(_old_level_reference(v, block))


def test_the_level_reference_falls_back_where_the_faster_order_differs() -> None:
    """Samples of a wide range: the faster order gives other block means (so the fallback matters), the
    exactness check says so, and the reference is numpy's mean's."""
    rng = np.random.default_rng(2)
    differ = 0
    for _ in range(40):
        v = (2.0 ** rng.uniform(-40.0, 0.0, size=(1, 1, 10, 10))).astype(np.float32)
        assert not slope._block_sums_exact(v, 100)
        assert _float_bits(slope.level_reference(v)) == _float_bits(_old_level_reference(v))
        differ += _float_bits(_faster_order(v)) != _float_bits(_old_level_reference(v))
    assert differ >= 5


def _exponent_samples(rng: np.random.Generator, e_lo: int, e_hi: int, n: int) -> npt.NDArray[np.float32]:
    """float32 samples of biased exponents e_lo .. e_hi (both present, the smallest and the largest of
    them: mantissa zero at e_lo, all ones at e_hi), random mantissas between."""
    exps = rng.integers(e_lo, e_hi + 1, size=n).astype(np.uint32)
    mant = rng.integers(0, 1 << 23, size=n).astype(np.uint32)
    bits = (exps << np.uint32(23)) | mant
    bits[0] = np.uint32(e_lo << 23)
    bits[1] = np.uint32((e_hi << 23) | ((1 << 23) - 1))
    out: npt.NDArray[np.float32] = bits.view(np.float32)
    return out


@settings(max_examples=60, deadline=None)
@given(e_lo=st.integers(1, 200), span=st.integers(0, 32), count=st.integers(1, 300), seed=st.integers(0, 2**32 - 1))
@example(e_lo=100, span=22, count=100, seed=1)  # at the bound: 22 + 7 = 29
@example(e_lo=100, span=23, count=100, seed=1)  # past it
@example(e_lo=50, span=22, count=128, seed=2)  # 22 + 7
@example(e_lo=50, span=22, count=129, seed=2)  # 22 + 8
@example(e_lo=1, span=29, count=1, seed=3)  # the widest span, one sample a block: 29 + 0
@example(e_lo=1, span=30, count=2, seed=3)
def test_block_sums_said_exact_are_exact(e_lo: int, span: int, count: int, seed: int) -> None:
    """When `_block_sums_exact` says so, `count` of the samples sum to the exact sum in float64 in any
    order (numpy's pairwise sum, Python's in order and reversed), the largest ones and `count` copies of
    the largest too; it says so exactly when the exponents' span plus ceil(log2 count) is at most 29."""
    e_hi = min(e_lo + span, 254)
    rng = np.random.default_rng(seed)
    v = _exponent_samples(rng, e_lo, e_hi, max(count, 2) + 5)
    ok = slope._block_sums_exact(v, count)
    assert ok == (e_hi - e_lo + (count - 1).bit_length() <= 29)
    if ok:
        x = v.astype(np.float64)
        for pick in (x[:count], x[::-1][:count], np.sort(x)[::-1][:count], np.full(count, x[1])):
            exact = math.fsum(pick.tolist())
            assert float(np.sum(pick)) == exact == float(sum(pick.tolist())) == float(sum(pick[::-1].tolist()))


def test_block_sums_exact_refuses_what_it_cannot_vouch_for() -> None:
    v = np.full((1, 1, 4, 4), 0.5, dtype=np.float32)
    assert slope._block_sums_exact(v, 16)
    assert slope._block_sums_exact(np.zeros((1, 1, 4, 4), np.float32), 16)  # all zeros: exact
    for bad in (-0.5, -0.0, np.inf, np.nan):
        w = v.copy()
        w[0, 0, 1, 2] = bad
        assert not slope._block_sums_exact(w, 16)
    assert not slope._block_sums_exact(v.astype(np.float64), 16)
    assert not slope._block_sums_exact(np.asfortranarray(np.full((1, 1, 4, 5), 0.5, np.float32)), 16)
    assert not slope._block_sums_exact(np.zeros((1, 1, 0, 4), np.float32), 16)
    # subnormal samples count as exponent 1 (their spacing is the smallest normal's): 25 - 1 + 4 <= 29
    tiny = np.array([1, 7, 25 << 23 | 12345, 0] * 4, dtype=np.uint32).view(np.float32).reshape(1, 1, 4, 4)
    assert slope._block_sums_exact(tiny, 16)
    x = tiny.astype(np.float64).ravel()
    assert float(np.sum(x)) == math.fsum(x.tolist()) == float(sum(sorted(x.tolist())))
    assert not slope._block_sums_exact(np.array([1, 27 << 23], dtype=np.uint32).view(np.float32), 16)  # 26 + 4


@pytest.mark.parametrize("fill", [0.0, -0.0, -1.0, np.nan])
def test_the_level_reference_refuses_what_it_refused(fill: float) -> None:
    """No positive median (zeros of either sign, negatives, NaN): both refuse."""
    v = np.full((3, 3, 20, 20), fill, dtype=np.float32)
    with pytest.raises(InputError, match="median brightness"):
        _old_level_reference(v)
    with pytest.raises(InputError, match="median brightness"):
        slope.level_reference(v)


def test_the_level_reference_with_a_few_infinite_blocks() -> None:
    """An infinite sample (a few blocks infinite, the median still finite): not exact, numpy's order."""
    v = _scan_samples("camera", (3, 3, 20, 20), seed=4)
    v[0, 0, 3, 3] = np.inf
    assert not slope._block_sums_exact(v, 100)
    assert _float_bits(slope.level_reference(v)) == _float_bits(_old_level_reference(v))


# --- workspace.median ------------------------------------------------------------------------------------

def _check_median(values: npt.NDArray[Any]) -> None:
    want = float(np.median(values))
    got = workspace.median(values)
    if math.isnan(want):
        assert math.isnan(got)
    elif want == 0.0:
        assert got == 0.0  # the sign of a zero: see the xfail below
    else:
        assert _float_bits(got) == _float_bits(want), (values, got, want)


def test_the_median_is_numpys() -> None:
    rng = np.random.default_rng(8)
    for n in [1, 2, 3, 4, 5, 8, 9, 10, 81, 100, 729, 1000]:
        for _ in range(5):
            v = rng.normal(size=n) * 10.0 ** rng.integers(-5, 5)
            _check_median(v)
            _check_median(v.reshape(1, -1) if n % 2 else v.reshape(2, -1))  # any shape: all the values
            ties = np.round(v)
            _check_median(ties)
            w = v.copy()
            w[rng.integers(n)] = np.nan
            _check_median(w)
            w[rng.integers(n)] = rng.choice([np.inf, -np.inf])
            _check_median(w)
            _check_median(rng.integers(-1000, 1000, size=n))
            _check_median(rng.integers(0, 2**62, size=n, dtype=np.int64))
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        assert math.isnan(workspace.median(np.empty(0)))
    with np.errstate(over="ignore"):
        assert workspace.median(np.array([1.5e308, 1.7e308])) == math.inf == float(np.median([1.5e308, 1.7e308]))
    assert math.isnan(workspace.median(np.array([-np.inf, np.inf])))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=40))
def test_the_median_of_any_floats_is_numpys(values: list[float]) -> None:
    with np.errstate(all="ignore"):
        _check_median(np.array(values, dtype=np.float64))


@pytest.mark.xfail(strict=True, reason="workspace.median gives -0.0 where np.median gives 0.0: np.mean of the "
                                       "middle value(s) adds them to +0.0 first")
@pytest.mark.parametrize("values", [[-0.0], [-0.0, -0.0], [1.0, -0.0, -0.0, -1.0], [-0.0, -2.0, 3.0]])
def test_the_median_of_negative_zeros_is_numpys_to_the_bit(values: list[float]) -> None:
    v = np.array(values)
    assert _float_bits(workspace.median(v)) == _float_bits(float(np.median(v)))


@pytest.mark.xfail(strict=True, reason="float32 values: np.median takes the two middle values' mean in "
                                       "float32, workspace.median in float64")
def test_the_median_of_an_even_count_of_float32_is_numpys() -> None:
    v = np.array([1.0, 1.0 + 2.0**-23], dtype=np.float32)
    assert workspace.median(v) == float(np.median(v))  # 1.0000000596046448 against 1.0


def test_the_guidance_asks_medians_of_float64_only() -> None:
    """Where the guidance asks `median` (block means, window scores and levels) the values are float64:
    the float32 difference above does not reach it (the scores and levels of a spot map are float64)."""
    v = _scan_samples("camera", (3, 3, 40, 40), seed=1)
    req = ScanRequest(1, (0.0, 0.0), 0.1)
    sm = spot.spot_map(v, req, 12)
    assert sm.score.dtype == sm.level.dtype == np.float64
    assert _float_bits(workspace.median(sm.score)) == _float_bits(float(np.median(sm.score)))
    assert _float_bits(workspace.median(sm.level)) == _float_bits(float(np.median(sm.level)))


# --- rays ------------------------------------------------------------------------------------------------

def _old_rays_to_ground(pose: CameraPose, uv: npt.ArrayLike, ground_z_ned_m: float) -> F64:
    """`geometry.rays_to_ground` before 45c3e29 (numpy at every size)."""
    pts = np.asarray(uv, dtype=np.float64)
    r = quat_to_matrix(pose.q_wxyz)
    px, py, pz = pose.pos_ned_m
    d = pts[..., 0, None] * r[:, 0] + pts[..., 1, None] * r[:, 1] + r[:, 2]
    dz = d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z_ned_m - pz) / dz
    ok = (np.abs(dz) > geometry._MIN_DOWN) & (t > 0.0) & np.isfinite(t)
    t = np.where(ok, t, np.nan)
    out = np.empty((*pts.shape[:-1], 2), dtype=np.float64)
    out[..., 0] = px + t * d[..., 0]
    out[..., 1] = py + t * d[..., 1]
    return out


def _poses(rng: np.random.Generator, n: int) -> list[CameraPose]:
    """Nadir, tilted toward the horizon, level with it (rays parallel to the ground), any attitude."""
    out = [CameraPose((12.0, -7.0, -300.0), NADIR_NORTH_UP_Q),
           CameraPose((0.0, 0.0, -50.0), pitch_yaw_quat(0.0, 30.0)),  # boresight on the horizon
           CameraPose((3.0, 4.0, -80.0), pitch_yaw_quat(-5.0, -120.0))]
    for _ in range(n):
        q = rng.normal(size=4)
        tilt = tuple((q / np.linalg.norm(q)).tolist())
        q_wxyz = quat_multiply((tilt[0], tilt[1], tilt[2], tilt[3]), NADIR_NORTH_UP_Q) if rng.random() < 0.5 else (
            tilt[0], tilt[1], tilt[2], tilt[3])
        x, y, z = rng.normal(scale=100.0, size=3).tolist()
        out.append(CameraPose((x, y, z), q_wxyz))
    return out


def _tans(rng: np.random.Generator, n: int) -> F64:
    t = rng.uniform(-0.4, 0.4, size=n)
    t[rng.random(n) < 0.05] = 0.0
    return t


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (3, 3), (5, 8), (27, 27), (40, 1)])
def test_window_rays_as_a_grid_are_the_rays_of_each_point(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    for pose in _poses(rng, 6):
        v, u = _tans(rng, shape[0]), _tans(rng, shape[1])
        if shape[1] > 1:
            u[-1] = np.nan
        pts = np.empty((*shape, 2))
        pts[..., 0] = u[None, :]
        pts[..., 1] = v[:, None]
        for ground in (0.0, pose.pos_ned_m[2] + 10.0, pose.pos_ned_m[2] - 10.0, pose.pos_ned_m[2]):
            got = geometry.rays_to_ground_grid(pose, u, v, ground)
            assert_same_bits(got, geometry.rays_to_ground(pose, pts, ground))
            assert_same_bits(got, _old_rays_to_ground(pose, pts, ground))


@pytest.mark.parametrize("shape", [(2,), (0, 2), (1, 2), (39, 2), (40, 2), (41, 2), (3, 3, 2), (4, 10, 2)])
def test_the_rays_of_a_few_points_on_floats_are_numpys(shape: tuple[int, ...]) -> None:
    """Up to 80 coordinates `rays_to_ground` runs on Python floats; past them on numpy, as before."""
    rng = np.random.default_rng(sum(shape))
    for pose in _poses(rng, 10):
        uv = rng.uniform(-0.5, 0.5, size=shape)
        flat = uv.reshape(-1, 2)
        if len(flat) > 2:
            flat[0] = (np.nan, 0.1)
            flat[1] = (0.0, 0.0)
        for ground in (0.0, pose.pos_ned_m[2] + 1.0, pose.pos_ned_m[2] - 1.0):
            assert_same_bits(geometry.rays_to_ground(pose, uv, ground), _old_rays_to_ground(pose, uv, ground))
    level = CameraPose((0.0, 0.0, -50.0), pitch_yaw_quat(0.0, 0.0))  # the centre ray level with the ground
    ray = np.array([[0.0, 0.0], [0.0, -0.1], [0.0, 0.1]])
    got = geometry.rays_to_ground(level, ray, 0.0)
    assert_same_bits(got, _old_rays_to_ground(level, ray, 0.0))
    assert np.isnan(got[:2]).all() and np.isfinite(got[2]).all()


# --- the texture and level sums --------------------------------------------------------------------------

def _old_texture_sums(m: F64, win: int, step: int) -> tuple[F64, F64]:
    """`spot._texture_sums` before 45c3e29: the neighbour differences along the lines a line at a time,
    each array's box sums on its own."""
    h, w = m.shape
    g = np.empty((h, w))
    np.subtract(m[1:], m[:-1], out=g[:-1])
    np.abs(g[:-1], out=g[:-1])
    g[-1] = 0.0
    dx = np.abs(m[:, 1:] - m[:, :-1])
    g[:, :-1] += dx
    return spot._box_sums(g, win, step), np.abs(spot._box_sums(m, win, step))


def _mosaics(h: int, w: int, seed: int) -> dict[str, F64]:
    rng = np.random.default_rng(seed)
    signs = rng.choice([-1.0, 1.0], size=(h, w))
    return {
        "camera": rng.random((h, w), dtype=np.float32).astype(np.float64),
        "wide": rng.normal(size=(h, w)) * 10.0 ** rng.uniform(-6, 6, size=(h, w)),
        "signed": signs * 0.25,  # level sums of exactly zero, of either sign
        "zeros": np.where(rng.random((h, w)) < 0.5, -0.0, 0.0),
        "const": np.full((h, w), 0.3),
    }


@pytest.mark.parametrize("h, w, win, step", [(300, 300, 40, 10), (300, 300, 37, 9), (60, 45, 13, 3), (30, 30, 2, 1),
                                             (40, 40, 40, 10), (41, 43, 40, 10), (50, 20, 8, 8), (50, 40, 5, 7),
                                             (12, 9, 3, 4), (7, 2, 2, 1), (2, 2, 2, 1)])
def test_the_texture_and_level_sums_of_the_pair_are_the_row_by_row_sums(h: int, w: int, win: int, step: int) -> None:
    """The texture's sums to the bit, the level's |sums| to the bit: the stride past the window (no whole
    block), a remainder of rows, one window down or across (a single column in the second pass)."""
    for m in _mosaics(h, w, seed=h * w + win * step).values():
        pair = np.empty((2, h, w))
        pair[1] = m
        tex, level = spot._texture_sums(pair, win, step)
        want_tex, want_level = _old_texture_sums(m, win, step)
        assert_same_bits(tex, want_tex)
        assert_same_bits(level, want_level)
        assert_same_bits(pair[1], m)  # the mosaic is left as it was


@pytest.mark.parametrize("h, w, win, step", [(30, 1, 7, 3), (30, 1, 2, 5), (25, 17, 6, 2), (9, 4, 9, 1)])
def test_window_sums_of_a_pair_are_each_arrays(h: int, w: int, win: int, step: int) -> None:
    """`_window_sums_of_pair` against `_window_sums` of each array: non-negative ones to the bit, signed
    ones the same numbers (a zero's sign apart, which the level's |.| drops); one column included."""
    rng = np.random.default_rng(h + w + win + step)
    pos = rng.random((2, h, w), dtype=np.float32).astype(np.float64)
    got = spot._window_sums_of_pair(pos, win, step)
    for i in range(2):
        assert_same_bits(got[i], spot._window_sums(pos[i], win, step))
    signed = rng.choice([-0.5, 0.5, -0.0, 0.0, 0.25], size=(2, h, w))
    got = spot._window_sums_of_pair(signed, win, step)
    for i in range(2):
        want = spot._window_sums(signed[i], win, step)
        assert np.array_equal(got[i], want)
        assert_same_bits(np.abs(got[i]), np.abs(want))


# --- the smaller cuts ------------------------------------------------------------------------------------

def _old_abs_dev_sum(values: F64) -> F64:
    """`contrast._abs_dev_sum` before 45c3e29 (on the float64 copy): numpy's mean and sum."""
    shifted = np.subtract(values, values[..., :1, :1], out=np.empty(values.shape))
    mean = shifted.mean(axis=(-2, -1), keepdims=True)
    np.subtract(shifted, mean, out=shifted)
    np.abs(shifted, out=shifted)
    out: F64 = shifted.sum(axis=(-2, -1))
    return out


@pytest.mark.parametrize("shape", [(3, 3, 100, 100), (3, 3, 1, 1), (1, 2, 7, 5), (2, 1, 33, 1)])
def test_the_digital_figure_of_merit_from_float32_samples_is_the_float64_copys(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(sum(shape))
    raw = rng.random(shape, dtype=np.float32)
    raw[0, 0] = 0.5  # a flat subframe: exactly zero
    for normalized in (True, False):
        want = _old_abs_dev_sum(raw.astype(np.float64))
        if normalized:
            want = want / float(shape[2] * shape[3])
        assert_same_bits(contrast._digital_foms(raw, normalized), want)
        assert_same_bits(contrast.digital_foms(raw.astype(np.float64), normalized=normalized), want)


def _old_gradient_contrast(v: F64) -> F64:
    """`texture.gradient_contrast` of C-ordered samples before 45c3e29: the differences along the lines a
    line at a time, numpy's means."""
    rows, cols, lines, elems = v.shape
    n_lines = rows * cols * (lines - 1) * elems
    work = np.empty(n_lines + rows * cols * lines * (elems - 1))
    d_lines = work[:n_lines].reshape(rows, cols, lines - 1, elems)
    d_elems = work[n_lines:].reshape(rows, cols, lines, elems - 1)
    np.subtract(v[:, :, 1:, :], v[:, :, :-1, :], out=d_lines)
    np.subtract(v[:, :, :, 1:], v[:, :, :, :-1], out=d_elems)
    np.abs(work, out=work)
    high = d_lines.mean(axis=(2, 3)) + d_elems.mean(axis=(2, 3))
    level = np.abs(v.mean(axis=(2, 3)))
    floor = 1e-6 * max(float(level.max()), 1e-12)
    out: F64 = high / np.maximum(level, floor)
    return out


@pytest.mark.parametrize("shape", [(3, 3, 100, 100), (3, 3, 2, 2), (1, 2, 7, 5), (2, 1, 2, 33)])
def test_the_texture_figure_of_merit_on_the_flat_samples_is_np_diffs(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(sum(shape))
    for v in (rng.random(shape, dtype=np.float32).astype(np.float64), rng.normal(size=shape)):
        v[0, 0] = 0.0
        assert_same_bits(texture._gradient_contrast(v), _old_gradient_contrast(v))
        assert_same_bits(texture.gradient_contrast(v), _old_gradient_contrast(v))


@pytest.mark.parametrize("grid, centre, half", [((3, 3), (0.0, 0.0), 0.17632698070846498), ((1, 1), (0.1, -0.2), 0.05),
                                                ((5, 7), (-0.013, 0.3), 0.3), ((2, 4), (1e-9, -1e-9), 1e-3)])
def test_subframe_offsets_centres_and_corners_on_floats_are_numpys(grid: tuple[int, int], centre: tuple[float, float],
                                                                   half: float) -> None:
    rows, cols = grid
    du = -half + (np.arange(cols, dtype=np.float64) + 0.5) * (2.0 * half / cols)
    dv = -half + (np.arange(rows, dtype=np.float64) + 0.5) * (2.0 * half / rows)
    offsets = np.empty((rows, cols, 2))
    offsets[..., 0] = du[None, :]
    offsets[..., 1] = dv[:, None]
    assert_same_bits(geometry.subframe_offsets_tan(grid, half), offsets)
    req = ScanRequest(1, centre, half, grid)
    centres = offsets.copy()
    centres[..., 0] += centre[0]
    centres[..., 1] += centre[1]
    assert_same_bits(geometry.subframe_centers_tan(req), centres)
    signs = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    corners = centres[:, :, None, :] + signs[None, None, :, :] * np.array([half / cols, half / rows])
    assert_same_bits(geometry.subframe_corners_tan(req), corners)


def _old_ground_to_tan(pose: CameraPose, north_m: float, east_m: float, ground_z: float) -> tuple[float, float] | None:
    w = np.array([north_m, east_m, ground_z], dtype=np.float64) - np.asarray(pose.pos_ned_m)
    x, y, z = quat_to_matrix(pose.q_wxyz).T @ w
    if not z > geometry._MIN_DOWN * max(1.0, float(np.linalg.norm(w))):
        return None
    return float(x / z), float(y / z)


def test_ground_to_tan_decides_in_front_as_the_norm_does() -> None:
    """Ground points a hair in front of the focal plane or behind it (z against 1e-12 |w|, |w| either
    side of 1), and ordinary ones: the same answers and tangents."""
    rng = np.random.default_rng(4)
    for pose in _poses(rng, 8):
        r = quat_to_matrix(pose.q_wxyz)
        x_ax, y_ax, z_ax = r[:, 0], r[:, 1], r[:, 2]
        cases = 0
        for _ in range(150):
            size = 10.0 ** rng.uniform(-3.0, 6.0)
            a, b = rng.normal(size=2)
            lateral = (a * x_ax + b * y_ax) / math.hypot(a, b)
            ratio = geometry._MIN_DOWN * (1.0 + rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-12.0, -1.0))
            w = size * (lateral + ratio * z_ax) if rng.random() < 0.8 else size * rng.normal(size=3)
            px, py, pz = pose.pos_ned_m
            n, e, gz = px + float(w[0]), py + float(w[1]), pz + float(w[2])
            got, want = geometry.ground_to_tan(pose, n, e, gz), _old_ground_to_tan(pose, n, e, gz)
            assert (got is None) == (want is None), (n, e, gz)
            if got is not None and want is not None:
                assert [_float_bits(x) for x in got] == [_float_bits(x) for x in want]
                cases += 1
        assert 0 < cases < 150


def test_pitch_yaw_quat_on_floats_is_np_crosss() -> None:
    rng = np.random.default_rng(6)
    for pitch, yaw in [(-90.0, 0.0), (0.0, 0.0), (90.0, 180.0), *rng.uniform(-180.0, 180.0, size=(200, 2)).tolist()]:
        p, y = math.radians(pitch), math.radians(yaw)
        z = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)])
        x = np.array([-math.sin(y), math.cos(y), 0.0])
        want = matrix_to_quat(np.column_stack([x, np.cross(z, x), z]))
        assert [_float_bits(c) for c in pitch_yaw_quat(pitch, yaw)] == [_float_bits(c) for c in want]


def test_the_cached_camera_matrix_is_quat_to_matrix() -> None:
    rng = np.random.default_rng(9)
    poses = _poses(rng, 40)  # more attitudes than the cache keeps
    for pose in poses + poses:
        m = pose.matrix()
        assert_same_bits(m, quat_to_matrix(pose.q_wxyz))
        assert not m.flags.writeable
        assert geometry._rotation(pose.q_wxyz)[1] == tuple(tuple(row) for row in quat_to_matrix(pose.q_wxyz).tolist())


def _old_rk4(contour: DescentContour, a_min: float, a_max: float,
             ) -> Callable[[float, float, float, float, float], tuple[float, float, float, float]]:
    """The RK4 step of `predict_impact` before 45c3e29: the derivative calling `throttle_law`."""
    g = contour.gravity_mps2
    thrust = throttle_law(contour, a_min, a_max)

    def deriv(v: float, p: float, h: float) -> tuple[float, float, float, float]:
        c = math.cos(p)
        a_t = thrust(v, c, h)
        s = math.sin(p)
        dpsi = -g * s / v if v > 1e-9 else 0.0
        return -a_t + g * c, dpsi, -v * c, v * s

    def rk4(v: float, p: float, h: float, r: float, dt: float) -> tuple[float, float, float, float]:
        k1 = deriv(v, p, h)
        hdt = 0.5 * dt
        k2 = deriv(v + hdt * k1[0], p + hdt * k1[1], h + hdt * k1[2])
        k3 = deriv(v + hdt * k2[0], p + hdt * k2[1], h + hdt * k2[2])
        k4 = deriv(v + dt * k3[0], p + dt * k3[1], h + dt * k3[2])
        w = dt / 6.0
        return (v + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                p + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                h + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
                r + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]))

    return rk4


@pytest.mark.parametrize("limits", [(0.0, math.inf), (0.0, 20.0), (2.0, 6.0)])
def test_the_predictions_rk4_step_is_the_one_through_the_throttle_law(limits: tuple[float, float]) -> None:
    new, old = _rk4_step(CONTOUR, *limits), _old_rk4(CONTOUR, *limits)
    rng = np.random.default_rng(1)
    h_cv = CONTOUR.const_velocity_alt_m
    states = [(0.0, 0.3, 100.0), (1e-10, 0.0, h_cv), (CONTOUR.top_speed_mps, 0.1, 5000.0), (5.0, 1.0, h_cv + 1e-9)]
    states += list(zip(rng.uniform(0.0, 120.0, 1500), rng.uniform(0.0, 1.6, 1500), rng.uniform(-5.0, 3000.0, 1500),
                       strict=True))
    for v, p, h in states:
        dt = float(rng.choice([0.1, 0.5, 1.0, 0.0371]))
        got, want = new(float(v), float(p), float(h), 7.0, dt), old(float(v), float(p), float(h), 7.0, dt)
        assert [_float_bits(x) for x in got] == [_float_bits(x) for x in want], (v, p, h, dt)


def test_evolve_is_dataclasses_replace() -> None:
    base = GuidanceState(mode=Mode.TRACK, site_ne_m=(1.0, 2.0), bias_est_ne_mps=(0.5, -0.5), cycles=7)
    changes: list[dict[str, object]] = [{}, {"cycles": 8}, {"site_ne_m": None, "mode": Mode.FALLBACK},
                                        {"bias_est_ne_mps": (1.0, 1.0), "extra_dv_mps": 2.5, "fine_candidates_ne_m": ()}]
    for ch in changes:
        got, want = planning._evolve(base, **ch), dataclasses.replace(base, **ch)  # type: ignore[arg-type]
        assert type(got) is GuidanceState
        assert got == want
        assert all(getattr(got, f.name) is getattr(want, f.name) for f in dataclasses.fields(GuidanceState))
    with pytest.raises(TypeError):
        planning._evolve(base, no_such_field=1)
