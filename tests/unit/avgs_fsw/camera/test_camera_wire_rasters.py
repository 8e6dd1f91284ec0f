"""Format version 3: several rasters (and a zoom) in a request and its frame; single rasters stay version 2."""

import struct

import numpy as np
import pytest

from avgs_fsw.camera.driver import (
    CameraInfo,
    FrameError,
    SampleType,
    ScanRequestError,
    check_request,
)
from avgs_fsw.camera.wire import (
    FRAME_HEADER,
    REQUEST_STRUCT,
    decode,
    decode_info,
    encode_frame,
    encode_info,
    encode_request,
    max_frame_len,
    plausible_request_length,
    read_request,
)
from avgs_fsw.core.scan import Raster, Scan, ScanRequest

FINE = (Raster((0.1, -0.05), 0.01, (1, 1), (16, 8), zoom=4.0), Raster((-0.2, 0.0), 0.02, (2, 1), (3, 5)))


def multi(rid: int = 5) -> ScanRequest:
    return ScanRequest(rid, (0.0, 0.01), 0.15, grid=(3, 3), samples=(10, 12), t_request_us=-3, zoom=1.5,
                       extra_rasters=FINE)


def scan_of(req: ScanRequest, dtype: str = "f4") -> Scan:
    rng = np.random.default_rng(2)
    def arr(r: Raster) -> np.ndarray:
        return rng.uniform(0, 1, (*r.grid, *r.samples)).astype(dtype)
    return Scan(req, 9, 1_000_000, arr(req.raster0), (1.0, 2.0, -300.0), (1.0, 0.0, 0.0, 0.0), 1e5,
                format_version=req.format_version, extra={"exposure_s": 0.9},
                extra_subframes=tuple(arr(r) for r in req.extra_rasters))


def test_a_single_raster_request_is_still_the_64_byte_version_2_one() -> None:
    req = ScanRequest(7, (0.1, 0.2), 0.05)
    data = encode_request(req, nonce=11)
    assert len(data) == REQUEST_STRUCT.size == 64 and struct.unpack_from("<H", data, 4)[0] == 2
    frame = encode_frame(scan_of(req))
    assert struct.unpack_from("<HH", frame, 4) == (2, FRAME_HEADER.size)


def test_a_multi_raster_request_round_trips() -> None:
    req = multi()
    data = encode_request(req, nonce=2**63)
    assert len(data) == 40 + 3 * 40 and plausible_request_length(len(data))
    wire = read_request(data)
    assert wire.request == req and wire.nonce == 2**63
    # a zoom alone makes it version 3 as well
    z = ScanRequest(1, (0.0, 0.0), 0.05, zoom=2.0)
    assert read_request(encode_request(z, nonce=1)).request == z


def test_a_multi_raster_frame_round_trips() -> None:
    req = multi()
    scan = scan_of(req, "<u2")
    frame = encode_frame(scan, stream_id=3, nonce=4, raster_adjusted=(False, True, False))
    assert len(frame) <= max_frame_len(req, SampleType.U16)
    h, got = decode(frame)
    assert h.format_version == 3 and h.raster_adjusted(1) and not h.raster_adjusted(2) and not h.placement_adjusted
    assert got.request == req and got.format_version == 3
    np.testing.assert_array_equal(got.subframes, scan.subframes)
    for a, b in zip(got.extra_subframes, scan.extra_subframes, strict=True):
        np.testing.assert_array_equal(a, b)


def _patch(data: bytes, offset: int, fmt: str, *values: object) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, *values)
    return bytes(b)


ENTRY0 = FRAME_HEADER.size + 8  # the raster table's first entry


