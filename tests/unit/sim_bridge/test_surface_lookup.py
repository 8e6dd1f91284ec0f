"""The fast height lookups give the very bits of the numpy formula they replace, everywhere.

`reference_height` is the formula `Surface.height_at` had (numpy float32 scalar
arithmetic on the grid samples); the lookups must match it bit for bit at
random points, on and off the grid, on nodes, edges and corners, for float32
and float64 heights, in RAM and memory-mapped, and for every kind of input.
"""

from __future__ import annotations

import copy
import math
import pickle
import struct
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from sim_bridge.surface.model import Surface, _reflect_101


def reference_height(s: Surface, north_m: Any, east_m: Any) -> float:
    """The numpy formula of `height_at`, as it was written before the fast lookup."""
    i, j = s.to_index(north_m, east_m)
    i = min(max(i, 0.0), s.shape[0] - 1.0)
    j = min(max(j, 0.0), s.shape[1] - 1.0)
    i0, j0 = int(min(np.floor(i), s.shape[0] - 2)), int(min(np.floor(j), s.shape[1] - 2))
    fi, fj = i - i0, j - j0
    h = s.heights_m
    return float((1 - fi) * ((1 - fj) * h[i0, j0] + fj * h[i0, j0 + 1])
                 + fi * ((1 - fj) * h[i0 + 1, j0] + fj * h[i0 + 1, j0 + 1]))


def reference_mirrored(s: Surface, north_m: Any, east_m: Any) -> float:
    i, j = s.to_index(north_m, east_m)
    fi, fj = _reflect_101(i, s.shape[0]), _reflect_101(j, s.shape[1])
    return reference_height(s, s.origin_ne_m[0] + fi * s.spacing_m, s.origin_ne_m[1] + fj * s.spacing_m)


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _heights(shape: tuple[int, int], dtype: type, seed: int = 0) -> npt.NDArray[Any]:
    """Rough heights with every scale in them: metres, millimetres, large and tiny magnitudes."""
    rng = np.random.default_rng(seed)
    h = rng.normal(0.0, 30.0, shape) * rng.choice([1.0, 1e-3, 1e3, 1e-30], shape, p=[0.7, 0.1, 0.1, 0.1])
    h[0, 0], h[-1, -1] = 0.0, -0.0
    out: npt.NDArray[Any] = h.astype(dtype)
    return out


def _surface(shape: tuple[int, int] = (37, 53), dtype: type = np.float32, seed: int = 0) -> Surface:
    h = _heights(shape, dtype, seed)
    return Surface(h, np.ones(shape, np.float32), 0.37, (-5.2, 11.0))


def _points(s: Surface, n: int, seed: int = 1) -> list[tuple[float, float]]:
    """Random points on and far off the grid, grid nodes, the four edges and the corners."""
    rng = np.random.default_rng(seed)
    (n0, e0), (sn, se) = s.origin_ne_m, s.size_m
    pts = [(float(a), float(b)) for a, b in zip(rng.uniform(n0 - 1.5 * sn, n0 + 2.5 * sn, n),
                                                rng.uniform(e0 - 1.5 * se, e0 + 2.5 * se, n), strict=True)]
    pts += [(float(a), float(b)) for a, b in zip(rng.uniform(n0, n0 + sn, n), rng.uniform(e0, e0 + se, n), strict=True)]
    ni, nj = s.shape
    for i in range(ni):
        for j in (0, 1, nj // 2, nj - 2, nj - 1):
            node = (n0 + i * s.spacing_m, e0 + j * s.spacing_m)
            pts += [node, (node[0], node[1] + 0.5 * s.spacing_m), (node[0] + 1e-9, node[1] - 1e-12)]
    for a in (n0, n0 + sn, n0 - 1e-12, n0 + sn + 1e-9, n0 - sn, n0 + 2 * sn, n0 - 1e6):
        for b in (e0, e0 + se, e0 + se / 3, e0 - 1e-12, e0 + se + 1e-9, e0 + 2 * se, e0 + 1e6):
            pts.append((a, b))
    return pts


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_lookups_equal_the_numpy_formula_bit_for_bit(dtype: type) -> None:
    s = _surface(dtype=dtype)
    assert s._grid is not None  # the fast path is the one under test
    for north, east in _points(s, 4000):
        assert bits(s.height_at(north, east)) == bits(reference_height(s, north, east)), (north, east)
        assert bits(s.mirrored_height_at(north, east)) == bits(reference_mirrored(s, north, east)), (north, east)


def test_a_memory_mapped_grid_reads_the_same(tmp_path: Path) -> None:
    h = _heights((64, 48), np.float32, seed=5)
    np.save(tmp_path / "h.npy", h)
    mapped = np.load(tmp_path / "h.npy", mmap_mode="r")
    s = Surface(mapped, np.ones(h.shape, np.float32), 0.25, (-8.0, -6.0))
    ram = Surface(h.copy(), np.ones(h.shape, np.float32), 0.25, (-8.0, -6.0))
    assert isinstance(s.heights_m, np.memmap) and s._grid is not None
    for north, east in _points(s, 2000, seed=7):
        assert bits(s.height_at(north, east)) == bits(reference_height(ram, north, east))
        assert bits(s.mirrored_height_at(north, east)) == bits(reference_mirrored(ram, north, east))


def test_other_inputs_and_grids_get_the_numpy_formula() -> None:
    """numpy scalars and ints as points, a strided grid, odd dtypes: each as the formula computes it."""
    s = _surface()
    strided = Surface(np.asfortranarray(s.heights_m), s.albedo, s.spacing_m, s.origin_ne_m)
    f16 = Surface(np.clip(s.heights_m, -6e4, 6e4).astype(np.float16), s.albedo, s.spacing_m, s.origin_ne_m)
    np_origin = Surface(s.heights_m, s.albedo, np.float64(0.37), (np.float64(-5.2), np.float64(11.0)))
    big_endian = Surface(s.heights_m.astype(">f4"), s.albedo, s.spacing_m, s.origin_ne_m)
    thin = Surface(s.heights_m[:1].copy(), s.albedo[:1].copy(), s.spacing_m, s.origin_ne_m)
    assert all(x._grid is None for x in (strided, f16, np_origin, big_endian, thin))
    for surf in (s, strided, f16, np_origin, big_endian, thin):
        for north, east in _points(s, 300, seed=3)[:400]:
            for n_in, e_in in ((np.float64(north), np.float64(east)), (np.float32(north), east),
                               (round(north), round(east)), (north, east)):
                got = surf.height_at(n_in, e_in)  # type: ignore[arg-type]
                assert bits(got) == bits(reference_height(surf, n_in, e_in)), (surf.heights_m.dtype, n_in, e_in)
                got = surf.mirrored_height_at(n_in, e_in)  # type: ignore[arg-type]
                assert bits(got) == bits(reference_mirrored(surf, n_in, e_in))


def test_a_nan_point_is_refused_as_before() -> None:
    s = _surface()
    for fn in (s.height_at, s.mirrored_height_at, s._height_at_numpy):
        with pytest.raises(ValueError):
            fn(math.nan, 12.0)


def test_a_surface_still_pickles_and_copies() -> None:
    s = _surface()
    for t in (pickle.loads(pickle.dumps(s)), copy.deepcopy(s)):
        assert t._grid is not None and np.array_equal(t.heights_m, s.heights_m)
        assert bits(t.height_at(1.234, 15.5)) == bits(s.height_at(1.234, 15.5))
