"""The scan recording of a run: every scan a camera served, one `scan_NNNN.npz` file each, replayable.

`avgs sim --scans DIR` (and so every `avgs sil` run, under `scans/`) records
with `ScanRecorder`, which wraps the simulator's render function: the scan is
returned at once (the camera server replies with it) and its file is written
afterwards on the recorder's writer thread, so a scan's 20 ms or so of
writing is off the reply's path. `recording_render` is the same recording
written in the render call itself (for tools and tests that read the files
straight after). Each file is an uncompressed NumPy archive (no pickles, no
compression to pay per scan) named by the scan's frame counter, holding
(format version 2):

    format_version       2 (RECORDING_FORMAT_VERSION); files without it are version 1
    scan_format_version  the Scan's format version (avgs_fsw.core.scan.SCAN_FORMAT_VERSION)
    frame_counter        the frame counter
    request_id           the request the scan answers
    t_request_us         when the request was placed (vehicle time, us)
    t_exposure_us        when the scan was exposed (vehicle time, us)
    center_tan, half_width_tan             the placement asked for
    scan_center_tan, scan_half_width_tan   the placement taken (clipped into the field of view)
    subframes            (rows, cols, lines, elements) in the described sample type
    pixel_clock_hz       NaN when the device gives none
    camera_pos_ned_m, camera_q_wxyz   the pose at exposure, NaN when the device gives none
    extra_json           the scan's extra values as a JSON object

An exposure of several rasters, or one read at a zoom (scan format 3, what
adaptive scanning asks for), is written as format version 3: the fields
above for raster 0, and

    zoom                 raster 0's zoom, as asked and as taken
    asked_rasters        (n, 4) float: centre u, centre v, half-width, zoom of each extra raster asked for
    asked_divisions      (n, 4) int: grid rows, cols, lines, elements of each
    rasters, divisions   the same for the extra rasters as taken
    rasterK_subframes    raster K's samples (K = 1..n), shaped as its division

A scan of one raster at zoom 1 is still written as version 2, byte for byte
as before, so older readers read the nominal recordings.

and `camera.json` beside them the camera's description (the wire's info
JSON). Version 1 files (written before this format) hold only subframes,
t_exposure_us, request_id, center_tan and half_width_tan; the replay driver
reads both (docs/sil.md, "Replaying a landing").
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import queue
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from avgs_fsw.camera.driver import CameraInfo, CameraUnavailableError, FrameError, SampleType
from avgs_fsw.camera.wire import decode_info, encode_info
from avgs_fsw.core.scan import (
    MULTI_RASTER_FORMAT_VERSION,
    SCAN_FORMAT_VERSION,
    Raster,
    Scan,
    ScanRequest,
)
from avgs_fsw.errors import ParamError

log = logging.getLogger(__name__)

RECORDING_FORMAT_VERSION = 2
"""Version of the `scan_NNNN.npz` layout of a single raster at zoom 1; a file without `format_version` is
version 1."""
MULTI_RASTER_RECORDING_VERSION = 3
"""Version of the layout of an exposure of several rasters or at a zoom (its extra rasters kept whole)."""
_READS = (1, RECORDING_FORMAT_VERSION, MULTI_RASTER_RECORDING_VERSION)

CAMERA_FILE = "camera.json"
SCAN_FILE = re.compile(r"scan_(\d+)\.npz$")

RenderFn = Callable[[ScanRequest], Scan]
WriteFn = Callable[[Path, Scan, ScanRequest], Path]


@dataclass(frozen=True, slots=True)
class RecordedScan:
    """One recorded scan: the scan as served, the request it was asked with, and the file's version.

    A version 1 file did not keep the request time: `request_time_known` is
    then False and both requests carry 0 for it.
    """

    scan: Scan
    asked: ScanRequest
    format_version: int
    request_time_known: bool
    path: Path


def scan_file_name(frame_counter: int) -> str:
    """`scan_NNNN.npz`: the recording's file of a frame counter."""
    return f"scan_{int(frame_counter):04d}.npz"


def _nan_tuple(values: tuple[float, ...] | None, n: int) -> np.ndarray:
    return np.array(values if values is not None else (math.nan,) * n, dtype=np.float64)


