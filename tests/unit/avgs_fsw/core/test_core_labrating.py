"""Lab rating from the filtered raster video signal."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avgs_fsw.core.labrating import (
    LabRatingParams,
    lab_channels,
    lab_rating,
    lab_ratings,
    raster_signal,
)
from avgs_fsw.errors import InputError, ParamError
from avgs_fsw.params import from_mapping, with_overrides

LINES = ELEMENTS = 100


def scene(seed: int, rocks: int) -> np.ndarray:
    """A lit, non-negative 100 x 100 subframe: smooth shading plus `rocks` bright/dark blobs."""
    rng = np.random.default_rng(seed)
    i, j = np.mgrid[0:LINES, 0:ELEMENTS].astype(np.float64)
    img = 0.5 + 0.05 * np.sin(i / 17.0) + 0.04 * np.cos(j / 23.0)
    for _ in range(rocks):
        ci, cj, r = rng.uniform(0, LINES), rng.uniform(0, ELEMENTS), rng.uniform(1.0, 4.0)
        blob = np.exp(-((i - ci) ** 2 + (j - cj) ** 2) / (2 * r * r))
        img += rng.choice([-0.3, 0.35]) * blob
    return np.clip(img, 0.02, None)


def grating(cycles_per_line: float = 0.0, cycles_per_frame: float = 0.0) -> np.ndarray:
    i, j = np.mgrid[0:LINES, 0:ELEMENTS].astype(np.float64)
    return 0.5 + 0.2 * np.sin(2 * np.pi * (cycles_per_line * j / ELEMENTS + cycles_per_frame * i / LINES))


FACTORS = [0.25, 0.4, 0.7, 1.0, 1.6, 2.5, 4.0]


@pytest.mark.parametrize("zero_phase", [False, True])
@pytest.mark.parametrize("factor", FACTORS)
def test_rating_is_unchanged_by_brightness_scaling(factor: float, zero_phase: bool) -> None:
    p = LabRatingParams(a=1.7, zero_phase=zero_phase)
    sub = scene(1, 40)
    base = lab_rating(sub, p)
    assert base > 0.0
    assert lab_rating(sub * factor, p) == pytest.approx(base, rel=0.01)


@settings(max_examples=60, deadline=None)
@given(factor=st.floats(0.25, 4.0), seed=st.integers(0, 10_000), rocks=st.integers(0, 60))
def test_scan_ratings_are_unchanged_by_brightness_scaling(factor: float, seed: int, rocks: int) -> None:
    subs = np.stack([scene(seed + k, rocks + 5 * k) for k in range(4)]).reshape(2, 2, LINES, ELEMENTS)
    base = lab_ratings(subs)
    np.testing.assert_allclose(lab_ratings(subs * factor), base, rtol=0.01)


def test_offsets_break_the_invariance_as_the_paper_says_they_correct_for() -> None:
    # The check above can fail: with a dark-current offset in the denominator the ratio drifts.
    p = LabRatingParams(c=0.05, e=0.05)
    sub = scene(1, 40)
    assert abs(lab_rating(sub * 0.25, p) / lab_rating(sub, p) - 1.0) > 0.05


def test_rough_subframe_rates_higher_than_smooth() -> None:
    smooth, rough = scene(4, 2), scene(4, 80)
    assert lab_rating(rough) > 2.0 * lab_rating(smooth)


def test_dc_channel_is_the_mean_brightness_for_low_and_high_corners() -> None:
    sub = scene(9, 30)
    for corner in (20.0, 20.0e3):
        vl = lab_channels(sub, LabRatingParams(dc_lowpass_hz=corner))[0]
        assert vl == pytest.approx(sub.mean(), rel=0.02)


def test_bands_separate_fine_along_line_detail_from_line_to_line_changes() -> None:
    # At 100 kHz a 100-element line lasts 1 ms: 20 cycles per line is 20 kHz (high band only),
    # 5 cycles per 100 lines is 50 Hz (mid band only).
    _, vm_fine, vh_fine = lab_channels(grating(cycles_per_line=20.0))
    _, vm_slow, vh_slow = lab_channels(grating(cycles_per_frame=5.0))
    assert vh_fine > 3.0 * vm_fine
    assert vh_slow < 0.3 * vm_slow
    # 3 kHz lies in both bands.
    _, vm_mid, vh_mid = lab_channels(grating(cycles_per_line=3.0))
    assert 0.5 < vh_mid / vm_mid < 2.0


def test_noise_lowpass_cuts_above_30_khz() -> None:
    sub = grating(cycles_per_line=45.0)  # 45 kHz
    with_lp = lab_channels(sub)[2]
    without = lab_channels(sub, LabRatingParams(noise_lowpass_hz=1.0e6))[2]  # above Nyquist: off
    assert with_lp < 0.6 * without
    assert lab_channels(grating(cycles_per_line=15.0))[2] > 2.0 * with_lp


def test_pixel_clock_sets_where_the_bands_fall() -> None:
    # The same raster at a 10x faster clock moves 2 cycles/line from 2 kHz to 20 kHz,
    # leaving the mid band (upper edge 9 kHz).
    sub = grating(cycles_per_line=2.0)
    _, vm_slow, _ = lab_channels(sub)
    _, vm_fast, _ = lab_channels(sub, LabRatingParams(pixel_clock_hz=1.0e6))
    assert vm_fast < 0.5 * vm_slow


def test_raster_is_lines_then_elements_in_time_order() -> None:
    sub = np.arange(12, dtype=np.float64).reshape(3, 4)
    np.testing.assert_array_equal(raster_signal(sub), np.arange(12.0))
    sig = raster_signal(sub, LabRatingParams(retrace_samples=3))
    assert sig.shape == (12 + 2 * 3,)
    np.testing.assert_array_equal(sig[:4], [0, 1, 2, 3])
    np.testing.assert_allclose(sig[4:7], [3 + (4 - 3) * k / 4 for k in (1, 2, 3)])
    np.testing.assert_array_equal(sig[7:11], [4, 5, 6, 7])


def test_retrace_keeps_the_invariance() -> None:
    p = LabRatingParams(retrace_samples=12)
    sub = scene(3, 30)
    assert lab_rating(sub * 3.0, p) == pytest.approx(lab_rating(sub, p), rel=1e-6)


def test_scan_ratings_match_one_by_one_and_have_the_grid_shape() -> None:
    subs = np.stack([scene(k, 10 * k) for k in range(9)]).reshape(3, 3, LINES, ELEMENTS)
    out = lab_ratings(subs)
    assert out.shape == (3, 3)
    for r in range(3):
        for c in range(3):
            assert out[r, c] == pytest.approx(lab_rating(subs[r, c]), rel=1e-12)


def test_combination_follows_the_paper_formula() -> None:
    sub = scene(2, 25)
    vl, vm, vh = lab_channels(sub)
    p = LabRatingParams(a=2.5, b=0.001, c=0.01, d=0.002, e=0.02)
    expected = 2.5 * (vm - 0.001) / (vl - 0.01) + (vh - 0.002) / (vl - 0.02)
    assert lab_rating(sub, p) == pytest.approx(expected, rel=1e-12)


def test_dark_subframe_rates_infinite() -> None:
    assert lab_rating(np.zeros((LINES, ELEMENTS))) == math.inf
    p = LabRatingParams(c=0.6)  # |VL| - c <= 0 for a scene of mean ~0.5
    assert lab_rating(scene(1, 10), p) == math.inf
    subs = np.stack([scene(1, 10), np.zeros((LINES, ELEMENTS))]).reshape(1, 2, LINES, ELEMENTS)
    out = lab_ratings(subs)
    assert math.isfinite(out[0, 0]) and out[0, 1] == math.inf


def test_params_are_checked() -> None:
    with pytest.raises(ParamError):
        LabRatingParams(mid_band_hz=(9.0e3, 30.0))
    with pytest.raises(ParamError):
        LabRatingParams(pixel_clock_hz=1.0e3)  # 30 Hz..9 kHz fine, 1 kHz high-band edge at Nyquist
    with pytest.raises(ParamError):
        from_mapping(LabRatingParams, {"filter_order": 0})
    p = with_overrides(LabRatingParams(), ["high_band_hz=2000,20000", "a=3"])
    assert p.high_band_hz == (2000.0, 20000.0) and p.a == 3.0
    # A corner at or above Nyquist is dropped rather than refused.
    slow = dataclasses.replace(LabRatingParams(), pixel_clock_hz=40.0e3)
    assert math.isfinite(lab_rating(scene(1, 10), slow))


@pytest.mark.parametrize("bad", [np.zeros(10), np.full((4, 4), np.nan), np.zeros((0, 4))])
def test_bad_input_raises(bad: np.ndarray) -> None:
    with pytest.raises(InputError):
        lab_rating(bad)


def test_bad_scan_shape_raises() -> None:
    with pytest.raises(InputError):
        lab_ratings(np.zeros((9, 100, 100)))
