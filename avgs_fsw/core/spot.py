"""Footprint-scale site choice: the smoothest lander-sized patch of a scan.

Near the ground the 3 x 3 subframes of a scan are a few metres across and the
rocks that matter are resolved, but a subframe's centre is still only one of
nine places to land, and on rough ground the safe patches between the rocks
are smaller than a subframe pitch and seldom at a centre. This module looks at
the whole scan as one mosaic of samples and scores every window the size of
the lander's footprint (`window_m`) by the same fine-texture contrast as the
texture figure of merit (`avgs_fsw.core.texture`): the mean absolute
difference between neighbouring samples over the window's mean level. The
window with the lowest score among those the vehicle can reach is the spot.

Everything here is pure and works in the scan's tangent plane: a window
centre (line, element of the mosaic) has a tangent (u, v), and the caller
maps it to the ground with the pose at exposure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.core.workspace import median, work_f64
from avgs_fsw.errors import InputError


def _ndi() -> Any:
    """scipy.ndimage, imported on first use (a third of a second of start-up; `prefetch` imports it early)."""
    from scipy import ndimage

    return ndimage


def mosaic(subframes: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The subframes (rows, cols, lines, elements) laid side by side: (rows * lines, cols * elements)."""
    v = _as_subframes(subframes)
    rows, cols, lines, elems = v.shape
    return _mosaic_into(v, np.empty((rows * lines, cols * elems), dtype=np.float64))


def _as_subframes(subframes: npt.ArrayLike) -> npt.NDArray[np.generic]:
    v = np.asarray(subframes)
    if v.ndim != 4:
        raise InputError(f"subframes of shape {v.shape}: need (rows, cols, lines, elements)")
    if v.dtype.kind not in "biuf":
        raise InputError(f"subframes of type {v.dtype}: need real numbers")
    return v


