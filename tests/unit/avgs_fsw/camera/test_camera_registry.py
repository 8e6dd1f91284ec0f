"""Driver specs, the registry's messages, field-of-view checks and `avgs drivers`."""

from __future__ import annotations

import math

import pytest

from avgs_fsw.camera import registry
from avgs_fsw.camera.driver import (
    CameraInfo,
    DriverSpecError,
    SampleType,
    ScanRequestError,
    check_request,
    clip_request,
    fits_fov,
)
from avgs_fsw.camera.zenoh_driver import ZenohCameraDriver
from avgs_fsw.core.scan import ScanRequest
from hil.cli import main


def test_parse_spec() -> None:
    assert registry.parse_spec("replay") == ("replay", {})
    assert registry.parse_spec(" zenoh: ") == ("zenoh", {})
    assert registry.parse_spec("zenoh:endpoint=tcp/127.0.0.1:7447,vehicle=lander1") == (
        "zenoh", {"endpoint": "tcp/127.0.0.1:7447", "vehicle": "lander1"})
    # list values keep their commas; a value may hold '=' after the first
    assert registry.parse_spec("zenoh:endpoint=tcp/a:1,tcp/b:2,vehicle=x") == (
        "zenoh", {"endpoint": "tcp/a:1,tcp/b:2", "vehicle": "x"})
    assert registry.parse_spec("replay:path=/data/run=3/scans") == ("replay", {"path": "/data/run=3/scans"})
    for bad in (":x=1", "zenoh:novalue", "zenoh:a=1,a=2"):
        with pytest.raises(DriverSpecError):
            registry.parse_spec(bad)


def test_shipped_drivers_are_registered() -> None:
    assert {"zenoh", "replay", "opencv"} <= set(registry.installed_names())
    entry = registry.get("zenoh")
    assert entry.factory is ZenohCameraDriver and entry.distribution == "avgs"


def test_errors_say_what_is_installed_and_allowed() -> None:
    with pytest.raises(DriverSpecError, match=r"unknown camera driver 'dissector9'.*installed: .*zenoh"):
        registry.create_from_spec("dissector9")
    with pytest.raises(DriverSpecError, match=r"unknown option 'port'.*endpoint, listen, vehicle"):
        registry.create_from_spec("zenoh:port=7447")
    with pytest.raises(DriverSpecError, match=r"zenoh.open_timeout_s.*minimum"):
        registry.create_from_spec("zenoh:open_timeout_s=-2")
    with pytest.raises(DriverSpecError, match=r"replay.sample_type.*u8, u16, f32"):
        registry.create_from_spec("replay:sample_type=i32")


def test_spec_builds_typed_options() -> None:
    d = registry.create_from_spec("zenoh:endpoint=tcp/127.0.0.1:1,tcp/127.0.0.1:2,shm=true,open_timeout_s=2")
    assert isinstance(d, ZenohCameraDriver)
    assert d.options.endpoint == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert d.options.shm is True and d.options.open_timeout_s == 2.0
    assert d.keys.scan == "avgs/lander1/camera/scan"
    d.close()


def info(shape: str = "rectangle") -> CameraInfo:
    return CameraInfo(driver="t", model="t", grid=(3, 3), samples=(10, 10), sample_type=SampleType.F32,
                      tfv_half_tan=(0.5, 0.4), max_sfv_half_tan=0.3, tfv_shape=shape)


def test_fov_checks_and_clipping_rectangle() -> None:
    i = info()
    ok = ScanRequest(1, (0.2, 0.1), 0.3)
    assert fits_fov(i, ok) and clip_request(i, ok) is ok
    assert not fits_fov(i, ScanRequest(2, (0.25, 0.0), 0.3))
    clipped = clip_request(i, ScanRequest(3, (0.9, -0.9), 0.45, t_request_us=5))
    assert clipped.half_width_tan == 0.3 and clipped.center_tan == pytest.approx((0.2, -0.1))
    assert clipped.request_id == 3 and clipped.t_request_us == 5
    check_request(i, clipped)
    with pytest.raises(ScanRequestError, match="outside the field of view"):
        check_request(i, ScanRequest(4, (0.3, 0.0), 0.3))
    with pytest.raises(ScanRequestError, match="positive"):
        clip_request(i, ScanRequest(5, (0.0, 0.0), 0.0))


def test_fov_checks_and_clipping_circle() -> None:
    i = info("circle")
    assert fits_fov(i, ScanRequest(1, (0.0, 0.0), 0.3))
    assert not fits_fov(i, ScanRequest(2, (0.2, 0.2), 0.2))
    c = clip_request(i, ScanRequest(3, (0.4, 0.3), 0.2))
    assert fits_fov(i, c)
    s = c.center_tan[0] / 0.4
    assert c.center_tan[1] == pytest.approx(0.3 * s)  # moved towards the boresight
    assert math.hypot(abs(c.center_tan[0]) + 0.2, abs(c.center_tan[1]) + 0.2) == pytest.approx(0.5)


def test_fixed_raster_devices_refuse_others() -> None:
    from dataclasses import replace
    i = replace(info(), flexible_raster=False)
    check_request(i, ScanRequest(1, (0.0, 0.0), 0.1, grid=(3, 3), samples=(10, 10)))
    with pytest.raises(ScanRequestError, match="scans only"):
        check_request(i, ScanRequest(1, (0.0, 0.0), 0.1, grid=(3, 3), samples=(20, 10)))


def test_avgs_drivers_lists_them(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["drivers"]) == 0
    out = capsys.readouterr().out
    for name in ("zenoh:", "replay:", "opencv:"):
        assert name in out
    assert "endpoint=tcp/127.0.0.1:7447" in out and "open_timeout_s=5.0 s" in out
    assert main(["drivers", "--json", "zenoh"]) == 0
    assert '"name": "zenoh"' in capsys.readouterr().out
    assert main(["drivers", "nonesuch"]) == 2
