"""The total field of view limits where a scan can be placed: clipped or refused, with a reason."""

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.errors import ParamError
from sim_bridge.camera import (
    CameraParams,
    RadianceMap,
    ScanRefused,
    place_scan,
    sample_tan_axes,
    take_scan,
)
from sim_bridge.surface.model import Surface

T30 = math.tan(math.radians(30.0))


def test_a_scan_inside_the_tfv_is_taken_as_asked() -> None:
    req = ScanRequest(1, (0.2, -0.1), 0.3)
    placed = place_scan(req, CameraParams())
    assert placed.request == req and not placed.clipped and placed.reason is None


def test_square_tfv_clips_by_moving_then_shrinking() -> None:
    p = CameraParams(tfv_full_deg=60.0)
    placed = place_scan(ScanRequest(1, (0.5, 0.0), 0.2), p)
    assert placed.clipped and "outside the square TFV" in (placed.reason or "")
    assert placed.request.half_width_tan == pytest.approx(0.2)
    assert placed.request.center_tan[0] == pytest.approx(T30 - 0.2)
    assert placed.request.center_tan[1] == 0.0
    placed = place_scan(ScanRequest(1, (0.1, 0.1), 0.9), p)
    assert placed.request.half_width_tan == pytest.approx(T30)
    assert placed.request.center_tan == pytest.approx((0.0, 0.0))


def test_circular_tfv_keeps_every_corner_inside() -> None:
    p = CameraParams(tfv_shape="circle")
    for center, hw in (((0.35, 0.35), 0.1), ((-0.55, 0.1), 0.05), ((0.0, 0.0), 0.5)):
        placement = place_scan(ScanRequest(1, center, hw), p)
        assert placement.clipped
        placed = placement.request
        cu, cv = placed.center_tan
        corner = math.hypot(abs(cu) + placed.half_width_tan, abs(cv) + placed.half_width_tan)
        assert corner <= T30 + 1e-9
        assert corner == pytest.approx(T30, rel=1e-6)  # moved no further than needed
        if center != (0.0, 0.0):  # moved towards the boresight along the same direction
            assert math.atan2(cv, cu) == pytest.approx(math.atan2(center[1], center[0]))


def test_refuse_policy_and_bad_requests_give_a_reason() -> None:
    with pytest.raises(ScanRefused, match="outside the square TFV of 60 deg"):
        place_scan(ScanRequest(4, (0.5, 0.0), 0.2), CameraParams(tfv_policy="refuse"))
    with pytest.raises(ScanRefused, match="half_width_tan"):
        place_scan(ScanRequest(4, (0.0, 0.0), 0.0), CameraParams())
    with pytest.raises(ScanRefused, match="max_scan_samples"):
        place_scan(ScanRequest(4, (0.0, 0.0), 0.1, samples=(1000, 1000)), CameraParams())
    with pytest.raises(ScanRefused, match="positive"):
        place_scan(ScanRequest(4, (0.0, 0.0), 0.1, grid=(0, 3)), CameraParams())
    with pytest.raises(ParamError, match="tfv_policy"):
        CameraParams(tfv_policy="ignore")


def test_sample_centres_tile_the_scanned_square() -> None:
    u, v = sample_tan_axes(ScanRequest(1, (0.1, -0.2), 0.3, grid=(3, 2), samples=(10, 25)))
    assert u.size == 50 and v.size == 30
    np.testing.assert_allclose(np.diff(u), 0.6 / 50)
    np.testing.assert_allclose(np.diff(v), 0.6 / 30)
    assert u[0] - 0.3 / 50 == pytest.approx(0.1 - 0.3) and v[-1] + 0.3 / 30 == pytest.approx(-0.2 + 0.3)


def test_a_clipped_scan_reports_what_it_took() -> None:
    s = Surface(np.zeros((100, 100), np.float32), np.ones((100, 100), np.float32), 1.0)
    scene = RadianceMap.build(s, np.full((100, 100), 0.5, np.float32))
    req = ScanRequest(3, (0.7, 0.0), 0.1, grid=(1, 1), samples=(10, 10))
    scan = take_scan(req, (50.0, 50.0, -50.0), NADIR_NORTH_UP_Q, scene, CameraParams(), np.random.default_rng(0),
                     frame_counter=1, t_exposure_us=0)
    assert scan.extra["clipped"] == 1.0 and scan.extra["requested_center_u"] == 0.7
    assert scan.request.request_id == 3
    assert scan.request.center_tan[0] == pytest.approx(T30 - 0.1)
