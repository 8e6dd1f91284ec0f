"""Work arrays kept from one cycle to the next, for the image arithmetic of the guidance step (and a
median without numpy's layers).

A scan is 9 x 10^4 samples: every intermediate of its size is 0.7 MB, and a
fresh one costs a page fault per 4 KiB the first time it is written (the
allocator gives large freed blocks back to the system), which took more time
than the arithmetic itself. As in flight software that allocates nothing in its
rate group, each thread keeps one array per (name, shape, dtype) and hands it
out again. Only intermediates live here: a function never returns one, and two
uses of the same name in one computation are a bug (each call site has its own
name). The numbers computed are the same as with fresh arrays.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import numpy.typing as npt

_MAX_ARRAYS = 64
"""Past this many arrays in one thread (shapes that come and go), the pool starts again."""

_local = threading.local()


def work_array(name: str, shape: tuple[int, ...], dtype: npt.DTypeLike = np.float64) -> npt.NDArray[np.generic]:
    """This thread's work array `name` of `shape` and `dtype`, uninitialised (what the last user left)."""
    pool: dict[tuple[str, tuple[int, ...], str], npt.NDArray[np.generic]] | None = getattr(_local, "pool", None)
    if pool is None:
        pool = {}
        _local.pool = pool
    dt = np.dtype(dtype)
    key = (name, shape, dt.str)
    arr = pool.get(key)
    if arr is None:
        if len(pool) >= _MAX_ARRAYS:
            pool.clear()
        arr = np.empty(shape, dtype=dt)
        pool[key] = arr
    return arr


def work_f64(name: str, shape: tuple[int, ...]) -> npt.NDArray[np.float64]:
    """`work_array` of float64."""
    out: npt.NDArray[np.float64] = work_array(name, shape, np.float64)  # type: ignore[assignment]
    return out


def median(values: npt.ArrayLike) -> float:
    """`float(np.median(values))` of real numbers, the same number at a third of the cost for the small arrays
    of a cycle: the middle order statistics by one partition (NaN if any value is NaN), their mean as np.mean
    takes it (the sum of the two, over two).

    Two differences, neither met by the guidance (its callers pass float64 and test the median's sign or
    scale by it): a middle value of -0.0 stays -0.0 (numpy's mean gives +0.0), and the mean of two float32
    middle values is taken in float64 (numpy's in float32). Pinned, with the rest, in
    tests/unit/avgs_fsw/core/test_core_fast_paths_exact.py."""
    v = np.asarray(values)
    n = v.size
    if n == 0 or v.dtype.kind not in "fiu":
        return float(np.median(v))
    v = v.reshape(-1)
    h = n // 2
    if n % 2:
        part = np.partition(v, [h, n - 1])
        mid = float(part[h])
    else:
        part = np.partition(v, [h - 1, h, n - 1])
        mid = (float(part[h - 1]) + float(part[h])) / 2.0
    return math.nan if v.dtype.kind == "f" and math.isnan(part[-1]) else mid
