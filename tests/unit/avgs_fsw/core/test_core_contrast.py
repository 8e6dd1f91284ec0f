"""Digital figure of merit: sum of |g - mean g| over a subframe's samples."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from avgs_fsw.core.contrast import digital_fom, digital_foms
from avgs_fsw.core.resolution import resample_area
from avgs_fsw.errors import InputError


def test_hand_computed_value() -> None:
    sub = np.array([[0.0, 2.0], [4.0, 6.0]])  # mean 3, deviations 3, 1, 1, 3
    assert digital_fom(sub) == pytest.approx(8.0)
    assert digital_fom(sub, normalized=True) == pytest.approx(2.0)


def test_integer_gray_levels_are_accepted() -> None:
    sub = np.array([[0, 7], [7, 0]], dtype=np.uint8)  # unsigned: no wrap-around in g - mean
    assert digital_fom(sub) == pytest.approx(14.0)


@settings(max_examples=150, deadline=None)
@given(
    value=st.floats(min_value=-1e6, max_value=1e6, allow_nan=False),
    lines=st.integers(1, 30),
    elements=st.integers(1, 30),
)
def test_constant_subframe_has_zero_fom(value: float, lines: int, elements: int) -> None:
    sub = np.full((lines, elements), value)
    assert digital_fom(sub) == 0.0
    assert digital_fom(sub, normalized=True) == 0.0


@settings(max_examples=100, deadline=None)
@given(
    sub=hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                   elements=st.floats(0.0, 7.0)),
    offset=st.floats(-100.0, 100.0),
    gain=st.floats(0.1, 10.0),
)
def test_fom_ignores_offset_and_scales_with_contrast(sub: np.ndarray, offset: float, gain: float) -> None:
    base = digital_fom(sub)
    assert digital_fom(sub + offset) == pytest.approx(base, rel=1e-9, abs=1e-9)
    assert digital_fom(sub * gain) == pytest.approx(base * gain, rel=1e-9, abs=1e-9)


def test_vectorised_form_matches_the_scalar_one_and_normalises_by_sample_count() -> None:
    rng = np.random.default_rng(11)
    subs = rng.integers(0, 8, size=(3, 3, 10, 12)).astype(np.float64)
    out = digital_foms(subs)
    assert out.shape == (3, 3)
    for r in range(3):
        for c in range(3):
            assert out[r, c] == pytest.approx(digital_fom(subs[r, c]) / 120.0)
    raw = digital_foms(subs, normalized=False)
    np.testing.assert_allclose(raw, out * 120.0)


def test_normalised_form_compares_subframes_of_different_size() -> None:
    rng = np.random.default_rng(5)
    texture = rng.integers(0, 8, size=(40, 40)).astype(np.float64)
    small = texture[:20, :20]
    # Same statistics, four times the samples: raw sums differ ~4x, normalised ones agree.
    assert digital_fom(texture) > 3.0 * digital_fom(small)
    assert digital_fom(texture, True) == pytest.approx(digital_fom(small, True), rel=0.1)


def test_coarser_resolution_lowers_the_contrast_of_fine_texture() -> None:
    rng = np.random.default_rng(2)
    rough = rng.integers(0, 8, size=(12, 12)).astype(np.float64)
    seen = resample_area(rough, 0.914, 1.828)
    assert digital_fom(seen, True) < digital_fom(rough, True)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((0, 3)), np.zeros(5), np.array([[np.nan, 1.0]]), np.array([["a", "b"]])],
)
def test_bad_subframes_raise_input_error(bad: np.ndarray) -> None:
    with pytest.raises(InputError):
        digital_fom(bad)


def test_bad_scan_shape_raises_input_error() -> None:
    with pytest.raises(InputError):
        digital_foms(np.zeros((3, 3, 10)))
