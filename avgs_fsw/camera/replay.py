"""The replay driver: a run's recorded scans, recorded frames, or any image files, played back.

A run's recording (`scan_NNNN.npz`, as `avgs sil` leaves under `scans/`,
see avgs_fsw.camera.recording) is replayed in lockstep by default
(`match=request`): each request is answered with the scan recorded for the
same request id (and request time, when the recording has it), with its
recorded exposure time, placement and samples. Flown again with the same
seed, the flight software asks the same requests and gets the same scans,
so it takes the same decisions. A request the recording placed elsewhere
(the run has diverged from the recorded one) is refused, counted under
`diverged`; a request it has no scan for gets None, as it got in the run.

Recorded frames (`*.avgf`, the wire format, as `FrameRecorder` writes them)
are returned in file-name order whatever the request points at (`match=order`,
their default): open-loop playback of what a camera saw. The raster must match
the recording; each scan answers the new request's id and time but keeps the
recorded placement, pose and samples, so the flight software maps it where it
was taken.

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
from avgs_fsw.camera.recording import RecordedScan, read_camera, read_scan
from avgs_fsw.camera.wire import decode_frame, read_header
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.params import param

log = logging.getLogger(__name__)

FRAME_SUFFIX = ".avgf"
RECORDING_SUFFIX = ".npz"
MATCHES = ("auto", "request", "order")


@dataclasses.dataclass(frozen=True, slots=True)
class ReplayOptions:
    """Options of the replay driver."""

    path: str = param("", doc="a directory, a file or a glob pattern of a run's recorded scans (.npz), "
                              "recorded frames (.avgf) or images")
    match: str = param("auto", choices=MATCHES,
                       doc="request: answer each request with the scan recorded for it (lockstep replay); "
                           "order: play the files in name order whatever is asked; auto: request for a run's "
                           "recording (.npz), order for frames and images")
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
    keep = (RECORDING_SUFFIX, FRAME_SUFFIX, *IMAGE_SUFFIXES)
    return sorted(f for f in files if f.suffix.lower() in keep)


class ReplayCameraDriver:
    """Plays back a run's recorded scans (in lockstep), recorded frames or any image files."""

    Options = ReplayOptions

    def __init__(self, options: ReplayOptions | None = None) -> None:
        self.options = options or ReplayOptions()
        self.counters = DriverCounters()
        self._files: list[Path] = []
        self._kind = "images"
        self._by_request: dict[int, list[RecordedScan]] = {}
        self._info: CameraInfo | None = None
        self._next = 0
        self._counter = 0
        self._cache: tuple[Path, FloatImage] | None = None

    @property
    def matching(self) -> bool:
        """Whether requests are answered by the scan recorded for them (else files in order)."""
        m = self.options.match
        return m == "request" or (m == "auto" and self._kind == "recording")

    def open(self) -> None:
        """List the files and describe the device from the first of them (and the recording's camera)."""
        if self._info is not None:
            return
        o = self.options
        if not o.path:
            raise CameraUnavailableError("replay camera: no path given (replay:path=DIR|FILE|GLOB)")
        files = list_files(o.path)
        by_kind = {
            "recording": [f for f in files if f.suffix.lower() == RECORDING_SUFFIX],
            "frames": [f for f in files if f.suffix.lower() == FRAME_SUFFIX],
            "images": [f for f in files if f.suffix.lower() in IMAGE_SUFFIXES],
        }
        self._kind = next((k for k, v in by_kind.items() if v), "images")
        self._files = by_kind[self._kind]
        if not self._files:
            raise CameraUnavailableError(f"replay camera: no recorded frames ({FRAME_SUFFIX}), a run's "
                                         f"recorded scans ({RECORDING_SUFFIX}) or images "
                                         f"({', '.join(IMAGE_SUFFIXES)}) at {o.path}")
        if self._kind == "images" and o.match == "request":
            raise CameraUnavailableError(f"replay camera: images at {o.path} hold no requests to match "
                                         "(match=order or auto)")
        t = math.tan(math.radians(o.fov_deg) / 2.0)
        if self._kind == "images":
            image = load_image(self._files[0])
            f = focal_px(image.shape[1], math.radians(o.fov_deg))
            tu, tv = tfv_half_tan(image.shape, f)
            self._info = CameraInfo(
                driver="replay", model=f"replay of {len(self._files)} images at {o.path} "
                                       f"({image.shape[1]} x {image.shape[0]}, {o.fov_deg:g} deg across)",
                grid=o.grid, samples=o.samples, sample_type=SampleType(o.sample_type),
                tfv_half_tan=(tu, tv), max_sfv_half_tan=min(tu, tv), pixel_clock_hz=None)
            self._cache = (self._files[0], image)
        else:
            first = self._read(self._files[0])
            if first is None:
                raise CameraUnavailableError(f"replay camera: {self._files[0]} is not a readable "
                                             f"{'recorded scan' if self._kind == 'recording' else 'frame'}")
            recorded = read_camera(self._files[0].parent) if self._kind == "recording" else None
            what = "recorded scans" if self._kind == "recording" else "recorded frames"
            model = f"replay of {len(self._files)} {what} at {o.path}"
            if recorded is not None:
                model += f" (recorded from {recorded.model})"
            self._info = CameraInfo(
                driver="replay", model=model, grid=first.request.grid, samples=first.request.samples,
                sample_type=SampleType.of_dtype(first.subframes.dtype),
                tfv_half_tan=recorded.tfv_half_tan if recorded is not None else (t, t),
                max_sfv_half_tan=recorded.max_sfv_half_tan if recorded is not None else t,
                pixel_clock_hz=first.pixel_clock_hz,
                tfv_shape=recorded.tfv_shape if recorded is not None else "rectangle",
                # matched by request, the recorded camera's rasters, divisions and zoom: the flight software
                # asks what it asked in the run (each request is then held to the recorded one); in order,
                # only the recorded division
                flexible_raster=self.matching and recorded is not None and recorded.flexible_raster,
                max_rasters=recorded.max_rasters if recorded is not None else 1,
                zoom_max=recorded.zoom_max if recorded is not None else 1.0)
            if self.matching:
                self._index()
        self._next = 0
        log.info("replay camera open: %s (%s)", self._info.model,
                 "each request answered by its recorded scan" if self.matching else "files in order")

    def _index(self) -> None:
        """The recorded scans by the request they answer (read once, at open)."""
        self._by_request = {}
        for path in self._files:
            rec = self._recorded(path)
            if rec is not None:
                self._by_request.setdefault(rec.asked.request_id, []).append(rec)

    def close(self) -> None:
        """Forget the files; idempotent."""
        self._info = None
        self._cache = None
        self._by_request = {}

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

    def _recorded(self, path: Path) -> RecordedScan | None:
        """A run's recorded scan, or a frame as one (its request as asked, its time as recorded)."""
        try:
            if self._kind == "recording":
                return read_scan(path)
            data = path.read_bytes()
            header = read_header(data)
            scan = decode_frame(data)
        except (OSError, FrameError) as exc:
            self.counters.reject(getattr(exc, "reason", "io"), f"{path}: {exc}")
            log.warning("replay camera: skipping %s: %s", path, exc)
            return None
        asked = None if header.placement_adjusted else scan.request
        return RecordedScan(scan, asked or scan.request, 2, True, path)

    def _read(self, path: Path) -> Scan | None:
        rec = self._recorded(path)
        return rec.scan if rec is not None else None

    def _take_file(self) -> Path | None:
        if self._next >= len(self._files):
            if not self.options.loop:
                return None
            self._next = 0
        path = self._files[self._next]
        self._next += 1
        return path

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        """The scan for `request`: its recorded one (matching), else the next file; None at the end
        (without loop), for a request never recorded, or on an unreadable or diverged file."""
        info = self._info
        if info is None:
            raise CameraError("replay camera: scan() before open() or after close()")
        images = self._kind == "images"
        placed = clip_request(info, request) if images else request
        check_request(info, placed, within_fov=images)
        if self.matching:
            return self._answer(request)
        path = self._take_file()
        if path is None:
            self.counters.timeouts += 1
            log.info("replay camera: end of the recording")
            return None
        self._counter += 1
        if not images:
            rec = self._read(path)
            if rec is None:
                return None
            if len(rec.request.extra_rasters) != len(request.extra_rasters):
                raise ScanRequestError(f"replay camera: {path} holds {1 + len(rec.request.extra_rasters)} "
                                       f"rasters, asked for {1 + len(request.extra_rasters)}")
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

    def _answer(self, request: ScanRequest) -> Scan | None:
        """The scan recorded for `request`, as it was served then; None if there is none or it was placed
        elsewhere (the replay has left the recorded run: refused, counted under `diverged`)."""
        rid = request.request_id
        candidates = self._by_request.get(rid, [])
        if not candidates:
            self.counters.timeouts += 1
            log.info("replay camera: no recorded scan answers request %d", rid)
            return None
        timed = [r for r in candidates if r.request_time_known and r.asked.t_request_us == request.t_request_us]
        rec = timed[0] if timed else candidates[0]
        why = _divergence(rec, request)
        if why is not None:
            self.counters.reject("diverged", f"diverged: request {rid}: {why} ({rec.path.name})")
            log.warning("replay camera: request %d has left the recording: %s", rid, why)
            return None
        candidates.remove(rec)
        scan = dataclasses.replace(rec.scan, request=dataclasses.replace(rec.scan.request,
                                                                         t_request_us=request.t_request_us))
        self.counters.scans += 1
        return scan


