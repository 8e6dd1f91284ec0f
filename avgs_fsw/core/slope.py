"""Slopes from shading: the tilt of a footprint along the sun, from its brightness against level ground.

The reflectance law assumed is Lambert's, the one the simulator renders
(`sim_bridge.surface.shading`): the signal of a facet is K * albedo *
cos(i), i the angle between its normal and the sun, whatever the view
angle, with K the camera's gain (signal proportional to radiance: no dark
offset, no automatic gain within a scan). For ground whose height rises by
`g_s` per metre toward the sun and `g_c` across the sun line, under a sun at
elevation e,

    cos(i) / sin(e) = (1 - g_s cot e) / sqrt(1 + g_s^2 + g_c^2)

and level ground gives sin(e). With the across component taken as zero, the
ratio R of a footprint's mean brightness to the level ground's is
R = sin(e + t) / sin(e) for a tilt t toward the sun (the ground falling
toward the sun, its normal leaning sunward: brighter) and the estimate is

    t = asin(R sin e) - e          (degrees, + toward the sun, - away)

Where R sin e > 1 (brighter than a facet facing the sun squarely) it is
clipped to t = 90 - e; R = 0, a footprint wholly in shadow, gives t = -e,
"tilted away by at least the sun's elevation", as a shadow is either ground
steeper than that or ground behind something tall: a shaded footprint is
refused either way.

The level ground's brightness is the median over the scan of the means of
10 x 10-sample blocks (`level_reference`): the scene's ground is taken to be
level on the whole, and its median patch to be of the median albedo. The
guidance takes it from the first scan of a landing, the widest view, and
keeps it (`GuidanceState.slope_reference_fs`): a later, narrower scan may lie
wholly on one slope, whose median would make the slope read as level.

What it cannot see, and how wrong it can be (`along_sun_error_deg`):

- Tilt across the sun line. It enters only through the normalisation
  sqrt(1 + g_c^2): a footprint tilted c across the sun reads as tilted
  away by asin(sin e) - asin(sin e cos c) (0.5 deg for c = 10 deg under a
  30 deg sun). A plane of tilt T whose downhill azimuth is D from the sun's
  azimuth reads as about atan(tan T cos D), a little less: the estimate is a lower bound of the
  true slope, exact only for slopes facing toward or away from the sun.
- Albedo. A footprint whose albedo differs from the reference's by a
  fraction a reads as tilted by about a sin(e) / cos(e + t) radians (a tan e
  on level ground): 1.7 deg per 5 % under a 30 deg sun, 5 deg per 5 % under
  a 60 deg sun. A low sun sees slopes better.
- A reference that is not level: when the whole scan lies on one slope, its
  median is the slope's own brightness and the slope reads as level.
- Non-Lambertian ground. Regolith lies between Lambert's law and
  Lommel-Seeliger's (mu0 / (mu0 + mu), dark lunar-like soils), whose
  brightness also falls with the emission angle. On Lommel-Seeliger ground
  seen from above, a 10 deg slope under a 30 deg sun reads as 6.3 deg
  (facing the sun) or 7.3 deg (facing away): the contrast of slopes is
  weaker and the estimate low by up to a third.

Everything here is pure numpy on the scan's samples; low is dark.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.workspace import median
from avgs_fsw.errors import InputError

F64 = npt.NDArray[np.float64]


def _check_sun(sun_elevation_deg: float) -> float:
    if not (math.isfinite(sun_elevation_deg) and 0.0 < sun_elevation_deg < 90.0):
        raise InputError(f"sun elevation {sun_elevation_deg} deg: need 0 < elevation < 90")
    return math.radians(sun_elevation_deg)


def slope_from_ratio_deg(ratio: npt.ArrayLike, sun_elevation_deg: float) -> F64:
    """Tilt along the sun (deg, + toward the sun) of ground `ratio` times as bright as level ground.

    Lambert's law with no tilt across the sun: ratio = sin(e + t) / sin(e).
    A ratio at or below zero (shadow) gives -e; one above 1 / sin(e) gives 90 - e.
    """
    e = _check_sun(sun_elevation_deg)
    r = np.asarray(ratio, dtype=np.float64)
    if not np.isfinite(r).all():
        raise InputError("brightness ratio holds NaN or infinite values")
    t = np.arcsin(np.clip(r * math.sin(e), 0.0, 1.0)) - e
    out: F64 = np.degrees(t)
    return out


def ratio_for_slope(tilt_toward_sun_deg: npt.ArrayLike, sun_elevation_deg: float,
                    tilt_across_deg: npt.ArrayLike = 0.0) -> F64:
    """The brightness over level ground's of a plane tilted toward the sun and across it (deg): the forward law."""
    e = _check_sun(sun_elevation_deg)
    p = np.tan(np.radians(np.asarray(tilt_toward_sun_deg, dtype=np.float64)))
    c = np.tan(np.radians(np.asarray(tilt_across_deg, dtype=np.float64)))
    out: F64 = np.maximum((1.0 + p / math.tan(e)) / np.sqrt(1.0 + p * p + c * c), 0.0)
    return out


