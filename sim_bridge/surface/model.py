"""The surface: a height field with albedo on a regular grid, in the local NED frame.

Grid indices are [i, j] with i along north and j along east; sample [i, j]
lies at north = origin_ne_m[0] + i * spacing_m, east = origin_ne_m[1] + j * spacing_m.
Heights are metres above the datum, up positive (NED z of the ground is -height).

`height_at` is called at every physics step, so it does not go through numpy
scalars or a memory map's Python-level indexing: the four corner samples are
read as Python floats and the bilinear blend is done on Python floats,
rounded to float32 after every operation exactly where numpy's float32 scalar
arithmetic rounds (a double holds the exact product of two float32 and rounds
a sum of two of them innocuously), so the heights are the same bits as the
plain numpy formula (`_height_at_numpy`) gives.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np
import numpy.typing as npt


class _Floats(Protocol):
    """Floats read by index (a memoryview cast to "f" or "d")."""

    def __getitem__(self, k: int, /) -> float: ...


class _Cell(Protocol):
    """One float32 (a memoryview cast to "f"): a float stored in it is rounded to float32."""

    def __getitem__(self, k: int, /) -> float: ...

    def __setitem__(self, k: int, value: float, /) -> None: ...


_tls = threading.local()


def _f32_cell() -> _Cell:
    """This thread's float32 cell: storing a float rounds it to float32 as numpy's cast does."""
    cell = getattr(_tls, "cell", None)
    if cell is None:
        cell = _tls.cell = memoryview(bytearray(4)).cast("f")
    return cast(_Cell, cell)


@dataclass(frozen=True, slots=True)
class _Grid:
    """What the fast lookups read: the grid's constants and its samples as a flat buffer of floats."""

    origin_n_m: float
    origin_e_m: float
    spacing_m: float
    i_top: float
    """n_i - 1.0: the largest fractional index along north."""
    j_top: float
    i0_top: int
    """n_i - 2: the largest lower corner of a cell along north."""
    j0_top: int
    i_last: int
    """n_i - 1: the mirror's turning index along north."""
    j_last: int
    i_period: float
    """2 (n_i - 1): the period of the mirrored world along north, in samples."""
    j_period: float
    n_j: int
    samples: _Floats
    """heights_m in row-major order, read in place (memory map or not)."""
    float32: bool