def _placements(rasters: tuple[Raster, ...]) -> tuple[np.ndarray, np.ndarray]:
    place = np.array([(*r.center_tan, r.half_width_tan, r.zoom) for r in rasters], dtype=np.float64).reshape(-1, 4)
    division = np.array([(*r.grid, *r.samples) for r in rasters], dtype=np.int64).reshape(-1, 4)
    return place, division


def _raster_fields(scan: Scan, asked: ScanRequest) -> dict[str, np.ndarray]:
    """The version 3 fields: raster 0's zoom and every extra raster, as asked and as taken, with its samples."""
    asked_place, asked_division = _placements(asked.extra_rasters)
    place, division = _placements(scan.request.extra_rasters)
    out = {"zoom": np.array([asked.zoom, scan.request.zoom], dtype=np.float64),
           "asked_rasters": asked_place, "asked_divisions": asked_division, "rasters": place, "divisions": division}
    for k, samples in enumerate(scan.extra_subframes, start=1):
        out[f"raster{k}_subframes"] = np.asarray(samples)
    return out


def write_scan(directory: Path, scan: Scan, asked: ScanRequest) -> Path:
    """Record `scan`, served for `asked`, as `scan_NNNN.npz` in `directory` (atomically); the path.

    Version 3 when the exposure holds more than one raster or a zoom, else version 2."""
    multi = (MULTI_RASTER_FORMAT_VERSION in (scan.request.format_version, asked.format_version)
             or bool(scan.extra_subframes))
    extra = _raster_fields(scan, asked) if multi else {}
    fields: dict[str, Any] = dict(
        format_version=np.int64(MULTI_RASTER_RECORDING_VERSION if multi else RECORDING_FORMAT_VERSION),
        scan_format_version=np.int64(scan.format_version),
        frame_counter=np.int64(scan.frame_counter),
        request_id=np.int64(asked.request_id),
        t_request_us=np.int64(asked.t_request_us),
        t_exposure_us=np.int64(scan.t_exposure_us),
        center_tan=np.array(asked.center_tan, dtype=np.float64),
        half_width_tan=np.float64(asked.half_width_tan),
        scan_center_tan=np.array(scan.request.center_tan, dtype=np.float64),
        scan_half_width_tan=np.float64(scan.request.half_width_tan),
        subframes=np.asarray(scan.subframes),
        pixel_clock_hz=np.float64(scan.pixel_clock_hz if scan.pixel_clock_hz is not None else math.nan),
        camera_pos_ned_m=_nan_tuple(scan.camera_pos_ned_m, 3),
        camera_q_wxyz=_nan_tuple(scan.camera_q_wxyz, 4),
        extra_json=np.array(json.dumps({k: float(v) for k, v in scan.extra.items()})),
        **extra)
    buf = io.BytesIO()
    np.savez(buf, **fields)
    path = directory / scan_file_name(scan.frame_counter)
    part = path.with_name(path.name + ".part")
    part.write_bytes(buf.getbuffer())
    os.replace(part, path)  # a reader never sees half a file
    return path


def write_camera(directory: Path, info: CameraInfo) -> Path:
    """The camera's description beside the scans (`camera.json`)."""
    path = directory / CAMERA_FILE
    path.write_bytes(encode_info(info, stream_id=0))
    return path


def read_camera(directory: Path) -> CameraInfo | None:
    """The recorded camera's description, or None when the directory has none (version 1)."""
    path = directory / CAMERA_FILE
    if not path.is_file():
        return None
    try:
        return decode_info(path.read_bytes())
    except (OSError, FrameError) as exc:
        log.warning("%s: unreadable camera description: %s", path, exc)
        return None


def _int(z: np.lib.npyio.NpzFile, key: str) -> int:
    return int(np.asarray(z[key]).item())


def _float(z: np.lib.npyio.NpzFile, key: str) -> float:
    return float(np.asarray(z[key]).item())


def _pair(z: np.lib.npyio.NpzFile, key: str) -> tuple[float, float]:
    a = np.asarray(z[key], dtype=np.float64).reshape(-1)
    if a.size != 2:
        raise ValueError(f"{key} holds {a.size} values, not 2")
    return float(a[0]), float(a[1])


