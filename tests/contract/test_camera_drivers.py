"""One contract suite for every camera driver found in the `avgs.camera_drivers` entry-point group.

Each driver gets a rig that sets up its device: the shipped ones below (a
synthetic camera server in a separate process for zenoh, ramp images for
replay, a ramp video for opencv), a rig registered by the driver's own
package in `avgs.camera_driver_rigs`, or `AVGS_CAMERA_SPEC=NAME:options` for
a device on the bench. Drivers with none are skipped with the reason.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from avgs_fsw.camera import registry
from avgs_fsw.camera.contract import ContractRig, installed_rigs, spec_rig
from avgs_fsw.camera.driver import (
    CameraDriver,
    CameraError,
    CameraInfo,
    SampleType,
    ScanRequestError,
    check_request,
)
from avgs_fsw.core.scan import Scan, ScanRequest
from sim_bridge.camera_server import ramp_value, synthetic_server_process

pytestmark = pytest.mark.timeout(120)

DRIVERS = registry.installed_names()
RAMP_TFV_DEG = 60.0
RAMP_T = math.tan(math.radians(RAMP_TFV_DEG) / 2.0)
IMAGE_W, IMAGE_H = 640, 480


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def ramp_means(request: ScanRequest) -> npt.NDArray[np.float64]:
    """The ramp scene at each subframe's centre: its mean, the scene being linear."""
    rows, cols = request.grid
    cu, cv = request.center_tan
    hw = request.half_width_tan
    uc = cu - hw + (np.arange(cols) + 0.5) * (2.0 * hw / cols)
    vc = cv - hw + (np.arange(rows) + 0.5) * (2.0 * hw / rows)
    return ramp_value(uc[None, :], vc[:, None], (RAMP_T, RAMP_T))


def ramp_image() -> npt.NDArray[np.float64]:
    """The ramp as a 640 x 480 picture, mapped as `avgs_fsw.camera.image_sampling` documents."""
    f = (IMAGE_W / 2.0) / RAMP_T  # 60 deg across the width
    u = (np.arange(IMAGE_W) + 0.5 - IMAGE_W / 2.0) / f
    v = (np.arange(IMAGE_H) + 0.5 - IMAGE_H / 2.0) / f
    return ramp_value(u[None, :], v[:, None], (RAMP_T, RAMP_T))


# -- rigs of the shipped drivers ----------------------------------------------------------

@contextlib.contextmanager
def zenoh_rig(workdir: Path) -> Iterator[ContractRig]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with synthetic_server_process(endpoint, vehicle="contract",
                                  args=["--tfv-deg", str(RAMP_TFV_DEG)]) as proc:

        @contextlib.contextmanager
        def stall() -> Iterator[None]:
            os.kill(proc.pid, signal.SIGSTOP)
            try:
                yield
            finally:
                os.kill(proc.pid, signal.SIGCONT)

        yield ContractRig(options={"endpoint": endpoint, "vehicle": "contract", "open_timeout_s": 15.0},
                          stall=stall, expected_means=ramp_means, mean_tolerance=1e-5)


@contextlib.contextmanager
def replay_rig(workdir: Path) -> Iterator[ContractRig]:
    img = ramp_image()
    d = workdir / "images"
    d.mkdir()
    cv2.imwrite(str(d / "a_view.png"), np.rint(img * 65535).astype(np.uint16))
    np.save(d / "b_view.npy", img.astype(np.float32))
    gray8 = np.rint(img * 255).astype(np.uint8)
    cv2.imwrite(str(d / "c_view.bmp"), cv2.merge([gray8, gray8, gray8]))
    (d / "notes.txt").write_text("not an image: ignored\n")
    yield ContractRig(options={"path": str(d), "fov_deg": RAMP_TFV_DEG},
                      expected_means=ramp_means, mean_tolerance=0.004)


def write_ramp_video(workdir: Path) -> tuple[Path, float] | None:
    """A few ramp frames as a video file, and the tolerance its codec allows (None: no codec)."""
    gray8 = np.rint(ramp_image() * 255).astype(np.uint8)
    frame = cv2.merge([gray8, gray8, gray8])
    # FFV1 is lossless and written by opencv-python-headless; MJPG is the lossy fallback
    for fourcc, name, tolerance in (("FFV1", "ramp.avi", 0.004), ("MJPG", "ramp_mjpg.avi", 0.03)):
        path = workdir / name
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10.0, (IMAGE_W, IMAGE_H))
        ok = writer.isOpened()
        if ok:
            for _ in range(4):
                writer.write(frame)
        writer.release()
        if ok:
            return path, tolerance
    return None


@contextlib.contextmanager
def opencv_rig(workdir: Path) -> Iterator[ContractRig]:
    video = write_ramp_video(workdir)
    if video is None:
        pytest.skip("no video codec writable here for the opencv rig")
    yield ContractRig(options={"device": str(video[0]), "fov_deg": RAMP_TFV_DEG, "loop": True},
                      expected_means=ramp_means, mean_tolerance=video[1])


