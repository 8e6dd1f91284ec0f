"""Rotation conventions shared by the whole project."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from avgs_fsw.core.rotation import (
    NADIR_NORTH_UP_Q,
    matrix_to_quat,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_euler,
    quat_multiply,
    quat_to_euler,
    quat_to_matrix,
    rotate,
)

angles = st.floats(min_value=-1.5, max_value=1.5, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(angles, angles, angles)
def test_euler_round_trip(roll: float, pitch: float, yaw: float) -> None:
    r, p, y = quat_to_euler(quat_from_euler(roll, pitch, yaw))
    assert math.isclose(r, roll, abs_tol=1e-9)
    assert math.isclose(p, pitch, abs_tol=1e-9)
    assert math.isclose(y, yaw, abs_tol=1e-9)


@settings(max_examples=100, deadline=None)
@given(angles, angles, angles)
def test_matrix_round_trip_and_orthonormal(roll: float, pitch: float, yaw: float) -> None:
    q = quat_from_euler(roll, pitch, yaw)
    m = quat_to_matrix(q)
    assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.allclose(quat_to_matrix(matrix_to_quat(m)), m, atol=1e-12)


def test_yaw_turns_body_forward_toward_east() -> None:
    q = quat_from_euler(0.0, 0.0, math.pi / 2)
    assert np.allclose(rotate(q, [1, 0, 0]), [0, 1, 0], atol=1e-12)


def test_composition_order() -> None:
    a = quat_from_axis_angle([0, 0, 1], math.pi / 2)
    b = quat_from_axis_angle([1, 0, 0], math.pi / 2)
    v = np.array([0.0, 1.0, 0.0])
    assert np.allclose(rotate(quat_multiply(a, b), v), rotate(a, rotate(b, v)), atol=1e-12)
    assert np.allclose(rotate(quat_multiply(a, quat_conjugate(a)), v), v, atol=1e-12)


def test_nadir_camera_axes() -> None:
    assert np.allclose(rotate(NADIR_NORTH_UP_Q, [1, 0, 0]), [0, 1, 0], atol=1e-12)  # right = east
    assert np.allclose(rotate(NADIR_NORTH_UP_Q, [0, 1, 0]), [-1, 0, 0], atol=1e-12)  # down = south
    assert np.allclose(rotate(NADIR_NORTH_UP_Q, [0, 0, 1]), [0, 0, 1], atol=1e-12)  # boresight = down
