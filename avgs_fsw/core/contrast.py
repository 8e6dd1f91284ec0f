"""The digital simulation's figure of merit: how much a subframe's gray levels vary.

FOM = sum over the subframe's samples of |g - mean(g)|: the digital stand-in for
removing the DC component of the video, rectifying the AC part and integrating.
Large means high contrast (rough); the normalised form divides by the sample
count so that subframes with different numbers of samples compare fairly.
Apply the sensor's ground resolution first (`resolution.resample_area`): the
paper computes the FOM over the resolvable samples.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.workspace import work_f64
from avgs_fsw.errors import InputError


def _as_samples(a: npt.ArrayLike, ndim: int, what: str) -> npt.NDArray[np.float64]:
    arr = np.asarray(a)
    if arr.ndim != ndim:
        raise InputError(f"{what} of shape {arr.shape}: need {ndim} axes")
    if arr.size == 0:
        raise InputError(f"{what} of shape {arr.shape} holds no samples")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise InputError(f"{what} of type {arr.dtype}: need real numbers")
    values = arr.astype(np.float64, copy=False)
    if not np.isfinite(values).all():
        raise InputError(f"{what} holds NaN or infinite values")
    return values


def _abs_dev_sum(values: npt.NDArray[np.float64] | npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
    """Sum of |g - mean g| over the last two axes, in float64 (float32 samples are taken to float64 by the
    first subtraction: exact, the numbers of a float64 copy).

    Deviations are taken after subtracting the first sample: the same value in exact
    arithmetic, less cancellation on a bright, low-contrast subframe, and exactly zero
    on a constant one.
    """
    # in a work array when the samples are C-ordered (a fresh result would be laid out the same way)
    work = work_f64("contrast.shifted", values.shape) if values.flags.c_contiguous else None
    shifted = np.subtract(values, values[..., :1, :1], out=work, dtype=np.float64)
    # np.mean and np.sum without their Python layers: the same reductions (mean = sum / count)
    mean = np.add.reduce(shifted, axis=(-2, -1), keepdims=True)
    np.true_divide(mean, shifted.shape[-2] * shifted.shape[-1], out=mean)
    np.subtract(shifted, mean, out=shifted)  # in place: one work array, not three
    np.abs(shifted, out=shifted)
    out: npt.NDArray[np.float64] = np.add.reduce(shifted, axis=(-2, -1))
    return out


def digital_fom(subframe: npt.ArrayLike, normalized: bool = False) -> float:
    """The figure of merit of one subframe (lines x elements): sum of |g - mean g|.

    With `normalized`, the sum is divided by the number of samples (mean absolute
    deviation, in gray-level units).
    """
    values = _as_samples(subframe, 2, "subframe")
    total = float(_abs_dev_sum(values))
    return total / values.size if normalized else total


def digital_foms(subframes: npt.ArrayLike, normalized: bool = True) -> npt.NDArray[np.float64]:
    """Figures of merit of a scan shaped (rows, cols, lines, elements) -> (rows, cols).

    Normalised by default: per-sample values are what telemetry and the command line
    show; the choice is the same either way when every subframe has the same size.
    """
    return _digital_foms(_as_samples(subframes, 4, "subframes"), normalized)


def _digital_foms(values: npt.NDArray[np.float64] | npt.NDArray[np.float32],
                  normalized: bool = True) -> npt.NDArray[np.float64]:
    """`digital_foms` of samples known good: float64 or float32, (rows, cols, lines, elements), none empty,
    all finite."""
    total = _abs_dev_sum(values)
    if normalized:
        total = total / float(values.shape[2] * values.shape[3])
    return total