def _optional(z: np.lib.npyio.NpzFile, key: str, n: int) -> tuple[float, ...] | None:
    if key not in z.files:
        return None
    a = np.asarray(z[key], dtype=np.float64).reshape(-1)
    if a.size != n or not np.isfinite(a).all():
        return None
    return tuple(float(x) for x in a)


def read_scan(path: Path) -> RecordedScan:
    """One recorded scan (either version); FrameError naming the file and the field when it cannot be read."""
    frame = SCAN_FILE.search(path.name)
    try:
        with np.load(path, allow_pickle=False) as z:
            version = _int(z, "format_version") if "format_version" in z.files else 1
            if version not in _READS:
                raise FrameError("version", f"{path}: recording format version {version}, "
                                            f"this end reads {', '.join(map(str, _READS))}")
            subframes = np.array(z["subframes"])
            if subframes.ndim != 4 or min(subframes.shape) < 1:
                raise FrameError("size", f"{path}: subframes of shape {subframes.shape}, "
                                         "not (rows, cols, lines, elements)")
            SampleType.of_dtype(subframes.dtype)
            grid = (int(subframes.shape[0]), int(subframes.shape[1]))
            samples = (int(subframes.shape[2]), int(subframes.shape[3]))
            rid = _int(z, "request_id")
            t_exp = _int(z, "t_exposure_us")
            asked_c, asked_hw = _pair(z, "center_tan"), _float(z, "half_width_tan")
            if version >= 2:
                t_req = _int(z, "t_request_us")
                counter = _int(z, "frame_counter")
                taken_c, taken_hw = _pair(z, "scan_center_tan"), _float(z, "scan_half_width_tan")
                clock = _float(z, "pixel_clock_hz")
                pos = _optional(z, "camera_pos_ned_m", 3)
                q = _optional(z, "camera_q_wxyz", 4)
                scan_version = _int(z, "scan_format_version")
                extra_raw = json.loads(str(np.asarray(z["extra_json"]).item()))
                extra = {str(k): float(v) for k, v in dict(extra_raw).items()}
            else:
                t_req, taken_c, taken_hw, clock, pos, q = 0, asked_c, asked_hw, math.nan, None, None
                counter = int(frame.group(1)) if frame else 0
                scan_version, extra = SCAN_FORMAT_VERSION, {}
            zooms: tuple[float, float] = (1.0, 1.0)
            asked_more: tuple[Raster, ...] = ()
            taken_more: tuple[Raster, ...] = ()
            more: tuple[np.ndarray, ...] = ()
            if version >= MULTI_RASTER_RECORDING_VERSION:
                zooms, asked_more, taken_more, more = _read_rasters(z, path)
    except FrameError:
        raise
    except (OSError, ValueError, KeyError, TypeError, EOFError) as exc:
        raise FrameError("recording", f"{path}: not a readable recorded scan ({exc})") from None
    asked = ScanRequest(rid, asked_c, asked_hw, grid=grid, samples=samples, t_request_us=t_req, zoom=zooms[0],
                        extra_rasters=asked_more)
    taken = ScanRequest(rid, taken_c, taken_hw, grid=grid, samples=samples, t_request_us=t_req, zoom=zooms[1],
                        extra_rasters=taken_more)
    scan = Scan(request=taken, frame_counter=counter, t_exposure_us=t_exp, subframes=subframes,
                camera_pos_ned_m=pos if pos is None else (pos[0], pos[1], pos[2]),
                camera_q_wxyz=q if q is None else (q[0], q[1], q[2], q[3]),
                pixel_clock_hz=None if math.isnan(clock) else clock, format_version=scan_version, extra=extra,
                extra_subframes=more)
    return RecordedScan(scan, asked, version, version >= 2, path)


