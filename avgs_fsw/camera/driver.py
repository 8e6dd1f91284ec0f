"""The camera-driver interface: what the flight software asks of any camera, and its errors.

A driver is anything with `open()`, `close()`, `describe()` and `scan()`
(`CameraDriver`, a typing.Protocol). `scan(request, timeout_s)` returns the
`Scan` or None when no usable scan came in time (timeout, refused frame,
end of a recording): the guidance treats None as a missed scan and never
steers on it. Errors are raised only for what retrying cannot cure: a device
that cannot be opened, a request the device can never serve, misuse.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np

from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.errors import AvgsError


class CameraError(AvgsError):
    """Base of every error a camera driver raises on purpose."""


class DriverSpecError(CameraError, ValueError):
    """A driver name or option is unknown or its value cannot be used; the message lists what is."""


class CameraUnavailableError(CameraError):
    """The device cannot be opened or reached (no server, no device, no files)."""


class ScanRequestError(CameraError, ValueError):
    """The device can never serve this request (outside the field of view, wrong raster)."""


class ContractError(CameraError):
    """A driver breaks a clause of the driver contract (avgs_fsw.camera.contract); `clause` names it."""

    def __init__(self, driver: str, clause: str, detail: str) -> None:
        super().__init__(f"camera driver {driver} fails the contract clause {clause}: {detail}")
        self.driver = driver
        self.clause = clause


class FrameError(CameraError, ValueError):
    """A frame fails to decode or check. `reason` is a short tag for counting (e.g. "magic")."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


class SampleType(StrEnum):
    """How samples are stored: unsigned 8 or 16 bit counts, or float32 in 0..1 of full scale."""

    U8 = "u8"
    U16 = "u16"
    F32 = "f32"

    @property
    def dtype(self) -> np.dtype[np.generic]:
        """The little-endian numpy dtype of one sample."""
        return np.dtype({"u8": "u1", "u16": "<u2", "f32": "<f4"}[self.value])

    @property
    def full_scale(self) -> float:
        """The sample value that means full scale (255, 65535 or 1.0)."""
        return {"u8": 255.0, "u16": 65535.0, "f32": 1.0}[self.value]

    @classmethod
    def of_dtype(cls, dtype: np.dtype[np.generic] | type) -> SampleType:
        """The sample type of a numpy dtype (uint8, uint16, float32), or FrameError."""
        dt = np.dtype(dtype)
        for st in cls:
            if dt.kind == st.dtype.kind and dt.itemsize == st.dtype.itemsize:
                return st
        raise FrameError("sample_type", f"samples of dtype {dt} are not u8, u16 or f32")


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """What a device can do: its nominal raster, sample type and fields of view.

    Fields of view are in the camera's tangent plane (u = x/z right, v = y/z
    down). The total field of view (TFV) is where a scan may be placed:
    a rectangle |u| <= tfv_half_tan[0], |v| <= tfv_half_tan[1], or the circle
    u^2 + v^2 <= tfv_half_tan[0]^2 when `tfv_shape` is "circle". A scan's
    half-width may not exceed `max_sfv_half_tan` (the largest scanned field).
    """

    driver: str
    model: str
    grid: tuple[int, int]
    samples: tuple[int, int]
    sample_type: SampleType
    tfv_half_tan: tuple[float, float]
    max_sfv_half_tan: float
    pixel_clock_hz: float | None = None
    tfv_shape: str = "rectangle"
    flexible_raster: bool = True
    """Other grids and sample counts than the nominal ones are served too."""
    max_rasters: int = 1
    """Most rasters one exposure may hold (1: a version 2 camera, one raster per request)."""
    zoom_max: float = 1.0
    """Largest zoom setting a raster may ask for (1: no zoom)."""


@runtime_checkable
class CameraDriver(Protocol):
    """A camera as the flight software sees it. Drivers are created closed; `open()` first."""

    def open(self) -> None:
        """Connect to the device; CameraUnavailableError if it cannot be reached."""

    def close(self) -> None:
        """Release the device. Safe to call more than once, and on a driver never opened."""

    def describe(self) -> CameraInfo:
        """What the opened device can do (CameraError if not open)."""

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        """Take one scan, or None if no usable scan arrived within `timeout_s` seconds."""


@dataclass(slots=True)
class DriverCounters:
    """Running counts a driver keeps for health reporting: scans, misses and refusals by reason."""

    scans: int = 0
    timeouts: int = 0
    rejected_frames: int = 0
    rejections: Counter[str] = field(default_factory=Counter)
    last_rejection: str | None = None

    def reject(self, reason: str, message: str) -> None:
        """Count one refused frame under `reason`."""
        self.rejected_frames += 1
        self.rejections[reason] += 1
        self.last_rejection = message


