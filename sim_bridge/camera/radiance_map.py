"""Box-filter pyramids of a surface's radiance and heights, built once per surface and sun.

Level 0 is the surface grid itself; each level above averages 2 x 2 texels of
the one below (an odd edge is padded by repeating it), so a texel of level L is
the mean of 2^L x 2^L grid points: the paper's sensor resolution model (a
sample of ground resolution r is the mean of (r/d)^2 grid points) for any
power-of-two r/d, and between two levels by blending them.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from avgs_fsw.errors import InputError
from sim_bridge.surface.model import Surface

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
MAX_GRID_SIDE = 32767  # cv2.remap needs source sides below SHRT_MAX


def _halve(a: F32) -> F32:
    """2 x 2 box average, repeating the last row/column where the size is odd."""
    h, w = a.shape
    if h % 2 or w % 2:
        a = np.pad(a, ((0, h % 2), (0, w % 2)), mode="edge")
        h, w = a.shape
    out = cv2.resize(a, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return np.asarray(out, dtype=np.float32)


def build_pyramid(a: F32, min_size: int = 2) -> tuple[F32, ...]:
    """Level 0 (`a` itself, as contiguous float32) and its box-averaged halvings down to `min_size`.

    Halving stops when the shorter side would drop below `min_size` texels.
    """
    levels = [np.ascontiguousarray(a, dtype=np.float32)]
    while min(levels[-1].shape) >= 2 * min_size:
        levels.append(_halve(levels[-1]))
    return tuple(levels)


@dataclass(frozen=True, slots=True)
class RadianceMap:
    """A surface with its radiance (shading, shadows, albedo: 0..1) ready for rendering."""

    surface: Surface
    radiance_levels: tuple[F32, ...]
    height_levels: tuple[F32, ...]
    mean_height_m: float
    build_s: float
    max_height_m: float = math.nan
    """The highest grid height (NaN: not known, or the heights hold a NaN); no level is higher."""

    @classmethod
    def build(cls, surface: Surface, radiance: npt.ArrayLike) -> RadianceMap:
        """Prepare `radiance` (same grid as `surface`, float, 0..1) for any number of scans."""
        rad = np.asarray(radiance)
        if rad.shape != surface.shape:
            raise InputError(f"radiance shape {rad.shape} differs from the surface grid {surface.shape}")
        if not np.issubdtype(rad.dtype, np.floating):
            raise InputError(f"radiance must be a float array (0..1), got dtype {rad.dtype}")
        if min(surface.shape) < 2:
            raise InputError(f"surface grid {surface.shape} is too small to render")
        if max(surface.shape) >= MAX_GRID_SIDE:
            raise InputError(f"surface grid {surface.shape} exceeds {MAX_GRID_SIDE - 1} samples a side "
                             "(cv2.remap's limit); use a coarser spacing or a smaller area")
        t0 = time.perf_counter()
        rad_levels = build_pyramid(rad.astype(np.float32, copy=False))
        h_levels = build_pyramid(np.asarray(surface.heights_m, dtype=np.float32))
        build_s = time.perf_counter() - t0
        mean_h = float(h_levels[-1].mean())  # a first guess of the ground plane only
        max_h = float(h_levels[0].max())
        log.debug("radiance map %s: %d levels in %.3f s", surface.shape, len(rad_levels), build_s)
        return cls(surface, rad_levels, h_levels, mean_h, build_s, max_h)

    @property
    def n_levels(self) -> int:
        return len(self.radiance_levels)