@pytest.mark.parametrize(("mangle", "reason"), [
    (lambda d: _patch(d, FRAME_HEADER.size, "<H", 0), "rasters"),           # no rasters
    (lambda d: _patch(d, FRAME_HEADER.size, "<H", 65), "rasters"),          # more than a header holds
    (lambda d: _patch(d, FRAME_HEADER.size, "<H", 2), "size"),              # a raster left out of the count
    (lambda d: _patch(d, ENTRY0 + 56 + 24, "<H", 2), "size"),               # raster 1 grows: its length lies
    (lambda d: _patch(d, ENTRY0 + 56 + 40, "<Q", 10**12), "size"),          # raster 1's samples length absurd
    (lambda d: _patch(d, ENTRY0, "<d", 0.33), "geometry"),                 # raster 0 of the table is not the header's
    (lambda d: _patch(d, ENTRY0 + 56 + 28, "<H", 0), "geometry"),           # an empty raster
    (lambda d: d[:-1], "size"),
    (lambda d: _patch(d, 6, "<H", FRAME_HEADER.size), "header"),           # a version 3 header with no table
])
def test_bad_multi_raster_frames_are_refused_with_a_reason(mangle, reason) -> None:  # type: ignore[no-untyped-def]
    frame = encode_frame(scan_of(multi()))
    with pytest.raises(FrameError) as exc:
        decode(mangle(frame))
    assert exc.value.reason == reason, exc.value


@pytest.mark.parametrize(("data", "reason"), [
    (struct.pack("<4sHHQqQH6x", b"AVGQ", 3, 40, 1, 0, 0, 0), "rasters"),
    (struct.pack("<4sHHQqQH6x", b"AVGQ", 3, 80, 1, 0, 0, 65) + b"\0" * 40, "rasters"),
    (struct.pack("<4sHHQqQH6x", b"AVGQ", 3, 80, 1, 0, 0, 2) + b"\0" * 40, "size"),
    (struct.pack("<4sHHQqQH6x", b"AVGQ", 3, 99, 1, 0, 0, 1) + b"\0" * 40, "size"),
    (b"AVGQ\x03\x00", "short"),
])
def test_bad_version_3_requests_are_refused(data: bytes, reason: str) -> None:
    with pytest.raises(FrameError) as exc:
        read_request(data)
    assert exc.value.reason == reason


def test_plausible_lengths() -> None:
    assert [n for n in range(0, 3000) if plausible_request_length(n)] == [64, *range(80, 40 + 40 * 64 + 1, 40)]


def test_the_description_says_how_many_rasters_and_stays_readable_as_version_2() -> None:
    info = CameraInfo(driver="zenoh", model="m", grid=(3, 3), samples=(4, 4), sample_type=SampleType.F32,
                      tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5, max_rasters=8, zoom_max=10.0)
    data = encode_info(info, stream_id=1)
    assert b'"format_version":2' in data and decode_info(data) == info
    old = data.replace(b',"max_rasters":8,"zoom_max":10.0', b"")
    assert decode_info(old).max_rasters == 1 and decode_info(old).zoom_max == 1.0
    with pytest.raises(FrameError, match="max_rasters"):
        decode_info(data.replace(b'"max_rasters":8', b'"max_rasters":0'))
    with pytest.raises(FrameError, match="info"):
        decode_info(data.replace(b'"max_rasters":8', b'"max_rasters":8.5'))


def test_a_driver_refuses_what_its_camera_cannot_read_before_sending() -> None:
    v2 = CameraInfo(driver="zenoh", model="old", grid=(3, 3), samples=(10, 12), sample_type=SampleType.F32,
                    tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5)
    with pytest.raises(ScanRequestError, match="has 3 rasters: .*reads one raster per exposure"):
        check_request(v2, multi())
    v3 = CameraInfo(driver="zenoh", model="new", grid=(3, 3), samples=(10, 12), sample_type=SampleType.F32,
                    tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5, max_rasters=3, zoom_max=4.0)
    check_request(v3, multi())
    with pytest.raises(ScanRequestError, match="zoom 5"):
        check_request(v3, ScanRequest(1, (0.0, 0.0), 0.1, zoom=5.0))
    bad = ScanRequest(1, (0.0, 0.0), 0.1, extra_rasters=(Raster((float("nan"), 0.0), 0.01),))
    with pytest.raises(ScanRequestError, match="raster 1 centre"):
        check_request(v3, bad)