def _rasters_of(place: np.ndarray, division: np.ndarray, what: str, path: Path) -> tuple[Raster, ...]:
    if place.ndim != 2 or place.shape[1] != 4 or division.shape != place.shape:
        raise FrameError("size", f"{path}: {what} of shapes {place.shape} and {division.shape}, not (n, 4) each")
    out = []
    for k, (p, d) in enumerate(zip(place, division, strict=True), start=1):
        cu, cv, hw, zoom = (float(x) for x in p)
        rows, cols, lines, elements = (int(x) for x in d)
        if not (all(math.isfinite(x) for x in (cu, cv, hw, zoom)) and hw > 0.0 and zoom >= 1.0
                and min(rows, cols, lines, elements) >= 1):
            raise FrameError("geometry", f"{path}: {what}: raster {k} placed at ({cu}, {cv}) half-width {hw} "
                                         f"zoom {zoom}, division {tuple(d.tolist())}: not a raster")
        out.append(Raster((cu, cv), hw, (rows, cols), (lines, elements), zoom))
    return tuple(out)


def _read_rasters(z: np.lib.npyio.NpzFile, path: Path) -> tuple[tuple[float, float], tuple[Raster, ...],
                                                                   tuple[Raster, ...], tuple[np.ndarray, ...]]:
    """A version 3 file's raster 0 zooms (asked, taken), extra rasters asked and taken, and their samples."""
    zoom = np.asarray(z["zoom"], dtype=np.float64).reshape(-1)
    if zoom.size != 2 or not np.isfinite(zoom).all() or zoom.min() < 1.0:
        raise FrameError("geometry", f"{path}: zoom {zoom.tolist()}: not two zooms of 1 or more")
    asked = _rasters_of(np.asarray(z["asked_rasters"], np.float64), np.asarray(z["asked_divisions"]),
                        "asked_rasters", path)
    taken = _rasters_of(np.asarray(z["rasters"], np.float64), np.asarray(z["divisions"]), "rasters", path)
    more = []
    for k, r in enumerate(taken, start=1):
        key = f"raster{k}_subframes"
        if key not in z.files:
            raise FrameError("size", f"{path}: raster {k}: no samples ({key})")
        a = np.array(z[key])
        if a.shape != (*r.grid, *r.samples):
            raise FrameError("size", f"{path}: raster {k}: samples of shape {a.shape}, its division is "
                                     f"{(*r.grid, *r.samples)}")
        SampleType.of_dtype(a.dtype)
        more.append(a)
    return (float(zoom[0]), float(zoom[1])), asked, taken, tuple(more)


def list_scans(directory: Path) -> list[Path]:
    """The recorded scans of a directory, in frame-counter order."""
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := SCAN_FILE.search(p.name))]
    return [p for _, p in sorted(found)]


def _open_recording(directory: Path | str, info: CameraInfo) -> Path:
    """The recording directory (created) with the camera's description in it; CameraUnavailableError if not."""
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_camera(out, info)
    except OSError as exc:
        raise CameraUnavailableError(f"{out}: cannot record scans here: {exc.strerror or exc}") from None
    return out


def _as_recorded(scan: Scan, want: SampleType) -> Scan:
    """`scan` with samples of its own (later changes to the caller's arrays do not reach the file), stored in the
    described sample type (float samples of an f32 camera as float32)."""
    samples = np.asarray(scan.subframes)
    if want is SampleType.F32 and samples.dtype.kind == "f":
        kept = samples.astype(np.float32)  # a copy, whatever the dtype was
    else:
        kept = samples.copy()
    more = tuple(np.asarray(a).astype(np.float32) if want is SampleType.F32 and np.asarray(a).dtype.kind == "f"
                 else np.array(a) for a in scan.extra_subframes)
    return Scan(scan.request, scan.frame_counter, scan.t_exposure_us, kept, scan.camera_pos_ned_m,
                scan.camera_q_wxyz, scan.pixel_clock_hz, scan.format_version, dict(scan.extra), more)


def recording_render(render: RenderFn, directory: Path | str, info: CameraInfo) -> RenderFn:
    """`render` that also records each scan it returns into `directory` (created), as served for `info`.

    The file is written inside the call, before the scan is returned (what a
    reader that opens the files straight after wants); the simulator records
    with `ScanRecorder` instead, which writes after the scan is returned. The
    description goes to `camera.json` once.
    """
    out = _open_recording(directory, info)
    lock = threading.Lock()
    want = info.sample_type

    def recorded(request: ScanRequest) -> Scan:
        scan = render(request)
        with lock:
            write_scan(out, _as_recorded(scan, want), request)
        return scan

    return recorded


