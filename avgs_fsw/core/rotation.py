"""Quaternions and rotation matrices, in one convention for the whole project.

A quaternion is (w, x, y, z), unit norm, and rotates vectors of a frame A into
frame B (for attitude: body to NED). `quat_to_matrix(q) @ v_a` gives v_b.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Quat = tuple[float, float, float, float]
Mat3 = npt.NDArray[np.float64]


def quat_normalize(q: Quat) -> Quat:
    """q scaled to unit norm (w made non-negative so each rotation has one form)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        raise ValueError("zero quaternion")
    s = 1.0 / n if w >= 0.0 else -1.0 / n
    return (w * s, x * s, y * s, z * s)


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product a*b: rotate by b first, then by a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Quat) -> Quat:
    """The inverse rotation of a unit quaternion."""
    w, x, y, z = q
    return (w, -x, -y, -z)


def quat_to_matrix(q: Quat) -> Mat3:
    """3 x 3 rotation matrix of a unit quaternion."""
    w, x, y, z = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def matrix_to_quat(m: npt.ArrayLike) -> Quat:
    """Unit quaternion of a 3 x 3 rotation matrix (Shepperd's method)."""
    r = np.asarray(m, dtype=np.float64)
    tr = float(r[0, 0] + r[1, 1] + r[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2.0
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2.0
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2.0
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    return quat_normalize((float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Body-to-NED quaternion from aerospace Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return quat_normalize((
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ))


def quat_to_euler(q: Quat) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a body-to-NED quaternion."""
    w, x, y, z = quat_normalize(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_from_axis_angle(axis: npt.ArrayLike, angle_rad: float) -> Quat:
    """Rotation by `angle_rad` about `axis` (need not be unit)."""
    a = np.asarray(axis, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    a = a / n
    s = math.sin(angle_rad / 2)
    return quat_normalize((math.cos(angle_rad / 2), float(a[0] * s), float(a[1] * s), float(a[2] * s)))


def rotate(q: Quat, v: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The vector v (in the quaternion's source frame) expressed in its target frame."""
    return quat_to_matrix(q) @ np.asarray(v, dtype=np.float64)


# Camera frame (x right, y down, z boresight) of a camera looking straight down with
# image "up" to the north: x = east, y = south, z = down. Columns are the camera axes in NED.
NADIR_NORTH_UP_MATRIX: Mat3 = np.array(
    [[0.0, -1.0, 0.0],
     [1.0, 0.0, 0.0],
     [0.0, 0.0, 1.0]],
    dtype=np.float64,
)
NADIR_NORTH_UP_Q: Quat = matrix_to_quat(NADIR_NORTH_UP_MATRIX)
