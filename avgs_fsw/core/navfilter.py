"""A complementary filter on the navigation position: carried on by the velocity, pulled to each fix.

The navigation outputs come at tens of hertz, each position with its own
error; the velocity (a Doppler radar's) is far more precise. The guidance maps
a scan to the ground with the position at the exposure and predicts the
impact point with the position at the decision, two different fixes, so the
site it steers to is off by both errors (about 0.7 m per axis for the 0.5 m
of `paper-lab`'s navigation). Carrying the estimate on by the measured
velocity between fixes and pulling it toward each fix by the fraction
dt / tau averages the fixes over about `tau_s` without lagging a manoeuvre:
the velocity says where the vehicle went.

Error of the estimate, for white fix noise sigma_p and velocity noise sigma_v
at fix interval dt, alpha = dt / tau: about sqrt((alpha^2 sigma_p^2 +
dt^2 sigma_v^2) / (2 alpha)); for 0.5 m and 0.05 m/s at 20 Hz and tau = 2 s,
0.06 m. A bias in the velocity turns into a position offset of tau times
it, so tau stays a few seconds.

Pure apart from its own estimate: `update` takes a fix and returns the
estimate at its time. A fix older than the last (a reset of the vehicle's
clock, a message out of order) or one after a gap longer than `max_gap_s`
starts the estimate again from that fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from avgs_fsw.errors import InputError

Vec3 = tuple[float, float, float]

_US = 1_000_000


@dataclass(slots=True)
class PositionFilter:
    """Position estimate from fixes and velocities (NED, metres and m/s, vehicle time in us)."""

    tau_s: float
    max_gap_s: float = 1.0
    _t_us: int | None = field(default=None, init=False)
    _pos: Vec3 = field(default=(0.0, 0.0, 0.0), init=False)
    _vel: Vec3 = field(default=(0.0, 0.0, 0.0), init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tau_s) and self.tau_s > 0.0):
            raise InputError(f"position filter time constant {self.tau_s} s: need a positive, finite time")
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0.0):
            raise InputError(f"position filter gap {self.max_gap_s} s: need a positive, finite time")

    def reset(self) -> None:
        """Forget the estimate: the next fix starts it."""
        self._t_us = None

    def update(self, t_us: int, pos_ned_m: Vec3, vel_ned_mps: Vec3) -> Vec3:
        """The estimate at `t_us` after the fix `pos_ned_m` with the velocity `vel_ned_mps`."""
        z = (float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
        v = (float(vel_ned_mps[0]), float(vel_ned_mps[1]), float(vel_ned_mps[2]))
        if self._t_us is not None and t_us == self._t_us:
            return self._pos  # the same fix again
        if self._t_us is None or t_us < self._t_us or (t_us - self._t_us) / _US > self.max_gap_s:
            self._t_us, self._pos, self._vel = int(t_us), z, v
            return z
        dt = (t_us - self._t_us) / _US
        alpha = min(dt / self.tau_s, 1.0)
        p, v0 = self._pos, self._vel
        # carried on with the mean of the two velocities (trapezoid), then pulled toward the fix
        est = (p[0] + 0.5 * (v0[0] + v[0]) * dt, p[1] + 0.5 * (v0[1] + v[1]) * dt, p[2] + 0.5 * (v0[2] + v[2]) * dt)
        self._pos = (est[0] + alpha * (z[0] - est[0]), est[1] + alpha * (z[1] - est[1]),
                     est[2] + alpha * (z[2] - est[2]))
        self._t_us, self._vel = int(t_us), v
        return self._pos
