"""The camera wire format: round trips, the documented byte layout, and every refusal."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avgs_fsw.camera.driver import CameraInfo, FrameError, SampleType
from avgs_fsw.camera.wire import (
    FRAME_FORMAT_VERSION,
    FRAME_HEADER,
    MAX_EXTRA_LEN,
    MAX_HEADER_LEN,
    REQUEST_STRUCT,
    decode,
    decode_frame,
    decode_info,
    decode_request,
    encode_frame,
    encode_info,
    encode_request,
    max_frame_len,
    read_header,
    read_info,
    read_request,
    set_nonce,
)
from avgs_fsw.core.scan import Scan, ScanRequest


def make_scan(dtype: str = "f32", grid: tuple[int, int] = (3, 3), samples: tuple[int, int] = (4, 5),
              pose: bool = True, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    shape = grid + samples
    st_ = SampleType(dtype)
    if st_ is SampleType.F32:
        data = rng.random(shape, dtype=np.float32)
    else:
        data = rng.integers(0, int(st_.full_scale) + 1, size=shape).astype(st_.dtype)
    req = ScanRequest(request_id=77, center_tan=(0.125, -0.25), half_width_tan=0.2, grid=grid,
                      samples=samples, t_request_us=123_456_789)
    return Scan(request=req, frame_counter=9, t_exposure_us=123_500_000, subframes=data,
                camera_pos_ned_m=(1.0, -2.0, -300.0) if pose else None,
                camera_q_wxyz=(0.5, 0.5, 0.5, 0.5) if pose else None,
                pixel_clock_hz=1e5 if pose else None, extra={"clipped": 0.0, "footprint_m": 0.75})


@pytest.mark.parametrize("dtype", ["u8", "u16", "f32"])
@pytest.mark.parametrize("pose", [True, False])
def test_frame_round_trip(dtype: str, pose: bool) -> None:
    scan = make_scan(dtype, pose=pose)
    header, back = decode(encode_frame(scan, stream_id=0xDEADBEEF))
    assert header.stream_id == 0xDEADBEEF and not header.placement_adjusted
    assert back.request == scan.request
    assert (back.frame_counter, back.t_exposure_us) == (9, 123_500_000)
    assert back.camera_pos_ned_m == scan.camera_pos_ned_m and back.camera_q_wxyz == scan.camera_q_wxyz
    assert back.pixel_clock_hz == scan.pixel_clock_hz
    assert back.extra == scan.extra
    assert back.subframes.dtype == SampleType(dtype).dtype
    np.testing.assert_array_equal(back.subframes, scan.subframes)
    assert not back.subframes.flags.writeable  # a view of the received bytes


def test_byte_layout_matches_the_icd() -> None:
    scan = make_scan("u16")
    data = encode_frame(scan, stream_id=5, placement_adjusted=True, nonce=0x0123_4567_89AB_CDEF)
    assert FRAME_HEADER.size == 168 and REQUEST_STRUCT.size == 64 and FRAME_FORMAT_VERSION == 2
    assert data[0:4] == b"AVGF"
    assert struct.unpack_from("<HHI", data, 4) == (2, 168, 0b1111)
    assert struct.unpack_from("<IQQqq", data, 12) == (5, 9, 77, 123_456_789, 123_500_000)
    assert struct.unpack_from("<HHHHB", data, 48) == (3, 3, 4, 5, 2)
    assert struct.unpack_from("<ddd", data, 64) == (0.125, -0.25, 0.2)
    assert struct.unpack_from("<3d", data, 88) == (1.0, -2.0, -300.0)
    assert struct.unpack_from("<4d", data, 112) == (0.5, 0.5, 0.5, 0.5)
    assert struct.unpack_from("<d", data, 144) == (1e5,)
    n = 3 * 3 * 4 * 5 * 2
    assert struct.unpack_from("<Q", data, 152) == (n,)
    assert struct.unpack_from("<Q", data, 160) == (0x0123_4567_89AB_CDEF,)
    (extra_len,) = struct.unpack_from("<I", data, 60)
    assert len(data) == 168 + n + extra_len
    first = np.frombuffer(data, dtype="<u2", count=5, offset=168)
    np.testing.assert_array_equal(first, scan.subframes[0, 0, 0, :])
    assert json.loads(data[168 + n:]) == scan.extra
    assert read_header(data).nonce == 0x0123_4567_89AB_CDEF


def test_request_layout_matches_the_icd() -> None:
    req = ScanRequest(9, (0.25, -0.5), 0.125, grid=(3, 2), samples=(10, 20), t_request_us=-7)
    data = encode_request(req, nonce=2**64 - 2)
    assert struct.unpack_from("<4sHHQq", data, 0) == (b"AVGQ", 2, 64, 9, -7)
    assert struct.unpack_from("<dddHHHH", data, 24) == (0.25, -0.5, 0.125, 3, 2, 10, 20)
    assert struct.unpack_from("<Q", data, 56) == (2**64 - 2,)


def test_set_nonce_stamps_a_served_frame() -> None:
    data = encode_frame(make_scan("f32"), stream_id=3)
    assert read_header(data).nonce == 0
    stamped = set_nonce(data, 0xFEED)
    assert len(stamped) == len(data) and read_header(stamped).nonce == 0xFEED
    assert stamped[:160] == data[:160] and stamped[168:] == data[168:]
    with pytest.raises(FrameError, match="header"):
        set_nonce(b"\x00garbage", 1)
    with pytest.raises(FrameError, match="range"):
        set_nonce(data, -1)


def _patch(data: bytes, offset: int, fmt: str, *values: object) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, *values)
    return bytes(b)


@pytest.mark.parametrize(("mangle", "reason"), [
    (lambda d: d[:5], "short"),
    (lambda d: b"XXXX" + d[4:], "magic"),
    (lambda d: _patch(d, 4, "<H", 1), "version"),
    (lambda d: _patch(d, 4, "<H", 4), "version"),
    (lambda d: _patch(d, 4, "<H", 3), "header"),  # a version 2 body under version 3: no raster table
    (lambda d: _patch(d, 6, "<H", 100), "header"),
    (lambda d: _patch(d, 6, "<H", 160), "header"),
    (lambda d: _patch(d, 6, "<H", MAX_HEADER_LEN + 1), "header"),
    (lambda d: _patch(d, 60, "<I", MAX_EXTRA_LEN + 1), "extra"),
    (lambda d: d[:120], "short"),
    (lambda d: d[:-1], "size"),
    (lambda d: d + b"\x00", "size"),
    (lambda d: _patch(d, 152, "<Q", 10), "size"),
    (lambda d: _patch(d, 50, "<H", 4), "size"),
    (lambda d: _patch(d, 56, "<B", 9), "sample_type"),
    (lambda d: _patch(d, 48, "<H", 0), "geometry"),
])
def test_bad_frames_are_refused_with_a_reason(mangle, reason) -> None:  # type: ignore[no-untyped-def]
    data = encode_frame(make_scan("f32"))
    with pytest.raises(FrameError) as exc:
        decode_frame(mangle(data))
    assert exc.value.reason == reason
    assert str(exc.value).startswith(reason)


def _with_extra(extra: bytes) -> bytes:
    scan = make_scan("u8")
    data = encode_frame(Scan(scan.request, 1, 0, scan.subframes))
    return _patch(data, 60, "<I", len(extra)) + extra


@pytest.mark.parametrize("extra", [
    b"[1,2]",
    b'{"a": "b"}',
    b'{"a": ' + b"9" * 400 + b"}",  # an integer no float holds
    b'{"a": ' + b"1" * 5000 + b"}",  # more digits than int() reads
    b"[" * 5000 + b"]" * 5000,  # nested past the parser's recursion limit
    b"\xff\xfe",
])
def test_bad_extra_is_refused(extra: bytes) -> None:
    with pytest.raises(FrameError) as exc:
        decode_frame(_with_extra(extra))
    assert exc.value.reason == "extra"


def test_max_frame_len_bounds_what_a_request_can_be_answered_with() -> None:
    scan = make_scan("f32")
    data = encode_frame(scan)
    limit = max_frame_len(scan.request, SampleType.F32)
    assert len(data) < limit == MAX_HEADER_LEN + 3 * 3 * 4 * 5 * 4 + MAX_EXTRA_LEN
    assert max_frame_len(scan.request, SampleType.U8) < limit


def test_encode_refuses_what_it_cannot_describe() -> None:
    scan = make_scan("f32")
    with pytest.raises(FrameError, match="geometry"):
        encode_frame(Scan(scan.request, 1, 0, np.zeros((2, 2, 4, 5), np.float32)))
    with pytest.raises(FrameError, match="sample_type"):
        encode_frame(Scan(scan.request, 1, 0, np.zeros((3, 3, 4, 5), np.int32)))
    with pytest.raises(FrameError, match="range"):
        encode_frame(Scan(scan.request, -1, 0, np.zeros((3, 3, 4, 5), np.float32)))


def test_request_round_trip_and_refusals() -> None:
    req = ScanRequest(2**40, (-0.1, 0.3), 0.05, grid=(5, 4), samples=(64, 32), t_request_us=-5)
    data = encode_request(req, nonce=0xDEAD_BEEF_0BAD_F00D)
    assert len(data) == 64 and data[:4] == b"AVGQ"
    assert decode_request(data) == req
    wire = read_request(data)
    assert wire.request == req and wire.nonce == 0xDEAD_BEEF_0BAD_F00D
    with pytest.raises(FrameError, match="range"):
        encode_request(req, nonce=2**64)
    with pytest.raises(FrameError, match="version"):
        decode_request(_patch(data, 4, "<H", 1))
    with pytest.raises(FrameError, match="magic"):
        decode_request(b"AVGF" + data[4:])
    with pytest.raises(FrameError, match="version"):
        decode_request(_patch(data, 4, "<H", 4))
    with pytest.raises(FrameError, match="rasters|size"):  # a version 2 body under version 3
        decode_request(_patch(data, 4, "<H", 3))
    with pytest.raises(FrameError, match="size"):
        decode_request(data + b"\x00")
    with pytest.raises(FrameError, match="short"):
        decode_request(b"AVG")


def test_info_round_trip() -> None:
    info = CameraInfo(driver="zenoh", model="m", grid=(3, 3), samples=(100, 100), sample_type=SampleType.U16,
                      tfv_half_tan=(0.5, 0.4), max_sfv_half_tan=0.3, pixel_clock_hz=None, tfv_shape="circle",
                      flexible_raster=False)
    data = encode_info(info, stream_id=0xCAFE_F00D)
    assert decode_info(data) == info
    assert read_info(data).stream_id == 0xCAFE_F00D and read_info(data).info == info
    d = json.loads(data)
    assert d["stream_id"] == 0xCAFE_F00D and d["format_version"] == 2
    for key, value, reason in [("format_version", 1, "version"), ("format_version", 3, "version"),
                               ("stream_id", None, "info"), ("stream_id", -1, "info"),
                               ("stream_id", 2**32, "info"), ("stream_id", "7", "info"),
                               ("stream_id", True, "info"), ("grid", 3, "info"), ("grid", [0, 3], "info"),
                               ("tfv_half_tan", [float("nan"), 0.4], "info"),
                               ("max_sfv_half_tan", -1.0, "info"), ("tfv_shape", "hexagon", "info"),
                               ("sample_type", "f64", "info")]:
        bad = dict(d, **{key: value})
        if value is None:
            del bad[key]
        with pytest.raises(FrameError) as exc:
            decode_info(json.dumps(bad).encode())
        assert exc.value.reason == reason, (key, value)
    with pytest.raises(FrameError, match="info"):
        decode_info(b'{"format_version": 2, "stream_id": 1, "driver": "x"}')
    with pytest.raises(FrameError, match="info"):
        decode_info(b"[" * 5000)
    with pytest.raises(FrameError, match="info"):
        decode_info(b" " * (MAX_EXTRA_LEN + 1))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400), cut=st.integers(0, 400), flip=st.integers(0, 10_000))
def test_no_bytes_raise_anything_but_a_frame_error(data: bytes, cut: int, flip: int) -> None:
    """Random bytes, and valid payloads cut short or with a byte changed, are refused with a reason."""
    frame = encode_frame(make_scan("f32", samples=(2, 3)), nonce=5)
    request = encode_request(make_scan().request, nonce=5)
    info = encode_info(CameraInfo(driver="zenoh", model="m", grid=(3, 3), samples=(4, 4),
                                  sample_type=SampleType.F32, tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5),
                       stream_id=1)
    candidates = [data, b"AVGF" + data, b"AVGQ" + data, frame[:cut], request[:cut], info[:cut]]
    for good in (frame, request, info):
        b = bytearray(good)
        b[flip % len(b)] ^= 0xFF
        candidates.append(bytes(b))
    for c in candidates:
        for fn in (decode, read_request, read_info):
            try:
                fn(c)
            except FrameError:
                pass


@settings(max_examples=40, deadline=None)
@given(rows=st.integers(1, 4), cols=st.integers(1, 4), lines=st.integers(1, 9), elements=st.integers(1, 9),
       dtype=st.sampled_from(["u8", "u16", "f32"]), counter=st.integers(0, 2**64 - 1),
       seed=st.integers(0, 2**16))
def test_any_geometry_round_trips(rows: int, cols: int, lines: int, elements: int, dtype: str,
                                  counter: int, seed: int) -> None:
    scan = make_scan(dtype, grid=(rows, cols), samples=(lines, elements), seed=seed)
    scan = Scan(scan.request, counter, scan.t_exposure_us, scan.subframes)
    data = encode_frame(scan)
    assert read_header(data).frame_counter == counter
    back = decode_frame(data)
    np.testing.assert_array_equal(back.subframes, scan.subframes)
    assert back.request == scan.request and back.extra == {}
