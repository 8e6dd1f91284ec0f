"""Navigation outputs of the simulated lander: what its sensors would tell the flight software.

Position, velocity and attitude come from the true state with white Gaussian
noise; the radar altitude is the height of the footpad level above the ground
under the vehicle, with an absolute and a proportional noise. All noise is
drawn from the seeded Generator passed in; with the default zero noise the
outputs are the truth and no generator is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from avgs_fsw.core.rotation import quat_from_axis_angle, quat_multiply, quat_normalize
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.params import param
from sim_bridge.errors import SimError
from sim_bridge.lander.dynamics import HeightFn, LanderState, radar_altitude_m
from sim_bridge.lander.params import LanderParams


@dataclass(frozen=True, slots=True)
class NavParams:
    """Noise of each navigation output (one standard deviation); zero is the truth."""

    position_sigma_m: float = param(0.0, unit="m", min=0.0, max=1000.0,
                                    doc="noise on each position component")
    velocity_sigma_mps: float = param(0.0, unit="m/s", min=0.0, max=100.0,
                                      doc="noise on each velocity component (Doppler radar)")
    attitude_sigma_deg: float = param(0.0, unit="deg", min=0.0, max=30.0,
                                      doc="noise on each attitude axis (small body rotations)")
    radar_sigma_m: float = param(0.0, unit="m", min=0.0, max=100.0,
                                 doc="absolute noise of the radar altitude")
    radar_sigma_fraction: float = param(0.0, unit="", min=0.0, max=0.5,
                                        doc="noise of the radar altitude as a fraction of it")

    @property
    def noiseless(self) -> bool:
        return (self.position_sigma_m == 0.0 and self.velocity_sigma_mps == 0.0
                and self.attitude_sigma_deg == 0.0 and self.radar_sigma_m == 0.0
                and self.radar_sigma_fraction == 0.0)


@dataclass(frozen=True, slots=True)
class NavSolution:
    """One navigation output of the lander at vehicle time `t_us` (local NED)."""

    t_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    omega_body_rps: tuple[float, float, float]
    alt_agl_m: float
    """Radar altitude: footpad level above the ground under the vehicle."""
    landed: bool


def navigate(state: LanderState, params: LanderParams, height_at: HeightFn,
             nav: NavParams | None = None, rng: np.random.Generator | None = None) -> NavSolution:
    """The navigation output for `state`; noise from `rng` as `nav` says (a fixed number of draws)."""
    nav = nav if nav is not None else NavParams()
    alt = max(radar_altitude_m(state, params, height_at), 0.0) if not state.landed else 0.0
    pos, vel, q = state.pos_ned_m, state.vel_ned_mps, state.q_wxyz
    if not nav.noiseless:
        if rng is None:
            raise SimError("navigate: noisy navigation needs a random Generator")
        n = rng.standard_normal(10)
        sp, sv = nav.position_sigma_m, nav.velocity_sigma_mps
        pos = (pos[0] + sp * float(n[0]), pos[1] + sp * float(n[1]), pos[2] + sp * float(n[2]))
        vel = (vel[0] + sv * float(n[3]), vel[1] + sv * float(n[4]), vel[2] + sv * float(n[5]))
        sa = math.radians(nav.attitude_sigma_deg)
        rot = (sa * float(n[6]), sa * float(n[7]), sa * float(n[8]))
        angle = math.sqrt(rot[0] ** 2 + rot[1] ** 2 + rot[2] ** 2)
        if angle > 0.0:
            q = quat_normalize(quat_multiply(q, quat_from_axis_angle(rot, angle)))
        sr = math.hypot(nav.radar_sigma_m, nav.radar_sigma_fraction * alt)
        alt = max(alt + sr * float(n[9]), 0.0)
    return NavSolution(t_us=state.t_us, pos_ned_m=pos, vel_ned_mps=vel, q_wxyz=q,
                       omega_body_rps=state.omega_body_rps, alt_agl_m=alt, landed=state.landed)


def to_vehicle_state(sol: NavSolution) -> VehicleState:
    """The navigation output as the flight software's VehicleState."""
    return VehicleState(t_us=sol.t_us, pos_ned_m=sol.pos_ned_m, vel_ned_mps=sol.vel_ned_mps,
                        att_q_wxyz=sol.q_wxyz, alt_agl_m=sol.alt_agl_m, landed=sol.landed)
