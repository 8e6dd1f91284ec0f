"""Gimbal: rate limit, angle limits, locking, and the camera attitude it gives."""

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import NADIR_NORTH_UP_MATRIX, quat_from_euler, quat_to_matrix
from avgs_fsw.errors import ParamError
from sim_bridge.camera import GimbalCommand, GimbalParams, GimbalState, camera_attitude, step_gimbal
from sim_bridge.errors import SimError

IDENTITY = (1.0, 0.0, 0.0, 0.0)


def test_slew_is_rate_limited_and_stops_at_the_target() -> None:
    p = GimbalParams(max_rate_dps=60.0)
    cmd = GimbalCommand(math.radians(45.0), math.radians(-20.0))
    s = step_gimbal(GimbalState(), 0.5, cmd, p)
    assert math.degrees(s.pitch_rad) == pytest.approx(30.0)
    assert math.degrees(s.yaw_rad) == pytest.approx(-20.0)  # within one step: reached
    assert math.degrees(s.pitch_rate_rps) == pytest.approx(60.0)
    for _ in range(10):
        s = step_gimbal(s, 0.1, cmd, p)
    assert math.degrees(s.pitch_rad) == pytest.approx(45.0)
    assert s.pitch_rate_rps == pytest.approx(0.0)


def test_targets_are_clipped_to_the_angle_limits_and_none_holds() -> None:
    p = GimbalParams(max_rate_dps=1000.0, pitch_max_deg=80.0)
    s = step_gimbal(GimbalState(), 1.0, GimbalCommand(math.radians(120.0), 0.0), p)
    assert math.degrees(s.pitch_rad) == pytest.approx(80.0)
    assert step_gimbal(s, 1.0, None, p).pitch_rad == pytest.approx(s.pitch_rad)


def test_locked_gimbal_ignores_commands() -> None:
    p = GimbalParams(locked=True)
    s = step_gimbal(GimbalState(0.3, 0.2), 1.0, GimbalCommand(1.0, 1.0), p)
    assert (s.pitch_rad, s.yaw_rad) == (0.0, 0.0)
    q = camera_attitude(IDENTITY, GimbalState(0.5, 0.5), p)
    np.testing.assert_allclose(quat_to_matrix(q), NADIR_NORTH_UP_MATRIX, atol=1e-12)


def test_neutral_camera_looks_down_with_image_up_forward() -> None:
    m = quat_to_matrix(camera_attitude(IDENTITY, GimbalState(), GimbalParams()))
    np.testing.assert_allclose(m, NADIR_NORTH_UP_MATRIX, atol=1e-12)
    # Body facing east: image up (-camera y) is east, the boresight still down.
    m = quat_to_matrix(camera_attitude(quat_from_euler(0.0, 0.0, math.radians(90.0)), GimbalState(),
                                       GimbalParams()))
    np.testing.assert_allclose(-m[:, 1], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m[:, 2], [0.0, 0.0, 1.0], atol=1e-12)


def test_pitch_swings_the_boresight_forward_and_yaw_turns_it_right() -> None:
    p = GimbalParams()
    m = quat_to_matrix(camera_attitude(IDENTITY, GimbalState(math.radians(90.0), 0.0), p))
    np.testing.assert_allclose(m[:, 2], [1.0, 0.0, 0.0], atol=1e-12)  # looking forward
    np.testing.assert_allclose(m[:, 1], [0.0, 0.0, 1.0], atol=1e-12)  # image down = down
    m = quat_to_matrix(camera_attitude(IDENTITY, GimbalState(math.radians(30.0), math.radians(90.0)), p))
    np.testing.assert_allclose(m[:, 2], [0.0, 0.5, math.sqrt(3) / 2], atol=1e-12)
    # A pitched-up body (nose up 10 deg) tilts a neutral camera's boresight forward by 10 deg.
    m = quat_to_matrix(camera_attitude(quat_from_euler(0.0, math.radians(10.0), 0.0), GimbalState(), p))
    np.testing.assert_allclose(m[:, 2], [math.sin(math.radians(10)), 0.0, math.cos(math.radians(10))],
                               atol=1e-12)


def test_bad_limits_and_steps_are_refused() -> None:
    with pytest.raises(ParamError, match="pitch_min_deg"):
        GimbalParams(pitch_min_deg=10.0, pitch_max_deg=5.0)
    with pytest.raises(ParamError, match="max_rate_dps"):
        GimbalParams(max_rate_dps=-1.0)
    with pytest.raises(SimError, match="dt_s"):
        step_gimbal(GimbalState(), -1.0, None, GimbalParams())