SHIPPED_RIGS = {"zenoh": zenoh_rig, "replay": replay_rig, "opencv": opencv_rig}


@pytest.fixture(scope="module", params=DRIVERS)
def rig(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
        ) -> Iterator[tuple[str, ContractRig]]:
    name: str = request.param
    workdir = tmp_path_factory.mktemp(f"rig_{name}")
    with contextlib.ExitStack() as stack:
        from_env = stack.enter_context(spec_rig(name))
        if from_env is not None:
            yield name, from_env
            return
        factory = SHIPPED_RIGS.get(name) or installed_rigs().get(name)
        if factory is None:
            pytest.skip(f"camera driver {name}: no contract rig registered (avgs.camera_driver_rigs) "
                        f"and AVGS_CAMERA_SPEC does not name it")
        yield name, stack.enter_context(factory(workdir))


@pytest.fixture
def driver(rig: tuple[str, ContractRig]) -> Iterator[CameraDriver]:
    name, r = rig
    d = registry.create(name, r.options)
    d.open()
    try:
        yield d
    finally:
        d.close()


def nominal_request(info: CameraInfo, request_id: int = 1, t_us: int = 1_000_000) -> ScanRequest:
    hw = 0.5 * min(info.max_sfv_half_tan, *info.tfv_half_tan)
    return ScanRequest(request_id=request_id, center_tan=(0.0, 0.0), half_width_tan=hw,
                       grid=info.grid, samples=info.samples, t_request_us=t_us)


def check_scan(scan: Scan | None, request: ScanRequest, info: CameraInfo) -> Scan:
    assert scan is not None, "scan() returned None on a working device"
    assert scan.request.request_id == request.request_id
    assert scan.request.t_request_us == request.t_request_us
    assert scan.request.grid == request.grid and scan.request.samples == request.samples
    if (scan.request.center_tan, scan.request.half_width_tan) != (request.center_tan, request.half_width_tan):
        check_request(info, scan.request)  # an adjusted placement must still be a valid one
    assert scan.subframes.shape == request.grid + request.samples
    assert SampleType.of_dtype(scan.subframes.dtype) is info.sample_type
    values = np.asarray(scan.subframes, dtype=np.float64) / info.sample_type.full_scale
    assert np.isfinite(values).all()
    assert values.min() >= -1e-6 and values.max() <= 1.0 + 1e-6
    assert isinstance(scan.frame_counter, int) and isinstance(scan.t_exposure_us, int)
    return scan


# -- the contract ---------------------------------------------------------------------------

def test_entry_point_names_a_documented_driver(rig: tuple[str, ContractRig]) -> None:
    entry = registry.get(rig[0])
    assert entry.summary, f"{entry.target} has no docstring to list in `avgs drivers`"
    assert entry.options is not None, f"{entry.target} has no Options dataclass"
    rows = entry.option_rows()
    assert all(info is not None and info.doc for _, _, info in rows), "every option needs param(doc=...)"


def test_driver_satisfies_the_protocol(driver: CameraDriver) -> None:
    assert isinstance(driver, CameraDriver)


def test_scan_before_open_raises(rig: tuple[str, ContractRig]) -> None:
    d = registry.create(rig[0], rig[1].options)
    with pytest.raises(CameraError):
        d.scan(ScanRequest(1, (0.0, 0.0), 0.1), 1.0)
    d.close()  # closing a driver never opened is fine


def test_describe_is_consistent(driver: CameraDriver) -> None:
    info = driver.describe()
    assert isinstance(info, CameraInfo)
    assert info.driver and info.model
    assert min(info.grid) >= 1 and min(info.samples) >= 1
    assert isinstance(info.sample_type, SampleType)
    assert info.tfv_shape in ("rectangle", "circle")
    assert all(t > 0 and math.isfinite(t) for t in info.tfv_half_tan)
    assert 0 < info.max_sfv_half_tan <= max(info.tfv_half_tan) * (1 + 1e-9)
    assert info.pixel_clock_hz is None or info.pixel_clock_hz > 0
    assert driver.describe() == info


def test_nominal_scan_answers_the_request(driver: CameraDriver, rig: tuple[str, ContractRig]) -> None:
    info = driver.describe()
    req = nominal_request(info, request_id=41, t_us=2_000_000)
    t0 = time.monotonic()
    scan = driver.scan(req, rig[1].timeout_s)
    assert time.monotonic() - t0 < rig[1].timeout_s + 1.0
    check_scan(scan, req, info)


def test_frame_counter_increases_and_ids_echo(driver: CameraDriver, rig: tuple[str, ContractRig]) -> None:
    info = driver.describe()
    counters = []
    for i in range(4):
        req = nominal_request(info, request_id=100 + i, t_us=3_000_000 + i * 1_000_000)
        counters.append(check_scan(driver.scan(req, rig[1].timeout_s), req, info).frame_counter)
    assert all(b > a for a, b in zip(counters, counters[1:], strict=False)), counters


