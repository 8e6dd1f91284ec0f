"""Scratch arrays reused from scan to scan, one set per thread.

A scan touches a dozen mosaic-sized temporaries; fresh ones cost a page fault
per 4 KiB each time (about a millisecond per scan here), reused ones do not.
Nothing returned to a caller lives in a workspace.
"""

from __future__ import annotations

import threading

import numpy as np
import numpy.typing as npt

_MAX_ARRAYS = 64


class Workspace:
    """Named float32 scratch arrays, allocated on first use for each (name, shape)."""

    def __init__(self) -> None:
        self._arrays: dict[tuple[str, tuple[int, ...]], npt.NDArray[np.float32]] = {}

    def array(self, name: str, shape: tuple[int, ...]) -> npt.NDArray[np.float32]:
        """The scratch array `name` of this shape (contents undefined)."""
        key = (name, tuple(shape))
        a = self._arrays.get(key)
        if a is None:
            if len(self._arrays) >= _MAX_ARRAYS:
                self._arrays.clear()
            a = self._arrays[key] = np.empty(shape, np.float32)
        return a


_local = threading.local()


def workspace() -> Workspace:
    """This thread's workspace."""
    ws = getattr(_local, "ws", None)
    if ws is None:
        ws = _local.ws = Workspace()
    return ws
