"""Site choice: minimum rule, row-and-column rule, tie-breaking and hysteresis."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from avgs_fsw.core.choice import choose, choose_min, choose_row_column, row_column_scores
from avgs_fsw.core.contrast import digital_foms
from avgs_fsw.errors import InputError

SMOOTH_AMONG_ROUGH = np.array([[9.0, 9.0, 0.0],
                               [9.0, 9.0, 9.0],
                               [1.0, 2.0, 3.0]])


def test_min_rule_picks_the_lowest_cell() -> None:
    fom = np.array([[5.0, 4.0, 3.0], [2.0, 9.0, 8.0], [7.0, 6.0, 1.0]])
    assert choose_min(fom) == (2, 2)
    assert choose(fom, "min") == (2, 2)


def test_row_column_rule_passes_over_a_smooth_cell_in_rough_surroundings() -> None:
    # Rows sum to 18, 27, 6 and columns to 19, 20, 12: the lowest row and column meet at (2, 2),
    # while the single smoothest cell (0, 2) sits in the roughest neighbourhood.
    assert choose_min(SMOOTH_AMONG_ROUGH) == (0, 2)
    assert choose_row_column(SMOOTH_AMONG_ROUGH) == (2, 2)
    assert choose(SMOOTH_AMONG_ROUGH, "row-column") == (2, 2)


def test_row_column_intersection_need_not_be_the_lowest_of_its_row_or_column() -> None:
    fom = np.array([[1.0, 1.0, 6.0],
                    [1.0, 4.0, 1.0],
                    [7.0, 1.0, 1.0]])
    # Row sums 8, 6, 9 -> row 1; column sums 9, 6, 8 -> column 1; the cell itself is 4.
    assert choose_row_column(fom) == (1, 1)
    assert fom[1, 1] == fom[1].max()


def test_rectangular_grids() -> None:
    fom = np.array([[3.0, 1.0, 2.0, 5.0], [1.0, 1.0, 1.0, 9.0]])
    assert choose_min(fom) == (0, 1)  # ties (0,1),(1,0),(1,1),(1,2): nearest centre (0.5, 1.5)
    assert choose_row_column(fom) == (0, 1)  # rows 11, 12; columns 4, 2, 3, 14


@pytest.mark.parametrize(
    ("cells", "expected"),
    [
        ([(0, 0), (2, 2)], (0, 0)),  # equally far from the centre: lowest index
        ([(0, 0), (0, 1)], (0, 1)),  # (0, 1) is nearer the centre
        ([(1, 1), (0, 0)], (1, 1)),  # the centre itself
        ([(2, 0), (0, 2)], (0, 2)),  # same distance: lower row first
        ([(1, 0), (0, 1)], (0, 1)),
    ],
)
def test_min_ties_go_to_the_centre_then_lowest_index(cells: list[tuple[int, int]],
                                                     expected: tuple[int, int]) -> None:
    fom = np.full((3, 3), 5.0)
    for c in cells:
        fom[c] = 1.0
    assert choose_min(fom) == expected


def test_uniform_grids_choose_the_centre() -> None:
    assert choose_min(np.ones((3, 3))) == (1, 1)
    assert choose_row_column(np.ones((3, 3))) == (1, 1)
    assert choose_min(np.ones((4, 4))) == (1, 1)  # four central cells tie: lowest index
    assert choose_row_column(np.ones((4, 4))) == (1, 1)


def test_row_column_ties_per_axis() -> None:
    fom = np.array([[1.0, 5.0, 1.0],
                    [5.0, 5.0, 5.0],
                    [1.0, 5.0, 1.0]])
    # Rows 0 and 2 tie (7), columns 0 and 2 tie (7): both equally far from the centre -> lowest.
    assert choose_row_column(fom) == (0, 0)


def test_hysteresis_keeps_the_current_site_at_equal_scores() -> None:
    fom = np.ones((3, 3))
    for rule in ("min", "row-column"):
        assert choose(fom, rule, current=(0, 2)) == (0, 2)
        assert choose(fom, rule) == (1, 1)


def test_hysteresis_margin_min_rule() -> None:
    fom = np.full((3, 3), 10.0)
    fom[0, 0] = 8.0  # current
    fom[2, 2] = 7.0  # better by 1/8 = 12.5 % of the current score
    assert choose(fom, "min", current=(0, 0), margin=0.0) == (2, 2)
    assert choose(fom, "min", current=(0, 0), margin=0.1) == (2, 2)
    assert choose(fom, "min", current=(0, 0), margin=0.125) == (0, 0)  # not *more* than the margin
    assert choose(fom, "min", current=(0, 0), margin=0.2) == (0, 0)
    fom[2, 2] = 1.0  # a much better site: switch even with a large margin
    assert choose(fom, "min", current=(0, 0), margin=0.5) == (2, 2)


def test_hysteresis_margin_row_column_rule_applies_to_rows_and_columns_separately() -> None:
    fom = np.array([[1.0, 1.0, 1.0],
                    [1.0, 1.0, 1.0],
                    [0.5, 0.5, 0.5]])
    # Row sums 3, 3, 1.5: row 2 is better than the current row 0 by 50 %; columns all tie.
    assert choose(fom, "row-column", current=(0, 0), margin=0.2) == (2, 0)
    assert choose(fom, "row-column", current=(0, 0), margin=0.6) == (0, 0)
    assert choose(fom, "row-column", current=(0, 0)) == (2, 0)
    assert choose(fom, "row-column") == (2, 1)


def test_an_infinite_current_score_loses_to_any_finite_one() -> None:
    fom = np.full((3, 3), 100.0)
    fom[1, 1] = math.inf
    assert choose(fom, "min", current=(1, 1), margin=0.9) != (1, 1)
    all_inf = np.full((3, 3), math.inf)
    assert choose(all_inf, "min") == (1, 1)
    assert choose(all_inf, "min", current=(0, 0)) == (0, 0)
    assert choose(all_inf, "row-column", current=(2, 2)) == (2, 2)


@pytest.mark.parametrize(
    ("fom", "rule", "current", "margin"),
    [
        (np.array([[1.0, np.nan], [0.0, 0.0]]), "min", None, 0.0),
        (np.ones(9), "min", None, 0.0),
        (np.ones((0, 3)), "min", None, 0.0),
        (np.ones((3, 3)), "max", None, 0.0),
        (np.ones((3, 3)), "min", None, -0.1),
        (np.ones((3, 3)), "min", None, math.nan),
        (np.ones((3, 3)), "row-column", (3, 0), 0.0),
        (np.ones((3, 3)), "min", (-1, 0), 0.0),
        (np.array([[math.inf, -math.inf], [0.0, 0.0]]), "row-column", None, 0.0),
    ],
)
def test_bad_inputs_raise(fom: np.ndarray, rule: str, current: tuple[int, int] | None,
                          margin: float) -> None:
    with pytest.raises(InputError):
        choose(fom, rule, current=current, margin=margin)


grids = hnp.arrays(
    np.float64,
    st.tuples(st.integers(1, 5), st.integers(1, 5)),
    elements=st.floats(0.0, 100.0, allow_nan=False).map(lambda x: round(x, 1)),  # ties happen
)


@settings(max_examples=200, deadline=None)
@given(fom=grids)
def test_row_column_choice_minimises_row_plus_column_sum(fom: np.ndarray) -> None:
    r, c = choose_row_column(fom)
    rows, cols = row_column_scores(fom)
    assert rows[r] + cols[c] == pytest.approx((rows[:, None] + cols[None, :]).min())


@settings(max_examples=200, deadline=None)
@given(
    fom=grids,
    rule=st.sampled_from(["min", "row-column"]),
    cell=st.tuples(st.integers(0, 4), st.integers(0, 4)),
    delta=st.floats(0.01, 50.0),
    with_current=st.booleans(),
    current=st.tuples(st.integers(0, 4), st.integers(0, 4)),
    margin=st.floats(0.0, 1.0),
)
def test_more_contrast_never_makes_an_unchosen_cell_chosen(
    fom: np.ndarray, rule: str, cell: tuple[int, int], delta: float,
    with_current: bool, current: tuple[int, int], margin: float,
) -> None:
    rows, cols = fom.shape
    cell = (cell[0] % rows, cell[1] % cols)
    cur = (current[0] % rows, current[1] % cols) if with_current else None
    m = margin if with_current else 0.0
    before = choose(fom, rule, current=cur, margin=m)
    assume(before != cell)
    worse = fom.copy()
    worse[cell] += delta
    assert choose(worse, rule, current=cur, margin=m) != cell


@settings(max_examples=100, deadline=None)
@given(
    subframes=hnp.arrays(np.float64, (3, 3, 4, 4), elements=st.integers(0, 7).map(float)),
    rule=st.sampled_from(["min", "row-column"]),
    cell=st.tuples(st.integers(0, 2), st.integers(0, 2)),
    gain=st.floats(1.1, 5.0),
)
def test_stretching_an_unchosen_subframe_about_its_mean_never_makes_it_chosen(
    subframes: np.ndarray, rule: str, cell: tuple[int, int], gain: float,
) -> None:
    before = choose(digital_foms(subframes), rule)
    assume(before != cell)
    sub = subframes[cell]
    stretched = subframes.copy()
    stretched[cell] = sub.mean() + gain * (sub - sub.mean())
    assert choose(digital_foms(stretched), rule) != cell
