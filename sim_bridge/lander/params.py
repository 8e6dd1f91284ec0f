"""Parameters of the Viking terminal-descent model: vehicle, engines, attitude control, air, wind.

Values with a source are the Viking facts of the reference notes; the rest are
engineering assumptions, marked so in their doc text. The descent contour's
numbers are the calibrated ones (see docs/simulator.md): with them an unguided
descent from the nominal ignition state takes about 40 s and uses about the
paper's 57.4 kg of propellant.
"""

from __future__ import annotations

from dataclasses import dataclass

from avgs_fsw.core.contour import MARS_G_MPS2, DescentContour
from avgs_fsw.errors import ParamError
from avgs_fsw.params import param

G0_MPS2 = 9.80665
"""Standard gravity, for the specific impulse."""

CALIBRATED_CONTOUR = DescentContour()
"""The velocity-altitude contour the simulated autopilot flies by default: DescentContour's own
defaults are the calibrated values (40 s, 57.4 kg from ignition), shared with the flight software."""


@dataclass(frozen=True, slots=True)
class WindParams:
    """Steady wind plus gusts as a first-order Gauss-Markov process (NED, m/s)."""

    steady_ne_mps: tuple[float, float] = param((0.0, 0.0), unit="m/s", min=-60.0, max=60.0,
                                               doc="steady wind toward north and east")
    gust_sigma_mps: float = param(2.0, unit="m/s", min=0.0, max=30.0,
                                  doc="standard deviation of each horizontal gust component")
    gust_sigma_vertical_mps: float = param(0.5, unit="m/s", min=0.0, max=10.0,
                                           doc="standard deviation of the vertical gust")
    gust_time_constant_s: float = param(10.0, unit="s", min=0.1, max=1000.0,
                                        doc="correlation time of the gusts")


@dataclass(frozen=True, slots=True)
class InitialConditions:
    """Where and how the terminal descent starts (engine ignition by default)."""

    alt_m: float = param(1500.0, unit="m", min=1.0, max=5000.0,
                         doc="radar altitude at the start (footpads above the ground)")
    speed_mps: float = param(60.0, unit="m/s", min=0.0, max=200.0,
                             doc="speed over the ground at the start")
    flight_path_angle_deg: float = param(20.0, unit="deg", min=0.0, max=80.0,
                                         doc="angle of the velocity from the downward vertical")
    heading_deg: float = param(0.0, unit="deg", min=-360.0, max=360.0,
                               doc="direction of the horizontal motion, clockwise from north")
    north_m: float = param(0.0, unit="m", doc="start position north")
    east_m: float = param(0.0, unit="m", doc="start position east")


