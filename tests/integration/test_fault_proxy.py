"""The camera's Zenoh path through the fault proxy: scans pass unchanged, or are lost or delayed as asked."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from avgs_fsw.camera.zenoh_driver import ZenohCameraDriver, ZenohCameraOptions
from avgs_fsw.core.scan import ScanRequest
from hil.faults import ScanProxy, parse_fault_spec
from sim_bridge.camera_server import CameraServer, CameraServerOptions, RampRenderer, synthetic_info

pytestmark = pytest.mark.timeout(60)


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _request(i: int) -> ScanRequest:
    return ScanRequest(request_id=i, center_tan=(0.0, 0.0), half_width_tan=0.1, t_request_us=i * 1_000_000)


@pytest.mark.parametrize("spec", ["scan_loss=0", "scan_loss=0.5,seed=3", "scan_delay_ms=30"])
def test_scans_through_the_proxy(spec: str) -> None:
    info = synthetic_info()
    server_at, proxy_at = _endpoint(), _endpoint()
    server = CameraServer(RampRenderer(info), info, CameraServerOptions(vehicle="fp", listen=(server_at,)))
    server.start()
    proxy = ScanProxy("fp", server_at, proxy_at, parse_fault_spec(spec))
    driver = ZenohCameraDriver(ZenohCameraOptions(endpoint=(proxy_at,), vehicle="fp", open_timeout_s=10.0))
    direct = ZenohCameraDriver(ZenohCameraOptions(endpoint=(server_at,), vehicle="fp", open_timeout_s=10.0))
    try:
        driver.open()
        direct.open()
        got = [driver.scan(_request(i), 1.0) for i in range(1, 41)]
        answered = [s for s in got if s is not None]
        if "scan_loss=0.5" in spec:
            assert 10 <= len(answered) <= 30 and proxy.stats.lost == 40 - len(answered)
        else:
            assert len(answered) == 40 and proxy.stats.lost == 0
        if "delay" in spec:
            assert proxy.stats.delayed == 40
        want = direct.scan(_request(99), 1.0)
        assert want is not None
        np.testing.assert_array_equal(answered[0].subframes, want.subframes)  # the same scene, unchanged
        assert driver.counters.rejected_frames == 0
    finally:
        driver.close()
        direct.close()
        proxy.close()
        server.stop()


def test_scan_loss_is_decided_by_the_request_so_it_repeats() -> None:
    info = synthetic_info()
    lost = []
    for _ in range(2):
        server_at, proxy_at = _endpoint(), _endpoint()
        server = CameraServer(RampRenderer(info), info, CameraServerOptions(vehicle="fq", listen=(server_at,)))
        server.start()
        proxy = ScanProxy("fq", server_at, proxy_at, parse_fault_spec("scan_loss=0.3,seed=5"))
        driver = ZenohCameraDriver(ZenohCameraOptions(endpoint=(proxy_at,), vehicle="fq", open_timeout_s=10.0))
        try:
            driver.open()
            lost.append([driver.scan(_request(i), 0.5) is None for i in range(1, 21)])
        finally:
            driver.close()
            proxy.close()
            server.stop()
    assert lost[0] == lost[1] and any(lost[0]) and not all(lost[0])
