"""The replay driver: recorded scan frames, or any image files, played back one per scan.

Recorded frames (`*.avgf`, the wire format, as `FrameRecorder` writes them)
are returned in file-name order whatever the request points at: open-loop
playback of what a camera saw. The raster must match the recording; each
scan answers the new request's id and time but keeps the recorded placement,
pose and samples, so the flight software maps it where it was taken.

Image files (PNG, JPEG, TIFF, ..., or 2-D .npy arrays) are views through the
camera: each scan takes the next image and cuts the requested square out of
it as `image_sampling` describes (boresight at the image centre, `fov_deg`
across the width). Colour is turned to gray, u8/u16 scaled to 0..1. A square
reaching outside the image is clipped into it (`clip_request`) and the scan
says where it was taken.
"""

from __future__ import annotations

import dataclasses
import glob
import logging
import math
from pathlib import Path
from types import TracebackType

from avgs_fsw.camera.driver import (
    CameraError,
    CameraInfo,
    CameraUnavailableError,
    DriverCounters,
    FrameError,
    SampleType,
    ScanRequestError,
    check_request,
    clip_request,
)
from avgs_fsw.camera.image_sampling import (
    IMAGE_SUFFIXES,
    FloatImage,
    cut_scan,
    focal_px,
    load_image,
    quantize,
    tfv_half_tan,
)
from avgs_fsw.camera.wire import decode_frame
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.params import param

log = logging.getLogger(__name__)

FRAME_SUFFIX = ".avgf"


@dataclasses.dataclass(frozen=True, slots=True)
class ReplayOptions:
    """Options of the replay driver."""

    path: str = param("", doc="a directory, a file or a glob pattern of recorded frames (.avgf) or images")
    fov_deg: float = param(60.0, unit="deg", min=0.1, max=179.0,
                           doc="field of view across an image's width (images only)")
    sample_type: str = param("f32", choices=("u8", "u16", "f32"), doc="sample type of scans cut from images")
    loop: bool = param(True, doc="start again after the last file (else scan() returns None at the end)")
    grid: tuple[int, int] = param((3, 3), min=1, max=64, doc="nominal grid (images only)")
    samples: tuple[int, int] = param((100, 100), min=1, max=4096,
                                     doc="nominal lines and elements per subframe (images only)")


def list_files(path: str) -> list[Path]:
    """The playable files named by a directory, a file or a glob pattern, in name order."""
    p = Path(path).expanduser()
    if p.is_dir():
        files = [f for f in p.iterdir() if f.is_file()]
    elif p.is_file():
        files = [p]
    else:
        files = [Path(f) for f in glob.glob(str(p)) if Path(f).is_file()]
    keep = (FRAME_SUFFIX, *IMAGE_SUFFIXES)
    return sorted(f for f in files if f.suffix.lower() in keep)