def _divergence(rec: RecordedScan, request: ScanRequest) -> str | None:
    """How `request` differs from the one the recorded scan answered (None: it is the same)."""
    asked = rec.asked
    if rec.request_time_known and asked.t_request_us != request.t_request_us:
        return f"placed at {request.t_request_us} us, recorded at {asked.t_request_us} us"
    if len(asked.extra_rasters) != len(request.extra_rasters):
        return f"{1 + len(request.extra_rasters)} rasters, recorded {1 + len(asked.extra_rasters)}"
    for k, (was, now) in enumerate(zip(asked.rasters, request.rasters, strict=True)):
        what = f"raster {k}: " if asked.extra_rasters else ""
        if was.grid != now.grid or was.samples != now.samples:
            return f"{what}grid {now.grid} of {now.samples}, recorded {was.grid} of {was.samples}"
        a = (*was.center_tan, was.half_width_tan, was.zoom)
        b = (*now.center_tan, now.half_width_tan, now.zoom)
        if any(not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12) for x, y in zip(a, b, strict=True)):
            return (f"{what}centre ({b[0]:.9g}, {b[1]:.9g}) half-width {b[2]:.9g} zoom {b[3]:g}, recorded "
                    f"({a[0]:.9g}, {a[1]:.9g}) half-width {a[2]:.9g} zoom {a[3]:g}")
    return None
