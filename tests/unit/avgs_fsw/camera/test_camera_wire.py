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
    FRAME_HEADER,
    REQUEST_STRUCT,
    decode,
    decode_frame,
    decode_info,
    decode_request,
    encode_frame,
    encode_info,
    encode_request,
    read_header,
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
    data = encode_frame(scan, stream_id=5, placement_adjusted=True)
    assert FRAME_HEADER.size == 160 and REQUEST_STRUCT.size == 64
    assert data[0:4] == b"AVGF"
    assert struct.unpack_from("<HHI", data, 4) == (1, 160, 0b1111)
    assert struct.unpack_from("<IQQqq", data, 12) == (5, 9, 77, 123_456_789, 123_500_000)
    assert struct.unpack_from("<HHHHB", data, 48) == (3, 3, 4, 5, 2)
    assert struct.unpack_from("<ddd", data, 64) == (0.125, -0.25, 0.2)
    assert struct.unpack_from("<3d", data, 88) == (1.0, -2.0, -300.0)
    assert struct.unpack_from("<4d", data, 112) == (0.5, 0.5, 0.5, 0.5)
    assert struct.unpack_from("<d", data, 144) == (1e5,)
    n = 3 * 3 * 4 * 5 * 2
    assert struct.unpack_from("<Q", data, 152) == (n,)
    (extra_len,) = struct.unpack_from("<I", data, 60)
    assert len(data) == 160 + n + extra_len
    first = np.frombuffer(data, dtype="<u2", count=5, offset=160)
    np.testing.assert_array_equal(first, scan.subframes[0, 0, 0, :])
    assert json.loads(data[160 + n:]) == scan.extra


def _patch(data: bytes, offset: int, fmt: str, *values: object) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, *values)
    return bytes(b)


@pytest.mark.parametrize(("mangle", "reason"), [
    (lambda d: d[:5], "short"),
    (lambda d: b"XXXX" + d[4:], "magic"),
    (lambda d: _patch(d, 4, "<H", 2), "version"),
    (lambda d: _patch(d, 6, "<H", 100), "header"),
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


def test_bad_extra_is_refused() -> None:
    scan = make_scan("u8")
    data = encode_frame(scan)
    n = 3 * 3 * 4 * 5
    bad = data[:160 + n] + b"[1,2]" + b" " * (len(data) - 160 - n - 5)
    with pytest.raises(FrameError, match="extra"):
        decode_frame(bad)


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
    data = encode_request(req)
    assert len(data) == 64 and data[:4] == b"AVGQ"
    assert decode_request(data) == req
    with pytest.raises(FrameError, match="magic"):
        decode_request(b"AVGF" + data[4:])
    with pytest.raises(FrameError, match="version"):
        decode_request(_patch(data, 4, "<H", 3))
    with pytest.raises(FrameError, match="size"):
        decode_request(data + b"\x00")
    with pytest.raises(FrameError, match="short"):
        decode_request(b"AVG")


def test_info_round_trip() -> None:
    info = CameraInfo(driver="zenoh", model="m", grid=(3, 3), samples=(100, 100), sample_type=SampleType.U16,
                      tfv_half_tan=(0.5, 0.4), max_sfv_half_tan=0.3, pixel_clock_hz=None, tfv_shape="circle",
                      flexible_raster=False)
    assert decode_info(encode_info(info)) == info
    d = json.loads(encode_info(info))
    d["format_version"] = 2
    with pytest.raises(FrameError, match="version"):
        decode_info(json.dumps(d).encode())
    with pytest.raises(FrameError, match="info"):
        decode_info(b'{"format_version": 1, "driver": "x"}')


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
