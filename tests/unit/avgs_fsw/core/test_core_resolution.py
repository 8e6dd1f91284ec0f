"""Sensor resolution model: area-averaging resample of a gray-level grid."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avgs_fsw.core.resolution import resample_area, resampled_shape
from avgs_fsw.errors import InputError


def test_paper_example_12x12_at_0914_seen_at_1828_gives_6x6_block_means() -> None:
    rng = np.random.default_rng(3)
    grid = rng.integers(0, 8, size=(12, 12)).astype(np.float64)  # gray levels 0..7
    out = resample_area(grid, 0.914, 1.828)
    assert out.shape == (6, 6)
    blocks = grid.reshape(6, 2, 6, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(out, blocks, rtol=0, atol=1e-12)


def test_equal_resolution_is_identity_and_rectangular_grids_work() -> None:
    grid = np.arange(35, dtype=np.float64).reshape(5, 7)
    np.testing.assert_allclose(resample_area(grid, 0.5, 0.5), grid, atol=1e-12)
    out = resample_area(grid, 1.0, 2.0)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out[0, 0], grid[:2, :2].mean())
    np.testing.assert_allclose(out[1, 2], grid[2:4, 4:6].mean())


def test_non_integer_ratio_weights_cells_by_area() -> None:
    # Ratio 1.5 along one axis: output 0 covers cell 0 fully and half of cell 1.
    x = np.array([[1.0, 4.0, 10.0, 20.0]])  # 1 x 4
    out = resample_area(np.repeat(x, 3, axis=0), 1.0, 1.5)
    assert out.shape == (2, 2)
    # Row direction: 3 identical rows, so each output row equals the input row mean.
    np.testing.assert_allclose(out[0, 0], (1.0 * 1.0 + 4.0 * 0.5) / 1.5)
    np.testing.assert_allclose(out[0, 1], (4.0 * 0.5 + 10.0 * 1.0) / 1.5)


def test_non_integer_ratio_preserves_the_mean_when_it_divides_the_extent() -> None:
    rng = np.random.default_rng(7)
    grid = rng.random((15, 15))
    out = resample_area(grid, 1.0, 2.5)  # 15 cells -> exactly 6 samples of 2.5 cells
    assert out.shape == (6, 6)
    np.testing.assert_allclose(out.mean(), grid.mean(), rtol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(min_value=1, max_value=40),
    m=st.integers(min_value=1, max_value=40),
    ratio=st.floats(min_value=1.0, max_value=6.0, allow_nan=False),
    seed=st.integers(0, 2**31),
)
def test_output_shape_and_mean_of_covered_area(n: int, m: int, ratio: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    grid = rng.random((n, m))
    shape = resampled_shape((n, m), 1.0, ratio)
    if shape[0] < 1 or shape[1] < 1:
        with pytest.raises(InputError):
            resample_area(grid, 1.0, ratio)
        return
    out = resample_area(grid, 1.0, ratio)
    assert out.shape == (int(np.floor(n / ratio + 1e-9)), int(np.floor(m / ratio + 1e-9)))
    # Each sample is a weighted mean: within the range of the input.
    assert out.min() >= grid.min() - 1e-12 and out.max() <= grid.max() + 1e-12
    # Against an independent estimate: supersample each cell F x F and average the
    # subcells whose centres fall inside each output footprint.
    f = 32
    fine = np.repeat(np.repeat(grid, f, axis=0), f, axis=1)
    centres0 = (np.arange(n * f) + 0.5) / f
    centres1 = (np.arange(m * f) + 0.5) / f
    for k in range(out.shape[0]):
        for ll in range(out.shape[1]):
            s0 = (centres0 >= k * ratio) & (centres0 < (k + 1) * ratio)
            s1 = (centres1 >= ll * ratio) & (centres1 < (ll + 1) * ratio)
            ref = fine[np.ix_(s0, s1)].mean()
            assert abs(out[k, ll] - ref) <= 2.0 / (f * ratio) + 1e-9


def test_stack_of_grids_is_resampled_on_the_last_two_axes() -> None:
    rng = np.random.default_rng(1)
    stack = rng.random((2, 3, 8, 8))
    out = resample_area(stack, 1.0, 2.0)
    assert out.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(out[1, 2], resample_area(stack[1, 2], 1.0, 2.0))


@pytest.mark.parametrize(
    ("grid", "d", "r"),
    [
        (np.zeros((4, 4)), 1.0, 0.5),  # finer than the grid
        (np.zeros((4, 4)), 0.0, 1.0),
        (np.zeros((4, 4)), 1.0, -2.0),
        (np.zeros((4, 4)), 1.0, float("nan")),
        (np.zeros((4, 4)), 1.0, 5.0),  # smaller than one sample
        (np.zeros(4), 1.0, 1.0),  # not a grid
        (np.full((4, 4), np.nan), 1.0, 2.0),
    ],
)
def test_bad_inputs_raise_input_error(grid: np.ndarray, d: float, r: float) -> None:
    with pytest.raises(InputError):
        resample_area(grid, d, r)