def along_sun_error_deg(sun_elevation_deg: float, albedo_fraction: float, tilt_deg: float = 0.0) -> float:
    """First-order error (deg) of the estimate at tilt `tilt_deg` from a relative brightness error.

    A footprint whose albedo (or reference) is off by the fraction
    `albedo_fraction` reads as tilted by about that fraction times
    sin(e) / cos(e + t) radians.
    """
    e = _check_sun(sun_elevation_deg)
    c = math.cos(e + math.radians(tilt_deg))
    if c <= 1e-9:
        return math.inf
    return math.degrees(abs(albedo_fraction) * math.sin(e) / c)


def _block_sums_exact(v: npt.NDArray[np.generic], count: int) -> bool:
    """True when any `count` of the float32 samples `v` sum exactly in float64, in whatever order.

    Every float32 sample is a whole multiple of the spacing of the smallest non-zero one (2^(E_lo - 150),
    E_lo its biased exponent, at least 1), and `count` of them sum to less than count * 2^(E_hi - 126):
    exact in float64's 53 bits when E_hi - E_lo + ceil(log2 count) <= 29. Not negative, infinite or NaN
    (looked at through the bits: one pass for the largest, one for the smallest non-zero).
    """
    if v.dtype != np.float32 or not v.flags.c_contiguous or v.size == 0:
        return False
    bits = v.reshape(-1).view(np.uint32)
    hi = int(bits.max())
    if hi >= 0x7F800000:  # a negative sample (sign bit set), an infinity or a NaN
        return False
    if hi == 0:
        return True
    lo = int((bits - np.uint32(1)).min()) + 1  # the zeros wrap round to the largest
    return (hi >> 23) - max(lo >> 23, 1) + max(count - 1, 0).bit_length() <= 29


def level_reference(subframes: npt.ArrayLike, block_samples: int = 10) -> float:
    """The level ground's brightness in a scan: the median of its `block_samples`-square block means.

    The blocks average the sensor's noise first, so a scan that is mostly
    level but partly bright (or dark) does not pull the median by the noise's
    spread. Subframes smaller than a block count as one block each.
    """
    v = np.asarray(subframes)
    if v.ndim != 4 or v.size == 0 or v.dtype.kind not in "biuf":
        raise InputError(f"subframes of shape {v.shape} and type {v.dtype}: need (rows, cols, lines, elements)")
    rows, cols, lines, elems = v.shape
    bl, be = max(1, min(int(block_samples), lines)), max(1, min(int(block_samples), elems))
    nl, ne = lines // bl, elems // be
    if _block_sums_exact(v, bl * be):
        # every block's sum is exact in float64, so summed in any order it is the same number: along the
        # lines first (runs of whole lines), then across (several times faster than numpy's mean over both)
        sums = v[:, :, :nl * bl, :ne * be].reshape(rows, cols, nl, bl, ne * be).sum(axis=3, dtype=np.float64)
        means = sums.reshape(rows, cols, nl, ne, be).sum(axis=4) / (bl * be)
    else:
        means = v[:, :, :nl * bl, :ne * be].reshape(rows, cols, nl, bl, ne, be).mean(axis=(3, 5), dtype=np.float64)
    ref = median(means)
    if not (math.isfinite(ref) and ref > 0.0):
        raise InputError(f"the scan's median brightness is {ref}: no level-ground reference")
    return ref


def footprint_slopes_deg(levels: npt.ArrayLike, reference: float, sun_elevation_deg: float) -> F64:
    """Tilt along the sun (deg, + toward it) of footprints of mean brightness `levels`, level ground `reference`."""
    if not (math.isfinite(reference) and reference > 0.0):
        raise InputError(f"level-ground reference {reference}: need a positive, finite brightness")
    return slope_from_ratio_deg(np.asarray(levels, dtype=np.float64) / reference, sun_elevation_deg)


