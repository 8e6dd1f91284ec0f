"""The laboratory suitability rating, computed from the video signal a dissector would produce.

Each subframe is laid out as a time-ordered raster signal (lines top to bottom,
elements left to right, at `pixel_clock_hz`), passed through the paper's
filters as digital Butterworth filters (noise low-pass; a DC channel; a mid
band; a high band), rectified and averaged, and combined as

    rating = a (|VM| - b) / (|VL| - c) + (|VH| - d) / (|VL| - e).

The filters are linear, so with b..e at zero the rating does not change when
the scene's brightness is scaled: the AC-to-DC ratio the paper relies on.
Low is smooth. See docs/algorithms.md for the pixel clock and band choices.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.workspace import work_f64
from avgs_fsw.errors import InputError, ParamError
from avgs_fsw.params import param


def _sps() -> Any:
    """scipy.signal, imported on first use: it costs half a second of start-up that most runs never need."""
    from scipy import signal

    return signal


_OFFSET_LIMIT = 1.0e4


@dataclass(frozen=True, slots=True)
class LabRatingParams:
    """Weights, offsets and the filter bank of the lab rating.

    Offsets b..e are in the units of the samples given (fraction of full scale for
    float scans, counts for integer ones). Corner frequencies are in signal time at
    `pixel_clock_hz`; one that reaches the Nyquist frequency is dropped (a low-pass
    becomes a pass-through, a band's upper edge is removed).
    """

    a: float = param(1.0, unit="", min=0.0, max=1000.0,
                     doc="weight of the mid-band ratio (chosen empirically in the paper)")
    b: float = param(0.0, unit="sample", min=-_OFFSET_LIMIT, max=_OFFSET_LIMIT,
                     doc="noise/offset correction subtracted from |VM|")
    c: float = param(0.0, unit="sample", min=-_OFFSET_LIMIT, max=_OFFSET_LIMIT,
                     doc="offset correction subtracted from |VL| in the mid-band ratio")
    d: float = param(0.0, unit="sample", min=-_OFFSET_LIMIT, max=_OFFSET_LIMIT,
                     doc="noise/offset correction subtracted from |VH|")
    e: float = param(0.0, unit="sample", min=-_OFFSET_LIMIT, max=_OFFSET_LIMIT,
                     doc="offset correction subtracted from |VL| in the high-band ratio")
    pixel_clock_hz: float = param(100.0e3, unit="Hz", min=1.0e3, max=1.0e9,
                                  doc="element rate of the raster: 9 x 100 x 100 samples in 0.9 s")
    noise_lowpass_hz: float = param(30.0e3, unit="Hz", min=1.0, max=1.0e9,
                                    doc="noise low-pass ahead of the three channels")
    dc_lowpass_hz: float = param(20.0, unit="Hz", min=0.01, max=1.0e9,
                                 doc="corner of the DC channel (the paper prints 20 kHz)")
    mid_band_hz: tuple[float, float] = param((30.0, 9.0e3), unit="Hz", min=0.01, max=1.0e9,
                                             doc="mid band (low, high)")
    high_band_hz: tuple[float, float] = param((1.0e3, 30.0e3), unit="Hz", min=0.01, max=1.0e9,
                                              doc="high band (low, high)")
    filter_order: int = param(2, unit="", min=1, max=8,
                              doc="Butterworth order of each low-pass and of each band edge")
    zero_phase: bool = param(False, doc="filter forward and backward (not causal) instead of "
                                        "causally as an analog filter does")
    retrace_samples: int = param(0, unit="sample", min=0, max=10000,
                                 doc="samples of line retrace between lines (signal ramps to "
                                     "the next line's start; not integrated)")
    dark_floor: float = param(1.0e-9, unit="sample", min=0.0, max=_OFFSET_LIMIT,
                              doc="a denominator |VL| - c or |VL| - e at or below this gives "
                                  "an infinite rating (too dark to judge)")

    def __post_init__(self) -> None:
        nyq = self.pixel_clock_hz / 2.0
        for name, band in (("mid_band_hz", self.mid_band_hz), ("high_band_hz", self.high_band_hz)):
            if len(band) != 2 or not band[0] < band[1]:
                raise ParamError(f"{name}: {band} must be (low, high) with low < high")
            if band[0] >= nyq:
                raise ParamError(f"{name}: lower edge {band[0]:g} Hz is at or above the Nyquist "
                                 f"frequency {nyq:g} Hz of a {self.pixel_clock_hz:g} Hz pixel clock")
        if self.dc_lowpass_hz >= nyq:
            raise ParamError(f"dc_lowpass_hz: {self.dc_lowpass_hz:g} Hz is at or above the Nyquist "
                             f"frequency {nyq:g} Hz")


_NYQ_FRACTION = 0.999  # a corner this close to Nyquist is treated as "no filter"


@functools.lru_cache(maxsize=64)
def _sos(kind: str, order: int, corners_hz: tuple[float, ...], fs_hz: float) -> npt.NDArray[np.float64] | None:
    """Second-order sections of one filter, or None for a pass-through."""
    nyq = fs_hz / 2.0
    if kind == "lowpass":
        if corners_hz[0] >= _NYQ_FRACTION * nyq:
            return None
        sos = _sps().butter(order, corners_hz[0], btype="lowpass", fs=fs_hz, output="sos")
    else:
        lo, hi = corners_hz
        if hi >= _NYQ_FRACTION * nyq:
            sos = _sps().butter(order, lo, btype="highpass", fs=fs_hz, output="sos")
        else:
            sos = _sps().butter(order, (lo, hi), btype="bandpass", fs=fs_hz, output="sos")
    out: npt.NDArray[np.float64] = np.asarray(sos, dtype=np.float64)
    return out  # cached and shared: callers must not modify it


@functools.lru_cache(maxsize=64)
def _zi(sos: bytes, n_sections: int) -> npt.NDArray[np.float64]:
    arr = np.frombuffer(sos, dtype=np.float64).reshape(n_sections, 6)
    out: npt.NDArray[np.float64] = np.asarray(_sps().sosfilt_zi(arr), dtype=np.float64)
    out.setflags(write=False)
    return out


def _filter(sos: npt.NDArray[np.float64] | None, x: npt.NDArray[np.float64],
            zero_phase: bool) -> npt.NDArray[np.float64]:
    """Filter each row of x (batch, time); causal filters start settled on the first sample."""
    if sos is None:
        return x
    if zero_phase:
        y: npt.NDArray[np.float64] = _sps().sosfiltfilt(sos, x, axis=-1)
        return y
    zi = _zi(sos.tobytes(), sos.shape[0])[:, None, :] * x[None, :, :1]
    out, _ = _sps().sosfilt(sos, x, axis=-1, zi=zi)
    result: npt.NDArray[np.float64] = out
    return result


@functools.cache
def _sos_kernel() -> Callable[[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]], None] | None:
    """scipy's compiled loop behind `sosfilt` (filters a C-ordered float64 batch in place), or None.

    `sosfilt` copies its input and its initial state on every call; calling the loop on work
    arrays instead saves those copies, with the same arithmetic. Not public in scipy: if a
    release moves it, `sosfilt` itself is used.
    """
    try:
        from scipy.signal._sosfilt import _sosfilt
    except ImportError:  # pragma: no cover - depends on the scipy release
        return None
    kernel: Callable[[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]], None] = _sosfilt
    return kernel


def _filter_into(sos: npt.NDArray[np.float64], x: npt.NDArray[np.float64],
                 out: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """`_filter(sos, x, zero_phase=False)` written into `out` (C-ordered, x's shape): the same numbers."""
    zi = np.ascontiguousarray(_zi(sos.tobytes(), sos.shape[0])[None, :, :] * x[:, None, :1])
    np.copyto(out, x)
    kernel = _sos_kernel()
    if kernel is None:  # pragma: no cover - depends on the scipy release
        out[...] = _filter(sos, x, False)
    else:
        kernel(np.ascontiguousarray(sos), out, zi)
    return out


def lab_filter(sos: npt.NDArray[np.float64], x: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Each row of x (batch, time) through the second-order sections `sos`, causally, starting settled on its
    first sample: `scipy.signal.sosfilt` with that initial state, without its copies."""
    v = np.ascontiguousarray(x, dtype=np.float64)
    if v.ndim != 2:
        raise InputError(f"signals of shape {v.shape}: need (batch, time)")
    return _filter_into(np.asarray(sos, dtype=np.float64), v, np.empty_like(v))


def _as_raster_input(a: npt.ArrayLike, what: str) -> npt.NDArray[np.float64]:
    arr = np.asarray(a)
    if arr.ndim < 2 or arr.shape[-1] < 1 or arr.shape[-2] < 1:
        raise InputError(f"{what} of shape {arr.shape}: need lines x elements")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise InputError(f"{what} of type {arr.dtype}: need real numbers")
    values = arr.astype(np.float64, copy=False)
    if not np.isfinite(values).all():
        raise InputError(f"{what} holds NaN or infinite values")
    return values


def _raster(values: npt.NDArray[np.float64], retrace: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """(batch, lines, elements) -> signals (batch, time) and the mask of active (integrated) samples."""
    batch, lines, elements = values.shape
    if retrace == 0 or lines == 1:
        return values.reshape(batch, lines * elements), np.ones(lines * elements, dtype=np.bool_)
    last = values[:, :-1, -1:]
    first_next = values[:, 1:, :1]
    t = np.arange(1, retrace + 1, dtype=np.float64) / (retrace + 1)
    ramp = last + (first_next - last) * t  # (batch, lines-1, retrace)
    body = np.concatenate([values[:, :-1, :], ramp], axis=2).reshape(batch, -1)
    sig = np.concatenate([body, values[:, -1, :]], axis=1)
    mask_line = np.concatenate([np.ones(elements, np.bool_), np.zeros(retrace, np.bool_)])
    mask = np.concatenate([np.tile(mask_line, lines - 1), np.ones(elements, np.bool_)])
    return sig, mask


def raster_signal(subframe: npt.ArrayLike, params: LabRatingParams | None = None) -> npt.NDArray[np.float64]:
    """The time-ordered video signal of one subframe (lines x elements), one sample per clock.

    Lines run top to bottom and elements left to right; with `retrace_samples` > 0 each
    line is followed by a linear ramp to the next line's first element.
    """
    p = params or LabRatingParams()
    values = _as_raster_input(subframe, "subframe")
    if values.ndim != 2:
        raise InputError(f"subframe of shape {values.shape}: need lines x elements")
    sig, _ = _raster(values[None], p.retrace_samples)
    out: npt.NDArray[np.float64] = sig[0]
    return out


def lab_channels(subframes: npt.ArrayLike, params: LabRatingParams | None = None) -> npt.NDArray[np.float64]:
    """|VL|, |VM|, |VH| (rectified averages) of subframes shaped (..., lines, elements) -> (..., 3).

    All subframes are filtered in one vectorised call per filter.
    """
    return _lab_channels(_as_raster_input(subframes, "subframes"), params or LabRatingParams())


def _lab_channels(values: npt.NDArray[np.float64], p: LabRatingParams) -> npt.NDArray[np.float64]:
    """`lab_channels` of samples known good (`_as_raster_input`'s checks passed)."""
    lead = values.shape[:-2]
    flat = values.reshape((-1, *values.shape[-2:]))
    sig, mask = _raster(flat, p.retrace_samples)
    fs = p.pixel_clock_hz
    order = p.filter_order
    noise = _sos("lowpass", order, (p.noise_lowpass_hz,), fs)
    bands = (_sos("lowpass", order, (p.dc_lowpass_hz,), fs), _sos("bandpass", order, tuple(p.mid_band_hz), fs),
             _sos("bandpass", order, tuple(p.high_band_hz), fs))
    all_active = bool(mask.all())
    avg = np.empty((flat.shape[0], 3), dtype=np.float64)
    if all_active and not p.zero_phase and sig.flags.c_contiguous:
        # in two work arrays: the cleaned signal, and each channel in turn, rectified in place
        clean = sig if noise is None else _filter_into(noise, sig, work_f64("lab.clean", sig.shape))
        for k, sos in enumerate(bands):
            if sos is None:
                avg[:, k] = np.abs(clean).mean(axis=1)
                continue
            y = _filter_into(sos, clean, work_f64("lab.channel", sig.shape))
            np.abs(y, out=y)
            avg[:, k] = y.mean(axis=1)
        return avg.reshape((*lead, 3))
    clean = _filter(noise, sig, p.zero_phase)
    dc, mid, high = (_filter(sos, clean, p.zero_phase) for sos in bands)
    for k, y in enumerate((dc, mid, high)):
        active = y if all_active else y[:, mask]
        avg[:, k] = np.abs(active).mean(axis=1)
    return avg.reshape((*lead, 3))


def combine_channels(ch: npt.NDArray[np.float64], p: LabRatingParams) -> npt.NDArray[np.float64]:
    """Ratings from the channels of `lab_channels` (..., 3) -> (...); +inf where too dark to judge."""
    vl, vm, vh = ch[..., 0], ch[..., 1], ch[..., 2]
    den_m = vl - p.c
    den_h = vl - p.e
    dark = (den_m <= p.dark_floor) | (den_h <= p.dark_floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        rating = p.a * (vm - p.b) / den_m + (vh - p.d) / den_h
    out: npt.NDArray[np.float64] = np.where(dark, math.inf, rating)
    return out


def lab_rating(subframe: npt.ArrayLike, params: LabRatingParams | None = None) -> float:
    """The suitability rating of one subframe (lines x elements); +inf if too dark to judge."""
    values = _as_raster_input(subframe, "subframe")
    if values.ndim != 2:
        raise InputError(f"subframe of shape {values.shape}: need lines x elements")
    p = params or LabRatingParams()
    return float(combine_channels(lab_channels(values, p), p))


def lab_ratings(subframes: npt.ArrayLike, params: LabRatingParams | None = None) -> npt.NDArray[np.float64]:
    """Ratings of a scan shaped (rows, cols, lines, elements) -> (rows, cols); low is smooth."""
    values = _as_raster_input(subframes, "subframes")
    if values.ndim != 4:
        raise InputError(f"subframes of shape {values.shape}: need rows x cols x lines x elements")
    return _lab_ratings(values, params or LabRatingParams())


def _lab_ratings(values: npt.NDArray[np.float64], p: LabRatingParams) -> npt.NDArray[np.float64]:
    """`lab_ratings` of samples known good: float64, (rows, cols, lines, elements), none empty, all finite."""
    return combine_channels(_lab_channels(values, p), p)
