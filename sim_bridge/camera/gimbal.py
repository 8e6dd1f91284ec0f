"""The camera gimbal: a yaw (outer) / pitch (inner) pair, rate limited, or locked to the body.

Frames. Body: x forward, y right, z down (upright lander: body z points at the
ground). Camera: x right, y down (image), z boresight. At gimbal zero the camera
looks along body z (down) with image up = body x (forward): camera x = body y,
camera y = -body x, camera z = body z. Yaw turns the camera about the gimbal
base z axis (positive: forward towards right); pitch then turns it about the
yawed y axis (positive: the boresight swings from nadir towards forward, as
aerospace pitch-up does). Pitch +90 deg looks forward, level, with image up = up
(the MAVLink gimbal pitch is this pitch minus 90 deg). A fixed mount rotation
(roll, pitch, yaw; body -> gimbal base) sits between body and gimbal.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from avgs_fsw.core.rotation import (
    Quat,
    matrix_to_quat,
    quat_from_euler,
    quat_multiply,
    quat_normalize,
)
from sim_bridge.camera.params import GimbalParams
from sim_bridge.errors import SimError

# Camera axes (columns) in the gimbal base frame at gimbal zero: x = base y, y = -base x, z = base z.
MOUNT_NEUTRAL_MATRIX = np.array(
    [[0.0, -1.0, 0.0],
     [1.0, 0.0, 0.0],
     [0.0, 0.0, 1.0]],
    dtype=np.float64,
)
MOUNT_NEUTRAL_Q: Quat = matrix_to_quat(MOUNT_NEUTRAL_MATRIX)


@dataclass(frozen=True, slots=True)
class GimbalState:
    """Gimbal angles and the rates at which they last moved."""

    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    pitch_rate_rps: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True, slots=True)
class GimbalCommand:
    """Target gimbal angles; the gimbal slews towards them at its rate limit."""

    pitch_rad: float
    yaw_rad: float


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def _slew(angle: float, target: float, max_step: float) -> float:
    return angle + _clamp(target - angle, -max_step, max_step)


def step_gimbal(state: GimbalState, dt_s: float, command: GimbalCommand | None,
                params: GimbalParams) -> GimbalState:
    """The gimbal after `dt_s` seconds of slewing towards `command` (None: hold).

    Targets are clipped to the angle limits; each axis moves at most
    `max_rate_dps * dt_s`. A locked gimbal stays at zero whatever it is told.
    """
    if not (dt_s >= 0.0 and math.isfinite(dt_s)):
        raise SimError(f"gimbal step dt_s must be finite and non-negative, got {dt_s}")
    if params.locked:
        return GimbalState()
    if command is None:
        target_p, target_y = state.pitch_rad, state.yaw_rad
    else:
        if not (math.isfinite(command.pitch_rad) and math.isfinite(command.yaw_rad)):
            raise SimError(f"gimbal command must be finite, got {command}")
        target_p, target_y = command.pitch_rad, command.yaw_rad
    target_p = _clamp(target_p, math.radians(params.pitch_min_deg), math.radians(params.pitch_max_deg))
    target_y = _clamp(target_y, math.radians(params.yaw_min_deg), math.radians(params.yaw_max_deg))
    max_step = math.radians(params.max_rate_dps) * dt_s
    pitch = _slew(state.pitch_rad, target_p, max_step)
    yaw = _slew(state.yaw_rad, target_y, max_step)
    if dt_s > 0.0:
        rate_p, rate_y = (pitch - state.pitch_rad) / dt_s, (yaw - state.yaw_rad) / dt_s
    else:
        rate_p, rate_y = state.pitch_rate_rps, state.yaw_rate_rps
    return GimbalState(pitch, yaw, rate_p, rate_y)


@functools.lru_cache(maxsize=16)
def _mount_q(params: GimbalParams) -> Quat:
    """The mount rotation (body -> gimbal base) of `params`."""
    return quat_from_euler(math.radians(params.mount_roll_deg), math.radians(params.mount_pitch_deg),
                           math.radians(params.mount_yaw_deg))


def _about_y(angle_rad: float) -> Quat:
    """`quat_from_axis_angle((0.0, 1.0, 0.0), angle_rad)` on plain floats (the axis is unit already)."""
    s = math.sin(angle_rad / 2)
    return quat_normalize((math.cos(angle_rad / 2), 0.0 * s, 1.0 * s, 0.0 * s))


def _about_z(angle_rad: float) -> Quat:
    """`quat_from_axis_angle((0.0, 0.0, 1.0), angle_rad)` on plain floats (the axis is unit already)."""
    s = math.sin(angle_rad / 2)
    return quat_normalize((math.cos(angle_rad / 2), 0.0 * s, 0.0 * s, 1.0 * s))


def camera_in_body_q(state: GimbalState, params: GimbalParams) -> Quat:
    """Camera-to-body quaternion: mount, then gimbal yaw, then pitch, then the neutral axes."""
    mount = _mount_q(params)
    pitch, yaw = (0.0, 0.0) if params.locked else (state.pitch_rad, state.yaw_rad)
    q_yaw = _about_z(yaw)
    q_pitch = _about_y(pitch)
    return quat_normalize(quat_multiply(quat_multiply(quat_multiply(mount, q_yaw), q_pitch), MOUNT_NEUTRAL_Q))


def camera_attitude(body_q_wxyz: Quat, state: GimbalState, params: GimbalParams) -> Quat:
    """Camera-to-NED quaternion for a body-to-NED attitude and the gimbal's state."""
    return quat_normalize(quat_multiply(body_q_wxyz, camera_in_body_q(state, params)))