@dataclass(frozen=True, slots=True)
class LanderParams:
    """The Viking lander in terminal descent, its autopilot and its air."""

    # Mass and propulsion.
    dry_mass_kg: float = param(576.0, unit="kg", min=1.0, max=10000.0,
                               doc="mass without terminal-descent propellant (NASM: 576 kg unfuelled)")
    propellant_kg: float = param(85.0, unit="kg", min=0.0, max=1000.0,
                                 doc="hydrazine at ignition (Viking fact sheet: 85 kg)")
    isp_s: float = param(225.0, unit="s", min=100.0, max=400.0,
                         doc="specific impulse (assumption, 220-230 s)")
    engine_min_thrust_n: float = param(400.0, unit="N", min=0.0, max=10000.0,
                                       doc="least thrust of one engine (J. Spacecr. Rockets 14(1))")
    engine_max_thrust_n: float = param(2838.0, unit="N", min=1.0, max=20000.0,
                                       doc="greatest thrust of one engine")
    engine_radius_m: float = param(0.75, unit="m", min=0.05, max=5.0,
                                   doc="distance of each engine from the roll axis (assumption)")
    engine_time_constant_s: float = param(0.05, unit="s", min=0.0, max=2.0,
                                          doc="first-order lag of the throttle valves (assumption; 0: instant)")
    # Rigid body and attitude control.
    inertia_kgm2: tuple[float, float, float] = param((400.0, 400.0, 550.0), unit="kg m^2",
                                                     min=1.0, max=1e6,
                                                     doc="principal inertia about body x, y, z (assumption)")
    max_rate_dps: float = param(20.0, unit="deg/s", min=0.5, max=180.0,
                                doc="pitch/yaw rate limit of the attitude controller")
    max_angular_accel_dps2: float = param(30.0, unit="deg/s^2", min=0.5, max=1000.0,
                                          doc="pitch/yaw angular acceleration limit")
    attitude_gain_per_s: float = param(2.0, unit="1/s", min=0.1, max=50.0,
                                       doc="rate commanded per radian of thrust-direction error")
    rate_time_constant_s: float = param(0.2, unit="s", min=0.005, max=5.0,
                                        doc="time constant of the body-rate loop")
    rcs_max_torque_nm: float = param(60.0, unit="N m", min=0.0, max=10000.0,
                                     doc="roll-control thruster torque that holds the roll rate at zero")
    max_tilt_deg: float = param(45.0, unit="deg", min=0.0, max=89.0,
                                doc="largest angle of the commanded thrust from the vertical")
    # Autopilot.
    contour: DescentContour = param(CALIBRATED_CONTOUR, doc="velocity-altitude contour and throttle law")
    bias_time_constant_s: float = param(1.5, unit="s", min=0.5, max=60.0,
                                        doc="how fast the applied bias follows the command (under ~1 s it fights the attitude loop)")
    bias_envelope_per_s: float = param(0.1, unit="1/s", min=0.0, max=10.0,
                                       doc="bias accepted per metre above the constant-velocity altitude")
    bias_max_accel_mps2: float = param(2.0, unit="m/s^2", min=0.0, max=20.0,
                                       doc="horizontal acceleration spent at most on a bias change")
    constant_velocity_gain_per_s: float = param(1.0, unit="1/s", min=0.05, max=20.0,
                                                doc="velocity gain of the constant-velocity phase")
    # Geometry.
    pad_radius_m: float = param(1.28, unit="m", min=0.1, max=10.0,
                                doc="circumradius of the footpad triangle (2.21 m sides)")
    pad_below_cg_m: float = param(0.8, unit="m", min=0.0, max=10.0,
                                  doc="footpad soles below the centre of mass along body z (assumption)")
    # Air.
    gravity_mps2: float = param(MARS_G_MPS2, unit="m/s^2", min=0.1, max=30.0, doc="local gravity")
    drag_area_m2: float = param(4.0, unit="m^2", min=0.0, max=100.0,
                                doc="drag coefficient times reference area, Cd*A (assumption)")
    air_density_kgm3: float = param(0.019, unit="kg/m^3", min=0.0, max=2.0,
                                    doc="air density at the datum (Mars: 0.016-0.022)")
    scale_height_m: float = param(11100.0, unit="m", min=100.0, max=1e6,
                                  doc="density scale height")
    wind: WindParams = param(WindParams(), doc="steady wind and gusts")
    # Integration.
    dt_s: float = param(0.01, unit="s", min=0.0005, max=0.1, doc="fixed physics step")

    def __post_init__(self) -> None:
        if self.engine_max_thrust_n <= self.engine_min_thrust_n:
            raise ParamError(f"engine_max_thrust_n {self.engine_max_thrust_n} must exceed "
                             f"engine_min_thrust_n {self.engine_min_thrust_n}")

    @property
    def wet_mass_kg(self) -> float:
        return self.dry_mass_kg + self.propellant_kg

    @property
    def min_thrust_n(self) -> float:
        """Least total thrust of the three engines."""
        return 3.0 * self.engine_min_thrust_n

    @property
    def max_thrust_n(self) -> float:
        """Greatest total thrust of the three engines."""
        return 3.0 * self.engine_max_thrust_n