def _mosaic_into(v: npt.NDArray[np.generic], out: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """`mosaic` of checked subframes, written into `out`: one copy, cast on the way (exact in float64)."""
    rows, cols, lines, elems = v.shape
    out.reshape(rows, lines, cols, elems)[...] = v.transpose(0, 2, 1, 3)
    return out


def _work_mosaic(subframes: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """`mosaic` in this thread's work array (an intermediate: overwritten by the next call)."""
    v = _as_subframes(subframes)
    rows, cols, lines, elems = v.shape
    return _mosaic_into(v, work_f64("spot.mosaic", (rows * lines, cols * elems)))


def _window_sums(a: npt.NDArray[np.float64], w: int, step: int) -> npt.NDArray[np.float64]:
    """Sums of `w` consecutive rows of `a`, starting every `step` rows (as many windows as fit).

    From sums of blocks of `step` rows, so each sample is added once or twice, not once per window
    that holds it, and the work is vector additions of whole rows.
    """
    n = (a.shape[0] - w) // step + 1
    q, rem = divmod(w, step)
    out = np.zeros((n, *a.shape[1:]), dtype=np.float64)
    if q:
        full = n + q - 1
        blocks = a[:full * step:step].copy()  # row k of a block, added in order
        for k in range(1, step):
            blocks += a[k:full * step:step]
        for j in range(q):
            out += blocks[j:j + n]
    for i in range(rem):
        start = q * step + i
        out += a[start:start + (n - 1) * step + 1:step]
    return out


def _box_sums(a: npt.NDArray[np.float64], w: int, step: int = 1) -> npt.NDArray[np.float64]:
    """Sums over every w x w window of `a` (valid windows only, every `step`-th along each axis).

    Summed directly, down the columns then along the rows: no differences of a running (integral)
    image, whose rounding grows with the image; the two agree to that rounding, exactly when the
    sums are exact (float32 samples of one scan's range).
    """
    down = _window_sums(a, w, step)
    out: npt.NDArray[np.float64] = _window_sums(np.ascontiguousarray(down.T), w, step).T
    return out


def _window_sums_of_pair(a: npt.NDArray[np.float64], w: int, step: int) -> npt.NDArray[np.float64]:
    """`_window_sums` of both arrays of a pair `a` (2, rows, cols) at once, along their rows: the same additions
    in the same order, in fewer calls. A block's rows are added by one reduction over the block axis, which
    numpy runs row after row (its pairwise summation is along the innermost axis only, here the columns; with
    a single column it would be the block's, so then the rows are added one by one). The window sums start
    from their first block rather than from zero. Either way the texture's sums (of non-negative numbers)
    are the same to the bit, and the level's may differ only in the sign of a zero, which its |.| drops."""
    n = (a.shape[1] - w) // step + 1
    q, rem = divmod(w, step)
    if q:
        full = n + q - 1
        if a.shape[2] > 1:
            blocks: npt.NDArray[np.float64] = np.add.reduce(a[:, :full * step].reshape(2, full, step, a.shape[2]),
                                                            axis=2)
        else:
            blocks = a[:, :full * step:step].copy()  # row k of a block, added in order
            for k in range(1, step):
                blocks += a[:, k:full * step:step]
        out = blocks[:, :n].copy()
        for j in range(1, q):
            out += blocks[:, j:j + n]
    else:
        out = np.zeros((2, n, *a.shape[2:]), dtype=np.float64)
    for i in range(rem):
        start = q * step + i
        out += a[:, start:start + (n - 1) * step + 1:step]
    return out


def _box_sums_of_pair(a: npt.NDArray[np.float64], w: int, step: int) -> npt.NDArray[np.float64]:
    """`_box_sums` of both arrays of a pair (2, rows, cols) at once (see `_window_sums_of_pair`)."""
    down = _window_sums_of_pair(a, w, step)
    across = _window_sums_of_pair(np.ascontiguousarray(down.transpose(0, 2, 1)), w, step)
    out: npt.NDArray[np.float64] = across.transpose(0, 2, 1)
    return out


@dataclass(frozen=True, slots=True)
class SpotMap:
    """Scores of the footprint windows of a scan, at a stride, with their tangent-plane centres."""

    score: npt.NDArray[np.float64]
    """(n, m) texture of each window (low is smooth)."""
    level: npt.NDArray[np.float64]
    """(n, m) mean sample of each window."""
    center_tan: npt.NDArray[np.float64]
    """(n, m, 2) tangent (u, v) of each window's centre."""
    window_samples: int
    stride: int = 1
    """samples between neighbouring window centres"""


def spot_map(subframes: npt.ArrayLike, request: ScanRequest, window_samples: int,
             stride: int | None = None) -> SpotMap:
    """Fine-texture scores of every `window_samples`-wide window of the scan mosaic.

    The neighbour differences are taken along both axes of the mosaic (across
    the seams between subframes too: the dissector's subframes of one scan
    tile the scanned field without gaps). A window's score is its mean
    absolute difference over its mean level, so a dark, shadowed patch is not
    taken for a smooth one.
    """
    return _spot_map(subframes, request, window_samples, stride)


def _spot_map(subframes: npt.ArrayLike, request: ScanRequest, window_samples: int, stride: int | None = None,
              finite: bool = False) -> SpotMap:
    """`spot_map`; `finite`: the samples are known finite (not looked at again)."""
    v = _as_subframes(subframes)
    rows, cols, lines, elems = v.shape
    pair = work_f64("spot.pair", (2, rows * lines, cols * elems))  # the texture, then the mosaic
    m = _mosaic_into(v, pair[1])
    if not finite and not np.isfinite(m).all():
        raise InputError("subframes hold NaN or infinite values")
    h, w = m.shape
    win = int(window_samples)
    if not 2 <= win <= min(h, w):
        raise InputError(f"window of {window_samples} samples: need 2 .. {min(h, w)} for a {h} x {w} mosaic")
    step = max(1, win // 4) if stride is None else int(stride)
    if step < 1:
        raise InputError(f"stride {stride}: need >= 1")
    tex, level = _texture_sums(pair, win, step)
    floor = 1e-6 * max(float(level.max()), 1e-12)
    score = tex / np.maximum(level, floor)
    half = request.half_width_tan
    # tangent of sample (i, j): the mosaic spans the scan square; v grows down the lines, u along them
    i0 = (np.arange(score.shape[0]) * step + win / 2.0) / h
    j0 = (np.arange(score.shape[1]) * step + win / 2.0) / w
    u = request.center_tan[0] - half + 2.0 * half * j0
    v = request.center_tan[1] - half + 2.0 * half * i0
    centre = np.empty((*score.shape, 2), dtype=np.float64)
    centre[..., 0] = u[None, :]
    centre[..., 1] = v[:, None]
    return SpotMap(score, level / (win * win), centre, win, step)


def _texture_sums(pair: npt.NDArray[np.float64], win: int,
                  step: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The texture and |level| box sums of `spot_map`: `pair[1]` is the mosaic, `pair[0]` takes its texture."""
    m = pair[1]
    h, w = m.shape
    # |neighbour differences| down the lines, then those along them added (zero past the last of each)
    g = pair[0]
    np.subtract(m[1:], m[:-1], out=g[:-1])
    np.abs(g[:-1], out=g[:-1])
    g[-1] = 0.0
    # along the lines on the flat mosaic, one run of h * w - 1 (a row at a time is several times slower):
    # the difference from each line's last sample to the next line's first is no neighbour's and adds zero
    flat = m.ravel()
    dx = np.subtract(flat[1:], flat[:-1], out=work_f64("spot.dx", (h * w - 1,)))
    np.abs(dx, out=dx)
    dx[w - 1::w] = 0.0
    g.ravel()[:-1] += dx
    sums = _box_sums_of_pair(pair, win, step)
    return sums[0], np.abs(sums[1])


def at_window_centres(values: npt.ArrayLike, spots: SpotMap) -> npt.NDArray[np.float64]:
    """A mosaic-sized map's values at the centre sample of each of `spots`' windows: (n, m)."""
    v = np.asarray(values, dtype=np.float64)
    n, m = spots.score.shape
    half = spots.window_samples // 2
    ii = np.minimum(np.arange(n) * spots.stride + half, v.shape[0] - 1)
    jj = np.minimum(np.arange(m) * spots.stride + half, v.shape[1] - 1)
    out: npt.NDArray[np.float64] = v[np.ix_(ii, jj)]
    return out


def relative_texture(spots: SpotMap) -> npt.NDArray[np.float64]:
    """Each window's texture over the median window's (zeros if that median is not positive)."""
    med = median(spots.score)
    if not (math.isfinite(med) and med > 0.0):
        return np.zeros_like(spots.score)
    out: npt.NDArray[np.float64] = spots.score / med
    return out


def shadow_clearance(subframes: npt.ArrayLike, sample_m: float, threshold: float = 0.25,
                     min_area_m2: float = 0.1, local_m: float = 2.0) -> npt.NDArray[np.float64]:
    """Ground distance (m) from each mosaic sample to the nearest large shadow.

    Under a low sun a rock that stands high enough to matter casts a shadow
    that grows with its height; the texture of a window adds up every small
    rock and grain as well. A shadow here is a connected set of samples darker
    than `threshold` below the mean of the `local_m` around them, and a large
    one covers at least `min_area_m2` (a 0.22 m rock under a 30 deg sun casts
    about 0.1 m^2). With none in the scan every sample is "far": infinite.
    """
    m = mosaic(subframes)
    if not (math.isfinite(sample_m) and sample_m > 0.0):
        raise InputError(f"sample size {sample_m} m: need a positive, finite size")
    if not 0.0 < threshold < 1.0:
        raise InputError(f"shadow threshold {threshold}: need 0 < threshold < 1")
    k = max(1, int(round(local_m / sample_m)))
    local = _ndi().uniform_filter(m, size=k, mode="reflect")
    dark = m < (1.0 - threshold) * local
    labels, count = _ndi().label(dark)
    if count == 0:
        return np.full(m.shape, np.inf)
    area_m2 = np.bincount(labels.ravel())[1:] * sample_m * sample_m
    large = np.concatenate([[False], area_m2 >= min_area_m2])[labels]
    if not large.any():
        return np.full(m.shape, np.inf)
    out: npt.NDArray[np.float64] = _ndi().distance_transform_edt(~large) * sample_m
    return out


def shadow_score(clearance_m: npt.ArrayLike, spots: SpotMap, cap_m: float,
                 texture_weight: float = 0.01) -> npt.NDArray[np.float64]:
    """Window scores from the shadow clearance at each window's centre (low: far from shadows).

    1 - min(clearance, cap) / cap, plus `texture_weight` times the window's
    texture over the median window's, which orders windows equally far from
    every shadow (all at the cap) by smoothness. Always above zero, so the
    hysteresis of `best_spot` works as for the texture score.
    """
    c = np.asarray(clearance_m, dtype=np.float64)
    if not (math.isfinite(cap_m) and cap_m > 0.0):
        raise InputError(f"clearance cap {cap_m} m: need a positive, finite distance")
    at = at_window_centres(c, spots)
    out: npt.NDArray[np.float64] = 1.0 - np.minimum(at, cap_m) / cap_m + texture_weight * relative_texture(spots)
    return out


def relief_heights(subframes: npt.ArrayLike, sample_m: float, toward_sun_xy: tuple[float, float],
                   sun_elevation_deg: float, level_m: float = 3.0,
                   highpass_m: float = 3.0) -> npt.NDArray[np.float64]:
    """Heights (m) of the ground under each mosaic sample, from its shading under a low sun.

    Shape from shading along the sun: on a Lambertian ground under a sun at
    elevation e, a slope of angle t rising toward the sun (and level across
    it) has I / I_flat = sin(e - t) / sin e, so t = e - asin(sin e I / I_flat).
    `I_flat` is the mean of the `level_m` around each sample (the albedo and
    the camera's gain cancel); the slopes tan t are integrated along lines toward the sun
    (`toward_sun_xy`: that direction in the mosaic, x along the elements, y
    down the lines), and each line's unknown offset and drift are taken out by
    subtracting the mean over `highpass_m` along it. A shadow (I = 0) gives
    t = e, the slope of the sun's ray over it: a rock's height comes out
    of the length of its shadow as well as of its lit face. Lines across the
    sun are independent, so the heights are relative within `highpass_m`,
    which is what a footprint's obstacle is.
    """
    m = mosaic(subframes)
    if not np.isfinite(m).all():
        raise InputError("subframes hold NaN or infinite values")
    if not (math.isfinite(sample_m) and sample_m > 0.0):
        raise InputError(f"sample size {sample_m} m: need a positive, finite size")
    if not 0.0 < sun_elevation_deg < 90.0:
        raise InputError(f"sun elevation {sun_elevation_deg} deg: need 0 < elevation < 90")
    sx, sy = float(toward_sun_xy[0]), float(toward_sun_xy[1])
    norm = math.hypot(sx, sy)
    if not (math.isfinite(norm) and norm > 0.0):
        raise InputError(f"direction to the sun {toward_sun_xy}: need a finite, non-zero vector")
    c, s = sx / norm, sy / norm
    h, w = m.shape
    cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
    side = int(math.ceil(math.hypot(h, w))) + 2
    half = (side - 1) / 2.0
    # a frame whose rows run toward the sun: sample (b, a) of it lies at x = cx + a c - b s, y = cy + a s + b c
    bb, aa = np.mgrid[0:side, 0:side].astype(np.float64)
    aa -= half
    bb -= half
    rotated = _ndi().map_coordinates(m, [cy + aa * s + bb * c, cx + aa * c - bb * s], order=1, mode="reflect")
    k_level = max(3, int(round(level_m / sample_m)))
    flat = np.maximum(_ndi().uniform_filter(rotated, size=k_level, mode="reflect"), 1e-12)
    e = math.radians(sun_elevation_deg)
    tilt = e - np.arcsin(np.clip(rotated / flat * math.sin(e), 0.0, 1.0))
    slope = np.tan(tilt)
    z = np.cumsum(slope, axis=1) * sample_m
    k_hp = max(3, int(round(highpass_m / sample_m)))
    z -= _ndi().uniform_filter1d(z, size=k_hp, axis=1, mode="nearest")
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    dx, dy = xx - cx, yy - cy
    out: npt.NDArray[np.float64] = _ndi().map_coordinates(
        z, [half - dx * s + dy * c, half + dx * c + dy * s], order=1, mode="nearest")
    return out


def relief_score(heights_m: npt.ArrayLike, spots: SpotMap, footprint_samples: int,
                 texture_weight: float = 0.01) -> npt.NDArray[np.float64]:
    """Window scores from `relief_heights`: the highest ground within a footprint of each window's centre.

    The highest relative height within `footprint_samples` (a square that
    wide) of the centre, floored at zero, plus 0.02 m so that every score is
    positive (the hysteresis of `best_spot` is a fraction of it), plus
    `texture_weight` metres times the window's texture over the median
    window's, which orders windows of equal relief by smoothness.
    """
    z = np.asarray(heights_m, dtype=np.float64)
    if footprint_samples < 1:
        raise InputError(f"footprint of {footprint_samples} samples: need >= 1")
    top = _ndi().maximum_filter(z, size=int(footprint_samples), mode="nearest")
    at = np.maximum(at_window_centres(top, spots), 0.0)
    out: npt.NDArray[np.float64] = at + 0.02 + texture_weight * relative_texture(spots)
    return out


def window_samples_for(footprint_m: float, scan_width_m: float, samples_across: int) -> int:
    """How many samples a footprint `footprint_m` wide spans on a scan `scan_width_m` across."""
    if not (math.isfinite(footprint_m) and footprint_m > 0.0 and math.isfinite(scan_width_m)
            and scan_width_m > 0.0 and samples_across >= 2):
        raise InputError(f"footprint {footprint_m} m on a scan {scan_width_m} m across "
                         f"({samples_across} samples): need positive, finite sizes")
    return int(min(max(round(footprint_m / scan_width_m * samples_across), 2), samples_across))


def best_spot(score: npt.ArrayLike, allowed: npt.ArrayLike, current_score: float | None = None,
              margin: float = 0.0) -> tuple[int, int] | None:
    """The lowest-scoring allowed window, or None if none is allowed or none beats the current site.

    With `current_score`, a window must be lower by the fraction `margin` of it
    to take over (hysteresis).
    """
    sc = np.asarray(score, dtype=np.float64)
    ok = np.asarray(allowed, dtype=bool) & np.isfinite(sc)
    if sc.shape != ok.shape:
        raise InputError(f"scores {sc.shape} and mask {ok.shape} differ in shape")
    if not ok.any():
        return None
    masked = np.where(ok, sc, np.inf)
    flat = int(np.argmin(masked))
    i, j = divmod(flat, sc.shape[1])
    if current_score is not None and math.isfinite(current_score):
        if not masked[i, j] < current_score * (1.0 - margin):
            return None
    return (i, j)
