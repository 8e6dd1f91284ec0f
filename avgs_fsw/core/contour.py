"""The preprogrammed velocity-altitude descent contour and its throttle law.

Viking's terminal descent flies a gravity turn (thrust opposite the velocity)
whose speed follows a preset function of altitude. Here the contour is: hold
`top_speed_mps` high up, then a constant-deceleration branch
V(H) = sqrt(V_cv^2 + 2 a_n (H - H_cv)) down to the constant-velocity phase,
where the lander descends at `const_speed_mps` from `const_velocity_alt_m`.
Both the flight software (impact prediction) and the simulator's autopilot use
it: it is a property of the vehicle, as the real contour was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from avgs_fsw.params import param

MARS_G_MPS2 = 3.71


@dataclass(frozen=True, slots=True)
class DescentContour:
    """Parameters of the velocity-altitude contour and of the throttle law that tracks it."""

    top_speed_mps: float = param(60.0, unit="m/s", min=5.0, max=200.0,
                                 doc="speed held above the deceleration branch")
    decel_mps2: float = param(3.25, unit="m/s^2", min=0.2, max=10.0,
                              doc="constant deceleration of the lower branch")
    const_velocity_alt_m: float = param(15.0, unit="m", min=1.0, max=100.0,
                                        doc="altitude where the constant-velocity phase starts")
    const_speed_mps: float = param(2.4, unit="m/s", min=0.5, max=10.0,
                                   doc="descent speed of the constant-velocity phase")
    speed_gain_per_s: float = param(1.0, unit="1/s", min=0.05, max=20.0,
                                    doc="throttle-law gain on the speed error")
    gravity_mps2: float = param(MARS_G_MPS2, unit="m/s^2", min=0.1, max=30.0,
                                doc="local gravity")

    def reference_speed_mps(self, alt_m: float) -> float:
        """The contour speed at altitude `alt_m` above the ground."""
        h = max(alt_m - self.const_velocity_alt_m, 0.0)
        return min(self.top_speed_mps, math.sqrt(self.const_speed_mps**2 + 2.0 * self.decel_mps2 * h))

    def reference_speed_slope_per_s(self, alt_m: float) -> float:
        """dV_ref/dH at `alt_m` (per second: m/s per m); zero on the flat branches."""
        h = alt_m - self.const_velocity_alt_m
        if h <= 0.0:
            return 0.0
        v = math.sqrt(self.const_speed_mps**2 + 2.0 * self.decel_mps2 * h)
        if v >= self.top_speed_mps:
            return 0.0
        return self.decel_mps2 / v

    def thrust_accel_mps2(self, speed_mps: float, psi_rad: float, alt_m: float,
                          accel_min_mps2: float = 0.0, accel_max_mps2: float = math.inf) -> float:
        """Thrust acceleration (along -velocity) that the throttle law commands.

        Feed-forward keeps the speed on the contour as altitude falls
        (dV_ref/dt = dV_ref/dH * dH/dt with dH/dt = -V cos psi); the gain
        removes the speed error. The result is clipped to the engine limits.
        """
        g = self.gravity_mps2
        v_ref = self.reference_speed_mps(alt_m)
        dv_ref_dt = -self.reference_speed_slope_per_s(alt_m) * speed_mps * math.cos(psi_rad)
        wanted_dv_dt = dv_ref_dt - self.speed_gain_per_s * (speed_mps - v_ref)
        a_t = g * math.cos(psi_rad) - wanted_dv_dt
        return min(max(a_t, accel_min_mps2), accel_max_mps2)
