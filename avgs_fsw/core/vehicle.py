"""The vehicle state the flight software works from, as it arrives over the link.

Frame: local NED fixed to the surface (x north, y east, z down, metres), origin
on the surface datum. Attitude: unit quaternion (w, x, y, z) rotating body
vectors into NED. Times are vehicle time in microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One navigation solution of the vehicle, with the vehicle time it is valid at."""

    t_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    att_q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    alt_agl_m: float | None = None
    """Height above the ground under the vehicle (radar), when measured."""
    landed: bool = False
    gimbal_q_wxyz: tuple[float, float, float, float] | None = None
    """Camera attitude (camera frame to NED) when a gimbal reports it."""
    oldest_part_t_us: int | None = None
    """When the state is put together from several messages: the vehicle time of the oldest of them
    (an attitude or height kept from an earlier set whose new one was lost). None: all at `t_us`."""
