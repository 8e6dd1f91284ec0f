"""Scan geometry: subframe footprints on a level surface and the anchoring rule."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avgs_fsw.core.geometry import (
    CameraPose,
    anchored_request,
    centered_request,
    footprint_centers,
    footprints,
    ground_to_tan,
    half_width_tan_for,
    ray_to_ground,
    subframe_centers_tan,
    subframe_corners_tan,
    subframe_ground_center,
)
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q, quat_from_euler, quat_multiply
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.errors import InputError

GROUND_Z = 0.0


def nadir(alt_m: float, north_m: float = 0.0, east_m: float = 0.0) -> CameraPose:
    return CameraPose((north_m, east_m, GROUND_Z - alt_m), NADIR_NORTH_UP_Q)


def tilted(alt_m: float, roll: float, pitch: float, yaw: float,
           north_m: float = 0.0, east_m: float = 0.0) -> CameraPose:
    q = quat_multiply(quat_from_euler(roll, pitch, yaw), NADIR_NORTH_UP_Q)
    return CameraPose((north_m, east_m, GROUND_Z - alt_m), q)


def test_tan_plane_layout_rows_top_to_bottom_cols_left_to_right() -> None:
    req = ScanRequest(request_id=1, center_tan=(0.1, -0.2), half_width_tan=0.3)
    c = subframe_centers_tan(req)
    assert c.shape == (3, 3, 2)
    np.testing.assert_allclose(c[1, 1], (0.1, -0.2), atol=1e-12)
    np.testing.assert_allclose(c[0, 2], (0.1 + 0.2, -0.2 - 0.2), atol=1e-12)  # upper right: +u, -v
    np.testing.assert_allclose(c[2, 0], (0.1 - 0.2, -0.2 + 0.2), atol=1e-12)
    k = subframe_corners_tan(req)
    assert k.shape == (3, 3, 4, 2)
    np.testing.assert_allclose(k[0, 0, 0], (0.1 - 0.3, -0.2 - 0.3), atol=1e-12)  # top-left of the scan
    np.testing.assert_allclose(k[2, 2, 2], (0.1 + 0.3, -0.2 + 0.3), atol=1e-12)  # bottom-right
    np.testing.assert_allclose(k.mean(axis=2), c, atol=1e-12)
    # Neighbouring subframes share edges.
    np.testing.assert_allclose(k[0, 0, 1], k[0, 1, 0], atol=1e-12)


def test_rectangular_grid_layout() -> None:
    req = ScanRequest(request_id=1, center_tan=(0.0, 0.0), half_width_tan=0.4, grid=(2, 4))
    c = subframe_centers_tan(req)
    assert c.shape == (2, 4, 2)
    np.testing.assert_allclose(c[0, :, 0], [-0.3, -0.1, 0.1, 0.3])
    np.testing.assert_allclose(c[:, 0, 1], [-0.2, 0.2])


def test_half_width_tan() -> None:
    assert half_width_tan_for(90.0) == pytest.approx(1.0)
    assert half_width_tan_for(20.0) == pytest.approx(math.tan(math.radians(10.0)))
    for bad in (0.0, 180.0, -5.0, math.nan):
        with pytest.raises(InputError):
            half_width_tan_for(bad)


def test_nadir_footprints_are_squares_with_north_up_and_east_right() -> None:
    alt = 200.0
    h = half_width_tan_for(20.0)
    req = ScanRequest(request_id=1, center_tan=(0.0, 0.0), half_width_tan=h)
    pose = nadir(alt, north_m=50.0, east_m=-20.0)
    fp = footprints(pose, req, GROUND_Z)
    centres = footprint_centers(pose, req, GROUND_Z)
    side = 2.0 * h * alt / 3.0
    np.testing.assert_allclose(centres[1, 1], (50.0, -20.0), atol=1e-9)
    np.testing.assert_allclose(centres[0, 2], (50.0 + side, -20.0 + side), atol=1e-9)  # NE
    np.testing.assert_allclose(centres[2, 0], (50.0 - side, -20.0 - side), atol=1e-9)  # SW
    # Top-left corner of the upper-left subframe is the north-west corner of the scan.
    np.testing.assert_allclose(fp[0, 0, 0], (50.0 + 1.5 * side, -20.0 - 1.5 * side), atol=1e-9)
    edges = np.linalg.norm(np.roll(fp, -1, axis=2) - fp, axis=-1)
    np.testing.assert_allclose(edges, side, rtol=1e-12)


def test_ground_level_is_respected() -> None:
    pose = CameraPose((0.0, 0.0, -300.0), NADIR_NORTH_UP_Q)
    assert ray_to_ground(pose, 0.1, 0.0, -100.0) == pytest.approx((0.0, 0.1 * 200.0))
    assert ray_to_ground(pose, 0.1, 0.0, 0.0) == pytest.approx((0.0, 0.1 * 300.0))


tilts = st.floats(min_value=-0.6, max_value=0.6, allow_nan=False)
tans = st.floats(min_value=-0.4, max_value=0.4, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(roll=tilts, pitch=tilts, yaw=st.floats(-math.pi, math.pi), u=tans, v=tans,
       alt=st.floats(15.0, 1000.0), ground=st.floats(-50.0, 50.0))
def test_ray_to_ground_and_back_with_tilted_poses(roll: float, pitch: float, yaw: float,
                                                  u: float, v: float, alt: float,
                                                  ground: float) -> None:
    pose = CameraPose((12.0, -7.0, ground - alt), quat_multiply(quat_from_euler(roll, pitch, yaw),
                                                                NADIR_NORTH_UP_Q))
    ne = ray_to_ground(pose, u, v, ground)
    assert ne is not None
    back = ground_to_tan(pose, ne[0], ne[1], ground)
    assert back is not None
    assert back == pytest.approx((u, v), abs=1e-9)
    # The point is on the ray: its direction from the camera is parallel to R (u, v, 1).
    d = pose.matrix() @ np.array([u, v, 1.0])
    w = np.array([ne[0], ne[1], ground]) - np.array(pose.pos_ned_m)
    np.testing.assert_allclose(np.cross(d, w), 0.0, atol=1e-6 * np.linalg.norm(w))


def test_rays_that_miss_the_ground() -> None:
    # Camera looking at the horizon (pitched up 90 deg from nadir): the boresight is level.
    level = tilted(100.0, 0.0, math.pi / 2, 0.0)
    assert ray_to_ground(level, 0.0, 0.0, GROUND_Z) is None
    assert ray_to_ground(level, 0.0, -0.3, GROUND_Z) is None  # above the horizon
    assert ray_to_ground(level, 0.0, 0.3, GROUND_Z) is not None  # below it
    # A ground point behind the camera has no image.
    assert ground_to_tan(level, -50.0, 0.0, GROUND_Z) is None
    # Footprints mark missing corners with NaN.
    req = ScanRequest(request_id=1, center_tan=(0.0, 0.0), half_width_tan=0.3)
    fp = footprints(level, req, GROUND_Z)
    assert np.isnan(fp[0]).all() and np.isfinite(fp[2]).all()
    assert subframe_ground_center(level, req, (0, 1), GROUND_Z) is None
    assert subframe_ground_center(level, req, (2, 1), GROUND_Z) is not None


def test_centered_request_puts_the_scan_centre_on_the_target_with_a_tilted_camera() -> None:
    pose = tilted(700.0, 0.2, -0.3, 1.1, north_m=30.0, east_m=40.0)
    target = (-60.0, 150.0)
    req = centered_request(pose, target, GROUND_Z, half_width_tan_for(15.0), request_id=4,
                           t_request_us=123)
    assert req.request_id == 4 and req.t_request_us == 123 and req.grid == (3, 3)
    assert req.samples == (100, 100)
    np.testing.assert_allclose(footprint_centers(pose, req, GROUND_Z)[1, 1], target, atol=1e-6)


def test_anchoring_two_upper_right_choices_keep_the_upper_right_centre_fixed() -> None:
    """The paper's Fig. 8: two decisions for the upper-right subframe as the lander descends."""
    h = half_width_tan_for(20.0)
    ur = (0, 2)
    pip = (0.0, 0.0)
    # Scan 1 at 1000 m, centred on the predicted impact point.
    pose1 = nadir(1000.0)
    req1 = centered_request(pose1, pip, GROUND_Z, h, request_id=1)
    c1 = footprint_centers(pose1, req1, GROUND_Z)
    anchor = (float(c1[ur][0]), float(c1[ur][1]))
    assert anchor[0] > 0 and anchor[1] > 0  # upper right = north-east

    # Scan 2 at 800 m, the lander having drifted and tilted a little while steering.
    pose2 = tilted(800.0, 0.05, -0.04, 0.0, north_m=10.0, east_m=15.0)
    req2 = anchored_request(pose2, ur, anchor, GROUND_Z, h, request_id=2)
    c2 = footprint_centers(pose2, req2, GROUND_Z)
    np.testing.assert_allclose(c2[ur], anchor, atol=1e-6)
    # Second upper-right choice: its centre is the same point, so scan 3 keeps it again.
    anchor2 = subframe_ground_center(pose2, req2, ur, GROUND_Z)
    assert anchor2 is not None
    pose3 = nadir(600.0, north_m=25.0, east_m=30.0)
    req3 = anchored_request(pose3, ur, anchor2, GROUND_Z, h, request_id=3)
    c3 = footprint_centers(pose3, req3, GROUND_Z)
    np.testing.assert_allclose(c3[ur], anchor, atol=1e-6)

    # The scans shrink on the ground and their centres close in on the fixed subframe.
    def side(pose: CameraPose, req: ScanRequest) -> float:
        fp = footprints(pose, req, GROUND_Z)
        return float(np.linalg.norm(fp[0, 0, 0] - fp[0, 2, 1]))

    assert side(pose1, req1) > side(pose2, req2) > side(pose3, req3)
    gaps = [float(np.linalg.norm(c[1, 1] - np.array(anchor))) for c in (c1, c2, c3)]
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] == pytest.approx(gaps[0] * 600.0 / 1000.0, rel=1e-9)  # nadir: scales with altitude


