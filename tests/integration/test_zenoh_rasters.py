"""Several rasters per exposure over real Zenoh: hostile requests first, then frames that do not answer them.

The camera server runs the simulated dissector (its exposure budget, raster
count and zoom limits); raw requests are sent from a session of the test,
in the bytes of docs/icd-zenoh.md, not through the package's encoder. The
rogue camera, in its own process, answers multi-raster requests with frames
that are wrong in one way each.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from avgs_fsw.camera.driver import ScanRequestError
from avgs_fsw.camera.wire import REQUEST_STRUCT, read_header
from avgs_fsw.camera.zenoh_driver import (
    ZenohCameraDriver,
    ZenohCameraOptions,
    camera_keys,
    zenoh_config,
)
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import Raster, Scan, ScanRequest
from sim_bridge.camera import CameraParams, RadianceMap, take_scan
from sim_bridge.camera_server import (
    CameraServer,
    CameraServerOptions,
    info_from_camera_params,
    stop_process_group,
    synthetic_server_process,
)
from sim_bridge.surface.model import Surface

pytestmark = pytest.mark.timeout(60)

HEAD = struct.Struct("<4sHHQqQH6x")  # docs/icd-zenoh.md: version 3 request head
RASTER = struct.Struct("<dddHHHHd")  # one raster entry


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def raw_request(rid: int, rasters: list[tuple[float, float, float, int, int, int, int, float]], *,
                count: int | None = None, length: int | None = None) -> bytes:
    n = len(rasters) if count is None else count
    size = HEAD.size + RASTER.size * len(rasters) if length is None else length
    return HEAD.pack(b"AVGQ", 3, size, rid, rid * 1_000_000, 0xC0FFEE, n) + b"".join(RASTER.pack(*r) for r in rasters)


SURVEY = (0.0, 0.0, 0.17, 3, 3, 40, 40, 1.0)
FINE = (0.05, 0.02, 0.01, 1, 1, 64, 64, 3.0)


class SimCamera:
    """The simulated dissector over a small textured scene, 500 m up, nadir."""

    def __init__(self, params: CameraParams) -> None:
        rad = np.random.default_rng(5).uniform(0.2, 0.8, (600, 600)).astype(np.float32)
        self.scene = RadianceMap.build(Surface(np.zeros((600, 600), np.float32), np.ones((600, 600), np.float32),
                                               0.5), rad)
        self.params = params
        self.rng = np.random.default_rng(1)

    def __call__(self, req: ScanRequest) -> Scan:
        return take_scan(req, (150.0, 150.0, -500.0), NADIR_NORTH_UP_Q, self.scene, self.params, self.rng,
                         frame_counter=0, t_exposure_us=req.t_request_us + 1_000_000)


@contextlib.contextmanager
def sim_server(vehicle: str, params: CameraParams | None = None) -> Iterator[tuple[str, CameraServer]]:
    ep = free_endpoint()
    p = params or CameraParams()
    server = CameraServer(SimCamera(p), info_from_camera_params(p), CameraServerOptions(vehicle=vehicle, listen=(ep,)))
    server.start()
    try:
        yield ep, server
    finally:
        server.close()


def ask(session: zenoh.Session, key: str, payload: bytes) -> tuple[bytes | None, str | None]:
    """(frame bytes, None) or (None, error text) of the first reply."""
    for reply in session.get(key, payload=payload, timeout=20.0):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes(), None
        return None, reply.err.payload.to_string() if reply.err is not None else "?"
    return None, None


@pytest.mark.parametrize(("payload", "answer"), [
    (raw_request(1, [SURVEY] * 65), "bad request: 2640 bytes"),                     # absurd count: from its length
    (raw_request(2, [SURVEY, FINE], count=60000), "bad request: rasters"),            # a count its bytes do not hold
    (raw_request(3, [SURVEY, FINE], length=64), "bad request: size"),                 # a length field that lies
    (raw_request(4, [SURVEY] * 9), "bad request: request 4 has 9 rasters"),          # over the camera's max_rasters
    (raw_request(5, [SURVEY, (0.05, 0.0, 0.01, 1, 1, 64, 64, 50.0)]), "zoom"),        # a zoom the lens has not
    (raw_request(6, [SURVEY, (math.nan, 0.0, 0.01, 1, 1, 64, 64, 1.0)]), "raster 1: centre"),  # NaN centre
    (raw_request(7, [SURVEY, (0.0, 0.0, math.inf, 1, 1, 64, 64, 1.0)]), "raster 1: centre"),   # infinite size
    (raw_request(8, [SURVEY, (0.0, 0.0, 0.01, 1, 1, 0, 64, 1.0)]), "raster 1: grid"),          # empty raster
    (raw_request(9, [(0.0, 0.0, 0.17, 3, 3, 100, 100, 1.0), FINE]), "exceeds max_exposure_s"),  # over the budget
    (raw_request(10, [SURVEY, (0.0, 0.0, 0.01, 15, 15, 4096, 4096, 1.0)]), "max_scan_samples"),  # absurd size
])
def test_hostile_multi_raster_requests_are_refused_with_the_reason(payload: bytes, answer: str) -> None:
    with sim_server("hostile3") as (ep, server), zenoh.open(zenoh_config(connect=[ep])) as attacker:
        frame, err = ask(attacker, camera_keys("hostile3").scan, payload)
        assert frame is None and err is not None and answer in err, err
        c = server.counts()
        assert c["frames_served"] == 0 and c["bad_requests"] + c["render_errors"] == 1, c


def test_a_raw_multi_raster_request_is_answered_with_every_raster() -> None:
    with sim_server("raw3") as (ep, server), zenoh.open(zenoh_config(connect=[ep])) as session:
        frame, err = ask(session, camera_keys("raw3").scan, raw_request(11, [SURVEY, FINE, FINE]))
        assert err is None and frame is not None
        (version,) = struct.unpack_from("<H", frame, 4)
        (count,) = struct.unpack_from("<H", frame, 168)
        assert version == 3 and count == 3
        h = read_header(frame)
        assert [r.samples for r in h.extra_rasters] == [(64, 64), (64, 64)] and h.zoom == 1.0
        assert h.samples_len == 4 * (9 * 1600 + 2 * 4096)
        # the old single-raster request is still served, with a version 2 frame
        old = struct.pack("<4sHHQqdddHHHHQ", b"AVGQ", 2, 64, 12, 12_000_000, 0.0, 0.0, 0.17, 3, 3, 40, 40, 5)
        assert len(old) == REQUEST_STRUCT.size
        frame2, err2 = ask(session, camera_keys("raw3").scan, old)
        assert err2 is None and frame2 is not None and struct.unpack_from("<H", frame2, 4)[0] == 2
        assert len(frame2) == read_header(frame2).header_len + 4 * 9 * 1600 + read_header(frame2).extra_len
        assert server.counts()["frames_served"] == 2


def test_the_driver_gets_every_raster_and_a_version2_camera_refuses_them() -> None:
    fine = (Raster((0.05, 0.02), 0.01, (1, 1), (64, 64), zoom=3.0), Raster((-0.05, 0.0), 0.01, (1, 1), (32, 32)))
    req = ScanRequest(21, (0.0, 0.0), 0.17, grid=(3, 3), samples=(40, 40), t_request_us=1_000_000,
                      extra_rasters=fine)
    with sim_server("drv3") as (ep, _), ZenohCameraDriver(ZenohCameraOptions(endpoint=(ep,), vehicle="drv3")) as cam:
        info = cam.describe()
        assert info.max_rasters == CameraParams().max_rasters and info.zoom_max == CameraParams().zoom_max
        scan = cam.scan(req, 10.0)
        assert scan is not None, cam.counters.last_rejection
        assert scan.format_version == 3 and [a.shape for a in scan.extra_subframes] == [(1, 1, 64, 64), (1, 1, 32, 32)]
        assert scan.request.extra_rasters == fine and scan.extra["rasters"] == 3.0
        assert 0.0 < scan.extra["exposure_s"] <= CameraParams().max_exposure_s
    ep = free_endpoint()
    with synthetic_server_process(ep, vehicle="v2cam", args=["--max-rasters", "1", "--samples", "40x40"]), \
            ZenohCameraDriver(ZenohCameraOptions(endpoint=(ep,), vehicle="v2cam")) as cam:
        assert cam.describe().max_rasters == 1
        with pytest.raises(ScanRequestError, match="has 3 rasters: .*reads one raster per exposure"):
            cam.scan(req, 5.0)
        with pytest.raises(ScanRequestError, match="zoom"):
            cam.scan(ScanRequest(22, (0.0, 0.0), 0.17, grid=(3, 3), samples=(40, 40), zoom=2.0), 5.0)
        single = ScanRequest(23, (0.0, 0.0), 0.17, grid=(3, 3), samples=(40, 40), t_request_us=2_000_000)
        got = cam.scan(single, 5.0)
        assert got is not None and got.format_version == 2 and got.extra_subframes == ()


# -- a rogue camera answering multi-raster requests wrongly -----------------------------------

ROGUE = r'''
import dataclasses, math, os, sys, time
import numpy as np, zenoh
from avgs_fsw.camera.wire import encode_frame, encode_info, read_request, set_nonce
from avgs_fsw.camera.zenoh_driver import camera_keys, zenoh_config
from sim_bridge.camera_server import RampRenderer, synthetic_info

endpoint, vehicle, parent = sys.argv[1], sys.argv[2], int(sys.argv[3])
info = synthetic_info(samples=(20, 20))
render = RampRenderer(info)
keys = camera_keys(vehicle)
counter = [10]

def frame_for(req):
    counter[0] += 1
    scan = dataclasses.replace(render(req), frame_counter=counter[0])
    case = req.request_id % 100
    if case == 1:   # one raster dropped
        r = dataclasses.replace(scan.request, extra_rasters=scan.request.extra_rasters[:1])
        scan = dataclasses.replace(scan, request=r, extra_subframes=scan.extra_subframes[:1])
    elif case == 2:  # raster 1 taken elsewhere, not flagged
        r1 = dataclasses.replace(scan.request.extra_rasters[0], center_tan=(0.3, 0.3))
        r = dataclasses.replace(scan.request, extra_rasters=(r1, *scan.request.extra_rasters[1:]))
        scan = dataclasses.replace(scan, request=r)
    elif case == 3:  # raster 2 with a NaN
        bad = np.array(scan.extra_subframes[1], copy=True); bad[0, 0, 0, 0] = math.nan
        scan = dataclasses.replace(scan, extra_subframes=(scan.extra_subframes[0], bad))
    elif case == 4:  # raster 1 at another zoom
        r1 = dataclasses.replace(scan.request.extra_rasters[0], zoom=1.0)
        scan = dataclasses.replace(scan, request=dataclasses.replace(scan.request, extra_rasters=(r1, *scan.request.extra_rasters[1:])))
    elif case == 5:  # raster 1 moved and flagged, but outside the field of view at its zoom
        r1 = dataclasses.replace(scan.request.extra_rasters[0], center_tan=(0.28, 0.0))  # 0.30 > tan(30 deg) / 2
        scan = dataclasses.replace(scan, request=dataclasses.replace(scan.request, extra_rasters=(r1, *scan.request.extra_rasters[1:])))
        return encode_frame(scan, stream_id=7, raster_adjusted=(False, True, False))
    elif case == 6:  # a single-raster frame to a multi-raster request
        scan = dataclasses.replace(scan, request=dataclasses.replace(scan.request, extra_rasters=(), zoom=1.0),
                                   extra_subframes=())
    return encode_frame(scan, stream_id=7)

def on_scan(query):
    wire = read_request(query.payload.to_bytes())
    query.reply(keys.scan, set_nonce(frame_for(wire.request), wire.nonce))

session = zenoh.open(zenoh_config(listen=[endpoint]))
session.declare_queryable(keys.scan, on_scan)
session.declare_queryable(keys.info, lambda q: q.reply(keys.info, encode_info(info, stream_id=7)))
while os.getppid() == parent:
    time.sleep(0.2)
'''


def test_frames_that_do_not_answer_the_rasters_asked_are_refused() -> None:
    ep = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-c", ROGUE, ep, "rogue3", str(os.getpid())],
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        with ZenohCameraDriver(ZenohCameraOptions(endpoint=(ep,), vehicle="rogue3", open_timeout_s=15.0)) as cam:
            def req(rid: int) -> ScanRequest:
                fine = (Raster((0.05, 0.0), 0.02, (1, 1), (8, 8), zoom=2.0), Raster((-0.1, 0.1), 0.03, (1, 2), (6, 4)))
                return ScanRequest(rid, (0.0, 0.0), 0.2, grid=(3, 3), samples=(20, 20), t_request_us=rid * 1000,
                                   extra_rasters=fine)
            good = cam.scan(req(100), 5.0)
            assert good is not None and len(good.extra_subframes) == 2
            # the ramp: a raster's mean is the ramp at its centre, so the samples are where they were asked
            assert float(np.mean(good.extra_subframes[1])) == pytest.approx(0.5 + 0.3 * -0.1 / math.tan(math.radians(30))
                                                                            + 0.15 * 0.1 / math.tan(math.radians(30)), abs=1e-4)
            for case, reason in {1: "geometry", 2: "geometry", 3: "samples", 4: "geometry", 5: "geometry",
                                 6: "geometry"}.items():
                before = cam.counters.rejections[reason]
                assert cam.scan(req(100 + case), 3.0) is None, case
                assert cam.counters.rejections[reason] == before + 1, (case, cam.counters.rejections)
            assert cam.rejected_frames == 6
    finally:
        stop_process_group(proc)


def test_nothing_is_left_behind() -> None:
    """The servers and sessions above stopped (no thread of theirs still running)."""
    assert not [t for t in threading.enumerate() if t.name == "camera-server"]