def fits_fov(info: CameraInfo, request: ScanRequest) -> bool:
    """Whether the request's square lies inside the total field of view and its half-width is allowed."""
    cu, cv = request.center_tan
    hw = request.half_width_tan
    eps = 1e-9
    if hw > info.max_sfv_half_tan * (1.0 + eps):
        return False
    tu, tv = info.tfv_half_tan
    if info.tfv_shape == "circle":
        return math.hypot(abs(cu) + hw, abs(cv) + hw) <= tu * (1.0 + eps)
    return abs(cu) + hw <= tu * (1.0 + eps) and abs(cv) + hw <= tv * (1.0 + eps)


def check_request(info: CameraInfo, request: ScanRequest, *, within_fov: bool = True) -> None:
    """Raise ScanRequestError unless `request` is well formed for the device (and, with
    `within_fov`, lies inside its field of view).

    A request with more rasters than the device reads in one exposure (`max_rasters`; 1 for a
    version 2 camera) or a zoom it does not have is refused here, before anything is sent.
    The extra rasters must be well formed too; whether they fit the field of view at their zoom
    and the exposure's time is the device's call."""
    where = f"scan request {request.request_id}"
    n = 1 + len(request.extra_rasters)
    if n > info.max_rasters:
        what = ("reads one raster per exposure (scan format version 2)" if info.max_rasters == 1
                else f"reads at most {info.max_rasters} rasters per exposure")
        raise ScanRequestError(f"{where} has {n} rasters: {info.driver} camera {info.model!r} {what}")
    for k, r in enumerate(request.rasters):
        if not (math.isfinite(r.zoom) and 1.0 <= r.zoom <= info.zoom_max):
            raise ScanRequestError(f"{where}: raster {k} zoom {r.zoom} is outside the 1..{info.zoom_max:g} "
                                   f"of {info.driver} camera {info.model!r}")
        if k > 0:
            _check_raster_form(where, k, r.grid, r.samples, r.center_tan, r.half_width_tan)
    rows, cols = request.grid
    lines, elements = request.samples
    where = f"scan request {request.request_id}"
    if min(rows, cols, lines, elements) < 1:
        raise ScanRequestError(f"{where}: grid {request.grid} and samples {request.samples} must be positive")
    if not info.flexible_raster and (request.grid != info.grid or request.samples != info.samples):
        raise ScanRequestError(
            f"{where}: {info.driver} scans only grid {info.grid} of {info.samples} samples, "
            f"not grid {request.grid} of {request.samples}")
    cu, cv = request.center_tan
    hw = request.half_width_tan
    if not (math.isfinite(cu) and math.isfinite(cv) and math.isfinite(hw)) or hw <= 0.0:
        raise ScanRequestError(f"{where}: centre {request.center_tan} and half-width {hw} "
                               "must be finite, the half-width positive")
    if within_fov and not fits_fov(info, request):
        tu, tv = info.tfv_half_tan
        raise ScanRequestError(
            f"{where}: centre ({cu:.6g}, {cv:.6g}) half-width {hw:.6g} reaches outside the "
            f"field of view of {info.driver} (TFV half-widths {tu:.6g}, {tv:.6g}, {info.tfv_shape}; "
            f"largest scan half-width {info.max_sfv_half_tan:.6g})")


def _check_raster_form(where: str, k: int, grid: tuple[int, int], samples: tuple[int, int],
                       center: tuple[float, float], hw: float) -> None:
    if min(*grid, *samples) < 1:
        raise ScanRequestError(f"{where}: raster {k} grid {grid} and samples {samples} must be positive")
    if not (math.isfinite(center[0]) and math.isfinite(center[1]) and math.isfinite(hw)) or hw <= 0.0:
        raise ScanRequestError(f"{where}: raster {k} centre {center} and half-width {hw} "
                               "must be finite, the half-width positive")


def clip_request(info: CameraInfo, request: ScanRequest) -> ScanRequest:
    """The placement a device takes for `request`: itself if it fits, else shrunk to the largest
    allowed half-width and moved towards the boresight until it lies inside the field of view."""
    check_request(info, request, within_fov=False)
    if fits_fov(info, request):
        return request
    cu, cv = request.center_tan
    tu, tv = info.tfv_half_tan
    if info.tfv_shape == "circle":
        hw = min(request.half_width_tan, info.max_sfv_half_tan, tu / math.sqrt(2.0))
        a, b = abs(cu), abs(cv)
        # largest s in [0, 1] with (s a + hw)^2 + (s b + hw)^2 <= tu^2
        qa, qb, qc = a * a + b * b, 2.0 * hw * (a + b), 2.0 * hw * hw - tu * tu
        s = 1.0
        if qa > 0.0:
            s = (-qb + math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa)
            s = min(max(s, 0.0), 1.0) * (1.0 - 1e-12)
        cu2, cv2 = cu * s, cv * s
    else:
        hw = min(request.half_width_tan, info.max_sfv_half_tan, tu, tv)
        cu2 = min(max(cu, -(tu - hw)), tu - hw)
        cv2 = min(max(cv, -(tv - hw)), tv - hw)
    return replace(request, center_tan=(cu2, cv2), half_width_tan=hw)
