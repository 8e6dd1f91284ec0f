"""The OpenCV capture driver: a camera device or a video file through cv2.VideoCapture.

Each scan grabs one frame, turns it to gray and cuts the requested square out
of it as `image_sampling` describes (boresight at the frame centre, `fov_deg`
across the width, each subframe resampled to lines x elements with area
averaging); a square reaching outside the frame is clipped into it and the
scan says where it was taken. The grab runs on a worker thread so a stalled device makes
`scan()` return None at its timeout instead of hanging. The exposure time
is the request's time plus the wall time from the call to the grab.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import math
import time
from types import TracebackType

import cv2
import numpy as np
import numpy.typing as npt

from avgs_fsw.camera.driver import (
    CameraError,
    CameraInfo,
    CameraUnavailableError,
    DriverCounters,
    SampleType,
    clip_request,
)
from avgs_fsw.camera.image_sampling import cut_scan, focal_px, quantize, tfv_half_tan, to_gray_float
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.params import param

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, slots=True)
class OpenCVCaptureOptions:
    """Options of the OpenCV capture driver."""

    device: str = param("0", doc="camera index (0, 1, ...) or a video file path or stream URL")
    fov_deg: float = param(60.0, unit="deg", min=0.1, max=179.0, doc="field of view across the frame's width")
    sample_type: str = param("f32", choices=("u8", "u16", "f32"), doc="sample type of the scans")
    loop: bool = param(True, doc="video files: rewind at the end (else scan() returns None there)")
    width: int = param(0, unit="px", min=0, doc="capture width to ask the device for (0: its default)")
    height: int = param(0, unit="px", min=0, doc="capture height to ask the device for (0: its default)")
    grid: tuple[int, int] = param((3, 3), min=1, max=64, doc="nominal grid")
    samples: tuple[int, int] = param((100, 100), min=1, max=4096, doc="nominal lines and elements per subframe")


class OpenCVCameraDriver:
    """Scans cut from the frames of a camera device or video file (cv2.VideoCapture)."""

    Options = OpenCVCaptureOptions

    def __init__(self, options: OpenCVCaptureOptions | None = None) -> None:
        self.options = options or OpenCVCaptureOptions()
        self.counters = DriverCounters()
        self._cap: cv2.VideoCapture | None = None
        self._info: CameraInfo | None = None
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._pending: concurrent.futures.Future[npt.NDArray[np.generic] | None] | None = None
        self._first: npt.NDArray[np.generic] | None = None
        self._counter = 0
        dev = self.options.device.strip()
        self._is_index = dev.isdigit()
        self._is_file = not self._is_index and not dev.startswith("/dev/")

    def open(self) -> None:
        """Open the device or file and read one frame to learn its size."""
        if self._cap is not None:
            return
        o = self.options
        source: int | str = int(o.device) if self._is_index else o.device.strip()
        cap = cv2.VideoCapture(source)
        if not cap.isOpened():
            cap.release()
            raise CameraUnavailableError(f"opencv camera: cannot open {o.device!r}")
        if o.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, o.width)
        if o.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, o.height)
        if not self._is_file:
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # newest frame, where the backend allows it
        ok, frame = cap.read()
        if not ok or frame is None:
            cap.release()
            raise CameraUnavailableError(f"opencv camera: {o.device!r} opened but gave no frame")
        h, w = frame.shape[:2]
        f = focal_px(w, math.radians(o.fov_deg))
        tu, tv = tfv_half_tan(frame.shape, f)
        kind = "video file" if self._is_file else "camera"
        self._info = CameraInfo(
            driver="opencv", model=f"OpenCV {kind} {o.device} ({w} x {h}, {o.fov_deg:g} deg across)",
            grid=o.grid, samples=o.samples, sample_type=SampleType(o.sample_type),
            tfv_half_tan=(tu, tv), max_sfv_half_tan=min(tu, tv), pixel_clock_hz=None)
        self._cap, self._first = cap, frame
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="opencv-grab")
        self._pending = None
        log.info("opencv camera open: %s", self._info.model)

    def close(self) -> None:
        """Release the device; idempotent. A grab still stuck in the device is left to finish."""
        cap, self._cap = self._cap, None
        pool, self._pool = self._pool, None
        self._info = None
        self._first = None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        if cap is not None:
            pending = self._pending
            if pending is None or pending.done():
                cap.release()
            else:
                pending.add_done_callback(lambda _f: cap.release())
        self._pending = None

    def __enter__(self) -> OpenCVCameraDriver:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def describe(self) -> CameraInfo:
        if self._info is None:
            raise CameraError("opencv camera: describe() before open()")
        return self._info

    def _grab(self, cap: cv2.VideoCapture) -> npt.NDArray[np.generic] | None:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        ok, frame = cap.read()
        if (not ok or frame is None) and self._is_file and self.options.loop:
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = cap.read()
        return frame if ok else None

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        """Grab a frame and cut the request out of it; None on timeout or at the end of a file."""
        cap, pool, info = self._cap, self._pool, self._info
        if cap is None or pool is None or info is None:
            raise CameraError("opencv camera: scan() before open() or after close()")
        placed = clip_request(info, request)
        t0 = time.monotonic()
        if self._pending is not None and not self._pending.done():
            # the previous grab is still stuck in the device: wait for it within this timeout
            concurrent.futures.wait([self._pending], timeout=max(timeout_s, 0.0))
            if not self._pending.done():
                self.counters.timeouts += 1
                log.warning("opencv camera: device still busy, no scan for request %d", request.request_id)
                return None
        self._pending = pool.submit(self._grab, cap)
        remaining = max(timeout_s - (time.monotonic() - t0), 0.0)
        try:
            frame = self._pending.result(timeout=remaining)
        except concurrent.futures.TimeoutError:
            self.counters.timeouts += 1
            log.warning("opencv camera: no frame within %.3g s for request %d", timeout_s, request.request_id)
            return None
        t_grab_us = int((time.monotonic() - t0) * 1e6)
        if frame is None:
            self.counters.timeouts += 1
            log.info("opencv camera: %s gave no frame (end of file?)", self.options.device)
            return None
        image = to_gray_float(frame)
        f = focal_px(image.shape[1], math.radians(self.options.fov_deg))
        subframes = quantize(cut_scan(image, placed, f), info.sample_type)
        self._counter += 1
        self.counters.scans += 1
        return Scan(request=placed, frame_counter=self._counter, t_exposure_us=request.t_request_us + t_grab_us,
                    subframes=subframes)
