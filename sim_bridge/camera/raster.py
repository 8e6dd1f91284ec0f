"""The dissector's video signal in time order, as the lab rating's analogue filters would see it.

The beam reads subframe by subframe (row-major over the grid: A11, A12, ...,
A21, ...), each line by line (top to bottom) and each line element by element
(left to right), one sample per pixel-clock period. Between two lines of a
subframe the signal sits at the blank level for the line retrace; between two
subframes for the subframe retrace. Sample k of the signal is at k / pixel_clock_hz
seconds after the scan starts.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from sim_bridge.errors import SimError


def _blank_samples(duration_s: float, pixel_clock_hz: float, what: str) -> int:
    if not pixel_clock_hz > 0.0:
        raise SimError(f"pixel_clock_hz must be positive, got {pixel_clock_hz}")
    if not duration_s >= 0.0:
        raise SimError(f"{what} must be non-negative, got {duration_s}")
    return round(duration_s * pixel_clock_hz)


def _layout(shape: Sequence[int], pixel_clock_hz: float, line_retrace_s: float,
            subframe_retrace_s: float) -> tuple[int, int, int, int, int, int]:
    """(rows, cols, lines, elements, blank samples between lines, signal samples per subframe)."""
    if len(shape) != 4 or min(shape) < 1:
        raise SimError(f"scan shape must be (rows, cols, lines, elements) > 0, got {tuple(shape)}")
    rows, cols, lines, elements = (int(n) for n in shape)
    n_line = _blank_samples(line_retrace_s, pixel_clock_hz, "line_retrace_s")
    n_sub = _blank_samples(subframe_retrace_s, pixel_clock_hz, "subframe_retrace_s")
    per_sub = lines * elements + (lines - 1) * n_line + n_sub
    return rows, cols, lines, elements, n_line, per_sub


def raster_indices(shape: Sequence[int], pixel_clock_hz: float, *, line_retrace_s: float = 0.0,
                   subframe_retrace_s: float = 0.0) -> npt.NDArray[np.int64]:
    """Position in the signal of each sample of a (rows, cols, lines, elements) scan."""
    rows, cols, lines, elements, n_line, per_sub = _layout(shape, pixel_clock_hz, line_retrace_s,
                                                           subframe_retrace_s)
    sub = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols, 1, 1) * per_sub
    line = np.arange(lines, dtype=np.int64).reshape(1, 1, lines, 1) * (elements + n_line)
    elem = np.arange(elements, dtype=np.int64).reshape(1, 1, 1, elements)
    return sub + line + elem


def raster_length(shape: Sequence[int], pixel_clock_hz: float, *, line_retrace_s: float = 0.0,
                  subframe_retrace_s: float = 0.0) -> int:
    """Number of pixel-clock periods the scan takes, retraces included (none after the last).

    The last sample's place in `raster_indices` plus one, worked out without the index array."""
    rows, cols, lines, elements, n_line, per_sub = _layout(shape, pixel_clock_hz, line_retrace_s,
                                                           subframe_retrace_s)
    return (rows * cols - 1) * per_sub + (lines - 1) * (elements + n_line) + elements


def raster_signal(subframes: npt.ArrayLike, pixel_clock_hz: float, *, line_retrace_s: float = 0.0,
                  subframe_retrace_s: float = 0.0, blank_level: float = 0.0) -> npt.NDArray[np.float32]:
    """The scan's samples as one time-ordered 1-D signal at `pixel_clock_hz`, with blanking."""
    a = np.asarray(subframes, dtype=np.float32)
    if a.ndim != 4:
        raise SimError(f"subframes must be (rows, cols, lines, elements), got shape {a.shape}")
    idx = raster_indices(a.shape, pixel_clock_hz, line_retrace_s=line_retrace_s,
                         subframe_retrace_s=subframe_retrace_s)
    out = np.full(int(idx[-1, -1, -1, -1]) + 1, blank_level, dtype=np.float32)
    out[idx.ravel()] = a.ravel()
    return out


def raster_times_s(shape: Sequence[int], pixel_clock_hz: float, *, line_retrace_s: float = 0.0,
                   subframe_retrace_s: float = 0.0) -> npt.NDArray[np.float64]:
    """Time (s from the start of the scan) at which each sample of the scan is read."""
    idx = raster_indices(shape, pixel_clock_hz, line_retrace_s=line_retrace_s,
                         subframe_retrace_s=subframe_retrace_s)
    return idx / float(pixel_clock_hz)


def subframes_from_raster(signal: npt.ArrayLike, shape: Sequence[int], pixel_clock_hz: float, *,
                          line_retrace_s: float = 0.0, subframe_retrace_s: float = 0.0) -> npt.NDArray[np.float32]:
    """The (rows, cols, lines, elements) samples back out of a raster signal."""
    s = np.asarray(signal, dtype=np.float32)
    idx = raster_indices(shape, pixel_clock_hz, line_retrace_s=line_retrace_s,
                         subframe_retrace_s=subframe_retrace_s)
    if s.ndim != 1 or s.size < int(idx[-1, -1, -1, -1]) + 1:
        raise SimError(f"raster signal of {s.size} samples is too short for scan shape {tuple(shape)}")
    return s[idx]
