"""The camera handshake at start-up: no polling, no back-off, one description query once a server is there.

A flight software is often started beside its simulator (or again, mid-
descent): the driver's `open()` must find a camera server that starts after
it without asking over and over, and without Zenoh's connection back-off
growing while the server is still starting. Counted: the description
queries `open()` sent.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

from avgs_fsw.camera.driver import CameraUnavailableError
from avgs_fsw.camera.zenoh_driver import (
    CONNECT_RETRY_MS,
    ZenohCameraDriver,
    ZenohCameraOptions,
    zenoh_config,
)
from hil.procs import free_port
from sim_bridge.camera_server import (
    CameraServer,
    CameraServerOptions,
    RampRenderer,
    synthetic_info,
    synthetic_server_process,
)

pytestmark = pytest.mark.timeout(60)

VEHICLE = "startup"


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port(kind=socket.SOCK_STREAM)}"


def test_the_connection_is_retried_at_a_short_fixed_interval() -> None:
    retry = zenoh_config(connect=("tcp/127.0.0.1:9",)).get_json("connect/retry")
    assert '"period_increase_factor":1' in retry.replace(" ", "").replace(".0", "")
    assert f'"period_init_ms":{CONNECT_RETRY_MS}' in retry.replace(" ", "")
    assert f'"period_max_ms":{CONNECT_RETRY_MS}' in retry.replace(" ", "")
    assert CONNECT_RETRY_MS <= 100


def test_a_server_already_up_is_described_by_one_query() -> None:
    endpoint = _endpoint()
    info = synthetic_info()
    server = CameraServer(RampRenderer(info), info, CameraServerOptions(vehicle=VEHICLE, listen=(endpoint,)))
    server.start()
    try:
        for _ in range(3):
            cam = ZenohCameraDriver(ZenohCameraOptions(endpoint=(endpoint,), vehicle=VEHICLE, open_timeout_s=20.0))
            with cam:
                assert cam.describe() == info
            assert cam.info_queries == 1
    finally:
        server.stop()


def test_a_server_that_starts_later_is_asked_once_it_is_there() -> None:
    endpoint = _endpoint()
    cam = ZenohCameraDriver(ZenohCameraOptions(endpoint=(endpoint,), vehicle=VEHICLE, open_timeout_s=30.0))
    failure: list[BaseException] = []

    def opening() -> None:
        try:
            cam.open()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            failure.append(exc)

    opener = threading.Thread(target=opening, daemon=True)
    opener.start()
    time.sleep(1.0)  # the driver waits with no server: an old driver would ask every 50 ms meanwhile
    assert opener.is_alive() and cam.info_queries == 0
    with synthetic_server_process(endpoint, vehicle=VEHICLE):
        opener.join(30.0)
        assert not opener.is_alive() and failure == []
        try:
            assert cam.describe().model.startswith("synthetic ramp camera")
            assert cam.info_queries <= 2  # one, or a second if the first raced the server's declarations
        finally:
            cam.close()


def test_no_server_is_still_refused_at_the_deadline() -> None:
    cam = ZenohCameraDriver(ZenohCameraOptions(endpoint=(_endpoint(),), vehicle=VEHICLE, open_timeout_s=0.3))
    with pytest.raises(CameraUnavailableError, match="no camera server answered"):
        cam.open()
    assert cam.info_queries == 1  # one last look at the deadline, not a poll
