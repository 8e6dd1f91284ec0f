"""A scan: what the flight software asks the camera for, and what comes back.

The scanned field of view (SFV) is placed electronically in the image plane
of the camera, so it is described in tangent-plane coordinates of the camera
frame: u = x/z (right), v = y/z (down), camera z along the boresight. A grid
of `grid[0]` rows by `grid[1]` columns of subframes, each `samples[0]` lines
by `samples[1]` elements, covers the square of half-width `half_width_tan`
around `center_tan`. Rows run top to bottom (increasing v), columns left to
right (increasing u); inside a subframe lines run top to bottom and elements
left to right, in the order a dissector raster produces them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

SCAN_FORMAT_VERSION = 2
"""The format of a single-raster scan (and of every scan a version 2 camera serves)."""
MULTI_RASTER_FORMAT_VERSION = 3
"""The format of a request or frame with more than one raster (docs/icd-zenoh.md)."""


@dataclass(frozen=True, slots=True)
class Raster:
    """One raster of an exposure: a square of the tangent plane, its division and the zoom it is read at.

    `zoom` 1 is the widest setting; at zoom z the optics narrow the total field
    of view and the aperture's angular blur by z (the simulated camera's model,
    docs/camera-model.md).
    """

    center_tan: tuple[float, float]
    half_width_tan: float
    grid: tuple[int, int] = (1, 1)
    samples: tuple[int, int] = (100, 100)
    zoom: float = 1.0

    @property
    def sample_count(self) -> int:
        return self.grid[0] * self.grid[1] * self.samples[0] * self.samples[1]


@dataclass(frozen=True, slots=True)
class ScanRequest:
    """Where to place the scanned field of view and how to divide it.

    The fields describe raster 0; `extra_rasters` are read after it in the
    same exposure, in order (empty: a single-raster scan, format version 2).
    """

    request_id: int
    center_tan: tuple[float, float]
    half_width_tan: float
    grid: tuple[int, int] = (3, 3)
    samples: tuple[int, int] = (100, 100)
    t_request_us: int = 0
    zoom: float = 1.0
    extra_rasters: tuple[Raster, ...] = ()

    @property
    def raster0(self) -> Raster:
        """Raster 0 (the request's own fields) as a Raster."""
        return Raster(self.center_tan, self.half_width_tan, self.grid, self.samples, self.zoom)

    @property
    def rasters(self) -> tuple[Raster, ...]:
        """Every raster of the exposure, raster 0 first."""
        return (self.raster0, *self.extra_rasters)

    @property
    def format_version(self) -> int:
        """The wire format this request needs: 2 for one raster at zoom 1, else 3."""
        if self.extra_rasters or self.zoom != 1.0:
            return MULTI_RASTER_FORMAT_VERSION
        return SCAN_FORMAT_VERSION


@dataclass(frozen=True, slots=True)
class Scan:
    """The samples of one scan and what they were taken with.

    `subframes` has shape grid + samples: (rows, cols, lines, elements), as
    float32 (0..1 of full scale) or the device's integer sample type.
    `camera_pos_ned_m` / `camera_q_wxyz` give the pose at exposure when the
    device knows it (a simulator does); otherwise the flight software takes
    the pose from its navigation state at `t_exposure_us`.
    """

    request: ScanRequest
    frame_counter: int
    t_exposure_us: int
    subframes: npt.NDArray[np.generic]
    camera_pos_ned_m: tuple[float, float, float] | None = None
    camera_q_wxyz: tuple[float, float, float, float] | None = None
    pixel_clock_hz: float | None = None
    format_version: int = SCAN_FORMAT_VERSION
    extra: dict[str, float] = field(default_factory=dict)
    extra_subframes: tuple[npt.NDArray[np.generic], ...] = ()
    """The samples of `request.extra_rasters`, in order, each shaped grid + samples of its raster."""