@dataclass(frozen=True, slots=True)
class RecorderCounts:
    """What a `ScanRecorder` did: scans queued, files written, writes that failed, waits on a full queue."""

    queued: int
    written: int
    failed: int
    blocked: int


class ScanRecorder:
    """`render` that records each scan it returns into `directory`, the file written after the scan is returned.

    A call renders, queues a copy of the scan and returns the scan: a writer
    thread writes the queued scans in order (`write_scan`). The queue holds
    at most `queue_scans` scans; a call that finds it full waits for room
    (counted as `blocked`) rather than drop a scan. `flush()` waits until
    every queued scan is written; `close()` flushes and stops the thread
    (every close path of its owner must call it: scans still queued when the
    process ends are lost). A file that cannot be written is logged as an
    error and counted (`failed`); the scan was served all the same, as it
    was when the file was written in the render call. After `close()` a call
    raises CameraUnavailableError.
    """

    def __init__(self, render: RenderFn, directory: Path | str, info: CameraInfo, *, queue_scans: int = 16,
                 write: WriteFn = write_scan) -> None:
        if queue_scans < 1:
            raise ParamError(f"queue_scans {queue_scans}: must be at least 1")
        self.render = render
        self.directory = _open_recording(directory, info)
        self._want = info.sample_type
        self._write = write
        self._queue: queue.Queue[tuple[Scan, ScanRequest] | None] = queue.Queue(maxsize=queue_scans)
        self._lock = threading.Lock()  # the counts
        self._put_lock = threading.Lock()  # closing against queuing: nothing is queued after the end marker
        self._closed = False
        self._queued = self._written = self._failed = self._blocked = 0
        self.last_error: str | None = None
        """The message of the last write that failed (None: none did)."""
        self._thread = threading.Thread(target=self._drain, name="scan-recorder", daemon=True)
        self._thread.start()

    def __call__(self, request: ScanRequest) -> Scan:
        if self._closed:
            raise CameraUnavailableError(f"{self.directory}: the scan recorder is closed")
        scan = self.render(request)
        item = (_as_recorded(scan, self._want), request)
        with self._put_lock:
            if self._closed:  # closed while rendering: not served, so not recorded either
                raise CameraUnavailableError(f"{self.directory}: the scan recorder is closed")
            try:
                self._queue.put_nowait(item)
            except queue.Full:
                with self._lock:
                    self._blocked += 1
                log.warning("scan recorder %s: queue full (%d scans): waiting for the writer",
                            self.directory, self._queue.maxsize)
                self._queue.put(item)
            with self._lock:
                self._queued += 1
        return scan

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                scan, asked = item
                try:
                    self._write(self.directory, scan, asked)
                except Exception as exc:  # noqa: BLE001 - a failed file is counted and said, never ends the writer
                    message = (f"{self.directory / scan_file_name(scan.frame_counter)}: scan not recorded: "
                               f"{getattr(exc, 'strerror', None) or exc}")
                    with self._lock:
                        self._failed += 1
                        self.last_error = message
                    log.error("scan recorder: %s", message)
                else:
                    with self._lock:
                        self._written += 1
            finally:
                self._queue.task_done()

    def counts(self) -> RecorderCounts:
        """Scans queued, written and failed so far, and the calls that waited on a full queue."""
        with self._lock:
            return RecorderCounts(self._queued, self._written, self._failed, self._blocked)

    def flush(self) -> None:
        """Wait until every scan queued so far is written (or has failed)."""
        self._queue.join()

    def close(self) -> None:
        """Write every queued scan, then stop the writer thread; idempotent."""
        with self._put_lock:
            if self._closed:
                return
            self._closed = True
            self._queue.put(None)  # after every queued scan: the writer ends once they are written
        self._thread.join()
        c = self.counts()
        if c.failed:
            log.error("scan recorder %s: %d of %d scans not recorded (last: %s)", self.directory, c.failed,
                      c.queued, self.last_error)
        else:
            log.info("scan recorder %s: %d scans recorded (%d waits on a full queue)", self.directory, c.written,
                     c.blocked)

    def __enter__(self) -> ScanRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
