"""Fine-texture contrast: how much neighbouring samples differ, against the subframe's brightness.

    FOM = (mean |g[i+1, j] - g[i, j]| + mean |g[i, j+1] - g[i, j]|) / mean g

The numerator is a high-pass of the image (the paper's high band, along both
axes instead of along the lines only); dividing by the mean level makes it an
AC-to-DC ratio, independent of the exposure, so a dark subframe does not pass
for a smooth one. Rocks and the small shadows they cast at a low sun are fine
texture; albedo patches and the shading of large slopes are not, and weigh
little. Low is smooth. Measured on `paper-lab` (docs/validation.md) it ranks
subframes by their true safe fraction far better than the digital figure of
merit from high altitude down.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.workspace import work_f64
from avgs_fsw.errors import InputError


def gradient_contrast(subframes: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The texture figure of merit of a scan shaped (rows, cols, lines, elements) -> (rows, cols)."""
    values = np.asarray(subframes)
    if values.ndim != 4 or min(values.shape[2:]) < 2:
        raise InputError(f"subframes of shape {values.shape}: need (rows, cols, lines >= 2, elements >= 2)")
    if not np.issubdtype(values.dtype, np.number) or np.issubdtype(values.dtype, np.complexfloating):
        raise InputError(f"subframes of type {values.dtype}: need real numbers")
    v = values.astype(np.float64, copy=False)
    if not np.isfinite(v).all():
        raise InputError("subframes hold NaN or infinite values")
    return _gradient_contrast(v)


def _gradient_contrast(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """`gradient_contrast` of samples known good: float64, (rows, cols, lines >= 2, elements >= 2), all finite."""
    if v.flags.c_contiguous:
        # |differences| down the lines, then along them, in one work array (the numbers of np.diff)
        rows, cols, lines, elems = v.shape
        n_lines = rows * cols * (lines - 1) * elems
        work = work_f64("texture.differences", (n_lines + rows * cols * lines * (elems - 1),))
        d_lines = work[:n_lines].reshape(rows, cols, lines - 1, elems)
        d_elems = work[n_lines:].reshape(rows, cols, lines, elems - 1)
        np.subtract(v[:, :, 1:, :], v[:, :, :-1, :], out=d_lines)
        # along the lines on the flat samples (one run; a line at a time is slower), then each line's own
        # differences taken out of it (the one from a line's last sample to the next line's first is dropped)
        flat = v.reshape(-1)
        along = work_f64("texture.along", (flat.size,))
        np.subtract(flat[1:], flat[:-1], out=along[:-1])
        np.copyto(d_elems, along.reshape(v.shape)[:, :, :, :-1])
        np.abs(work, out=work)
        # np.mean without its Python layer: the same sum, over the count
        high = (np.add.reduce(d_lines, axis=(2, 3)) / ((lines - 1) * elems)
                + np.add.reduce(d_elems, axis=(2, 3)) / (lines * (elems - 1)))
        level = np.abs(np.add.reduce(v, axis=(2, 3)) / (lines * elems))
    else:
        high = np.abs(np.diff(v, axis=2)).mean(axis=(2, 3)) + np.abs(np.diff(v, axis=3)).mean(axis=(2, 3))
        level = np.abs(v.mean(axis=(2, 3)))
    floor = 1e-6 * max(float(level.max()), 1e-12)
    out: npt.NDArray[np.float64] = high / np.maximum(level, floor)
    return out
