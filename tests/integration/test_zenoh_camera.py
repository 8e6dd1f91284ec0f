"""The Zenoh camera link with real sessions on loopback: refusals, missing servers, recording, latency.

Servers run in separate processes where the test is about the wire (a rogue
server, a server that dies, the latency); in-process servers are used for
the server's own behaviour (render errors, adjusted placements, poll mode).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from avgs_fsw.camera.driver import CameraUnavailableError, SampleType
from avgs_fsw.camera.recorder import ZenohFrameRecorder
from avgs_fsw.camera.replay import ReplayCameraDriver, ReplayOptions
from avgs_fsw.camera.wire import read_header
from avgs_fsw.camera.zenoh_driver import ZenohCameraDriver, ZenohCameraOptions
from avgs_fsw.core.scan import Scan, ScanRequest
from sim_bridge.camera_server import (
    CameraServer,
    CameraServerOptions,
    RampRenderer,
    stop_process_group,
    synthetic_info,
    synthetic_server_process,
)

pytestmark = pytest.mark.timeout(60)


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def driver_for(endpoint: str, vehicle: str, open_timeout_s: float = 15.0) -> ZenohCameraDriver:
    return ZenohCameraDriver(ZenohCameraOptions(endpoint=(endpoint,), vehicle=vehicle,
                                                open_timeout_s=open_timeout_s))


def request(rid: int, *, hw: float = 0.2, grid: tuple[int, int] = (3, 3),
            samples: tuple[int, int] = (20, 20)) -> ScanRequest:
    return ScanRequest(request_id=rid, center_tan=(0.05, -0.02), half_width_tan=hw, grid=grid,
                       samples=samples, t_request_us=rid * 1000)


# -- a rogue server in its own process --------------------------------------------------------

ROGUE = r'''
import dataclasses, math, struct, sys, threading, time
import numpy as np, zenoh
from avgs_fsw.camera.wire import FRAME_FORMAT_VERSION, encode_frame, encode_info, read_request, set_nonce
from avgs_fsw.camera.zenoh_driver import camera_keys, zenoh_config
from avgs_fsw.core.scan import Scan
from sim_bridge.camera_server import RampRenderer, synthetic_info

endpoint, vehicle, parent = sys.argv[1], sys.argv[2], int(sys.argv[3])
info = synthetic_info(samples=(20, 20))
render = RampRenderer(info)
keys = camera_keys(vehicle)
counter = [10]

def good(req, **kw):
    counter[0] += 1
    scan = dataclasses.replace(render(req), frame_counter=counter[0])
    return encode_frame(scan, stream_id=7, **kw)

def frame_for(req):
    case = req.request_id % 100
    if case == 1:
        return b"\x00garbage" * 40
    if case == 2:
        data = bytearray(good(req)); data[4:6] = struct.pack("<H", FRAME_FORMAT_VERSION + 2); return bytes(data)
    if case == 3:
        return good(req)[:-100]
    if case == 4:
        return good(dataclasses.replace(req, request_id=req.request_id + 1))
    if case == 5:
        return good(dataclasses.replace(req, grid=(2, 2)))
    if case == 6:
        scan = render(req)
        u8 = np.rint(np.asarray(scan.subframes) * 255).astype(np.uint8)
        counter[0] += 1
        return encode_frame(dataclasses.replace(scan, subframes=u8, frame_counter=counter[0]), stream_id=7)
    if case == 7:
        return None
    if case == 8:
        return encode_frame(dataclasses.replace(render(req), frame_counter=3), stream_id=7)
    if case == 9:
        return good(dataclasses.replace(req, center_tan=(req.center_tan[0] + 0.05, req.center_tan[1])))
    if case == 10:
        scan = render(req)
        bad = np.array(scan.subframes, copy=True); bad[0, 0, 0, 0] = math.nan
        counter[0] += 1
        return encode_frame(dataclasses.replace(scan, subframes=bad, frame_counter=counter[0]), stream_id=7)
    if case == 11:
        scan = render(req)
        counter[0] += 1
        outside = dataclasses.replace(scan.request, center_tan=(0.9, 0.0))
        return encode_frame(dataclasses.replace(scan, request=outside, frame_counter=counter[0]),
                            stream_id=7, placement_adjusted=True)
    if case == 12:
        return good(dataclasses.replace(req, center_tan=(0.0, 0.0)), placement_adjusted=True)
    if case == 20:
        counter[0] += 1
        return encode_frame(dataclasses.replace(render(req), camera_pos_ned_m=(math.nan, 0.0, -100.0),
                                                frame_counter=counter[0]), stream_id=7)
    if case == 21:
        counter[0] += 1
        return encode_frame(dataclasses.replace(render(req), camera_q_wxyz=(2.0, 0.0, 0.0, 0.0),
                                                frame_counter=counter[0]), stream_id=7)
    return good(req)

def on_scan(query):
    wire = read_request(query.payload.to_bytes())
    data = frame_for(wire.request)
    if data is None:
        query.reply_err("camera is warming up")
    else:
        if data.startswith(b"AVGF"):
            data = set_nonce(data, wire.nonce)
        query.reply(keys.scan, data)

session = zenoh.open(zenoh_config(listen=[endpoint]))
session.declare_queryable(keys.scan, on_scan)
session.declare_queryable(keys.info, lambda q: q.reply(keys.info, encode_info(info, stream_id=7)))
import os
while os.getppid() == parent:
    time.sleep(0.2)
'''


@contextlib.contextmanager
def rogue_server(endpoint: str, vehicle: str) -> Iterator[subprocess.Popen[bytes]]:
    import os
    proc = subprocess.Popen([sys.executable, "-c", ROGUE, endpoint, vehicle, str(os.getpid())],
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        yield proc
    finally:
        stop_process_group(proc)


def test_frames_that_do_not_check_are_refused_and_counted() -> None:
    ep = free_endpoint()
    with rogue_server(ep, "rogue"), driver_for(ep, "rogue") as cam:
        first = cam.scan(request(100), 2.0)
        assert first is not None and first.frame_counter == 11
        expected = {1: "magic", 2: "version", 3: "size", 4: "request_id", 5: "geometry",
                    6: "sample_type", 7: "error_reply", 8: "frame_counter", 9: "geometry",
                    10: "samples", 11: "geometry", 20: "pose", 21: "pose"}
        for case, reason in expected.items():
            before = cam.counters.rejections[reason]
            assert cam.scan(request(100 + case), 2.0) is None, f"case {case} ({reason}) was accepted"
            assert cam.counters.rejections[reason] == before + 1, (case, reason, cam.counters.rejections)
        assert cam.rejected_frames == len(expected)
        assert cam.counters.timeouts == len(expected)
        # an adjusted placement inside the field of view is used, and says where it was taken
        adjusted = cam.scan(request(112), 2.0)
        assert adjusted is not None and adjusted.request.center_tan == (0.0, 0.0)
        assert adjusted.request.request_id == 112
        # a good frame after all that is accepted again
        last = cam.scan(request(113), 2.0)
        assert last is not None and last.request == request(113)
        assert cam.rejected_frames == len(expected)
        assert cam.counters.last_rejection is not None


def test_no_server_fails_open_quickly() -> None:
    ep = free_endpoint()
    cam = driver_for(ep, "nobody", open_timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(CameraUnavailableError, match="no camera server answered"):
        cam.open()
    assert time.monotonic() - t0 < 5.0
    cam.close()


def test_server_gone_gives_none_without_hanging_then_recovers() -> None:
    ep = free_endpoint()
    with synthetic_server_process(ep, vehicle="gone") as proc:
        cam = driver_for(ep, "gone")
        cam.open()
        try:
            assert cam.scan(request(1), 2.0) is not None
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=5)
            t0 = time.monotonic()
            assert cam.scan(request(2), 0.5) is None
            assert time.monotonic() - t0 < 1.5
            # a new server on the same endpoint is found again, its new stream accepted
            with synthetic_server_process(ep, vehicle="gone"):
                deadline = time.monotonic() + 15.0
                got: Scan | None = None
                rid = 3
                while got is None and time.monotonic() < deadline:
                    got = cam.scan(request(rid), 0.5)
                    rid += 1
                    if got is None:
                        time.sleep(0.1)
                assert got is not None, "no scan from the restarted server"
                assert got.frame_counter == 1
        finally:
            cam.close()


def test_full_scans_round_trip_whole() -> None:
    ep = free_endpoint()
    with synthetic_server_process(ep, vehicle="lat"), driver_for(ep, "lat") as cam:
        full = dict(hw=0.3, grid=(3, 3), samples=(100, 100))
        assert cam.scan(request(1, **full), 5.0) is not None  # warm-up
        times = []
        for rid in range(2, 32):
            t0 = time.perf_counter()
            scan = cam.scan(request(rid, **full), 5.0)
            times.append(time.perf_counter() - t0)
            assert scan is not None and scan.subframes.nbytes == 360_000
        median_ms = 1e3 * float(np.median(times))
        print(f"zenoh scan round trip 3x3x100x100 f32: median {median_ms:.2f} ms, "
              f"max {1e3 * max(times):.2f} ms")
        assert len(times) == 30  # every scan answered whole; its time is `avgs bench zenoh`'s


def test_published_frames_are_recorded_and_replayed(tmp_path) -> None:  # type: ignore[no-untyped-def]
    ep = free_endpoint()
    with synthetic_server_process(ep, vehicle="rec"), driver_for(ep, "rec") as cam:
        rid = 1
        with ZenohFrameRecorder(tmp_path / "rec", vehicle="rec", endpoint=(ep,)) as rec:
            # until the server has heard of the subscription, its frames go to nobody
            deadline = time.monotonic() + 10.0
            while rec.frames_written == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
                assert cam.scan(request(rid), 2.0) is not None
                rid += 1
            assert rec.frames_written > 0, "the recorder never heard a frame"
            taken = [cam.scan(request(rid + k), 2.0) for k in range(3)]
            wanted = {rid, rid + 1, rid + 2}
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and not wanted <= recorded_ids(tmp_path / "rec"):
                time.sleep(0.05)
    files = sorted((tmp_path / "rec").glob("frame_*.avgf"))
    assert [f.name for f in files] == [f"frame_{k:06d}.avgf" for k in range(len(files))]
    assert sorted(read_header(f.read_bytes()).request_id for f in files)[-3:] == sorted(wanted)
    for f in files:  # keep the three taken below
        if read_header(f.read_bytes()).request_id not in wanted:
            f.unlink()
    replay = ReplayCameraDriver(ReplayOptions(path=str(tmp_path / "rec"), loop=False))
    with replay:
        info = replay.describe()
        assert info.grid == (3, 3) and info.samples == (20, 20) and not info.flexible_raster
        for i, original in enumerate(taken):
            assert original is not None
            again = replay.scan(request(500 + i), 1.0)
            assert again is not None
            assert again.request.request_id == 500 + i
            assert again.request.t_request_us == request(500 + i).t_request_us
            assert again.request.center_tan == original.request.center_tan
            assert again.camera_q_wxyz == original.camera_q_wxyz
            np.testing.assert_array_equal(again.subframes, original.subframes)
        assert replay.scan(request(600), 1.0) is None  # end of the recording, no loop


def recorded_ids(directory) -> set[int]:  # type: ignore[no-untyped-def]
    return {read_header(f.read_bytes()).request_id for f in directory.glob("frame_*.avgf")}


# -- in-process servers: the server's own behaviour ----------------------------------------

@contextlib.contextmanager
def local_server(render, vehicle: str, *, threaded: bool = True):  # type: ignore[no-untyped-def]
    ep = free_endpoint()
    info = synthetic_info(samples=(20, 20))
    server = CameraServer(render(info), info, CameraServerOptions(vehicle=vehicle, listen=(ep,)))
    server.start(threaded=threaded)
    try:
        yield server, ep
    finally:
        server.stop()


def test_render_errors_become_error_replies() -> None:
    def failing(info):  # type: ignore[no-untyped-def]
        def render(req: ScanRequest) -> Scan:
            raise ValueError("surface not loaded")
        return render

    with local_server(failing, "err") as (server, ep), driver_for(ep, "err") as cam:
        assert cam.scan(request(1), 2.0) is None
        assert cam.counters.rejections["error_reply"] == 1
        assert "surface not loaded" in (cam.counters.last_rejection or "")
        assert server.render_errors == 1


def test_clipped_placement_is_flagged_and_accepted() -> None:
    def clipping(info):  # type: ignore[no-untyped-def]
        ramp = RampRenderer(info)

        def render(req: ScanRequest) -> Scan:
            return ramp(dataclasses.replace(req, half_width_tan=min(req.half_width_tan, 0.1)))
        return render

    with local_server(clipping, "clip") as (server, ep), driver_for(ep, "clip") as cam:
        scan = cam.scan(request(1, hw=0.3), 2.0)
        assert scan is not None and scan.request.half_width_tan == 0.1
        assert cam.rejected_frames == 0 and server.frames_served == 1


def test_request_outside_the_field_is_clipped_by_the_server() -> None:
    with local_server(RampRenderer, "edge") as (server, ep), driver_for(ep, "edge") as cam:
        t = cam.describe().tfv_half_tan[0]
        req = ScanRequest(request_id=3, center_tan=(t, -t), half_width_tan=0.2, grid=(3, 3), samples=(20, 20))
        scan = cam.scan(req, 2.0)
        assert scan is not None and cam.rejected_frames == 0
        cu, cv = scan.request.center_tan
        assert math.isclose(cu, t - 0.2) and math.isclose(cv, -(t - 0.2))
        assert scan.request.half_width_tan == 0.2 and scan.request.request_id == 3


def test_poll_mode_serves_in_the_owner_thread() -> None:
    seen: list[str] = []

    def recording(info):  # type: ignore[no-untyped-def]
        ramp = RampRenderer(info)

        def render(req: ScanRequest) -> Scan:
            seen.append(threading.current_thread().name)
            return ramp(req)
        return render

    with local_server(recording, "poll", threaded=False) as (server, ep), driver_for(ep, "poll") as cam:
        assert server.poll(0.0) == 0
        result: list[Scan | None] = []
        t = threading.Thread(target=lambda: result.append(cam.scan(request(1), 5.0)))
        t.start()
        deadline = time.monotonic() + 5.0
        served = 0
        while served == 0 and time.monotonic() < deadline:
            served = server.poll(0.1)
        t.join(timeout=5.0)
        assert served == 1 and result and result[0] is not None
        assert seen == [threading.current_thread().name]


def test_integer_samples_travel_unchanged() -> None:
    ep = free_endpoint()
    info = synthetic_info(samples=(16, 16), sample_type=SampleType.U16)
    server = CameraServer(RampRenderer(info), info, CameraServerOptions(vehicle="u16", listen=(ep,)))
    with server, driver_for(ep, "u16") as cam:
        req = request(5, samples=(16, 16))
        scan = cam.scan(req, 2.0)
        assert scan is not None and scan.subframes.dtype == np.uint16
        np.testing.assert_array_equal(scan.subframes, RampRenderer(info)(req).subframes)
