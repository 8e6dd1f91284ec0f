"""The camera wire format: scan requests, scan frames and the device description as bytes.

Shared by the Zenoh camera driver, the simulator's camera server, the frame
recorder and the replay driver, and specified in docs/icd-zenoh.md. A frame
is a fixed little-endian header (`FRAME_HEADER`, 168 bytes in version 2)
followed by the samples in raster order (rows, cols, lines, elements) and an
optional JSON object of extra values. The request carries a nonce the frame
answering it echoes. A request with several rasters (or a zoom) is format
version 3: a 40-byte head and one 40-byte entry per raster; its frame is the
version 2 header (version 3) followed by a raster table, and the samples of
every raster one after the other. Single-raster requests and frames stay
version 2, byte for byte, so either end talks to a version 2 peer. Decoding checks magic, version and every length,
refuses with a FrameError naming the reason (and nothing else, whatever the
bytes); the samples are a read-only numpy view of the received buffer.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from avgs_fsw.camera.driver import CameraInfo, FrameError, SampleType
from avgs_fsw.core.scan import (
    MULTI_RASTER_FORMAT_VERSION,
    SCAN_FORMAT_VERSION,
    Raster,
    Scan,
    ScanRequest,
)

FRAME_MAGIC = b"AVGF"
REQUEST_MAGIC = b"AVGQ"
FRAME_FORMAT_VERSION = SCAN_FORMAT_VERSION
"""Version of the frame, request and info layouts; a receiver refuses any other."""

FRAME_HEADER = struct.Struct("<4sHHIIQQqqHHHHB3xIddd3d4ddQQ")
"""magic, version, header_len, flags, stream_id, frame_counter, request_id, t_request_us,
t_exposure_us, rows, cols, lines, elements, sample_type, extra_len, center_u, center_v,
half_width_tan, camera_pos_ned_m[3], camera_q_wxyz[4], pixel_clock_hz, samples_len, nonce."""

REQUEST_STRUCT = struct.Struct("<4sHHQqdddHHHHQ")
"""magic, version, length, request_id, t_request_us, center_u, center_v, half_width_tan,
rows, cols, lines, elements, nonce."""

REQUEST3_HEAD = struct.Struct("<4sHHQqQH6x")
"""Version 3 request head: magic, version 3, length, request_id, t_request_us, nonce, raster_count."""
RASTER_STRUCT = struct.Struct("<dddHHHHd")
"""One raster of a version 3 request: center_u, center_v, half_width_tan, rows, cols, lines, elements, zoom."""
FRAME_RASTER_COUNT = struct.Struct("<H6x")
"""After the fixed header of a version 3 frame: the number of rasters."""
FRAME_RASTER_ENTRY = struct.Struct("<dddHHHHdQI4x")
"""One raster of a version 3 frame, as taken: center_u, center_v, half_width_tan, rows, cols, lines,
elements, zoom, samples_len, flags (bit 3: placement adjusted)."""
MAX_WIRE_RASTERS = 64
"""Most rasters a version 3 request or frame may hold (a device's own limit is in its description)."""
FORMAT_VERSIONS = (SCAN_FORMAT_VERSION, MULTI_RASTER_FORMAT_VERSION)
"""The request and frame versions this end reads."""

FRAME_NONCE_OFFSET = FRAME_HEADER.size - 8
"""Where the header holds the nonce it echoes (the last field of the version 2 header)."""

MAX_HEADER_LEN = 4096
"""Longest header accepted: a later sender may append fields, not kilobytes of them."""
MAX_EXTRA_LEN = 65536
"""Longest extra JSON accepted, in bytes."""

FLAG_POSITION_VALID = 1 << 0
FLAG_ATTITUDE_VALID = 1 << 1
FLAG_PIXEL_CLOCK_VALID = 1 << 2
FLAG_PLACEMENT_ADJUSTED = 1 << 3
"""The device scanned a different placement than asked (clipped into its field of view)."""

SAMPLE_TYPE_CODES: dict[SampleType, int] = {SampleType.U8: 1, SampleType.U16: 2, SampleType.F32: 3}
_CODE_TO_TYPE = {v: k for k, v in SAMPLE_TYPE_CODES.items()}

_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFF_FFFF
_U64_MAX = 0xFFFF_FFFF_FFFF_FFFF


@dataclass(frozen=True, slots=True)
class FrameHeader:
    """The checked header of one frame; the samples start at `header_len`."""

    format_version: int
    header_len: int
    flags: int
    stream_id: int
    frame_counter: int
    request_id: int
    t_request_us: int
    t_exposure_us: int
    grid: tuple[int, int]
    samples: tuple[int, int]
    sample_type: SampleType
    center_tan: tuple[float, float]
    half_width_tan: float
    camera_pos_ned_m: tuple[float, float, float] | None
    camera_q_wxyz: tuple[float, float, float, float] | None
    pixel_clock_hz: float | None
    samples_len: int
    extra_len: int
    nonce: int = 0
    """The nonce of the request this frame answers (0: a frame made for no query, e.g. recorded)."""
    zoom: float = 1.0
    """Raster 0's zoom (version 3; 1 in version 2)."""
    extra_rasters: tuple[Raster, ...] = ()
    """The rasters after raster 0, as taken (version 3)."""
    raster_flags: tuple[int, ...] = ()
    """Per raster, raster 0 first, its flags (bit 3: placement adjusted); empty in version 2."""

    @property
    def placement_adjusted(self) -> bool:
        return bool(self.flags & FLAG_PLACEMENT_ADJUSTED)

    def raster_adjusted(self, k: int) -> bool:
        """Whether raster `k` was scanned at another placement than asked (raster 0: flag bit 3)."""
        if k == 0 or not self.raster_flags:
            return self.placement_adjusted if k == 0 else False
        return bool(self.raster_flags[k] & FLAG_PLACEMENT_ADJUSTED)


@dataclass(frozen=True, slots=True)
class WireRequest:
    """A decoded scan request and the nonce its answer must echo."""

    request: ScanRequest
    nonce: int


@dataclass(frozen=True, slots=True)
class InfoReply:
    """A decoded device description and the camera session (`stream_id`) that gave it."""

    info: CameraInfo
    stream_id: int


def encode_request(request: ScanRequest, *, nonce: int) -> bytes:
    """The binary form of a scan request; `nonce` (64 bits) is echoed by the frame answering it.

    One raster at zoom 1: the 64-byte version 2 request. Otherwise version 3:
    a 40-byte head and a 40-byte entry per raster.
    """
    _check_range("request_id", request.request_id, _U64_MAX)
    _check_range("nonce", nonce, _U64_MAX)
    for r in request.rasters:
        _check_raster_counts(r)
    if request.format_version == SCAN_FORMAT_VERSION:
        rows, cols = request.grid
        lines, elements = request.samples
        return REQUEST_STRUCT.pack(
            REQUEST_MAGIC, FRAME_FORMAT_VERSION, REQUEST_STRUCT.size, request.request_id,
            request.t_request_us, float(request.center_tan[0]), float(request.center_tan[1]),
            float(request.half_width_tan), rows, cols, lines, elements, nonce)
    rasters = request.rasters
    if len(rasters) > MAX_WIRE_RASTERS:
        raise FrameError("range", f"{len(rasters)} rasters, a request holds at most {MAX_WIRE_RASTERS}")
    length = request_length(len(rasters))
    head = REQUEST3_HEAD.pack(REQUEST_MAGIC, MULTI_RASTER_FORMAT_VERSION, length, request.request_id,
                              request.t_request_us, nonce, len(rasters))
    return b"".join([head, *(RASTER_STRUCT.pack(float(r.center_tan[0]), float(r.center_tan[1]),
                                                float(r.half_width_tan), *r.grid, *r.samples, float(r.zoom))
                             for r in rasters)])


def request_length(rasters: int) -> int:
    """Bytes of a request with `rasters` rasters (64 for one raster at zoom 1 in version 2)."""
    return REQUEST3_HEAD.size + rasters * RASTER_STRUCT.size


def plausible_request_length(size: int) -> bool:
    """Whether a payload of `size` bytes can be a request of a version this end reads (checked before reading it)."""
    if size == REQUEST_STRUCT.size:
        return True
    n, rest = divmod(size - REQUEST3_HEAD.size, RASTER_STRUCT.size)
    return size > REQUEST3_HEAD.size and rest == 0 and 1 <= n <= MAX_WIRE_RASTERS


def decode_request(data: bytes | bytearray | memoryview) -> ScanRequest:
    """A scan request from its binary form, or FrameError with the reason."""
    return read_request(data).request


def read_request(data: bytes | bytearray | memoryview) -> WireRequest:
    """A scan request and its nonce from the binary form (version 2 or 3), or FrameError with the reason."""
    buf = memoryview(data)
    if len(buf) < 8:
        raise FrameError("short", f"request of {len(buf)} bytes is shorter than its 8-byte preamble")
    magic, version, length = struct.unpack_from("<4sHH", buf)
    if magic != REQUEST_MAGIC:
        raise FrameError("magic", f"request magic {bytes(magic)!r}, expected {REQUEST_MAGIC!r}")
    if version == MULTI_RASTER_FORMAT_VERSION:
        return _read_request3(buf, length)
    if version != FRAME_FORMAT_VERSION:
        raise FrameError("version", f"request format version {version}, this end reads "
                                    f"{' and '.join(str(v) for v in FORMAT_VERSIONS)}")
    if length != REQUEST_STRUCT.size or len(buf) != REQUEST_STRUCT.size:
        raise FrameError("size", f"request of {len(buf)} bytes (length field {length}), "
                                 f"expected {REQUEST_STRUCT.size}")
    (_, _, _, request_id, t_request_us, cu, cv, hw, rows, cols, lines, elements, nonce) = REQUEST_STRUCT.unpack(buf)
    return WireRequest(ScanRequest(request_id=request_id, center_tan=(cu, cv), half_width_tan=hw,
                                   grid=(rows, cols), samples=(lines, elements), t_request_us=t_request_us),
                       nonce)


def _read_request3(buf: memoryview, length: int) -> WireRequest:
    if len(buf) < REQUEST3_HEAD.size:
        raise FrameError("short", f"version 3 request of {len(buf)} bytes is shorter than its "
                                  f"{REQUEST3_HEAD.size}-byte head")
    (_, _, _, request_id, t_request_us, nonce, count) = REQUEST3_HEAD.unpack_from(buf)
    if not 1 <= count <= MAX_WIRE_RASTERS:
        raise FrameError("rasters", f"request of {count} rasters, a request holds 1 to {MAX_WIRE_RASTERS}")
    want = request_length(count)
    if length != want or len(buf) != want:
        raise FrameError("size", f"request of {len(buf)} bytes (length field {length}), "
                                 f"{count} rasters take {want}")
    rasters = []
    for k in range(count):
        cu, cv, hw, rows, cols, lines, elements, zoom = RASTER_STRUCT.unpack_from(
            buf, REQUEST3_HEAD.size + k * RASTER_STRUCT.size)
        rasters.append(Raster((cu, cv), hw, (rows, cols), (lines, elements), zoom))
    r0 = rasters[0]
    return WireRequest(ScanRequest(request_id=request_id, center_tan=r0.center_tan, half_width_tan=r0.half_width_tan,
                                   grid=r0.grid, samples=r0.samples, t_request_us=t_request_us, zoom=r0.zoom,
                                   extra_rasters=tuple(rasters[1:])), nonce)


def _check_raster_counts(r: Raster) -> None:
    for name, n in (("grid rows", r.grid[0]), ("grid cols", r.grid[1]), ("lines", r.samples[0]),
                    ("elements", r.samples[1])):
        _check_range(name, n, _U16_MAX)


def encode_frame(scan: Scan, *, stream_id: int = 0, placement_adjusted: bool = False, nonce: int = 0,
                 raster_adjusted: tuple[bool, ...] | None = None) -> bytes:
    """The wire form of a scan: header, samples (little-endian, C order), extra values as JSON.

    A scan of several rasters (or at a zoom) is a version 3 frame: the header, the raster
    table, every raster's samples in order; `raster_adjusted` flags each raster whose
    placement differs from the one asked (default: `placement_adjusted` for all).

    `stream_id` names the sender's run (a restarted server picks a new one, so
    receivers can tell a counter reset from a replayed frame); `nonce` is the
    one of the request answered (a server may also stamp it with `set_nonce`).
    """
    req = scan.request
    rows, cols = req.grid
    lines, elements = req.samples
    arr = np.asarray(scan.subframes)
    expected = (rows, cols, lines, elements)
    if arr.shape != expected:
        raise FrameError("geometry", f"subframes of shape {arr.shape} do not match the request's "
                                     f"grid {req.grid} of {req.samples} samples {expected}")
    st = SampleType.of_dtype(arr.dtype)
    payload = np.ascontiguousarray(arr, dtype=st.dtype)
    version = req.format_version
    if len(scan.extra_subframes) != len(req.extra_rasters):
        raise FrameError("geometry", f"{len(scan.extra_subframes)} extra rasters of samples for the "
                                     f"{len(req.extra_rasters)} the request holds")
    if 1 + len(req.extra_rasters) > MAX_WIRE_RASTERS:
        raise FrameError("range", f"{1 + len(req.extra_rasters)} rasters, a frame holds at most {MAX_WIRE_RASTERS}")
    parts = [payload]
    for k, (r, a) in enumerate(zip(req.extra_rasters, scan.extra_subframes, strict=True), start=1):
        a = np.asarray(a)
        if a.shape != (*r.grid, *r.samples):
            raise FrameError("geometry", f"raster {k} samples of shape {a.shape}, its raster is "
                                         f"{(*r.grid, *r.samples)}")
        if SampleType.of_dtype(a.dtype) is not st:
            raise FrameError("sample_type", f"raster {k} samples are {a.dtype}, raster 0's {arr.dtype}")
        parts.append(np.ascontiguousarray(a, dtype=st.dtype))
    extra = json.dumps(scan.extra, separators=(",", ":")).encode() if scan.extra else b""
    flags = 0
    pos: tuple[float, ...] = (math.nan,) * 3
    quat: tuple[float, ...] = (math.nan,) * 4
    if scan.camera_pos_ned_m is not None:
        flags |= FLAG_POSITION_VALID
        pos = tuple(float(x) for x in scan.camera_pos_ned_m)
    if scan.camera_q_wxyz is not None:
        flags |= FLAG_ATTITUDE_VALID
        quat = tuple(float(x) for x in scan.camera_q_wxyz)
    if len(pos) != 3 or len(quat) != 4:
        raise FrameError("range", f"camera pose needs 3 position and 4 quaternion values, got {pos} {quat}")
    clock = math.nan
    if scan.pixel_clock_hz is not None:
        flags |= FLAG_PIXEL_CLOCK_VALID
        clock = float(scan.pixel_clock_hz)
    if placement_adjusted:
        flags |= FLAG_PLACEMENT_ADJUSTED
    _check_range("frame_counter", scan.frame_counter, _U64_MAX)
    _check_range("request_id", req.request_id, _U64_MAX)
    _check_range("stream_id", stream_id, _U32_MAX)
    _check_range("nonce", nonce, _U64_MAX)
    for r in req.rasters:
        _check_raster_counts(r)
    samples_len = sum(p.nbytes for p in parts)
    table = b""
    if version != SCAN_FORMAT_VERSION:
        adjusted = raster_adjusted if raster_adjusted is not None else (placement_adjusted,) * len(parts)
        if len(adjusted) != len(parts):
            raise FrameError("geometry", f"{len(adjusted)} adjusted flags for {len(parts)} rasters")
        table = b"".join([FRAME_RASTER_COUNT.pack(len(parts)), *(
            FRAME_RASTER_ENTRY.pack(float(r.center_tan[0]), float(r.center_tan[1]), float(r.half_width_tan),
                                    *r.grid, *r.samples, float(r.zoom), p.nbytes,
                                    FLAG_PLACEMENT_ADJUSTED if adj else 0)
            for r, p, adj in zip(req.rasters, parts, adjusted, strict=True))])
        if adjusted[0]:
            flags |= FLAG_PLACEMENT_ADJUSTED
    header = FRAME_HEADER.pack(
        FRAME_MAGIC, version, FRAME_HEADER.size + len(table), flags, stream_id,
        scan.frame_counter, req.request_id, req.t_request_us, scan.t_exposure_us,
        rows, cols, lines, elements, SAMPLE_TYPE_CODES[st], len(extra),
        float(req.center_tan[0]), float(req.center_tan[1]), float(req.half_width_tan),
        *pos, *quat, clock, samples_len, nonce)
    return b"".join((header, table, *(p.data for p in parts), extra))


def set_nonce(frame: bytes, nonce: int) -> bytes:
    """`frame` with its header's nonce field set to `nonce` (FrameError if there is no header to set it in)."""
    _check_range("nonce", nonce, _U64_MAX)
    if len(frame) < FRAME_HEADER.size or frame[:4] != FRAME_MAGIC:
        raise FrameError("header", f"a frame of {len(frame)} bytes has no version {FRAME_FORMAT_VERSION} "
                                   "header to set a nonce in")
    view = memoryview(frame)  # one copy of the frame, not two
    return b"".join((view[:FRAME_NONCE_OFFSET], struct.pack("<Q", nonce), view[FRAME_NONCE_OFFSET + 8:]))


def max_frame_len(request: ScanRequest, sample_type: SampleType) -> int:
    """The most bytes a frame answering `request` with `sample_type` samples may hold.

    A receiver refuses a longer payload before reading any of it.
    """
    n = sum(r.sample_count for r in request.rasters)
    return MAX_HEADER_LEN + n * sample_type.dtype.itemsize + MAX_EXTRA_LEN


def read_header(data: bytes | bytearray | memoryview) -> FrameHeader:
    """The header of a frame, checked against the buffer's length; FrameError otherwise."""
    buf = memoryview(data)
    if len(buf) < 8:
        raise FrameError("short", f"frame of {len(buf)} bytes is shorter than its 8-byte preamble")
    magic, version, header_len = struct.unpack_from("<4sHH", buf)
    if magic != FRAME_MAGIC:
        raise FrameError("magic", f"frame magic {bytes(magic)!r}, expected {FRAME_MAGIC!r}")
    if version not in FORMAT_VERSIONS:
        raise FrameError("version", f"frame format version {version}, this receiver reads "
                                    f"{' and '.join(str(v) for v in FORMAT_VERSIONS)}")
    if not FRAME_HEADER.size <= header_len <= MAX_HEADER_LEN:
        raise FrameError("header", f"header length field {header_len} is outside the "
                                   f"{FRAME_HEADER.size}..{MAX_HEADER_LEN} bytes of version {version}")
    if len(buf) < header_len:
        raise FrameError("short", f"frame of {len(buf)} bytes is shorter than its {header_len}-byte header")
    f = FRAME_HEADER.unpack_from(buf)
    (_, _, _, flags, stream_id, counter, request_id, t_req, t_exp, rows, cols, lines, elements,
     code, extra_len, cu, cv, hw) = f[:18]
    pos, quat, clock, samples_len, nonce = f[18:21], f[21:25], f[25], f[26], f[27]
    if extra_len > MAX_EXTRA_LEN:
        raise FrameError("extra", f"extra length field {extra_len} is over the {MAX_EXTRA_LEN} bytes allowed")
    if code not in _CODE_TO_TYPE:
        raise FrameError("sample_type", f"unknown sample type code {code}")
    st = _CODE_TO_TYPE[code]
    if min(rows, cols, lines, elements) < 1:
        raise FrameError("geometry", f"grid ({rows}, {cols}) of ({lines}, {elements}) samples is empty")
    expected = rows * cols * lines * elements * st.dtype.itemsize
    zoom = 1.0
    extra_rasters: tuple[Raster, ...] = ()
    raster_flags: tuple[int, ...] = ()
    if version == MULTI_RASTER_FORMAT_VERSION:
        zoom, extra_rasters, raster_flags, expected = _read_raster_table(
            buf, header_len, st, (rows, cols, lines, elements), (cu, cv, hw))
    if samples_len != expected:
        raise FrameError("size", f"samples length field {samples_len} does not match grid ({rows}, {cols}) "
                                 f"of ({lines}, {elements}) {st.value} samples"
                                 f"{f' and {len(extra_rasters)} more rasters' if extra_rasters else ''} "
                                 f"({expected} bytes)")
    total = header_len + samples_len + extra_len
    if len(buf) != total:
        raise FrameError("size", f"frame of {len(buf)} bytes, its header announces {total} "
                                 f"({header_len} header + {samples_len} samples + {extra_len} extra)")
    return FrameHeader(
        format_version=version, header_len=header_len, flags=flags, stream_id=stream_id,
        frame_counter=counter, request_id=request_id, t_request_us=t_req, t_exposure_us=t_exp,
        grid=(rows, cols), samples=(lines, elements), sample_type=st, center_tan=(cu, cv),
        half_width_tan=hw,
        camera_pos_ned_m=tuple(pos) if flags & FLAG_POSITION_VALID else None,
        camera_q_wxyz=tuple(quat) if flags & FLAG_ATTITUDE_VALID else None,
        pixel_clock_hz=clock if flags & FLAG_PIXEL_CLOCK_VALID else None,
        samples_len=samples_len, extra_len=extra_len, nonce=nonce, zoom=zoom, extra_rasters=extra_rasters,
        raster_flags=raster_flags)


def _read_raster_table(buf: memoryview, header_len: int, st: SampleType, shape0: tuple[int, int, int, int],
                       place0: tuple[float, float, float]
                       ) -> tuple[float, tuple[Raster, ...], tuple[int, ...], int]:
    """Raster 0's zoom, the other rasters, every raster's flags and the samples' total bytes of a
    version 3 frame's raster table (FrameError when it does not hold together)."""
    start = FRAME_HEADER.size
    if header_len < start + FRAME_RASTER_COUNT.size:
        raise FrameError("header", f"version 3 header of {header_len} bytes has no raster table")
    (count,) = FRAME_RASTER_COUNT.unpack_from(buf, start)
    need = start + FRAME_RASTER_COUNT.size + count * FRAME_RASTER_ENTRY.size
    if not 1 <= count <= MAX_WIRE_RASTERS or header_len < need:
        raise FrameError("rasters", f"raster table of {count} rasters (1 to {MAX_WIRE_RASTERS}) "
                                    f"does not fit a {header_len}-byte header")
    rasters: list[Raster] = []
    flags: list[int] = []
    total = 0
    for k in range(count):
        cu, cv, hw, rows, cols, lines, elements, zoom, n_bytes, f = FRAME_RASTER_ENTRY.unpack_from(
            buf, start + FRAME_RASTER_COUNT.size + k * FRAME_RASTER_ENTRY.size)
        if min(rows, cols, lines, elements) < 1:
            raise FrameError("geometry", f"raster {k}: grid ({rows}, {cols}) of ({lines}, {elements}) is empty")
        want = rows * cols * lines * elements * st.dtype.itemsize
        if n_bytes != want:
            raise FrameError("size", f"raster {k}: samples length {n_bytes}, its grid holds {want} bytes")
        if k == 0 and ((rows, cols, lines, elements) != shape0
                       or not all(a == b or (a != a and b != b) for a, b in zip((cu, cv, hw), place0, strict=True))):
            raise FrameError("geometry", "raster 0 of the raster table is not the one the header describes")
        rasters.append(Raster((cu, cv), hw, (rows, cols), (lines, elements), zoom))
        flags.append(int(f))
        total += want
    return rasters[0].zoom, tuple(rasters[1:]), tuple(flags), total


def decode(data: bytes | bytearray | memoryview) -> tuple[FrameHeader, Scan]:
    """Header and scan of a frame; the samples are a read-only view of `data`."""
    h = read_header(data)
    n = h.grid[0] * h.grid[1] * h.samples[0] * h.samples[1]
    samples = np.frombuffer(data, dtype=h.sample_type.dtype, count=n, offset=h.header_len)
    samples = samples.reshape(h.grid + h.samples)
    more: list[np.ndarray[Any, Any]] = []
    offset = h.header_len + n * h.sample_type.dtype.itemsize
    for r in h.extra_rasters:
        m = r.sample_count
        more.append(np.frombuffer(data, dtype=h.sample_type.dtype, count=m, offset=offset)
                    .reshape(r.grid + r.samples))
        offset += m * h.sample_type.dtype.itemsize
    extra: dict[str, float] = {}
    if h.extra_len:
        start = h.header_len + h.samples_len
        try:
            parsed = json.loads(bytes(memoryview(data)[start:start + h.extra_len]))
            if not isinstance(parsed, dict):
                raise ValueError("not an object")
            extra = {str(k): float(v) for k, v in parsed.items()}
        except (ValueError, TypeError, OverflowError, RecursionError) as exc:
            raise FrameError("extra", f"extra values are not a JSON object of numbers: {exc}") from None
    request = ScanRequest(request_id=h.request_id, center_tan=h.center_tan, half_width_tan=h.half_width_tan,
                          grid=h.grid, samples=h.samples, t_request_us=h.t_request_us, zoom=h.zoom,
                          extra_rasters=h.extra_rasters)
    scan = Scan(request=request, frame_counter=h.frame_counter, t_exposure_us=h.t_exposure_us,
                subframes=samples, camera_pos_ned_m=h.camera_pos_ned_m, camera_q_wxyz=h.camera_q_wxyz,
                pixel_clock_hz=h.pixel_clock_hz, format_version=h.format_version, extra=extra,
                extra_subframes=tuple(more))
    return h, scan


def decode_frame(data: bytes | bytearray | memoryview) -> Scan:
    """The scan of a frame, or FrameError (wrong magic or version, short payload, size mismatch)."""
    return decode(data)[1]


def encode_info(info: CameraInfo, *, stream_id: int) -> bytes:
    """The device description as a JSON object (the answer on `.../camera/info`), naming the
    camera session (`stream_id`, the one its frames carry)."""
    _check_range("stream_id", stream_id, _U32_MAX)
    d: dict[str, Any] = asdict(info)
    d["sample_type"] = info.sample_type.value
    d["format_version"] = FRAME_FORMAT_VERSION
    d["stream_id"] = stream_id
    return json.dumps(d, separators=(",", ":")).encode()


def decode_info(data: bytes | bytearray | memoryview) -> CameraInfo:
    """A device description from its JSON form, or FrameError naming what is wrong."""
    return read_info(data).info


def read_info(data: bytes | bytearray | memoryview) -> InfoReply:
    """A device description and the camera session's stream id from the JSON form, or FrameError."""
    if len(data) > MAX_EXTRA_LEN:
        raise FrameError("info", f"camera info of {len(data)} bytes is over the {MAX_EXTRA_LEN} allowed")
    try:
        d = json.loads(bytes(data))
    except (ValueError, RecursionError) as exc:
        raise FrameError("info", f"camera info is not JSON: {exc}") from None
    if not isinstance(d, dict):
        raise FrameError("info", "camera info is not a JSON object")
    version = d.pop("format_version", None)
    if version != FRAME_FORMAT_VERSION:
        raise FrameError("version", f"camera info format version {version}, this end reads {FRAME_FORMAT_VERSION}")
    stream_id = d.pop("stream_id", None)
    if type(stream_id) is not int or not 0 <= stream_id <= _U32_MAX:
        raise FrameError("info", f"camera info stream_id {stream_id!r} is not an integer in 0..{_U32_MAX}")
    try:
        info = CameraInfo(
            driver=str(d["driver"]), model=str(d["model"]),
            grid=_int_pair(d["grid"]), samples=_int_pair(d["samples"]),
            sample_type=SampleType(d["sample_type"]),
            tfv_half_tan=(float(d["tfv_half_tan"][0]), float(d["tfv_half_tan"][1])),
            max_sfv_half_tan=float(d["max_sfv_half_tan"]),
            pixel_clock_hz=None if d.get("pixel_clock_hz") is None else float(d["pixel_clock_hz"]),
            tfv_shape=str(d.get("tfv_shape", "rectangle")),
            flexible_raster=bool(d.get("flexible_raster", True)),
            max_rasters=_count(d.get("max_rasters", 1)),
            zoom_max=float(d.get("zoom_max", 1.0)))
    except (KeyError, TypeError, ValueError, IndexError, OverflowError) as exc:
        raise FrameError("info", f"camera info is missing or has a bad field: {exc!r}") from None
    if min(*info.grid, *info.samples) < 1 or info.tfv_shape not in ("rectangle", "circle"):
        raise FrameError("info", f"camera info has grid {info.grid} of {info.samples} samples and field "
                                 f"of view shape {info.tfv_shape!r}: positive counts and rectangle or circle")
    if not 1 <= info.max_rasters <= MAX_WIRE_RASTERS or not (math.isfinite(info.zoom_max) and info.zoom_max >= 1.0):
        raise FrameError("info", f"camera info max_rasters {info.max_rasters} (1..{MAX_WIRE_RASTERS}) and "
                                 f"zoom_max {info.zoom_max} (finite, at least 1)")
    sizes = (*info.tfv_half_tan, info.max_sfv_half_tan)
    if not all(math.isfinite(t) and t > 0.0 for t in sizes):
        raise FrameError("info", f"camera info fields of view {sizes} must be finite and positive")
    return InfoReply(info, stream_id)


def _count(v: Any) -> int:
    if type(v) is not int:
        raise ValueError(f"{v!r} is not an integer")
    return v


def _int_pair(v: Any) -> tuple[int, int]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"{v!r} is not a pair")
    a, b = v
    return int(a), int(b)


def _check_range(name: str, value: int, top: int) -> None:
    if not 0 <= value <= top:
        raise FrameError("range", f"{name} {value} is outside 0..{top}")
