"""The raster video signal reads the scan in the dissector's order, with blanking between lines and subframes."""

import numpy as np
import pytest

from sim_bridge.camera import (
    raster_indices,
    raster_length,
    raster_signal,
    raster_times_s,
    subframes_from_raster,
)
from sim_bridge.errors import SimError

SHAPE = (2, 3, 4, 5)  # rows, cols, lines, elements


def coded() -> np.ndarray:
    """Each sample's value encodes its (row, col, line, element)."""
    r, c, ln, e = np.indices(SHAPE)
    return (r * 1000 + c * 100 + ln * 10 + e).astype(np.float32)


def test_no_blanking_is_subframe_by_subframe_line_by_line_element_by_element() -> None:
    sig = raster_signal(coded(), 1e5)
    expect = [r * 1000 + c * 100 + ln * 10 + e
              for r in range(2) for c in range(3) for ln in range(4) for e in range(5)]
    np.testing.assert_array_equal(sig, np.array(expect, np.float32))


def test_blanking_between_lines_and_subframes() -> None:
    clock = 1e5  # 10 us per sample
    sig = raster_signal(coded(), clock, line_retrace_s=20e-6, subframe_retrace_s=70e-6, blank_level=-1.0)
    per_sub = 4 * 5 + 3 * 2 + 7
    assert sig.size == raster_length(SHAPE, clock, line_retrace_s=20e-6, subframe_retrace_s=70e-6)
    assert sig.size == 6 * per_sub - 7
    np.testing.assert_array_equal(sig[:5], [0, 1, 2, 3, 4])  # A11, first line
    np.testing.assert_array_equal(sig[5:7], [-1, -1])  # line retrace
    np.testing.assert_array_equal(sig[7:12], [10, 11, 12, 13, 14])  # second line
    np.testing.assert_array_equal(sig[per_sub - 7:per_sub], [-1] * 7)  # subframe retrace
    assert sig[per_sub] == 100  # A12 starts
    assert sig[3 * per_sub] == 1000  # A21: the grid is read row by row
    assert np.count_nonzero(sig == -1.0) == 6 * 3 * 2 + 5 * 7


def test_times_and_round_trip() -> None:
    kw = {"line_retrace_s": 20e-6, "subframe_retrace_s": 70e-6}
    t = raster_times_s(SHAPE, 1e5, **kw)
    assert t[0, 0, 0, 1] == pytest.approx(10e-6)
    assert t[0, 0, 1, 0] == pytest.approx(70e-6)
    assert t[0, 1, 0, 0] == pytest.approx((4 * 5 + 3 * 2 + 7) * 10e-6)
    idx = raster_indices(SHAPE, 1e5, **kw)
    assert np.all(np.diff(idx.ravel()) > 0)  # row-major order is time order
    sig = raster_signal(coded(), 1e5, **kw)
    np.testing.assert_array_equal(subframes_from_raster(sig, SHAPE, 1e5, **kw), coded())
    with pytest.raises(SimError, match="too short"):
        subframes_from_raster(sig[:-1], SHAPE, 1e5, **kw)
    with pytest.raises(SimError, match="shape"):
        raster_signal(np.zeros((3, 4)), 1e5)
