"""The scan recording of a run: every scan a camera served, one `scan_NNNN.npz` file each, replayable.

`avgs sim --scans DIR` (and so every `avgs sil` run, under `scans/`) records
with `recording_render`, which wraps the simulator's render function. Each
file is an uncompressed NumPy archive (no pickles) named by the scan's frame
counter, holding (format version 2):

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
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avgs_fsw.camera.driver import CameraInfo, CameraUnavailableError, FrameError, SampleType
from avgs_fsw.camera.wire import decode_info, encode_info
from avgs_fsw.core.scan import SCAN_FORMAT_VERSION, Scan, ScanRequest

log = logging.getLogger(__name__)

RECORDING_FORMAT_VERSION = 2
"""Version of the `scan_NNNN.npz` layout; a file without `format_version` is version 1."""

CAMERA_FILE = "camera.json"
SCAN_FILE = re.compile(r"scan_(\d+)\.npz$")

RenderFn = Callable[[ScanRequest], Scan]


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


def write_scan(directory: Path, scan: Scan, asked: ScanRequest) -> Path:
    """Record `scan`, served for `asked`, as `scan_NNNN.npz` in `directory` (atomically); the path."""
    buf = io.BytesIO()
    np.savez(buf,
             format_version=np.int64(RECORDING_FORMAT_VERSION),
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
             extra_json=np.array(json.dumps({k: float(v) for k, v in scan.extra.items()})))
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
            if version not in (1, RECORDING_FORMAT_VERSION):
                raise FrameError("version", f"{path}: recording format version {version}, "
                                            f"this end reads 1 and {RECORDING_FORMAT_VERSION}")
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
    except FrameError:
        raise
    except (OSError, ValueError, KeyError, TypeError, EOFError) as exc:
        raise FrameError("recording", f"{path}: not a readable recorded scan ({exc})") from None
    asked = ScanRequest(rid, asked_c, asked_hw, grid=grid, samples=samples, t_request_us=t_req)
    taken = ScanRequest(rid, taken_c, taken_hw, grid=grid, samples=samples, t_request_us=t_req)
    scan = Scan(request=taken, frame_counter=counter, t_exposure_us=t_exp, subframes=subframes,
                camera_pos_ned_m=pos if pos is None else (pos[0], pos[1], pos[2]),
                camera_q_wxyz=q if q is None else (q[0], q[1], q[2], q[3]),
                pixel_clock_hz=None if math.isnan(clock) else clock, format_version=scan_version, extra=extra)
    return RecordedScan(scan, asked, version, version >= 2, path)


def list_scans(directory: Path) -> list[Path]:
    """The recorded scans of a directory, in frame-counter order."""
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := SCAN_FILE.search(p.name))]
    return [p for _, p in sorted(found)]


def recording_render(render: RenderFn, directory: Path | str, info: CameraInfo) -> RenderFn:
    """`render` that also records each scan it returns into `directory` (created), as served for `info`.

    Samples are stored in the described sample type, as the camera server
    sends them (float samples of an f32 camera as float32). The description
    goes to `camera.json` once. The simulator's `--scans DIR`.
    """
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_camera(out, info)
    except OSError as exc:
        raise CameraUnavailableError(f"{out}: cannot record scans here: {exc.strerror or exc}") from None
    lock = threading.Lock()
    want = info.sample_type

    def recorded(request: ScanRequest) -> Scan:
        scan = render(request)
        samples = np.asarray(scan.subframes)
        kept = scan
        if want is SampleType.F32 and samples.dtype.kind == "f" and samples.dtype != want.dtype:
            kept = Scan(scan.request, scan.frame_counter, scan.t_exposure_us, samples.astype(np.float32),
                        scan.camera_pos_ned_m, scan.camera_q_wxyz, scan.pixel_clock_hz, scan.format_version,
                        dict(scan.extra))
        with lock:
            write_scan(out, kept, request)
        return scan

    return recorded