def test_anchored_request_tan_centre_is_anchor_minus_offset() -> None:
    pose = nadir(500.0)
    h = 0.15
    req = anchored_request(pose, (2, 1), (-40.0, 5.0), GROUND_Z, h, request_id=9,
                           grid=(3, 3), samples=(50, 60), t_request_us=7)
    u_a, v_a = 5.0 / 500.0, 40.0 / 500.0  # east -> +u, south -> +v
    assert req.center_tan == pytest.approx((u_a - 0.0, v_a - 0.1))
    assert req.samples == (50, 60) and req.t_request_us == 7 and req.half_width_tan == h


@pytest.mark.parametrize(
    "kwargs",
    [
        {"chosen": (3, 0)},
        {"chosen": (0, -1)},
        {"half_width_tan": 0.0},
        {"anchor_ne_m": (0.0, 0.0), "pose": tilted(100.0, 0.0, math.pi / 2, 0.0)},  # behind/level
        {"samples": (0, 100)},
    ],
)
def test_anchored_request_rejects_bad_inputs(kwargs: dict[str, object]) -> None:
    args: dict[str, object] = {"pose": nadir(100.0), "chosen": (0, 0), "anchor_ne_m": (1.0, 1.0),
                               "ground_z_ned_m": GROUND_Z, "half_width_tan": 0.2, "request_id": 1}
    args.update(kwargs)
    with pytest.raises(InputError):
        anchored_request(**args)  # type: ignore[arg-type]


def test_pose_is_checked() -> None:
    with pytest.raises(InputError):
        CameraPose((0.0, 0.0, -1.0), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(InputError):
        CameraPose((0.0, math.nan, -1.0), NADIR_NORTH_UP_Q)
