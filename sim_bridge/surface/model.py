"""The surface: a height field with albedo on a regular grid, in the local NED frame.

Grid indices are [i, j] with i along north and j along east; sample [i, j]
lies at north = origin_ne_m[0] + i * spacing_m, east = origin_ne_m[1] + j * spacing_m.
Heights are metres above the datum, up positive (NED z of the ground is -height).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, slots=True)
class Surface:
    """Heights and albedo on a grid, with what was put there."""

    heights_m: npt.NDArray[np.float32]
    albedo: npt.NDArray[np.float32]
    spacing_m: float
    origin_ne_m: tuple[float, float] = (0.0, 0.0)
    feature_counts: Mapping[str, int] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.heights_m.ndim != 2:
            raise ValueError(f"heights must be 2-D, got shape {self.heights_m.shape}")
        if self.albedo.shape != self.heights_m.shape:
            raise ValueError(f"albedo shape {self.albedo.shape} != heights shape {self.heights_m.shape}")
        if not self.spacing_m > 0:
            raise ValueError(f"spacing must be positive, got {self.spacing_m}")

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.heights_m.shape[0]), int(self.heights_m.shape[1]))

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent (north, east) in metres, sample centre to sample centre."""
        return ((self.shape[0] - 1) * self.spacing_m, (self.shape[1] - 1) * self.spacing_m)

    @property
    def center_ne_m(self) -> tuple[float, float]:
        return (self.origin_ne_m[0] + self.size_m[0] / 2, self.origin_ne_m[1] + self.size_m[1] / 2)

    def to_index(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Fractional grid index (i, j) of a point."""
        return ((north_m - self.origin_ne_m[0]) / self.spacing_m,
                (east_m - self.origin_ne_m[1]) / self.spacing_m)

    def contains(self, north_m: float, east_m: float) -> bool:
        i, j = self.to_index(north_m, east_m)
        return 0.0 <= i <= self.shape[0] - 1 and 0.0 <= j <= self.shape[1] - 1

    def fold(self, north_m: float, east_m: float) -> tuple[float, float]:
        """The point of the grid a point of the mirrored world stands for (itself on the grid).

        Beyond an edge the world is the terrain mirrored about the edge samples
        (as OpenCV's BORDER_REFLECT_101, which the camera renders with), and
        again past the far edge of the mirror image, without end.
        """
        i, j = self.to_index(north_m, east_m)
        fi, fj = _reflect_101(i, self.shape[0]), _reflect_101(j, self.shape[1])
        return (self.origin_ne_m[0] + fi * self.spacing_m, self.origin_ne_m[1] + fj * self.spacing_m)

    def mirrored_height_at(self, north_m: float, east_m: float) -> float:
        """Bilinear height at a point of the mirrored world (`fold`): the ground the camera shows."""
        return self.height_at(*self.fold(north_m, east_m))

    def height_at(self, north_m: float, east_m: float) -> float:
        """Bilinear height at a point; outside the grid, the nearest edge sample."""
        i, j = self.to_index(north_m, east_m)
        i = min(max(i, 0.0), self.shape[0] - 1.0)
        j = min(max(j, 0.0), self.shape[1] - 1.0)
        i0, j0 = int(min(np.floor(i), self.shape[0] - 2)), int(min(np.floor(j), self.shape[1] - 2))
        fi, fj = i - i0, j - j0
        h = self.heights_m
        return float((1 - fi) * ((1 - fj) * h[i0, j0] + fj * h[i0, j0 + 1])
                     + fi * ((1 - fj) * h[i0 + 1, j0] + fj * h[i0 + 1, j0 + 1]))


def _reflect_101(x: float, n: int) -> float:
    """Fractional index `x` reflected into 0 .. n - 1 about the edge samples (period 2 (n - 1))."""
    if n < 2:
        return 0.0
    period = 2.0 * (n - 1)
    r = float(x) % period
    return period - r if r > n - 1 else r


def reflect_indices(idx: npt.ArrayLike, n: int) -> npt.NDArray[np.intp]:
    """Integer indices reflected into 0 .. n - 1 as `_reflect_101` (mirror without repeating the edge)."""
    a = np.asarray(idx, dtype=np.int64)
    if n < 2:
        return np.zeros(a.shape, dtype=np.intp)
    period = 2 * (n - 1)
    r = np.mod(a, period)
    out: npt.NDArray[np.intp] = np.where(r > n - 1, period - r, r).astype(np.intp)
    return out