@dataclass(frozen=True, slots=True)
class Surface:
    """Heights and albedo on a grid, with what was put there."""

    heights_m: npt.NDArray[np.float32]
    albedo: npt.NDArray[np.float32]
    spacing_m: float
    origin_ne_m: tuple[float, float] = (0.0, 0.0)
    feature_counts: Mapping[str, int] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)
    _grid: _Grid | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.heights_m.ndim != 2:
            raise ValueError(f"heights must be 2-D, got shape {self.heights_m.shape}")
        if self.albedo.shape != self.heights_m.shape:
            raise ValueError(f"albedo shape {self.albedo.shape} != heights shape {self.heights_m.shape}")
        if not self.spacing_m > 0:
            raise ValueError(f"spacing must be positive, got {self.spacing_m}")
        object.__setattr__(self, "_grid", self._fast_grid())

    def __reduce__(self) -> tuple[Any, ...]:
        return (Surface, (self.heights_m, self.albedo, self.spacing_m, self.origin_ne_m,
                          self.feature_counts, self.meta))

    def _fast_grid(self) -> _Grid | None:
        """What the fast lookups need, or None where they could not give the numpy formula's bits.

        That is where numpy's arithmetic would not be float32 (or float64) scalars meeting Python
        floats: other height dtypes, an origin or spacing not made of Python numbers; or where the
        samples cannot be read in place (not C-contiguous, not in native byte order); or a grid
        under 2 x 2.
        """
        h = self.heights_m
        ni, nj = int(h.shape[0]), int(h.shape[1])
        kind = h.dtype.type
        plain = all(type(x) in (float, int) for x in (*self.origin_ne_m, self.spacing_m))
        if (kind not in (np.float32, np.float64) or not plain or min(ni, nj) < 2
                or not h.flags.c_contiguous or not h.dtype.isnative):
            return None
        samples = cast(_Floats, h.data.cast("B").cast("f" if kind is np.float32 else "d"))
        return _Grid(self.origin_ne_m[0], self.origin_ne_m[1], self.spacing_m, ni - 1.0, nj - 1.0,
                     ni - 2, nj - 2, ni - 1, nj - 1, 2.0 * (ni - 1), 2.0 * (nj - 1), nj, samples,
                     kind is np.float32)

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
        g = self._grid
        if g is None or type(north_m) is not float or type(east_m) is not float:
            return self.height_at(*self.fold(north_m, east_m))
        # fold (with _reflect_101's arithmetic), then height_at of the folded point
        o_n, o_e, s = g.origin_n_m, g.origin_e_m, g.spacing_m
        r = ((north_m - o_n) / s) % g.i_period
        fi = g.i_period - r if r > g.i_last else r
        r = ((east_m - o_e) / s) % g.j_period
        fj = g.j_period - r if r > g.j_last else r
        return _bilinear(g, ((o_n + fi * s) - o_n) / s, ((o_e + fj * s) - o_e) / s)

    def height_at(self, north_m: float, east_m: float) -> float:
        """Bilinear height at a point; outside the grid, the nearest edge sample."""
        g = self._grid
        if g is None or type(north_m) is not float or type(east_m) is not float:
            return self._height_at_numpy(north_m, east_m)
        return _bilinear(g, (north_m - g.origin_n_m) / g.spacing_m, (east_m - g.origin_e_m) / g.spacing_m)

    def _height_at_numpy(self, north_m: float, east_m: float) -> float:
        """`height_at` as numpy scalar arithmetic on the grid samples: the reference for its bits."""
        i, j = self.to_index(north_m, east_m)
        i = min(max(i, 0.0), self.shape[0] - 1.0)
        j = min(max(j, 0.0), self.shape[1] - 1.0)
        i0, j0 = int(min(np.floor(i), self.shape[0] - 2)), int(min(np.floor(j), self.shape[1] - 2))
        fi, fj = i - i0, j - j0
        h = self.heights_m
        return float((1 - fi) * ((1 - fj) * h[i0, j0] + fj * h[i0, j0 + 1])
                     + fi * ((1 - fj) * h[i0 + 1, j0] + fj * h[i0 + 1, j0 + 1]))


def _bilinear(g: _Grid, i: float, j: float) -> float:
    """`Surface._height_at_numpy` at the fractional index (i, j), on Python floats, to the same bits."""
    # min(max(i, 0.0), top) and min(floor(i), top0), spelt out (same results, NaN and -0.0 included)
    if 0.0 > i:
        i = 0.0
    if g.i_top < i:
        i = g.i_top
    if 0.0 > j:
        j = 0.0
    if g.j_top < j:
        j = g.j_top
    i0 = math.floor(i)
    if g.i0_top < i0:
        i0 = g.i0_top
    j0 = math.floor(j)
    if g.j0_top < j0:
        j0 = g.j0_top
    fi = i - i0
    fj = j - j0
    h = g.samples
    k = i0 * g.n_j + j0
    h00, h01 = h[k], h[k + 1]
    k += g.n_j
    h10, h11 = h[k], h[k + 1]
    if not g.float32:  # float64 samples: numpy's float64 scalars compute as Python floats do
        return (1 - fi) * ((1 - fj) * h00 + fj * h01) + fi * ((1 - fj) * h10 + fj * h11)
    # float32 samples: a Python float meeting a float32 scalar is first rounded to float32 (NEP 50),
    # and each float32 operation rounds its result; storing into the float32 cell rounds the same way.
    c = _f32_cell()
    c[0] = 1 - fj
    a = c[0]
    c[0] = fj
    b = c[0]
    c[0] = a * h00
    p00 = c[0]
    c[0] = b * h01
    p01 = c[0]
    c[0] = a * h10
    p10 = c[0]
    c[0] = b * h11
    p11 = c[0]
    c[0] = p00 + p01
    s0 = c[0]
    c[0] = p10 + p11
    s1 = c[0]
    c[0] = 1 - fi
    a = c[0]
    c[0] = fi
    b = c[0]
    c[0] = a * s0
    s0 = c[0]
    c[0] = b * s1
    s1 = c[0]
    c[0] = s0 + s1
    result: float = c[0]
    return result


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