def test_off_centre_scan_places_the_subframes(driver: CameraDriver, rig: tuple[str, ContractRig]) -> None:
    info = driver.describe()
    tu, tv = info.tfv_half_tan
    hw = 0.25 * min(info.max_sfv_half_tan, tu, tv)
    req = ScanRequest(request_id=7, center_tan=(0.4 * tu, -0.3 * tv), half_width_tan=hw,
                      grid=info.grid, samples=info.samples, t_request_us=5_000_000)
    scan = check_scan(driver.scan(req, rig[1].timeout_s), req, info)
    if rig[1].expected_means is not None:
        got = np.asarray(scan.subframes, dtype=np.float64).mean(axis=(2, 3)) / info.sample_type.full_scale
        want = rig[1].expected_means(scan.request)
        np.testing.assert_allclose(got, want, atol=rig[1].mean_tolerance)


def test_other_rasters_when_flexible(driver: CameraDriver, rig: tuple[str, ContractRig]) -> None:
    info = driver.describe()
    if not info.flexible_raster:
        req = ScanRequest(8, (0.0, 0.0), 0.5 * info.max_sfv_half_tan,
                          grid=(info.grid[0] + 1, info.grid[1]), samples=info.samples)
        with pytest.raises(ScanRequestError):
            driver.scan(req, rig[1].timeout_s)
        return
    hw = 0.3 * min(info.max_sfv_half_tan, *info.tfv_half_tan)
    req = ScanRequest(request_id=9, center_tan=(-0.2 * info.tfv_half_tan[0], 0.25 * info.tfv_half_tan[1]),
                      half_width_tan=hw, grid=(2, 3), samples=(12, 20), t_request_us=6_000_000)
    scan = check_scan(driver.scan(req, rig[1].timeout_s), req, info)
    if rig[1].expected_means is not None:
        got = np.asarray(scan.subframes, dtype=np.float64).mean(axis=(2, 3)) / info.sample_type.full_scale
        np.testing.assert_allclose(got, rig[1].expected_means(scan.request), atol=rig[1].mean_tolerance)


def test_request_outside_the_field_of_view_is_clipped_or_refused(driver: CameraDriver,
                                                                 rig: tuple[str, ContractRig]) -> None:
    info = driver.describe()
    tu, _ = info.tfv_half_tan
    req = ScanRequest(10, (tu, 0.0), 0.5 * info.max_sfv_half_tan, grid=info.grid, samples=info.samples,
                      t_request_us=7_000_000)
    try:
        scan = driver.scan(req, rig[1].timeout_s)
    except ScanRequestError:
        pass
    else:
        # a device may take the square it can instead, inside its field of view, and say so
        assert scan is not None
        assert scan.request.center_tan[0] < tu
        check_scan(scan, scan.request, info)
        assert scan.request.request_id == req.request_id
        check_request(info, scan.request)
        if rig[1].expected_means is not None:
            got = np.asarray(scan.subframes, dtype=np.float64).mean(axis=(2, 3)) / info.sample_type.full_scale
            np.testing.assert_allclose(got, rig[1].expected_means(scan.request), atol=rig[1].mean_tolerance)
    for bad in (ScanRequest(11, (0.0, 0.0), -0.1, grid=info.grid, samples=info.samples),
                ScanRequest(12, (math.nan, 0.0), 0.1, grid=info.grid, samples=info.samples),
                ScanRequest(13, (0.0, 0.0), 0.1, grid=(0, 3), samples=info.samples)):
        with pytest.raises(ScanRequestError):
            driver.scan(bad, rig[1].timeout_s)


def test_close_is_idempotent_and_reopen_works(rig: tuple[str, ContractRig]) -> None:
    name, r = rig
    d = registry.create(name, r.options)
    d.open()
    d.open()  # opening twice is harmless
    info = d.describe()
    d.close()
    d.close()
    with pytest.raises(CameraError):
        d.scan(nominal_request(info), r.timeout_s)
    d.open()
    try:
        req = nominal_request(d.describe(), request_id=12)
        check_scan(d.scan(req, r.timeout_s), req, d.describe())
    finally:
        d.close()


def test_stalled_device_times_out_with_none(driver: CameraDriver, rig: tuple[str, ContractRig]) -> None:
    r = rig[1]
    if r.stall is None:
        pytest.skip(f"camera driver {rig[0]}: its rig cannot stall the device")
    info = driver.describe()
    with r.stall():
        t0 = time.monotonic()
        scan = driver.scan(nominal_request(info, request_id=13), 0.3)
        elapsed = time.monotonic() - t0
    assert scan is None
    assert elapsed < 1.5, f"scan() took {elapsed:.2f} s with a 0.3 s timeout"
    # the device answers again afterwards
    deadline = time.monotonic() + 10.0
    while True:
        req = nominal_request(info, request_id=14, t_us=9_000_000)
        got = driver.scan(req, r.timeout_s)
        if got is not None or time.monotonic() > deadline:
            break
    check_scan(got, req, info)