def steep_footprints(levels: npt.ArrayLike, reference: float, sun_elevation_deg: float,
                     limit_deg: float) -> tuple[npt.NDArray[np.bool_], F64]:
    """Which footprints of mean brightness `levels` are too steep (`too_steep(footprint_slopes_deg(...),
    limit_deg)`), and their slopes, worked out only where they are too steep (NaN elsewhere).

    The slope grows with the brightness, so a footprint is too steep when its clipped ratio r sin e lies
    above sin(e + limit) or below sin(e - limit); only those within 1e-12 of either are close enough for
    the rounding of the slope to decide, and their slopes are worked out as `footprint_slopes_deg` does
    (the same operations on the same numbers) together with those of the steep ones.
    """
    if not (math.isfinite(reference) and reference > 0.0):
        raise InputError(f"level-ground reference {reference}: need a positive, finite brightness")
    e = _check_sun(sun_elevation_deg)
    r = np.asarray(levels, dtype=np.float64) / reference
    if not np.isfinite(r).all():
        raise InputError("brightness ratio holds NaN or infinite values")
    if not (math.isfinite(limit_deg) and limit_deg > 0.0):
        raise InputError(f"slope limit {limit_deg} deg, margin 0.0 deg: need 0 <= margin < limit")
    x = np.clip(r * math.sin(e), 0.0, 1.0)
    low, high = e - math.radians(limit_deg), e + math.radians(limit_deg)
    if not (1e-6 < low and high < 0.5 * math.pi - 1e-6) or x.size < 64:
        slopes = np.degrees(np.arcsin(x) - e)
        return np.abs(slopes) > limit_deg, slopes
    x_low, x_high = math.sin(low), math.sin(high)
    band = 1e-12
    ask = (x > x_high - band) | (x < x_low + band)  # too steep, or close enough to need the slope
    steep = np.zeros(x.shape, dtype=np.bool_)
    slopes = np.full(x.shape, np.nan)
    if ask.any():
        at = np.flatnonzero(ask)
        got = np.degrees(np.arcsin(x.ravel()[at]) - e)
        slopes.ravel()[at] = got
        steep.ravel()[at] = np.abs(got) > limit_deg
    return steep, slopes


def central_means(subframes: npt.ArrayLike, window_samples: int) -> F64:
    """Mean sample of the central `window_samples` square of each subframe: (rows, cols).

    The window is clamped to the subframe; where the subframe has an even
    size and the window an odd one (or the reverse) it sits half a sample
    toward the first line and element.
    """
    v = np.asarray(subframes)
    if v.ndim != 4 or v.dtype.kind not in "biuf":
        raise InputError(f"subframes of shape {v.shape} and type {v.dtype}: need (rows, cols, lines, elements)")
    lines, elems = v.shape[2], v.shape[3]
    k = int(window_samples)
    if k < 1:
        raise InputError(f"window of {window_samples} samples: need >= 1")
    kl, ke = min(k, lines), min(k, elems)
    i0, j0 = (lines - kl) // 2, (elems - ke) // 2
    out: F64 = np.mean(v[:, :, i0:i0 + kl, j0:j0 + ke], axis=(2, 3), dtype=np.float64)
    if not np.isfinite(out).all():
        raise InputError("subframes hold NaN or infinite values")
    return out


def subframe_slopes_deg(subframes: npt.ArrayLike, sun_elevation_deg: float, window_samples: int,
                        reference: float | None = None) -> F64:
    """Tilt along the sun (deg, + toward it) of the central window of each subframe: (rows, cols).

    The reference is the scan's median sample unless given. A whole subframe
    is not used: the two flanks of a hill inside it cancel in its mean.
    """
    ref = level_reference(subframes) if reference is None else reference
    return footprint_slopes_deg(central_means(subframes, window_samples), ref, sun_elevation_deg)


def too_steep(slopes_deg: npt.ArrayLike, limit_deg: float, margin_deg: float = 0.0) -> npt.NDArray[np.bool_]:
    """Which estimates exceed the limit less the margin, either way along the sun."""
    if not (math.isfinite(limit_deg) and limit_deg > 0.0 and math.isfinite(margin_deg)
            and 0.0 <= margin_deg < limit_deg):
        raise InputError(f"slope limit {limit_deg} deg, margin {margin_deg} deg: need 0 <= margin < limit")
    s = np.asarray(slopes_deg, dtype=np.float64)
    out: npt.NDArray[np.bool_] = np.abs(s) > (limit_deg - margin_deg)
    return out