class ReplayCameraDriver:
    """Plays back recorded scans or any image files, one per scan."""

    Options = ReplayOptions

    def __init__(self, options: ReplayOptions | None = None) -> None:
        self.options = options or ReplayOptions()
        self.counters = DriverCounters()
        self._files: list[Path] = []
        self._frames_mode = False
        self._info: CameraInfo | None = None
        self._next = 0
        self._counter = 0
        self._cache: tuple[Path, FloatImage] | None = None

    def open(self) -> None:
        """List the files and describe the device from the first of them."""
        if self._info is not None:
            return
        o = self.options
        if not o.path:
            raise CameraUnavailableError("replay camera: no path given (replay:path=DIR|FILE|GLOB)")
        files = list_files(o.path)
        frames = [f for f in files if f.suffix.lower() == FRAME_SUFFIX]
        self._frames_mode = bool(frames)
        self._files = frames if frames else files
        if not self._files:
            raise CameraUnavailableError(f"replay camera: no recorded frames ({FRAME_SUFFIX}) or images "
                                         f"({', '.join(IMAGE_SUFFIXES)}) at {o.path}")
        t = math.tan(math.radians(o.fov_deg) / 2.0)
        if self._frames_mode:
            first = self._read_frame(self._files[0])
            if first is None:
                raise CameraUnavailableError(f"replay camera: {self._files[0]} is not a readable frame")
            self._info = CameraInfo(
                driver="replay", model=f"replay of {len(self._files)} recorded frames at {o.path}",
                grid=first.request.grid, samples=first.request.samples,
                sample_type=SampleType.of_dtype(first.subframes.dtype), tfv_half_tan=(t, t),
                max_sfv_half_tan=t, pixel_clock_hz=first.pixel_clock_hz, flexible_raster=False)
        else:
            image = load_image(self._files[0])
            f = focal_px(image.shape[1], math.radians(o.fov_deg))
            tu, tv = tfv_half_tan(image.shape, f)
            self._info = CameraInfo(
                driver="replay", model=f"replay of {len(self._files)} images at {o.path} "
                                       f"({image.shape[1]} x {image.shape[0]}, {o.fov_deg:g} deg across)",
                grid=o.grid, samples=o.samples, sample_type=SampleType(o.sample_type),
                tfv_half_tan=(tu, tv), max_sfv_half_tan=min(tu, tv), pixel_clock_hz=None)
            self._cache = (self._files[0], image)
        self._next = 0
        log.info("replay camera open: %s", self._info.model)

    def close(self) -> None:
        """Forget the files; idempotent."""
        self._info = None
        self._cache = None

    def __enter__(self) -> ReplayCameraDriver:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def describe(self) -> CameraInfo:
        if self._info is None:
            raise CameraError("replay camera: describe() before open()")
        return self._info

    def _read_frame(self, path: Path) -> Scan | None:
        try:
            return decode_frame(path.read_bytes())
        except (OSError, FrameError) as exc:
            self.counters.reject(getattr(exc, "reason", "io"), f"{path}: {exc}")
            log.warning("replay camera: skipping %s: %s", path, exc)
            return None

    def _take_file(self) -> Path | None:
        if self._next >= len(self._files):
            if not self.options.loop:
                return None
            self._next = 0
        path = self._files[self._next]
        self._next += 1
        return path

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        """The next file as a scan for `request`; None at the end (without loop) or on an unreadable file."""
        info = self._info
        if info is None:
            raise CameraError("replay camera: scan() before open() or after close()")
        placed = request if self._frames_mode else clip_request(info, request)
        check_request(info, placed, within_fov=not self._frames_mode)
        path = self._take_file()
        if path is None:
            self.counters.timeouts += 1
            log.info("replay camera: end of the recording")
            return None
        self._counter += 1
        if self._frames_mode:
            rec = self._read_frame(path)
            if rec is None:
                return None
            if rec.request.grid != request.grid or rec.request.samples != request.samples:
                raise ScanRequestError(f"replay camera: {path} holds grid {rec.request.grid} of "
                                       f"{rec.request.samples} samples, asked for {request.grid} of {request.samples}")
            latency_us = rec.t_exposure_us - rec.request.t_request_us
            placed = dataclasses.replace(rec.request, request_id=request.request_id,
                                         t_request_us=request.t_request_us)
            scan = dataclasses.replace(rec, request=placed, frame_counter=self._counter,
                                       t_exposure_us=request.t_request_us + latency_us)
        else:
            if self._cache is not None and self._cache[0] == path:
                image = self._cache[1]
            else:
                try:
                    image = load_image(path)
                except CameraUnavailableError as exc:
                    self.counters.reject("image", str(exc))
                    log.warning("replay camera: skipping %s", exc)
                    return None
                self._cache = (path, image)
            f = focal_px(image.shape[1], math.radians(self.options.fov_deg))
            subframes = quantize(cut_scan(image, placed, f), info.sample_type)
            scan = Scan(request=placed, frame_counter=self._counter, t_exposure_us=request.t_request_us,
                        subframes=subframes, extra={"file_index": float(self._next - 1)})
        self.counters.scans += 1
        return scan
