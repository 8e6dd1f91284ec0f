"""Sensor resolution model: what a camera of ground resolution r sees of a grid of spacing d.

Each output sample is the exact area-weighted mean of the input cells its
footprint covers, so the ratio r/d need not be an integer (the paper's model,
generalised: its example is 12 x 12 points at 0.914 m seen at 1.828 m, giving
6 x 6 means of 2 x 2 blocks).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from avgs_fsw.errors import InputError

# floor(n d / r) is taken with this relative slack so that 12 * 0.914 / 1.828 counts as 6,
# not 5.999999999999999.
_FLOOR_SLACK = 1e-9


def area_weights(n_in: int, ratio: float) -> npt.NDArray[np.float64]:
    """Matrix W (n_out x n_in) with W[k, i] the share of output sample k covered by input cell i.

    Output sample k spans input coordinates [k*ratio, (k+1)*ratio) in cell units; each
    row sums to one, so `W @ x` is the area-weighted mean along one axis.
    """
    n_out = math.floor(n_in / ratio * (1.0 + _FLOOR_SLACK))
    if n_out < 1:
        raise InputError(f"{n_in} cells at a ratio of {ratio:g} give no output sample")
    lo = np.arange(n_out, dtype=np.float64)[:, None] * ratio
    hi = np.minimum(lo + ratio, float(n_in))
    cells = np.arange(n_in, dtype=np.float64)[None, :]
    overlap = np.clip(np.minimum(hi, cells + 1.0) - np.maximum(lo, cells), 0.0, None)
    weights: npt.NDArray[np.float64] = overlap / overlap.sum(axis=1, keepdims=True)
    return weights


def resampled_shape(shape: tuple[int, int], spacing_m: float, resolution_m: float) -> tuple[int, int]:
    """The output shape floor(n d / r) per axis that `resample_area` gives."""
    _check_scales(spacing_m, resolution_m)
    ratio = resolution_m / spacing_m
    return (math.floor(shape[0] / ratio * (1.0 + _FLOOR_SLACK)),
            math.floor(shape[1] / ratio * (1.0 + _FLOOR_SLACK)))


def _check_scales(spacing_m: float, resolution_m: float) -> None:
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise InputError(f"grid spacing {spacing_m} m: must be a positive number")
    if not (math.isfinite(resolution_m) and resolution_m > 0.0):
        raise InputError(f"ground resolution {resolution_m} m: must be a positive number")
    if resolution_m < spacing_m * (1.0 - _FLOOR_SLACK):
        raise InputError(
            f"ground resolution {resolution_m} m is finer than the grid spacing {spacing_m} m: "
            "the grid cannot show detail it does not hold"
        )


def resample_area(grid: npt.ArrayLike, spacing_m: float, resolution_m: float) -> npt.NDArray[np.float64]:
    """Area-average `grid` (spacing `spacing_m`) to samples of size `resolution_m` >= spacing.

    Works on the last two axes (so a stack of grids is resampled at once); the output
    has floor(n * spacing / resolution) samples per axis, aligned with the grid's first
    cell; a remainder of less than one output sample at the far edge is dropped.
    """
    _check_scales(spacing_m, resolution_m)
    arr = np.asarray(grid)
    if arr.ndim < 2:
        raise InputError(f"grid of shape {arr.shape}: need at least two axes")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise InputError(f"grid of type {arr.dtype}: need real numbers")
    values = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(values)):
        raise InputError("grid holds NaN or infinite values")
    ratio = resolution_m / spacing_m
    n0, n1 = values.shape[-2], values.shape[-1]
    out_shape = resampled_shape((n0, n1), spacing_m, resolution_m)
    if out_shape[0] < 1 or out_shape[1] < 1:
        raise InputError(
            f"a {n0} x {n1} grid at {spacing_m} m seen at {resolution_m} m is smaller than one sample"
        )
    w0 = area_weights(n0, ratio)
    w1 = area_weights(n1, ratio)
    out: npt.NDArray[np.float64] = np.einsum("ki,...ij,lj->...kl", w0, values, w1, optimize=True)
    return out
