"""Shading of a surface by the sun: the paper's F = cos(theta), albedo and cast shadows.

Radiance (0..1) = albedo * max(cos theta, 0) * (1 - shadow), theta the angle
between the surface normal (from the height gradient) and the direction to
the sun. Shadows are cast by the heights: the grid is rotated so the sunlight
runs along its rows, and along each row a sample is in shadow when some
sample nearer the sun stands above the sun ray through it; with
w(t) = z(t) + t tan(elevation), t the distance down-sun, that is
max(w before t) > w(t), one cumulative maximum per row. The shadow mask is
rotated back with linear interpolation, so shadow edges are soft by about a
sample.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim_bridge.surface.model import Surface

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]

#: The paper's gray levels: 0 (light) to 7 (dark).
PAPER_GRAY_LEVELS = 8


@dataclass(frozen=True, slots=True)
class Sun:
    """The sun's direction: elevation above the horizon, azimuth from north toward east (to the sun)."""

    elevation_deg: float
    azimuth_deg: float

    def __post_init__(self) -> None:
        if not 0.0 < self.elevation_deg <= 90.0:
            raise ValueError(f"sun elevation must be in (0, 90] deg, got {self.elevation_deg}")
        if not math.isfinite(self.azimuth_deg):
            raise ValueError(f"sun azimuth must be finite, got {self.azimuth_deg}")

    @property
    def direction_neu(self) -> tuple[float, float, float]:
        """Unit vector to the sun in (north, east, up)."""
        el, az = math.radians(self.elevation_deg), math.radians(self.azimuth_deg)
        return (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))


def cos_incidence(heights_m: F32, spacing_m: float, sun: Sun) -> F32:
    """cos(theta) between the surface normal and the sun (may be negative) at every sample."""
    gn, ge = np.gradient(heights_m.astype(np.float32, copy=False), np.float32(spacing_m))
    sn, se, su = (np.float32(c) for c in sun.direction_neu)
    # normal = (-dz/dn, -dz/de, 1) / |.|
    num = su - gn * sn - ge * se
    gn *= gn
    ge *= ge
    gn += ge
    gn += np.float32(1.0)
    np.sqrt(gn, out=gn)
    num /= gn
    return num.astype(np.float32, copy=False)


def cast_shadows(heights_m: F32, spacing_m: float, sun: Sun, strip_rows: int = 1024) -> F32:
    """Fraction of each sample in cast shadow (0 lit .. 1 shadowed), from the heights."""
    import cv2  # here: reading a scenario's [surface] needs no OpenCV

    z = np.ascontiguousarray(heights_m, dtype=np.float32)
    ni, nj = z.shape
    if sun.elevation_deg >= 90.0:
        return np.zeros_like(z)
    tan_el = math.tan(math.radians(sun.elevation_deg))
    az = math.radians(sun.azimuth_deg)
    # image coordinates x = j (east), y = i (north); light travels away from the sun
    d = np.array([-math.sin(az), -math.cos(az)])  # down-sun, in (x, y)
    p = np.array([-d[1], d[0]])  # across
    c = np.array([(nj - 1) / 2, (ni - 1) / 2])
    side = int(math.ceil(math.hypot(ni, nj))) + 2
    cr = (side - 1) / 2
    # rotated pixel (x', y') <- source c + (x' - cr) d + (y' - cr) p
    to_src = np.array([[d[0], p[0], c[0] - cr * (d[0] + p[0])],
                       [d[1], p[1], c[1] - cr * (d[1] + p[1])]])
    step = np.float32(spacing_m * tan_el)
    ramp = np.arange(side, dtype=np.float32) * step
    # a sample is lit when it is within this of the horizon of the samples before it
    tol = np.float32(1e-4 + 0.05 * spacing_m * tan_el)
    shadow_rot = np.zeros((side, side), dtype=np.uint8)
    for r0 in range(0, side, strip_rows):
        rows = min(strip_rows, side - r0)
        m = to_src.copy()
        m[:, 2] += to_src[:, 1] * r0
        w = cv2.warpAffine(z, m, (side, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE)
        w += ramp[None, :]
        horizon = np.maximum.accumulate(w, axis=1)
        shadow_rot[r0:r0 + rows, 1:] = (horizon[:, :-1] > w[:, 1:] + tol).view(np.uint8) * np.uint8(255)
    # back: source pixel (x, y) -> rotated (cr + (x - c).d, cr + (x - c).p)
    to_rot = np.array([[d[0], d[1], cr - c @ d], [p[0], p[1], cr - c @ p]])
    back = cv2.warpAffine(shadow_rot, to_rot, (nj, ni), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out = back.astype(np.float32)
    out *= np.float32(1.0 / 255.0)
    return out


def shade(surface: Surface, sun: Sun, shadows: bool = True) -> F32:
    """Radiance 0..1 = albedo * max(cos theta, 0) * (1 - shadow) at every sample."""
    t0 = time.perf_counter()
    rad = cos_incidence(surface.heights_m, surface.spacing_m, sun)
    np.maximum(rad, np.float32(0.0), out=rad)
    rad *= surface.albedo
    if shadows:
        sh = cast_shadows(surface.heights_m, surface.spacing_m, sun)
        np.subtract(np.float32(1.0), sh, out=sh)
        rad *= sh
    np.clip(rad, 0.0, 1.0, out=rad)
    log.info("shaded %d x %d in %.2f s", *rad.shape, time.perf_counter() - t0)
    return rad


def to_gray8(radiance: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Radiance 0..1 as 8-bit gray (0 black .. 255 white), rounded."""
    r = np.asarray(radiance, dtype=np.float32)
    return np.rint(np.clip(r, 0.0, 1.0) * np.float32(255.0)).astype(np.uint8)


def quantize_paper(radiance: npt.ArrayLike, levels: int = PAPER_GRAY_LEVELS) -> npt.NDArray[np.uint8]:
    """The paper's gray levels: F in 0..1 scaled to 7..0 and quantised (0 light .. 7 dark).

    Level = floor(7 (1 - F)): the scaled value's whole part. Levels 0..6 are
    bins of F 1/7 wide (F = 1 is level 0); level 7 is F = 0 exactly, that is
    ground in shadow or facing away from the sun. Flat ground under a sun
    30 deg high (F = 0.5) sits mid-bin, at level 3.
    """
    top = levels - 1
    r = np.clip(np.asarray(radiance, dtype=np.float32), 0.0, 1.0)
    q = np.floor((np.float32(1.0) - r) * np.float32(top))
    return np.clip(q, 0, top).astype(np.uint8)


def paper_levels_to_gray8(levels_img: npt.ArrayLike, levels: int = PAPER_GRAY_LEVELS) -> npt.NDArray[np.uint8]:
    """Display form of paper gray levels: level 0 white .. level 7 black."""
    q = np.asarray(levels_img, dtype=np.float32)
    return np.rint((levels - 1 - q) * (255.0 / (levels - 1))).astype(np.uint8)
