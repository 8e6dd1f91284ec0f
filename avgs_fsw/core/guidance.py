"""The AVGS guidance state machine: one pure step per cycle, from inputs to commands and events.

`step(state, inputs, params) -> (state, commands, events)` does, each cycle
(about 1 s of vehicle time): predict the impact point from the vehicle state
with the steering bias taken out; check the scan that answers the outstanding
request; score its subframes, choose the site (with hysteresis) and map it to
the surface with the camera pose at exposure; plan the bias toward it; place
the next scan by the anchoring rule. Modes:

- STANDBY  above the activation altitude: nothing is commanded.
- ACQUIRE  the first scan, centred on the predicted impact point (PIP).
- TRACK    a decision on each scan that passes its checks; the bias plan in between.
- LOCKED   below the lock altitude: no more steering, zero bias, no scans.
- FALLBACK stale or missing vehicle state, a late, missing or bad scan, no
           prediction: never a steering bias; back to TRACK on good inputs.
- LANDED   the vehicle reports touchdown.

No clock, no I/O: time is `inputs.now_us` (vehicle time), so the same step runs
in lockstep simulation, real-time HIL and tests, with the same results.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.choice import choose
from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.contrast import digital_foms
from avgs_fsw.core.geometry import (
    CameraPose,
    anchored_request,
    centered_request,
    footprint_centers,
    footprints,
    ground_to_tan,
    half_width_tan_for,
    ray_to_ground,
    rays_to_ground,
)
from avgs_fsw.core.impact import (
    REST_SPEED_MPS,
    ImpactPrediction,
    PathSample,
    bias_free_velocity,
    predict_impact,
)
from avgs_fsw.core.labrating import LabRatingParams, lab_ratings
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q, Quat, matrix_to_quat, quat_multiply
from avgs_fsw.core.scan import SCAN_FORMAT_VERSION, Scan, ScanRequest
from avgs_fsw.core.spot import (
    best_spot,
    level_penalty,
    neighbourhood_max,
    relative_texture,
    relief_heights,
    relief_score,
    shadow_clearance,
    shadow_score,
    spot_map,
    window_samples_for,
)
from avgs_fsw.core.steering import (
    STANDARD_GRAVITY_MPS2,
    VEHICLE_BIAS_HOLD_S,
    BiasPlan,
    SteeringLimits,
    bias_at,
    decay_at,
    delta_v_cost_mps,
    plan_bias,
    remaining_displacement,
)
from avgs_fsw.core.texture import gradient_contrast
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.core.workspace import work_f64
from avgs_fsw.errors import InputError, ParamError
from avgs_fsw.params import param

FootprintJudge = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]
"""Metres from each ground point (..., 2) to unsafe ground: a judge that knows the ground."""

log = logging.getLogger(__name__)

_US = 1_000_000
_NO_STATE = "no vehicle state"
_NEAR_NADIR_TAN = math.tan(math.radians(0.5))


class Mode(enum.Enum):
    """The guidance modes (see the module docstring)."""

    STANDBY = "standby"
    ACQUIRE = "acquire"
    TRACK = "track"
    LOCKED = "locked"
    FALLBACK = "fallback"
    LANDED = "landed"


@dataclass(frozen=True, slots=True)
class GuidanceParams:
    """Everything the guidance step is configured with."""

    activation_alt_m: float = param(1000.0, unit="m", min=1.0, max=100000.0,
                                    doc="altitude above the ground where site selection starts")
    lock_alt_m: float = param(15.0, unit="m", min=0.0, max=10000.0,
                              doc="below this altitude steering stops (bias zero)")
    landed_alt_m: float | None = param(None, unit="m", min=0.0, max=100.0,
                                       doc="altitude taken as touchdown; unset: trust the landed flag only")
    sfv_full_deg: float = param(20.0, unit="deg", min=0.1, max=120.0,
                                doc="scanned field of view, full angle (353 m across at 1000 m)")
    first_scan_sfv_full_deg: float = param(0.0, unit="deg", min=0.0, max=120.0,
                                           doc="scanned field of view of the scans before the first site, "
                                               "full angle (the same samples over a wider view); "
                                               "0: `sfv_full_deg`")
    tfv_full_deg: float = param(60.0, unit="deg", min=0.2, max=170.0,
                                doc="total field of view, full angle about the boresight; "
                                    "scan centres and sites outside it are refused")
    grid: tuple[int, int] = param((3, 3), unit="subframe", min=1, max=15, doc="rows, columns of the scan")
    samples: tuple[int, int] = param((100, 100), unit="sample", min=2, max=4096,
                                     doc="lines, elements of each subframe")
    fom: str = param("digital", choices=("digital", "lab", "gradient"),
                     doc="figure of merit (gradient: fine-texture contrast over the mean level, "
                         "avgs_fsw.core.texture)")
    rule: str = param("row-column", choices=("min", "row-column"), doc="site choice rule")
    hysteresis_margin: float = param(0.0, unit="1", min=0.0, max=10.0,
                                     doc="keep the current site unless another is better by this "
                                         "fraction of its score (0: the paper's rule)")
    normalized_fom: bool = param(True, doc="digital figure of merit per sample")
    lab: LabRatingParams = param(LabRatingParams(), doc="lab rating weights and filters")
    steering: SteeringLimits = param(SteeringLimits(), doc="bias velocity limits")
    contour: DescentContour = param(DescentContour(), doc="descent contour (impact prediction)")
    predict_step_s: float = param(0.5, unit="s", min=0.01, max=5.0, doc="impact prediction RK4 step")
    thrust_accel_min_mps2: float = param(0.0, unit="m/s^2", min=0.0, max=100.0,
                                         doc="lowest thrust acceleration in the prediction")
    thrust_accel_max_mps2: float = param(20.0, unit="m/s^2", min=0.0, max=1000.0,
                                         doc="highest thrust acceleration in the prediction")
    state_timeout_s: float = param(0.5, unit="s", min=0.0, max=60.0,
                                   doc="vehicle state older than this is stale")
    nav_filter_tau_s: float = param(0.0, unit="s", min=0.0, max=60.0,
                                    doc="time constant of the complementary filter on the navigation "
                                        "position (avgs_fsw.core.navfilter); 0: the fixes as they come")
    scan_timeout_s: float = param(2.5, unit="s", min=0.0, max=60.0,
                                  doc="a request unanswered for this long is late; it is asked again")
    scan_max_age_s: float = param(2.5, unit="s", min=0.0, max=60.0,
                                  doc="a scan exposed longer ago than this is refused")
    placement_lead_s: float = param(1.0, unit="s", min=0.0, max=10.0,
                                    doc="how long after the decision the next scan is exposed (the cycle "
                                        "period when the executive scans at the start of the next cycle); "
                                        "the scan is placed for the pose then")
    steer: bool = param(True, doc="command the bias and landing target (false: unguided, observe only)")
    point_gimbal: bool = param(False, doc="point a gimbal at each scan (false: place scans "
                                          "electronically in the total field of view)")
    mount_q_wxyz: tuple[float, float, float, float] = param(
        NADIR_NORTH_UP_Q, unit="", min=-1.0, max=1.0,
        doc="camera-to-body rotation of a fixed camera (default: boresight along body z, "
            "image up along body x)")
    fallback_zero_bias: bool = param(True, doc="command a zero bias in fallback (false: send nothing)")
    scan_placement: str = param("anchor", choices=("anchor", "centre"),
                                doc="anchor: the chosen subframe's centre stays where it was (the paper); "
                                    "centre: the next scan is centred on the site, so the site can move "
                                    "one subframe in any direction at each decision")
    site_bound: str = param("none", choices=("none", "first-scan"),
                            doc="first-scan: sites only inside the ground the first decision's scan covered "
                                "(the paper's laboratory runs)")
    site_step_max: float = param(0.0, unit="subframe", min=0.0, max=100.0,
                                 doc="a new site lies at most this many subframe pitches from the current "
                                     "one; a scan with none that near (one moved to stay in the total field "
                                     "of view) keeps the site (0: no limit, the paper's rules)")
    low_alt_m: float = param(0.0, unit="m", min=0.0, max=100000.0,
                             doc="at and below this altitude `fom_low` and `rule_low` replace `fom` and "
                                 "`rule` (two scales: what tells rough from smooth from high up is not "
                                 "what finds the rocks near the ground); 0: one figure of merit throughout")
    fom_low: str = param("same", choices=("same", "digital", "lab", "gradient"),
                         doc="figure of merit at and below `low_alt_m`")
    rule_low: str = param("same", choices=("same", "min", "row-column"), doc="site rule at and below `low_alt_m`")
    hold_alt_m: float = param(0.0, unit="m", min=0.0, max=10000.0,
                              doc="below this altitude the site chosen is kept (scans still scored); "
                                  "0: choose down to the lock altitude")
    divert_budget_kg: float = param(0.0, unit="kg", min=0.0, max=1000.0,
                                    doc="estimated propellant steering may spend in a landing; a new site "
                                        "whose plan would take the estimate past it is refused and the "
                                        "site kept (0: no budget)")
    vehicle_mass_kg: float = param(661.0, unit="kg", min=1.0, max=1e6,
                                   doc="vehicle mass for the propellant estimate")
    isp_s: float = param(225.0, unit="s", min=1.0, max=10000.0, doc="specific impulse for the propellant estimate")
    nominal_thrust_accel_mps2: float = param(7.0, unit="m/s^2", min=0.1, max=100.0,
                                             doc="thrust acceleration of the nominal descent, for the estimate")
    spot_alt_m: float = param(0.0, unit="m", min=0.0, max=10000.0,
                              doc="at and below this altitude the site is the smoothest footprint-sized "
                                  "window of the whole scan the vehicle can reach, not a subframe centre "
                                  "(avgs_fsw.core.spot); 0: subframe centres down to the lock altitude")
    spot_level_weight: float = param(0.0, unit="1", min=0.0, max=100.0,
                                     doc="below `spot_alt_m`, add this times a window's brightness "
                                         "departure from the scan's median window (slopes and shadows) "
                                         "to its texture score")
    divert_weight: float = param(0.0, unit="1/subframe", min=0.0, max=100.0,
                                 doc="scores are raised by this fraction per subframe pitch of distance "
                                     "from where the vehicle lands if it changes nothing (stay near the "
                                     "PIP when the ground there is about as good); 0: off")
    spot_neighbourhood: int = param(0, unit="stride", min=0, max=10,
                                    doc="below `spot_alt_m`, score each window by the worst within this "
                                        "many strides (a quarter window each) of it, so the spot's "
                                        "surroundings are smooth too")
    spot_window_m: float = param(4.0, unit="m", min=0.1, max=1000.0,
                                 doc="width on the ground of the windows scored below `spot_alt_m` "
                                     "(the lander's footprint and a margin)")
    spot_window_fraction: float = param(0.0, unit="1", min=0.0, max=0.5,
                                        doc="below `spot_alt_m`, the windows are at least this fraction of "
                                            "the scan's width wide (wider than a footprint high up, where a "
                                            "rock is a sample or less); 0: `spot_window_m` throughout")
    spot_score: str = param("texture", choices=("texture", "shadow", "relief"),
                            doc="below `spot_alt_m`, how windows are scored: their fine texture, "
                                "their distance from the nearest large shadow, or the highest ground "
                                "within a footprint of their centre, from the shading under the sun "
                                "(avgs_fsw.core.spot)")
    sun_elevation_deg: float = param(0.0, unit="deg", min=0.0, max=90.0,
                                     doc="the sun above the horizon (from the ephemeris), for "
                                         "`spot_score = relief`; 0: not known")
    sun_azimuth_deg: float = param(0.0, unit="deg", min=-360.0, max=360.0,
                                   doc="direction to the sun from north toward east, for `spot_score = relief`")
    relief_footprint_m: float = param(2.85, unit="m", min=0.1, max=100.0,
                                      doc="with `spot_score = relief`: the width over which the highest "
                                          "ground counts (the lander's footprint)")
    relief_level_m: float = param(3.0, unit="m", min=0.1, max=100.0,
                                  doc="with `spot_score = relief`: the ground over which the flat "
                                      "ground's brightness is taken")
    relief_highpass_m: float = param(3.0, unit="m", min=0.1, max=100.0,
                                     doc="with `spot_score = relief`: heights are relative to their mean "
                                         "over this length along the sun")
    shadow_threshold: float = param(0.25, unit="1", min=0.01, max=0.99,
                                    doc="with `spot_score = shadow`: a sample this fraction darker than "
                                        "the mean of the 2 m around it is in shadow")
    shadow_min_area_m2: float = param(0.1, unit="m^2", min=0.0, max=100.0,
                                      doc="with `spot_score = shadow`: shadows at least this large count "
                                          "(about a 0.22 m rock's under a 30 deg sun)")
    shadow_cap_m: float = param(2.0, unit="m", min=0.1, max=100.0,
                                doc="with `spot_score = shadow`: clearances beyond this are equally good "
                                    "(then the texture decides)")
    shadow_texture_weight: float = param(0.01, unit="1", min=0.0, max=100.0,
                                         doc="with `spot_score = shadow`: weight of a window's texture "
                                             "(over the median window's) added to its shadow score")
    survey_window_fraction: float = param(0.0, unit="1", min=0.0, max=0.5,
                                          doc="the first site is the smoothest reachable window this "
                                              "fraction of the first scan's width wide (a smooth area "
                                              "anywhere in the view, not one of nine subframe centres); "
                                              "0: the first site is a subframe centre")
    survey_distinct_ratio: float = param(0.0, unit="1", min=0.0, max=1.0,
                                         doc="the survey's window is taken only if its score is at most this "
                                             "fraction of the median window's (a distinctly smoother area in "
                                             "view); else the first site is a subframe centre; 0: always taken")
    survey_search_scans: int = param(0, unit="scan", min=0, max=8,
                                     doc="when the survey finds no distinct window in the first scan, the "
                                         "first site is a subframe centre as without it, and the next scans "
                                         "look at up to this many fields of the first scan's ground size around "
                                         "it (ahead, the sides, behind, then the corners), one a cycle, while "
                                         "the vehicle steers to that site; the first distinct reachable window "
                                         "found becomes the site (0: no search)")
    survey_max_level: float = param(0.0, unit="1", min=0.0, max=100.0,
                                    doc="in the survey, no window brighter than this many times the median "
                                        "window counts (a slope facing a low sun is bright); 0: no limit")
    response_aware_steering: bool = param(True, doc="size each bias plan for the displacement the vehicle "
                                                   "will achieve (its lag, rate limit and envelope, from the "
                                                   "bias already applied), not for the ideal v0 T / 2")
    reachability: bool = param(False, doc="choose only among subframes the vehicle can still reach "
                                          "(an improvement on the paper's rules)")
    reach_tolerance: float = param(0.25, unit="subframe", min=0.0, max=5.0,
                                   doc="how far short of a subframe centre still counts as reaching it, "
                                       "as a fraction of the distance between centres")
    bias_response_s: float = param(1.5, unit="s", min=0.0, max=60.0,
                                   doc="vehicle: time constant of the applied bias following the command "
                                       "(0: the bias follows at once)")
    bias_max_accel_mps2: float = param(2.0, unit="m/s^2", min=0.01, max=50.0,
                                       doc="vehicle: fastest change of the applied bias")
    bias_envelope_per_s: float = param(0.1, unit="1/s", min=0.0, max=10.0,
                                       doc="vehicle: largest bias accepted per metre above the "
                                           "constant-velocity altitude (0: no envelope)")

    def __post_init__(self) -> None:
        if not self.lock_alt_m < self.activation_alt_m:
            raise ParamError(f"lock_alt_m: {self.lock_alt_m} m must be below activation_alt_m "
                             f"{self.activation_alt_m} m")
        if not self.sfv_full_deg < self.tfv_full_deg:
            raise ParamError(f"sfv_full_deg: {self.sfv_full_deg} deg must be smaller than "
                             f"tfv_full_deg {self.tfv_full_deg} deg")
        if not self.first_scan_sfv_full_deg < self.tfv_full_deg:
            raise ParamError(f"first_scan_sfv_full_deg: {self.first_scan_sfv_full_deg} deg must be smaller "
                             f"than tfv_full_deg {self.tfv_full_deg} deg")
        if not self.thrust_accel_min_mps2 <= self.thrust_accel_max_mps2:
            raise ParamError("thrust_accel_min_mps2 must not exceed thrust_accel_max_mps2")
        if sum(x * x for x in self.mount_q_wxyz) < 1e-6:
            raise ParamError("mount_q_wxyz: zero quaternion")
        if self.spot_score == "relief" and not 0.0 < self.sun_elevation_deg < 90.0:
            raise ParamError(f"spot_score: 'relief' needs a sun between the horizon and the zenith: "
                             f"sun_elevation_deg is {self.sun_elevation_deg}")


@dataclass(frozen=True, slots=True)
class GuidanceInputs:
    """What one cycle sees: its vehicle time, the latest vehicle state and the latest scan received."""

    now_us: int
    vehicle: VehicleState | None = None
    scan: Scan | None = None
    """The latest scan received (may be one already seen, or answer an older request)."""
    designated_site_ne_m: tuple[float, float] | None = None
    """A site designated from outside the camera (an onboard hazard map, a ground station):
    while given, the step steers to it every cycle, makes no scan-based choice and asks for no scans."""
    footprint_judge: FootprintJudge | None = None
    """A judge that knows the ground (a study's upper bound, not a flight input): metres from each
    ground point (..., 2) to unsafe ground. While given, the footprint-scale choice scores its windows
    by it instead of by the image; the subframe choices above `spot_alt_m` are unchanged."""


@dataclass(frozen=True, slots=True)
class Commands:
    """What the cycle asks for. None means: send nothing of that kind this cycle."""

    bias_vel_ne_mps: tuple[float, float] | None = None
    """Horizontal bias velocity to add to the descent contour (north, east)."""
    scan_request: ScanRequest | None = None
    landing_target_ne_m: tuple[float, float] | None = None
    """The chosen site on the ground, for LANDING_TARGET (while steering)."""
    gimbal_pitch_yaw_deg: tuple[float, float] | None = None
    """Earth-frame pointing: pitch (negative down, -90 nadir), yaw clockwise from north."""
    foms: tuple[tuple[float, ...], ...] | None = None
    """The scores of the scan used this cycle (rows top to bottom); low is smooth."""
    chosen_index: tuple[int, int] | None = None
    pip_ne_m: tuple[float, float] | None = None
    """Nominal predicted impact point (bias taken out)."""
    predicted_impact_ne_m: tuple[float, float] | None = None
    """PIP plus what the bias plan in force still adds."""
    time_to_go_s: float | None = None
    ground_z_ned_m: float | None = None
    """Level of the ground the geometry assumed (NED z, down positive)."""
    bias_decay_ne_mps2: tuple[float, float] | None = None
    """The bias's rate of change under its plan (the plan's linear decay), sent with the bias: the vehicle
    flies it on if the commands stop."""


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth telling a person or a log: a mode change, a decision, a refusal."""

    t_us: int
    kind: str
    """One of: state, decision, fallback, scan_rejected, site_refused, request."""
    text: str
    data: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class GuidanceState:
    """Everything the step remembers from one cycle to the next."""

    mode: Mode = Mode.STANDBY
    t_us: int | None = None
    """Vehicle time of the last step."""
    mode_since_us: int | None = None
    last_state_t_us: int | None = None
    """Time stamp of the last fresh vehicle state."""
    last_scan_t_us: int | None = None
    """Exposure time of the last scan used."""
    last_scan_key: tuple[int, int] | None = None
    """(request_id, frame_counter) of the last scan looked at, so it is judged once."""
    outstanding: ScanRequest | None = None
    outstanding_t_us: int | None = None
    outstanding_pose: CameraPose | None = None
    """The camera pose the outstanding request was placed with."""
    outstanding_vel_ned_mps: tuple[float, float, float] | None = None
    outstanding_state_t_us: int | None = None
    outstanding_site_index: tuple[int, int] | None = None
    """Where the current site lies in the outstanding scan (for hysteresis), if it does."""
    outstanding_target_ne_m: tuple[float, float] | None = None
    """What the outstanding scan is placed on: this ground point ..."""
    outstanding_anchor_index: tuple[int, int] | None = None
    """... under this subframe (None: the scan's centre), ..."""
    outstanding_site_known: bool = False
    """... and whether that point is the current site (so `place_for_exposure` can redo it)."""
    next_request_id: int = 1
    site_index: tuple[int, int] | None = None
    site_ne_m: tuple[float, float] | None = None
    plan: BiasPlan | None = None
    plan_start_us: int | None = None
    bias_cmd_ne_mps: tuple[float, float] | None = None
    """The bias last commanded (what the vehicle is taken to be flying)."""
    bias_est_ne_mps: tuple[float, float] = (0.0, 0.0)
    """The bias the vehicle is estimated to have applied (its response to the commands), at `bias_est_t_us`."""
    bias_est_t_us: int | None = None
    extra_dv_mps: float = 0.0
    """Estimated delta-v spent on steering so far (the lateral accelerations of the applied bias)."""
    gimbal_yaw_deg: float | None = None
    site_bound_ne_m: tuple[float, float, float, float] | None = None
    """(north min, north max, east min, east max) sites must lie in (site_bound first-scan)."""
    search_step: int = 0
    """The survey's search field the outstanding scan looks at (1..survey_search_scans); 0: none yet, past
    the last: the search is over."""
    search_origin_ne_m: tuple[float, float] | None = None
    """The ground centre of the first scan, which the search's fields lie around ..."""
    search_axes: tuple[float, float, float, float] | None = None
    """... as the first scan's width along the flight direction and across it (north, east of each)."""
    fallback_reason: str | None = None
    cycles: int = 0
    decisions: int = 0
    scans_requested: int = 0
    scans_accepted: int = 0
    scans_rejected: int = 0
    fallbacks: int = 0
    sites_refused: int = 0


def initial_state() -> GuidanceState:
    """The state before the first cycle (STANDBY)."""
    return GuidanceState()


def altitude_m(vehicle: VehicleState) -> float:
    """Height above the ground: the radar's when measured, else above the datum."""
    return vehicle.alt_agl_m if vehicle.alt_agl_m is not None else -vehicle.pos_ned_m[2]


def ground_z_ned_m(vehicle: VehicleState) -> float:
    """NED z of the (level) ground the geometry assumes: under the vehicle, else the datum."""
    if vehicle.alt_agl_m is None:
        return 0.0
    return vehicle.pos_ned_m[2] + vehicle.alt_agl_m


def camera_pose(vehicle: VehicleState, params: GuidanceParams) -> CameraPose:
    """The camera pose from the vehicle state: the gimbal's attitude if reported, else body o mount."""
    if vehicle.gimbal_q_wxyz is not None:
        q = vehicle.gimbal_q_wxyz
    else:
        q = quat_multiply(vehicle.att_q_wxyz, params.mount_q_wxyz)
    return CameraPose(vehicle.pos_ned_m, q)


def pitch_yaw_quat(pitch_deg: float, yaw_deg: float) -> Quat:
    """Camera-to-NED attitude of a camera pointed at earth-frame (pitch, yaw) with no roll.

    Boresight f = (cos p cos y, cos p sin y, -sin p); image right is horizontal,
    (-sin y, cos y, 0). At pitch -90 and yaw 0 this is the nadir, north-up camera.
    """
    p, y = math.radians(pitch_deg), math.radians(yaw_deg)
    z = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)])
    x = np.array([-math.sin(y), math.cos(y), 0.0])
    m = np.column_stack([x, np.cross(z, x), z])
    return matrix_to_quat(m)


def pointing_deg(from_ned_m: tuple[float, float, float], to_ned_m: tuple[float, float, float],
                 yaw_hint_deg: float | None = None) -> tuple[float, float]:
    """Earth-frame (pitch, yaw) in degrees of the line from one point to another.

    Within half a degree of the nadir the yaw is ill-defined: `yaw_hint_deg` (the yaw
    commanded last) is kept there, so the image does not spin.
    """
    dn, de, dd = (to_ned_m[i] - from_ned_m[i] for i in range(3))
    hor = math.hypot(dn, de)
    pitch = -math.degrees(math.atan2(dd, hor))
    if hor <= _NEAR_NADIR_TAN * abs(dd):
        yaw = yaw_hint_deg if yaw_hint_deg is not None else 0.0
    else:
        yaw = math.degrees(math.atan2(de, dn))
    return pitch, yaw


def bias_between_cycles(state: GuidanceState, now_us: int, params: GuidanceParams) -> tuple[float, float] | None:
    """The bias to send at `now_us` between two steps (for an executive that streams setpoints).

    TRACK: the plan's linear decay; LOCKED or FALLBACK: zero (or nothing); otherwise nothing.
    """
    if not params.steer:
        return None
    if state.mode is Mode.TRACK and state.plan is not None and state.plan_start_us is not None:
        return bias_at(state.plan, (now_us - state.plan_start_us) / _US)
    if state.mode is Mode.LOCKED or (state.mode is Mode.FALLBACK and params.fallback_zero_bias):
        return (0.0, 0.0)
    return None


# --------------------------------------------------------------------------- internals


@dataclass(slots=True)
class _Cycle:
    """Scratch of one step: the events so far and the commands being built."""

    now_us: int
    events: list[Event] = field(default_factory=list)
    bias: tuple[float, float] | None = None
    request: ScanRequest | None = None
    target: tuple[float, float] | None = None
    gimbal: tuple[float, float] | None = None
    foms: tuple[tuple[float, ...], ...] | None = None
    chosen: tuple[int, int] | None = None
    pip: tuple[float, float] | None = None
    predicted: tuple[float, float] | None = None
    t_go: float | None = None
    ground_z: float | None = None
    decay: tuple[float, float] | None = None

    def event(self, kind: str, text: str, **data: object) -> None:
        self.events.append(Event(self.now_us, kind, text, data))

    def commands(self) -> Commands:
        return Commands(self.bias, self.request, self.target, self.gimbal, self.foms, self.chosen,
                        self.pip, self.predicted, self.t_go, self.ground_z,
                        self.decay if self.bias is not None else None)


def _to_mode(s: GuidanceState, mode: Mode, cyc: _Cycle, why: str) -> GuidanceState:
    if s.mode is mode:
        return s
    cyc.event("state", f"{s.mode.value} -> {mode.value}: {why}", old=s.mode.value, new=mode.value,
              reason=why)
    log.info("guidance %s -> %s: %s", s.mode.value, mode.value, why)
    s = replace(s, mode=mode, mode_since_us=cyc.now_us)
    if mode is not Mode.FALLBACK:
        s = replace(s, fallback_reason=None)
    return s


def _fallback(s: GuidanceState, cyc: _Cycle, reason: str, params: GuidanceParams) -> GuidanceState:
    """Enter (or stay in) FALLBACK: drop the plan, zero bias or nothing, and say why once.

    With no vehicle state at all (the link lost) nothing is commanded and the
    plan is kept: the vehicle, hearing nothing, flies it out (its bias hold),
    and the guidance takes it up again with the first state back.
    """
    if s.mode is not Mode.FALLBACK:
        s = replace(s, fallbacks=s.fallbacks + 1)
    s = _to_mode(s, Mode.FALLBACK, cyc, reason)
    if reason != s.fallback_reason:
        cyc.event("fallback", reason, reason=reason)
    if reason == _NO_STATE:
        cyc.target = None
        return replace(s, fallback_reason=reason)
    zero = (0.0, 0.0) if params.steer and params.fallback_zero_bias else None
    cyc.bias = zero
    cyc.target = None
    return replace(s, fallback_reason=reason, plan=None, plan_start_us=None, bias_cmd_ne_mps=zero)


def _stale_reason(vehicle: VehicleState | None, now_us: int, params: GuidanceParams) -> str | None:
    if vehicle is None:
        return "no vehicle state"
    age_s = (now_us - vehicle.t_us) / _US
    if age_s > params.state_timeout_s:
        return f"vehicle state {age_s:.2f} s old (timeout {params.state_timeout_s:g} s)"
    values = (*vehicle.pos_ned_m, *vehicle.vel_ned_mps, *vehicle.att_q_wxyz)
    if not all(math.isfinite(v) for v in values):
        return "vehicle state not finite"
    if vehicle.alt_agl_m is not None and not math.isfinite(vehicle.alt_agl_m):
        return "vehicle altitude not finite"
    return None


def _off_axis_ok(tan: tuple[float, float] | None, params: GuidanceParams) -> bool:
    if tan is None:
        return False
    return math.atan(math.hypot(tan[0], tan[1])) <= math.radians(params.tfv_full_deg) / 2.0


def _clamp_to_tfv(req: ScanRequest, params: GuidanceParams) -> ScanRequest:
    u, v = req.center_tan
    r = math.hypot(u, v)
    limit = math.tan(math.radians(params.tfv_full_deg) / 2.0)
    if r <= limit or r == 0.0:
        return req
    return replace(req, center_tan=(u * limit / r, v * limit / r))


def _place_request(s: GuidanceState, cyc: _Cycle, vehicle: VehicleState, pose: CameraPose,
                   ground_z: float, target: tuple[float, float], anchor_index: tuple[int, int] | None,
                   site_known: bool, params: GuidanceParams, *, reuse_id: int | None = None,
                   lead_s: float | None = None, repoint: bool = True) -> GuidanceState:
    """Place the next scan and record it as outstanding.

    Tries, in order: the anchoring rule (subframe `anchor_index` on `target`), then a
    scan centred on `target`. A placement whose centre lies outside the total field
    of view is refused; if none fits, the last is pulled in to the edge of the TFV.
    With `point_gimbal` and `repoint`, the camera is first pointed at the scan's
    ground centre; without `repoint` the scan is placed electronically for `pose`
    (the camera as it points now).
    """
    wide = params.first_scan_sfv_full_deg > 0.0 and s.site_ne_m is None  # no site yet: the wide view
    half = half_width_tan_for(params.first_scan_sfv_full_deg if wide else params.sfv_full_deg)
    rid = s.next_request_id if reuse_id is None else reuse_id
    if lead_s is None:
        lead_s = params.placement_lead_s
    if lead_s > 0.0:
        # The scan is exposed `lead_s` later (at the next cycle): place it for the pose then.
        v = vehicle.vel_ned_mps
        pos = pose.pos_ned_m
        pose = CameraPose((pos[0] + v[0] * lead_s, pos[1] + v[1] * lead_s, pos[2] + v[2] * lead_s),
                          pose.q_wxyz)
    centre_index = (params.grid[0] // 2, params.grid[1] // 2)

    def make(p: CameraPose, idx: tuple[int, int] | None) -> ScanRequest:
        if idx is None:
            return centered_request(p, target, ground_z, half, rid, params.grid, params.samples, cyc.now_us)
        return anchored_request(p, idx, target, ground_z, half, rid, params.grid, params.samples, cyc.now_us)

    options: list[tuple[tuple[int, int] | None, tuple[int, int] | None]] = []
    if anchor_index is not None:
        options.append((anchor_index, anchor_index))
    options.append((None, centre_index if site_known else None))

    use_pose = pose
    chosen: tuple[ScanRequest, tuple[int, int] | None] | None = None
    last: tuple[ScanRequest, tuple[int, int] | None] | None = None
    for idx, site_idx in options:
        try:
            req = make(pose, idx)
            if params.point_gimbal and repoint:
                centre = ray_to_ground(pose, req.center_tan[0], req.center_tan[1], ground_z)
                aim = centre if centre is not None else target
                pitch, yaw = pointing_deg(pose.pos_ned_m, (aim[0], aim[1], ground_z), s.gimbal_yaw_deg)
                use_pose = CameraPose(pose.pos_ned_m, pitch_yaw_quat(pitch, yaw))
                cyc.gimbal = (pitch, yaw)
                req = make(use_pose, idx)
        except InputError as exc:
            cyc.event("request", f"scan placement refused: {exc}", reason=str(exc))
            continue
        last = (req, site_idx)
        if (params.point_gimbal and repoint) or _off_axis_ok(req.center_tan, params):
            chosen = last
            break
    if chosen is None:
        if last is None:
            cyc.event("request", "no scan could be placed", target_n_m=target[0], target_e_m=target[1])
            return replace(s, outstanding=None, outstanding_t_us=None)
        req = _clamp_to_tfv(last[0], params)
        cyc.event("request", "scan centre outside the total field of view: pulled in to its edge",
                  request_id=rid)
        chosen = (req, last[1])
    req, site_idx = chosen
    cyc.request = req
    gimbal_yaw = cyc.gimbal[1] if cyc.gimbal is not None else s.gimbal_yaw_deg
    return replace(
        s, outstanding=req, outstanding_t_us=cyc.now_us, outstanding_pose=use_pose,
        outstanding_vel_ned_mps=vehicle.vel_ned_mps,
        outstanding_state_t_us=vehicle.t_us + int(round(lead_s * _US)),
        outstanding_site_index=site_idx,
        next_request_id=rid + 1 if reuse_id is None else s.next_request_id,
        scans_requested=s.scans_requested + (1 if reuse_id is None else 0), gimbal_yaw_deg=gimbal_yaw,
        outstanding_target_ne_m=target, outstanding_anchor_index=anchor_index,
        outstanding_site_known=site_known,
    )


def place_for_exposure(state: GuidanceState, vehicle: VehicleState | None, now_us: int,
                       params: GuidanceParams) -> tuple[GuidanceState, ScanRequest | None, tuple[Event, ...]]:
    """The outstanding request placed again for the pose the camera has now, just before exposure.

    A scan is placed in one cycle and exposed at the start of the next; in
    between the vehicle moves and, while steering, tilts by up to tens of
    degrees, which would throw an electronically placed scan hundreds of
    metres off its anchor. Calling this right before the exposure, with the
    vehicle state of that instant, keeps the anchoring rule exact. The request
    keeps its id (the scan still answers it) and its time (for the timeout).
    With a pointed gimbal (`point_gimbal`) the gimbal is not pointed again: the
    scan is placed electronically for the camera's attitude as the gimbal
    reports it, which takes up what the gimbal has not yet followed.
    With no fresh state or no outstanding request, the request is returned unchanged.
    """
    out = state.outstanding
    if (out is None or vehicle is None or state.outstanding_target_ne_m is None
            or _stale_reason(vehicle, now_us, params) is not None):
        return state, out, ()
    cyc = _Cycle(now_us)
    pose = camera_pose(vehicle, params)
    s = _place_request(state, cyc, vehicle, pose, ground_z_ned_m(vehicle), state.outstanding_target_ne_m,
                       state.outstanding_anchor_index, state.outstanding_site_known, params,
                       reuse_id=out.request_id, lead_s=0.0, repoint=False)
    if s.outstanding is None:  # cannot be placed from here: keep the one placed last cycle
        return state, out, tuple(cyc.events)
    s = replace(s, outstanding_t_us=state.outstanding_t_us,
                outstanding=replace(s.outstanding, t_request_us=out.t_request_us))
    return s, s.outstanding, tuple(cyc.events)


def _request_default(s: GuidanceState, cyc: _Cycle, vehicle: VehicleState, pose: CameraPose,
                     ground_z: float, pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """A scan centred on the current site if there is one, else on the PIP."""
    if s.site_ne_m is not None:
        return _place_request(s, cyc, vehicle, pose, ground_z, s.site_ne_m, None, True, params)
    return _place_request(s, cyc, vehicle, pose, ground_z, pred.impact_ne_m, None, False, params)


def _scan_problem(scan: Scan, s: GuidanceState, now_us: int, params: GuidanceParams) -> str | None:
    """Why a new scan cannot be used, or None if it passes the checks."""
    if scan.format_version != SCAN_FORMAT_VERSION:
        return f"format version {scan.format_version}, expected {SCAN_FORMAT_VERSION}"
    out = s.outstanding
    rid = scan.request.request_id
    if out is None:
        return f"answers request {rid}, none outstanding"
    if rid != out.request_id:
        return f"answers request {rid}, waiting for {out.request_id}"
    if tuple(scan.request.grid) != tuple(out.grid) or tuple(scan.request.samples) != tuple(out.samples):
        return f"grid {scan.request.grid} x {scan.request.samples}, asked {out.grid} x {out.samples}"
    arr = scan.subframes
    want = (*out.grid, *out.samples)
    if not isinstance(arr, np.ndarray) or tuple(arr.shape) != want:
        shape = getattr(arr, "shape", None)
        return f"subframes of shape {shape}, expected {want}"
    if arr.dtype.kind not in "uif":
        return f"samples of type {arr.dtype}, expected integers or floats"
    age_s = (now_us - scan.t_exposure_us) / _US
    if age_s > params.scan_max_age_s:
        return f"late: exposed {age_s:.2f} s ago (limit {params.scan_max_age_s:g} s)"
    if arr.dtype.kind == "f" and not bool(np.isfinite(arr).all()):
        return "samples hold NaN or infinite values"
    return None


def _low(params: GuidanceParams, alt_m: float) -> bool:
    """True below the altitude where the low-altitude figure of merit and rule take over."""
    return params.low_alt_m > 0.0 and alt_m <= params.low_alt_m


def _score(scan: Scan, params: GuidanceParams, alt_m: float | None = None) -> npt.NDArray[np.float64]:
    raw = np.asarray(scan.subframes)
    if raw.dtype == np.float64 or not raw.flags.c_contiguous:
        values = np.asarray(raw, dtype=np.float64)
    else:  # the float64 copy in a work array (a fresh one costs more than the scoring)
        values = work_f64("guidance.samples", raw.shape)
        np.copyto(values, raw, casting="unsafe")
    kind = params.fom
    if alt_m is not None and _low(params, alt_m) and params.fom_low != "same":
        kind = params.fom_low
    if kind == "lab":
        fom = lab_ratings(values, params.lab)
    elif kind == "gradient":
        fom = gradient_contrast(values)
    else:
        fom = digital_foms(values, normalized=params.normalized_fom)
    if np.any(np.isnan(fom)) or not np.any(np.isfinite(fom)):
        raise InputError("no subframe could be scored")
    return np.asarray(fom, dtype=np.float64)


def _exposure_pose(scan: Scan, s: GuidanceState) -> CameraPose:
    """The camera pose at exposure: the scan's own, else the request's pose moved on to the exposure."""
    if scan.camera_pos_ned_m is not None and scan.camera_q_wxyz is not None:
        return CameraPose(scan.camera_pos_ned_m, scan.camera_q_wxyz)
    pose = s.outstanding_pose
    if pose is None:
        raise InputError("no camera pose for the scan")
    vel = s.outstanding_vel_ned_mps
    t0 = s.outstanding_state_t_us
    if vel is None or t0 is None:
        return pose
    dt = (scan.t_exposure_us - t0) / _US
    pos = (pose.pos_ned_m[0] + vel[0] * dt, pose.pos_ned_m[1] + vel[1] * dt, pose.pos_ned_m[2] + vel[2] * dt)
    return CameraPose(pos, pose.q_wxyz)


def achieved_displacement(bias0_ne_mps: tuple[float, float], v0_ne_mps: tuple[float, float],
                          duration_s: float, pred: ImpactPrediction, params: GuidanceParams,
                          step_s: float = 0.25) -> tuple[float, float]:
    """The displacement of the touchdown point the vehicle will fly for a linear-decay plan.

    The command v0 (1 - t/T) is followed by the modelled vehicle (`estimate_bias`:
    lag, rate limit, the altitude envelope along the predicted descent) from the
    bias it has applied now, until the constant-velocity phase, where the
    vehicle drops any bias. The integral of the applied bias is the displacement.
    """
    return achieved_displacements(bias0_ne_mps, (v0_ne_mps,), duration_s, pred, params, step_s)[0]


def achieved_displacements(bias0_ne_mps: tuple[float, float], v0s_ne_mps: Sequence[tuple[float, float]],
                           duration_s: float, pred: ImpactPrediction, params: GuidanceParams,
                           step_s: float = 0.25) -> list[tuple[float, float]]:
    """`achieved_displacement` of several plans of the same duration from the same applied bias."""
    t_end = pred.time_to_cv_s
    if t_end <= 0.0:
        return [(0.0, 0.0) for _ in v0s_ne_mps]
    h_cv = params.contour.const_velocity_alt_m
    env_per_s = params.bias_envelope_per_s
    h, env = _response_grid(t_end, pred.path, h_cv, env_per_s, step_s)
    decay = _decay(t_end, step_s, duration_s)
    tau = params.bias_response_s
    amax = params.bias_max_accel_mps2
    lag = tau if tau > 0.0 else h  # the command is followed over tau (0: within the step)
    return [_displacement(bias0_ne_mps, v0_ne_mps, decay, env, h, lag, amax, env_per_s > 0.0)
            for v0_ne_mps in v0s_ne_mps]


def _displacement(bias0_ne_mps: tuple[float, float], v0_ne_mps: tuple[float, float], decay: tuple[float, ...],
                  env: tuple[float, ...], h: float, lag: float, amax: float, clip_env: bool) -> tuple[float, float]:
    """The loop of `achieved_displacement` in Python: the response of `estimate_bias`, one step of h a time.

    Locals and lists, not numpy scalars (the same floats, faster).
    """
    hypot = math.hypot
    v0n, v0e = v0_ne_mps
    v0 = hypot(v0n, v0e)
    bn, be = bias0_ne_mps
    dn = de = 0.0
    for f, env_k in zip(decay, env, strict=True):
        cn = v0n * f
        ce = v0e * f
        if clip_env:
            vf = v0 * f
            if vf > env_k:
                scale = env_k / vf
                cn = cn * scale
                ce = ce * scale
        rn = (cn - bn) / lag
        re = (ce - be) / lag
        r = hypot(rn, re)
        if r > amax:
            rn = rn * amax / r
            re = re * amax / r
        n1 = bn + rn * h
        e1 = be + re * h
        dn += 0.5 * (bn + n1) * h
        de += 0.5 * (be + e1) * h
        bn = n1
        be = e1
    return (dn, de)


@functools.lru_cache(maxsize=16)
def _response_grid(t_end_s: float, path: tuple[PathSample, ...], h_cv_m: float, env_per_s: float,
                   step_s: float) -> tuple[float, tuple[float, ...]]:
    """The steps of `achieved_displacement` to `t_end_s`: their length and the bias envelope at each.

    The same for every plan tried in one cycle (one prediction), so worked out once.
    """
    n = max(1, int(math.ceil(t_end_s / step_s)))
    h = t_end_s / n
    mids = (np.arange(n) + 0.5) * h
    if len(path) > 1:
        alts = np.interp(mids, [p[0] for p in path], [p[3] for p in path])
    else:
        alts = np.full(n, h_cv_m)
    env = env_per_s * np.maximum(alts - h_cv_m, 0.0)
    return h, tuple(env.tolist())


@functools.lru_cache(maxsize=64)
def _decay(t_end_s: float, step_s: float, duration_s: float) -> tuple[float, ...]:
    """The linear decay 1 - t / T of a plan `duration_s` long at the middle of each step to `t_end_s`."""
    n = max(1, int(math.ceil(t_end_s / step_s)))
    h = t_end_s / n
    mids = (np.arange(n) + 0.5) * h
    decay = np.maximum(1.0 - mids / duration_s, 0.0) if duration_s > 0.0 else np.zeros(n)
    return tuple(decay.tolist())


def _size_plan(s: GuidanceState, disp: tuple[float, float], pred: ImpactPrediction,
               params: GuidanceParams) -> tuple[BiasPlan, tuple[float, float]]:
    """A plan whose *achieved* displacement (vehicle response included) is `disp`, and that displacement.

    The achieved displacement is affine in v0 along a direction as long as no
    limit bites, so two secant steps on the amplitude find it; the result is
    then bounded by the steering limits like any plan.
    """
    t_go = pred.time_to_cv_s
    b0 = s.bias_est_ne_mps
    free, _ = _drift(s, pred, params)
    want = (disp[0] - free[0], disp[1] - free[1])
    dist = math.hypot(*want)
    ideal = plan_bias(want, t_go, params.steering)
    if dist < 1e-6 or ideal.duration_s <= 0.0:
        return ideal, (free[0] + ideal.achievable_ne_m[0], free[1] + ideal.achievable_ne_m[1])
    u = (want[0] / dist, want[1] / dist)
    amp = math.hypot(*ideal.v0_ne_mps) or 2.0 * dist / max(t_go, 1e-6)
    cap = min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * ideal.duration_s)
    # Secant iteration on the amplitude (the rate limit makes the response a little nonlinear).
    a_prev, f_prev = 0.0, 0.0
    got_amp: float | None = None  # the amplitude `got` is the displacement of
    for _ in range(5):
        got = achieved_displacement(b0, (u[0] * amp, u[1] * amp), ideal.duration_s, pred, params)
        got_amp = amp
        along = (got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1]
        if abs(along - dist) <= 1e-3 * dist or along <= 1e-9 or amp == a_prev:
            break
        slope = (along - f_prev) / (amp - a_prev)
        a_prev, f_prev = amp, along
        if slope <= 1e-9:
            break
        amp = min(max(amp + (dist - along) / slope, 0.0), cap)
    v0 = (u[0] * amp, u[1] * amp)
    if got_amp != amp:
        got = achieved_displacement(b0, v0, ideal.duration_s, pred, params)
    short = math.hypot(disp[0] - got[0], disp[1] - got[1]) > 0.01 * max(math.hypot(*disp), 1.0)
    limited_by = ("speed" if params.steering.max_bias_speed_mps <= params.steering.max_bias_accel_mps2
                  * ideal.duration_s else "accel") if short else None
    return BiasPlan(v0, ideal.duration_s, disp, got, limited_by), got


def _drift(s: GuidanceState, pred: ImpactPrediction,
           params: GuidanceParams) -> tuple[tuple[float, float], tuple[float, float]]:
    """What the applied bias still flies with no new plan, and where the vehicle then lands (PIP + that)."""
    return _drift_from(s.bias_est_ne_mps, pred, params)


@functools.lru_cache(maxsize=4)
def _drift_from(bias_ne_mps: tuple[float, float], pred: ImpactPrediction,
                params: GuidanceParams) -> tuple[tuple[float, float], tuple[float, float]]:
    """`_drift`, worked out once a cycle (the plan, the reach and the divert weight all ask for it)."""
    free = achieved_displacement(bias_ne_mps, (0.0, 0.0), pred.time_to_cv_s, pred, params)
    return free, (pred.impact_ne_m[0] + free[0], pred.impact_ne_m[1] + free[1])


def _column_pitch_m(centres: npt.NDArray[np.float64]) -> float:
    """Median ground distance between neighbouring subframe centres along a row (1 with one column)."""
    if centres.shape[1] < 2:
        return 1.0
    return _nanmedian(np.hypot(*np.diff(centres, axis=1).reshape(-1, 2).T))


def _nanmedian(values: npt.NDArray[np.float64]) -> float:
    """`np.nanmedian` of a few values (the same number: the median of those not NaN, NaN if none), without
    its overhead of masked arrays and partitions."""
    v = sorted(x for x in values.ravel().tolist() if not math.isnan(x))
    if not v:
        return math.nan
    mid = len(v) // 2
    return float(v[mid]) if len(v) % 2 else (v[mid - 1] + v[mid]) / 2.0


def reachable(s: GuidanceState, centres: npt.NDArray[np.float64], pred: ImpactPrediction,
              params: GuidanceParams) -> npt.NDArray[np.bool_]:
    """Which subframe centres the vehicle can still reach (within `reach_tolerance`).

    From the bias it has applied now, the vehicle drifts to PIP + free; with
    the largest plan the limits allow toward a centre it gets `reach` further
    along that direction (its lag, rate limit and envelope included). A centre
    is reachable if what is missing is within the tolerance (a fraction of the
    distance between subframe centres).
    """
    rows, cols = centres.shape[:2]
    short = np.full((rows, cols), np.inf)
    t_go = pred.time_to_cv_s
    free, base = _drift(s, pred, params)
    pitch = _column_pitch_m(centres)
    tol = params.reach_tolerance * (pitch if math.isfinite(pitch) else 1.0)
    cap = min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * max(t_go, 0.0))
    tried: list[tuple[int, int, float, tuple[float, float]]] = []  # the centres a full plan is tried toward
    for r in range(rows):
        for c in range(cols):
            n, e = float(centres[r, c, 0]), float(centres[r, c, 1])
            if not (math.isfinite(n) and math.isfinite(e)):
                continue
            dn, de = n - base[0], e - base[1]
            dist = math.hypot(dn, de)
            if dist <= tol or cap <= 0.0 or t_go <= params.steering.min_time_to_go_s:
                short[r, c] = dist
                continue
            tried.append((r, c, dist, (dn / dist, de / dist)))
    gots = achieved_displacements(s.bias_est_ne_mps, [(u[0] * cap, u[1] * cap) for *_, u in tried], t_go, pred,
                                  params)
    for (r, c, dist, u), got in zip(tried, gots, strict=True):
        along = (got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1]
        short[r, c] = max(dist - max(along, 0.0), 0.0)
    out = short <= tol
    if not out.any() and np.isfinite(short).any():
        out = short <= float(np.min(short)) + tol  # none in reach: the nearest misses
    return out


def reach_mask(s: GuidanceState, points_ne_m: npt.ArrayLike, pred: ImpactPrediction, params: GuidanceParams,
               tolerance_m: float, directions: int = 16) -> npt.NDArray[np.bool_]:
    """Which ground points (..., 2) the vehicle can still reach to within `tolerance_m`.

    As `reachable`, for many points: the furthest the vehicle gets along each of
    `directions` headings from where it drifts to is worked out once, and a
    point is reachable if its distance from there is within that reach
    (interpolated between headings) and the tolerance.
    """
    pts = np.asarray(points_ne_m, dtype=np.float64)
    t_go = pred.time_to_cv_s
    free, base = _drift(s, pred, params)
    dn, de = pts[..., 0] - base[0], pts[..., 1] - base[1]
    dist = np.hypot(dn, de)
    cap = min(params.steering.max_bias_speed_mps, params.steering.max_bias_accel_mps2 * max(t_go, 0.0))
    if cap <= 0.0 or t_go <= params.steering.min_time_to_go_s:
        out0: npt.NDArray[np.bool_] = np.nan_to_num(dist, nan=np.inf) <= tolerance_m
        return out0
    angles = np.arange(directions + 1) * (2.0 * math.pi / directions)
    along = np.empty(directions + 1)
    heads = [(math.cos(a), math.sin(a)) for a in angles[:-1]]
    gots = achieved_displacements(s.bias_est_ne_mps, [(u[0] * cap, u[1] * cap) for u in heads], t_go, pred, params)
    for k, (u, got) in enumerate(zip(heads, gots, strict=True)):
        along[k] = max((got[0] - free[0]) * u[0] + (got[1] - free[1]) * u[1], 0.0)
    along[-1] = along[0]
    reach = np.interp(np.mod(np.arctan2(de, dn), 2.0 * math.pi), angles, along)
    out: npt.NDArray[np.bool_] = np.nan_to_num(dist, nan=np.inf) <= reach + tolerance_m
    return out


def _divert_factor(points: npt.NDArray[np.float64], s: GuidanceState, pred: ImpactPrediction, pitch_m: float,
                   params: GuidanceParams) -> npt.NDArray[np.float64]:
    """1 + divert_weight x (distance from the drift point in subframe pitches), for points (..., 2)."""
    _, base = _drift(s, pred, params)
    d = np.hypot(points[..., 0] - base[0], points[..., 1] - base[1])
    out: npt.NDArray[np.float64] = 1.0 + params.divert_weight * np.nan_to_num(d, nan=0.0) / max(pitch_m, 1e-6)
    return out


def _spot_choice(s: GuidanceState, scan: Scan, pose: CameraPose, ground_z: float, pred: ImpactPrediction,
                 params: GuidanceParams, window_fraction: float = 0.0, distinct_ratio: float = 0.0,
                 max_level: float = 0.0, judge: FootprintJudge | None = None, why: list[str] | None = None,
                 ) -> tuple[tuple[float, float], tuple[int, int], float] | None:
    """The best-scoring reachable window of the scan: (ground point, subframe holding it, score).

    The window is `spot_window_m` wide, or `window_fraction` of the scan's
    width if that is more. With `distinct_ratio`, the best window counts only if
    its score is at most that fraction of the median window's; with `max_level`, no
    window brighter than that many times the median window's counts. With `judge`, the
    windows are scored by the true clearance at their ground points instead of by the
    image. None: no window can be placed or reached, none is distinct enough, or none
    beats the current site by the hysteresis margin (the site is then kept); `why`, if
    given, then gets the reason.
    """
    why = why if why is not None else []
    req = scan.request
    h = req.half_width_tan
    cu, cv = req.center_tan
    edges = rays_to_ground(pose, np.array([[cu - h, cv], [cu + h, cv]]), ground_z)
    if not np.all(np.isfinite(edges)):
        why.append("the scan's edge misses the ground")
        return None
    width_m = float(np.hypot(*(edges[1] - edges[0])))
    across = req.grid[1] * req.samples[1]
    window_m = max(params.spot_window_m, window_fraction * width_m)
    win = window_samples_for(window_m, width_m, across)
    if win >= min(req.grid[0] * req.samples[0], across):
        why.append("the scan is no larger than a window")
        return None
    sm = spot_map(scan.subframes, req, win)
    sample_m = width_m / across
    ground = rays_to_ground(pose, sm.center_tan, ground_z)
    if judge is not None:
        # the ground's truth in place of the image: 1 - clearance / 3 m, then the texture orders the clear ones
        clear = np.minimum(np.nan_to_num(np.asarray(judge(ground), dtype=np.float64), nan=0.0), 3.0)
        score = 1.0 - clear / 3.0 + 0.01 * relative_texture(sm)
    else:
        score = sm.score
        if params.spot_score == "shadow":
            clearance = shadow_clearance(scan.subframes, sample_m, params.shadow_threshold,
                                         params.shadow_min_area_m2)
            score = shadow_score(clearance, sm, params.shadow_cap_m, params.shadow_texture_weight)
        elif params.spot_score == "relief":
            toward_sun = _sun_in_mosaic(pose, req, ground_z, params)
            if toward_sun is None:
                return None
            heights = relief_heights(scan.subframes, sample_m, toward_sun, params.sun_elevation_deg,
                                     params.relief_level_m, params.relief_highpass_m)
            score = relief_score(heights, sm, max(1, int(round(params.relief_footprint_m / sample_m))))
        if params.spot_level_weight > 0.0:
            score = score + params.spot_level_weight * level_penalty(sm.level)
        if params.spot_neighbourhood > 0:
            score = neighbourhood_max(score, params.spot_neighbourhood)
    if params.divert_weight > 0.0:
        score = np.asarray(score * _divert_factor(ground, s, pred, width_m / req.grid[1], params))
    allowed = np.isfinite(ground[..., 0])
    counts = [f"{int(allowed.sum())} of {allowed.size} windows on the ground"]
    if params.reachability:
        allowed &= reach_mask(s, ground, pred, params, tolerance_m=0.25 * window_m)
        counts.append(f"{int(allowed.sum())} reachable")
    inside = None if _in_search(s, params) else _inside_bound(ground, s, params)  # a search field lies outside it
    if inside is not None and inside.any():
        allowed &= inside
    if max_level > 0.0:
        level = np.asarray(sm.level, dtype=np.float64)
        allowed &= level <= max_level * float(np.median(level))
        counts.append(f"{int(allowed.sum())} under the brightness ceiling")
    current: float | None = None
    if s.site_ne_m is not None:
        d = np.hypot(ground[..., 0] - s.site_ne_m[0], ground[..., 1] - s.site_ne_m[1])
        d = np.nan_to_num(d, nan=np.inf)
        k = np.unravel_index(int(np.argmin(d)), d.shape)
        still = not params.reachability or bool(allowed[k])
        if float(d[k]) <= 0.5 * window_m and still:
            current = float(score[k])
    pick = best_spot(score, allowed, current, params.hysteresis_margin)
    if pick is None:
        why.append(", ".join(counts) + ("; none beats the site by the hysteresis margin" if current is not None
                                        and allowed.any() else ""))
        return None
    if distinct_ratio > 0.0:
        finite = np.asarray(score)[np.isfinite(score)]
        if finite.size == 0 or not float(score[pick]) <= distinct_ratio * float(np.median(finite)):
            ratio = float(score[pick]) / float(np.median(finite)) if finite.size else math.nan
            why.append(f"the best allowed window scores {ratio:.2f} of the median, not {distinct_ratio:g} "
                       f"({', '.join(counts)})")
            return None
    uv = sm.center_tan[pick]
    rows, cols = req.grid
    col = int(min(max((uv[0] - (cu - h)) / (2 * h) * cols, 0), cols - 1))
    row = int(min(max((uv[1] - (cv - h)) / (2 * h) * rows, 0), rows - 1))
    return (float(ground[pick][0]), float(ground[pick][1])), (row, col), float(score[pick])


def _sun_in_mosaic(pose: CameraPose, request: ScanRequest, ground_z: float,
                   params: GuidanceParams) -> tuple[float, float] | None:
    """The direction toward the sun on the ground, in the scan mosaic (x along the elements, y down the lines).

    From the ground points of the mosaic's centre and of a step along each of its
    axes: the 2 x 2 map from mosaic to ground, inverted. None if a ray misses the ground.
    """
    cu, cv = request.center_tan
    step = 0.01 * request.half_width_tan
    g = rays_to_ground(pose, np.array([[cu, cv], [cu + step, cv], [cu, cv + step]]), ground_z)
    if not np.all(np.isfinite(g)):
        return None
    jac = np.column_stack([g[1] - g[0], g[2] - g[0]])  # (north, east) per unit step along x and y
    az = math.radians(params.sun_azimuth_deg)
    try:
        xy = np.linalg.solve(jac, np.array([math.cos(az), math.sin(az)]))
    except np.linalg.LinAlgError:
        return None
    return float(xy[0]), float(xy[1])


def _scan_bounds(pose: CameraPose, request: ScanRequest, ground_z: float) -> tuple[float, float, float, float] | None:
    """The north/east box of the ground a scan covers, or None if a corner ray misses the ground."""
    corners = footprints(pose, request, ground_z).reshape(-1, 2)
    if not np.all(np.isfinite(corners)):
        return None
    return (float(corners[:, 0].min()), float(corners[:, 0].max()),
            float(corners[:, 1].min()), float(corners[:, 1].max()))


def _near_site(centres: npt.NDArray[np.float64], s: GuidanceState,
               params: GuidanceParams) -> npt.NDArray[np.bool_] | None:
    """Which subframe sites lie within `site_step_max` pitches of the current site (None: no limit)."""
    if params.site_step_max <= 0.0 or s.site_ne_m is None:
        return None
    rows, cols = centres.shape[:2]
    steps = []
    if cols > 1:
        steps.append(np.hypot(*np.diff(centres, axis=1).reshape(-1, 2).T))
    if rows > 1:
        steps.append(np.hypot(*np.diff(centres, axis=0).reshape(-1, 2).T))
    pitch = _nanmedian(np.concatenate(steps)) if steps else math.nan
    if not math.isfinite(pitch):
        return None
    d = np.hypot(centres[..., 0] - s.site_ne_m[0], centres[..., 1] - s.site_ne_m[1])
    near: npt.NDArray[np.bool_] = np.nan_to_num(d, nan=np.inf) <= params.site_step_max * pitch * (1 + 1e-9)
    return near


def _inside_bound(centres: npt.NDArray[np.float64], s: GuidanceState,
                  params: GuidanceParams) -> npt.NDArray[np.bool_] | None:
    """Which subframe sites lie inside the site bound, or None when there is no bound."""
    if params.site_bound == "none" or s.site_bound_ne_m is None:
        return None
    n0, n1, e0, e1 = s.site_bound_ne_m
    n = centres[..., 0]
    e = centres[..., 1]
    inside: npt.NDArray[np.bool_] = (n >= n0) & (n <= n1) & (e >= e0) & (e <= e1)  # NaN: outside
    return inside


def _best_inside(fom: npt.NDArray[np.float64], inside: npt.NDArray[np.bool_], current: tuple[int, int] | None,
                 centres: npt.NDArray[np.float64], pred: ImpactPrediction) -> tuple[int, int]:
    """The lowest-scoring subframe inside the bound; none inside: the current site, else the one nearest the PIP."""
    if np.any(inside):
        return choose(np.where(inside, fom, np.inf), "min")
    if current is not None:
        return current
    d = np.hypot(centres[..., 0] - pred.impact_ne_m[0], centres[..., 1] - pred.impact_ne_m[1])
    return choose(np.nan_to_num(d, nan=np.inf), "min")


def _steer(s: GuidanceState, cyc: _Cycle, pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """Plan the bias from now toward the current site and command its first value."""
    if s.site_ne_m is None:
        return s
    disp = (s.site_ne_m[0] - pred.impact_ne_m[0], s.site_ne_m[1] - pred.impact_ne_m[1])
    if params.response_aware_steering:
        plan, got = _size_plan(s, disp, pred, params)
        cyc.predicted = (pred.impact_ne_m[0] + got[0], pred.impact_ne_m[1] + got[1])
    else:
        plan = plan_bias(disp, pred.time_to_cv_s, params.steering)
        rem = remaining_displacement(plan, 0.0)
        cyc.predicted = (pred.impact_ne_m[0] + rem[0], pred.impact_ne_m[1] + rem[1])
    if not params.steer:
        return replace(s, plan=plan, plan_start_us=cyc.now_us)
    cyc.bias = plan.v0_ne_mps
    cyc.decay = decay_at(plan, 0.0)
    cyc.target = s.site_ne_m
    return replace(s, plan=plan, plan_start_us=cyc.now_us, bias_cmd_ne_mps=plan.v0_ne_mps)


def _decide(s: GuidanceState, cyc: _Cycle, scan: Scan, vehicle: VehicleState, pose_now: CameraPose,
            ground_z: float, pred: ImpactPrediction, params: GuidanceParams,
            judge: FootprintJudge | None = None) -> GuidanceState:
    """Use a scan that passed its checks: score, choose, map, plan, and place the next scan."""
    if _in_search(s, params):
        return _search_decide(s, cyc, scan, vehicle, pose_now, ground_z, pred, params)
    fom = _score(scan, params, altitude_m(vehicle))
    pose_exp = _exposure_pose(scan, s)
    centres = footprint_centers(pose_exp, scan.request, ground_z)
    current = s.outstanding_site_index if s.site_ne_m is not None else None
    choice_fom = fom
    if params.reachability and s.site_ne_m is not None:
        reach = reachable(s, centres, pred, params)
        if reach.any():
            # unreachable subframes cannot win: worse than any reachable one, in order of their scores
            worst = float(np.nanmax(np.where(np.isfinite(fom), fom, np.nan))) if np.isfinite(fom).any() else 1.0
            choice_fom = np.where(reach, fom, 2.0 * abs(worst) + 1.0 + fom)
            choice_fom = np.where(np.isfinite(choice_fom), choice_fom, np.inf)
            if current is not None and not reach[current]:
                current = None
    if params.divert_weight > 0.0 and np.isfinite(centres).all():
        choice_fom = choice_fom * _divert_factor(centres, s, pred, _column_pitch_m(centres) or 1.0, params)
    rule = params.rule_low if _low(params, altitude_m(vehicle)) and params.rule_low != "same" else params.rule
    idx = choose(choice_fom, rule, current, params.hysteresis_margin)
    if params.site_bound == "first-scan" and s.site_bound_ne_m is None:
        s = replace(s, site_bound_ne_m=_scan_bounds(pose_exp, scan.request, ground_z))
    inside = _inside_bound(centres, s, params)
    if inside is not None and not inside[idx]:
        idx = _best_inside(choice_fom, inside, current, centres, pred)
    near = _near_site(centres, s, params)
    keep = near is not None and not bool(near.any())
    if near is not None and near.any() and not near[idx]:
        idx = _best_inside(choice_fom, near, current, centres, pred)
    holding = s.site_ne_m is not None and params.hold_alt_m > 0.0 and altitude_m(vehicle) <= params.hold_alt_m
    if holding and current is not None:
        idx = current
    cyc.foms = tuple(tuple(float(x) for x in row) for row in fom)
    s = replace(s, scans_accepted=s.scans_accepted + 1, last_scan_t_us=scan.t_exposure_us,
                decisions=s.decisions + 1)
    cand = (float(centres[idx][0]), float(centres[idx][1]))
    kept_idx = current if current is not None else (params.grid[0] // 2, params.grid[1] // 2)
    survey = params.survey_window_fraction > 0.0 and s.site_ne_m is None
    search = False
    spot = (params.spot_alt_m > 0.0 and altitude_m(vehicle) <= params.spot_alt_m and s.site_ne_m is not None
            and not holding)
    if survey or spot:
        if survey:
            got = _spot_choice(s, scan, pose_exp, ground_z, pred, params, params.survey_window_fraction,
                               params.survey_distinct_ratio, params.survey_max_level)
            search = got is None and params.survey_search_scans > 0
        else:
            got = _spot_choice(s, scan, pose_exp, ground_z, pred, params, params.spot_window_fraction, judge=judge)
        if got is not None:
            cand, idx, _ = got
        elif s.site_ne_m is not None:
            cand, idx = s.site_ne_m, kept_idx  # nothing reachable beats it: keep the site
        keep = False
    if (keep or holding) and s.site_ne_m is not None:
        # no subframe near the site, or below the hold altitude: keep it (and look at it again next cycle)
        cand, idx = s.site_ne_m, kept_idx
    alt = altitude_m(vehicle)
    if math.isfinite(cand[0]) and math.isfinite(cand[1]) and s.site_ne_m is not None:
        over = _over_budget(s, cand, pred, params)
        if over is not None:
            cyc.event("budget", f"site change refused: {over[0]:.2f} kg of steering propellant "
                                f"estimated, budget {over[1]:.2f} kg", estimated_kg=over[0], budget_kg=over[1],
                      site_n_m=cand[0], site_e_m=cand[1])
            cand, idx = s.site_ne_m, kept_idx
    refused: str | None = None
    if not (math.isfinite(cand[0]) and math.isfinite(cand[1])):
        refused = "its centre ray misses the ground"
    elif not params.point_gimbal and not _off_axis_ok(ground_to_tan(pose_now, cand[0], cand[1], ground_z), params):
        refused = "outside the total field of view"
    flat = [float(x) for x in fom.ravel()]
    if refused is None:
        s = replace(s, site_index=idx, site_ne_m=cand)
        cyc.chosen = idx
        anchor: tuple[int, int] | None = idx if params.scan_placement == "anchor" and not keep else None
    else:
        cyc.event("site_refused", f"subframe {idx} refused: {refused}", index=idx, reason=refused,
                  site_n_m=cand[0], site_e_m=cand[1])
        s = replace(s, sites_refused=s.sites_refused + 1)
        anchor = None
    s = _steer(s, cyc, pred, params)
    if refused is None:
        plan = s.plan
        v0 = plan.v0_ne_mps if plan is not None else (0.0, 0.0)
        cyc.event(
            "decision",
            f"alt {alt:.0f} m: site {idx[0]},{idx[1]} at N {cand[0]:.1f} E {cand[1]:.1f}, "
            f"bias {math.hypot(*v0):.1f} m/s",
            alt_m=alt, index=idx, site_n_m=cand[0], site_e_m=cand[1], foms=tuple(flat),
            fom_kind=params.fom_low if _low(params, alt) and params.fom_low != "same" else params.fom,
            rule=rule, pip_n_m=pred.impact_ne_m[0], pip_e_m=pred.impact_ne_m[1],
            time_to_go_s=pred.time_to_go_s, bias_n_mps=v0[0], bias_e_mps=v0[1],
            limited_by=plan.limited_by if plan is not None else None, request_id=scan.request.request_id,
            centres_ne_m=tuple(float(x) for x in centres.ravel()),
            steering_kg_est=extra_propellant_kg(s.extra_dv_mps, params),
        )
    if s.site_ne_m is not None and search:
        s = _search_start(s, cyc, scan, vehicle, pose_now, pose_exp, ground_z, params)
        return _to_mode(s, Mode.TRACK, cyc, "site chosen")
    if s.site_ne_m is not None:
        s = _place_request(s, cyc, vehicle, pose_now, ground_z, s.site_ne_m, anchor, True, params)
        return _to_mode(s, Mode.TRACK, cyc, "site chosen")
    s = _place_request(s, cyc, vehicle, pose_now, ground_z, pred.impact_ne_m, None, False, params)
    return _to_mode(s, Mode.ACQUIRE, cyc, "no site yet")


#: The search's fields around the first scan, in its widths along the flight direction and across it.
SEARCH_OFFSETS: tuple[tuple[int, int], ...] = ((1, 0), (0, -1), (0, 1), (-1, 0), (1, -1), (1, 1), (-1, -1), (-1, 1))


def _search_axes(pose: CameraPose, request: ScanRequest, ground_z: float, vehicle: VehicleState
                 ) -> tuple[tuple[float, float], tuple[float, float, float, float]] | None:
    """The scan's ground centre and its width along the flight direction and across it (as north, east)."""
    corners = footprints(pose, request, ground_z).reshape(-1, 2)
    centre = ray_to_ground(pose, request.center_tan[0], request.center_tan[1], ground_z)
    if centre is None or not np.all(np.isfinite(corners)):
        return None
    vn, ve = vehicle.vel_ned_mps[0], vehicle.vel_ned_mps[1]
    speed = math.hypot(vn, ve)
    ahead = (vn / speed, ve / speed) if speed > 0.1 else (1.0, 0.0)
    right = (-ahead[1], ahead[0])
    along = corners @ np.array(ahead)
    across = corners @ np.array(right)
    wa, wr = float(along.max() - along.min()), float(across.max() - across.min())
    return centre, (ahead[0] * wa, ahead[1] * wa, right[0] * wr, right[1] * wr)


def _site(s: GuidanceState) -> tuple[float, float]:
    assert s.site_ne_m is not None
    return s.site_ne_m


def _in_search(s: GuidanceState, params: GuidanceParams) -> bool:
    """Whether the outstanding scan looks at one of the survey's search fields."""
    return 0 < s.search_step <= params.survey_search_scans and s.site_ne_m is not None


def _search_field(s: GuidanceState, cyc: _Cycle, vehicle: VehicleState, pose_now: CameraPose, ground_z: float,
                  params: GuidanceParams) -> GuidanceState:
    """Place the scan of search field `s.search_step`, or, past the last, the scan of the site again."""
    assert s.site_ne_m is not None
    if (s.search_step <= params.survey_search_scans and s.search_origin_ne_m is not None
            and s.search_axes is not None):
        a, r = SEARCH_OFFSETS[s.search_step - 1]
        an, ae, rn, re = s.search_axes
        target = (s.search_origin_ne_m[0] + a * an + r * rn, s.search_origin_ne_m[1] + a * ae + r * re)
        cyc.event("search", f"search field {s.search_step} of {params.survey_search_scans} at "
                            f"N {target[0]:.0f} E {target[1]:.0f}", step=s.search_step,
                  target_n_m=target[0], target_e_m=target[1])
        return _place_request(s, cyc, vehicle, pose_now, ground_z, target, None, False, params)
    s = replace(s, search_step=params.survey_search_scans + 1)
    return _place_request(s, cyc, vehicle, pose_now, ground_z, _site(s), None, True, params)


def _search_start(s: GuidanceState, cyc: _Cycle, scan: Scan, vehicle: VehicleState, pose_now: CameraPose,
                  pose_exp: CameraPose, ground_z: float, params: GuidanceParams) -> GuidanceState:
    """No distinct smooth area in the first scan: the next scans look at the fields around it."""
    assert s.site_ne_m is not None
    axes = _search_axes(pose_exp, scan.request, ground_z, vehicle)
    if axes is None:  # the first scan's ground cannot be mapped: no search
        s = replace(s, search_step=params.survey_search_scans + 1)
        return _place_request(s, cyc, vehicle, pose_now, ground_z, _site(s), None, True, params)
    cyc.event("search", "no distinct smooth area in the first view: searching around it")
    s = replace(s, search_origin_ne_m=axes[0], search_axes=axes[1], search_step=1)
    return _search_field(s, cyc, vehicle, pose_now, ground_z, params)


def _search_decide(s: GuidanceState, cyc: _Cycle, scan: Scan, vehicle: VehicleState, pose_now: CameraPose,
                   ground_z: float, pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """A scan of a search field: its distinct reachable window, if any, becomes the site; the plan is renewed."""
    pose_exp = _exposure_pose(scan, s)
    fom = _score(scan, params, altitude_m(vehicle))
    cyc.foms = tuple(tuple(float(x) for x in row) for row in fom)
    s = replace(s, scans_accepted=s.scans_accepted + 1, last_scan_t_us=scan.t_exposure_us,
                decisions=s.decisions + 1)
    why: list[str] = []
    got = _spot_choice(s, scan, pose_exp, ground_z, pred, params, params.survey_window_fraction,
                       params.survey_distinct_ratio, params.survey_max_level, why=why)
    over = _over_budget(s, got[0], pred, params) if got is not None else None
    if got is not None and over is None:
        cand, idx, _ = got
        bound = _scan_bounds(pose_exp, scan.request, ground_z) if params.site_bound == "first-scan" else None
        s = replace(s, site_ne_m=cand, site_index=idx, search_step=params.survey_search_scans + 1,
                    site_bound_ne_m=bound or s.site_bound_ne_m)  # the site's ground is that field's now
        cyc.chosen = idx
        cyc.event("search", f"search field: a distinct smooth area at N {cand[0]:.1f} E {cand[1]:.1f}",
                  site_n_m=cand[0], site_e_m=cand[1])
    else:
        if over is not None:
            cyc.event("budget", f"search site refused: {over[0]:.2f} kg of steering propellant estimated, "
                                f"budget {over[1]:.2f} kg", estimated_kg=over[0], budget_kg=over[1])
        else:
            cyc.event("search", f"search field {s.search_step}: nothing taken ({'; '.join(why)})",
                      step=s.search_step)
        s = replace(s, search_step=s.search_step + 1)
    s = _steer(s, cyc, pred, params)
    plan = s.plan
    v0 = plan.v0_ne_mps if plan is not None else (0.0, 0.0)
    assert s.site_ne_m is not None
    cyc.event("decision", f"alt {altitude_m(vehicle):.0f} m: site at N {s.site_ne_m[0]:.1f} "
                          f"E {s.site_ne_m[1]:.1f}, bias {math.hypot(*v0):.1f} m/s (search)",
              alt_m=altitude_m(vehicle), index=s.site_index, site_n_m=s.site_ne_m[0], site_e_m=s.site_ne_m[1],
              foms=tuple(float(x) for x in fom.ravel()), fom_kind=params.fom, rule="survey",
              pip_n_m=pred.impact_ne_m[0], pip_e_m=pred.impact_ne_m[1], time_to_go_s=pred.time_to_go_s,
              bias_n_mps=v0[0], bias_e_mps=v0[1], limited_by=plan.limited_by if plan is not None else None,
              request_id=scan.request.request_id, steering_kg_est=extra_propellant_kg(s.extra_dv_mps, params))
    if _in_search(s, params):
        s = _search_field(s, cyc, vehicle, pose_now, ground_z, params)
    else:
        s = _place_request(s, cyc, vehicle, pose_now, ground_z, _site(s), None, True, params)
    return _to_mode(s, Mode.TRACK, cyc, "site chosen")


def _designated(s: GuidanceState, cyc: _Cycle, site: tuple[float, float], alt: float,
                pred: ImpactPrediction, params: GuidanceParams) -> GuidanceState:
    """Steer to a designated site: a new bias plan from the current PIP every cycle, no scans."""
    site = (float(site[0]), float(site[1]))
    if not (math.isfinite(site[0]) and math.isfinite(site[1])):
        return _fallback(s, cyc, "designated site not finite", params)
    new = s.site_ne_m != site
    s = replace(s, site_ne_m=site, site_index=None, outstanding=None, outstanding_t_us=None,
                outstanding_site_index=None)
    s = _steer(s, cyc, pred, params)
    if new:
        plan = s.plan
        v0 = plan.v0_ne_mps if plan is not None else (0.0, 0.0)
        s = replace(s, decisions=s.decisions + 1)
        cyc.event("decision", f"alt {alt:.0f} m: designated site at N {site[0]:.1f} E {site[1]:.1f}, "
                              f"bias {math.hypot(*v0):.1f} m/s",
                  alt_m=alt, index=None, site_n_m=site[0], site_e_m=site[1], designated=True,
                  pip_n_m=pred.impact_ne_m[0], pip_e_m=pred.impact_ne_m[1], time_to_go_s=pred.time_to_go_s,
                  bias_n_mps=v0[0], bias_e_mps=v0[1], limited_by=plan.limited_by if plan is not None else None)
    return _to_mode(s, Mode.TRACK, cyc, "site designated")


def _active(s: GuidanceState, cyc: _Cycle, inputs: GuidanceInputs, vehicle: VehicleState,
            params: GuidanceParams) -> GuidanceState:
    """ACQUIRE, TRACK or FALLBACK with a fresh vehicle state above the lock altitude."""
    ground_z = ground_z_ned_m(vehicle)
    cyc.ground_z = ground_z
    alt = altitude_m(vehicle)
    try:
        pose_now = camera_pose(vehicle, params)
        vel = bias_free_velocity(vehicle.vel_ned_mps, s.bias_est_ne_mps)
        pred = predict_impact(vehicle.pos_ned_m, vel, alt, params.contour, step_s=params.predict_step_s,
                              accel_limits_mps2=(params.thrust_accel_min_mps2, params.thrust_accel_max_mps2),
                              keep_path=params.response_aware_steering, path_spacing_s=1.0)
    except InputError as exc:
        return _fallback(s, cyc, f"no impact prediction: {exc}", params)
    cyc.pip = pred.impact_ne_m
    cyc.t_go = pred.time_to_go_s
    if inputs.designated_site_ne_m is not None:
        return _designated(s, cyc, inputs.designated_site_ne_m, alt, pred, params)

    scan = inputs.scan
    if scan is not None:
        key = (int(scan.request.request_id), int(scan.frame_counter))
        if key != s.last_scan_key:
            s = replace(s, last_scan_key=key)
            problem = _scan_problem(scan, s, cyc.now_us, params)
            if problem is None:
                try:
                    return _decide(s, cyc, scan, vehicle, pose_now, ground_z, pred, params,
                                   inputs.footprint_judge)
                except InputError as exc:
                    problem = str(exc)
            cyc.event("scan_rejected", f"scan {key[1]} refused: {problem}", request_id=key[0],
                      frame_counter=key[1], reason=problem)
            s = replace(s, scans_rejected=s.scans_rejected + 1)
            answered = s.outstanding is not None and key[0] == s.outstanding.request_id
            s = _fallback(s, cyc, f"bad scan: {problem}", params)
            if answered or s.outstanding is None:
                s = _request_default(s, cyc, vehicle, pose_now, ground_z, pred, params)
            return s

    # No new scan this cycle.
    if s.outstanding is None or s.outstanding_t_us is None:
        s = _request_default(s, cyc, vehicle, pose_now, ground_z, pred, params)
    else:
        waited_s = (cyc.now_us - s.outstanding_t_us) / _US
        if waited_s > params.scan_timeout_s:
            rid = s.outstanding.request_id
            s = _fallback(s, cyc, f"scan late: request {rid} unanswered for {waited_s:.1f} s", params)
            return _request_default(s, cyc, vehicle, pose_now, ground_z, pred, params)
    if s.mode is Mode.FALLBACK:
        zero = (0.0, 0.0) if params.steer and params.fallback_zero_bias else None
        cyc.bias = zero
        return replace(s, bias_cmd_ne_mps=zero)
    if s.mode is Mode.TRACK and s.plan is not None and s.plan_start_us is not None:
        # Waiting for the answer: hold the plan made on the last good scan.
        t = (cyc.now_us - s.plan_start_us) / _US
        rem = remaining_displacement(s.plan, t)
        cyc.predicted = (pred.impact_ne_m[0] + rem[0], pred.impact_ne_m[1] + rem[1])
        if params.steer:
            cyc.bias = bias_at(s.plan, t)
            cyc.decay = decay_at(s.plan, t)
            cyc.target = s.site_ne_m
            return replace(s, bias_cmd_ne_mps=cyc.bias)
    return s


def estimate_bias(bias_ne_mps: tuple[float, float], command_ne_mps: tuple[float, float] | None,
                  dt_s: float, alt_m: float, params: GuidanceParams) -> tuple[float, float]:
    """The vehicle's applied bias `dt_s` later, holding `command_ne_mps` (None: zero).

    The vehicle's response as the flight software models it: the command is
    clipped to the altitude envelope, and the applied bias follows it with a
    first-order lag `bias_response_s`, its rate limited to `bias_max_accel_mps2`.
    Predicting from the measured velocity minus this estimate (not minus the
    command) keeps the PIP steady while the vehicle is still building the bias.
    """
    cn, ce = command_ne_mps if command_ne_mps is not None else (0.0, 0.0)
    if params.bias_envelope_per_s > 0.0:
        lim = params.bias_envelope_per_s * max(alt_m - params.contour.const_velocity_alt_m, 0.0)
        mag = math.hypot(cn, ce)
        if mag > lim:
            k = lim / mag if mag > 0.0 else 0.0
            cn, ce = cn * k, ce * k
    bn, be = bias_ne_mps
    n = max(1, int(math.ceil(dt_s / 0.05)))
    h = dt_s / n
    for _ in range(n):
        if params.bias_response_s > 0.0:
            rn, re = (cn - bn) / params.bias_response_s, (ce - be) / params.bias_response_s
        else:
            rn, re = (cn - bn) / h, (ce - be) / h
        r = math.hypot(rn, re)
        if r > params.bias_max_accel_mps2:
            rn, re = rn * params.bias_max_accel_mps2 / r, re * params.bias_max_accel_mps2 / r
        bn, be = bn + rn * h, be + re * h
    return (bn, be)


def extra_thrust_accel_mps2(vel_ned_mps: tuple[float, float, float] | None, bias_ne_mps: tuple[float, float],
                            bias_accel_ne_mps2: tuple[float, float], alt_m: float, params: GuidanceParams) -> float:
    """How much more thrust acceleration the vehicle needs while its bias changes at `bias_accel_ne_mps2`.

    The gravity turn is flown on the velocity less the bias, u = v - b, with the
    thrust a_T opposite u; the bias acceleration a_b adds to it, so the engines
    deliver |a_b - a_T u/|u|| = sqrt(a_T^2 - 2 a_T (u/|u|).a_b + a_b^2) instead of
    a_T. Braking the motion (a_b against u) costs to first order, speeding it up
    saves as much; across a bias plan the two cancel only where the flight path
    keeps its angle, and it steepens on the way down. a_T is the contour's throttle
    law at the present state (`nominal_thrust_accel_mps2` when the velocity is not
    known or too slow to have a direction); without a velocity the direction term
    is left out.
    """
    abn, abe = bias_accel_ne_mps2
    a_b2 = abn * abn + abe * abe
    a_t = params.nominal_thrust_accel_mps2
    dot = 0.0
    if vel_ned_mps is not None:
        un, ue, ud = vel_ned_mps[0] - bias_ne_mps[0], vel_ned_mps[1] - bias_ne_mps[1], vel_ned_mps[2]
        speed = math.sqrt(un * un + ue * ue + ud * ud)
        if speed > REST_SPEED_MPS and alt_m > params.contour.const_velocity_alt_m:
            psi = math.acos(max(-1.0, min(1.0, ud / speed)))
            a_t = params.contour.thrust_accel_mps2(speed, psi, alt_m)
            dot = (un * abn + ue * abe) / speed
    return math.sqrt(max(a_t * a_t - 2.0 * a_t * dot + a_b2, 0.0)) - a_t


def _track_bias(s: GuidanceState, now_us: int, alt_m: float, params: GuidanceParams,
                vel_ned_mps: tuple[float, float, float] | None = None) -> GuidanceState:
    """Move the applied-bias estimate on to `now_us` under the command in force since the last cycle,
    and the estimate of the steering's extra delta-v with it (`extra_thrust_accel_mps2`)."""
    if s.bias_est_t_us is None or now_us <= s.bias_est_t_us:
        return replace(s, bias_est_t_us=now_us if s.bias_est_t_us is None else s.bias_est_t_us)
    dt = (now_us - s.bias_est_t_us) / _US
    cmd = s.bias_cmd_ne_mps if params.steer else None
    if cmd is not None and s.plan is not None and s.plan_start_us is not None and dt > VEHICLE_BIAS_HOLD_S:
        # No command for longer than the vehicle's bias hold (a lost link): it held the last one, then
        # flew the plan on along its decay. Followed in steps, the first the hold.
        t_us, est, spent = s.bias_est_t_us, s.bias_est_ne_mps, s.extra_dv_mps
        while t_us < now_us:
            held = t_us == s.bias_est_t_us
            t_next = min(now_us, t_us + int((VEHICLE_BIAS_HOLD_S if held else _FLOWN_STEP_S) * _US))
            c = cmd if held else bias_at(s.plan, (0.5 * (t_us + t_next) - s.plan_start_us) / _US)
            est, spent = _bias_step(est, spent, c, (t_next - t_us) / _US, alt_m, params, vel_ned_mps)
            t_us = t_next
        return replace(s, bias_est_ne_mps=est, bias_est_t_us=now_us, extra_dv_mps=spent)
    est, spent = _bias_step(s.bias_est_ne_mps, s.extra_dv_mps, cmd, dt, alt_m, params, vel_ned_mps)
    return replace(s, bias_est_ne_mps=est, bias_est_t_us=now_us, extra_dv_mps=spent)


_FLOWN_STEP_S = 0.25
"""Step of following a plan the vehicle flies out on its own."""


def _bias_step(est0: tuple[float, float], spent: float, cmd: tuple[float, float] | None, dt: float, alt_m: float,
               params: GuidanceParams, vel_ned_mps: tuple[float, float, float] | None
               ) -> tuple[tuple[float, float], float]:
    """The applied-bias estimate and the steering's delta-v `dt` later under `cmd`."""
    est = estimate_bias(est0, cmd, dt, alt_m, params)
    a_b = ((est[0] - est0[0]) / dt, (est[1] - est0[1]) / dt)
    mid = (0.5 * (est[0] + est0[0]), 0.5 * (est[1] + est0[1]))
    return est, spent + dt * extra_thrust_accel_mps2(vel_ned_mps, mid, a_b, alt_m, params)


def extra_propellant_kg(dv_mps: float, params: GuidanceParams) -> float:
    """Propellant for an extra delta-v `dv_mps` (rocket equation at `vehicle_mass_kg`, `isp_s`)."""
    return params.vehicle_mass_kg * (1.0 - math.exp(-max(dv_mps, 0.0) / (params.isp_s * STANDARD_GRAVITY_MPS2)))


def _plan_cost_mps(s: GuidanceState, site: tuple[float, float], pred: ImpactPrediction,
                   params: GuidanceParams) -> float:
    """Estimated extra delta-v of flying from the bias applied now to `site`."""
    disp = (site[0] - pred.impact_ne_m[0], site[1] - pred.impact_ne_m[1])
    if params.response_aware_steering:
        plan, _ = _size_plan(s, disp, pred, params)
    else:
        plan = plan_bias(disp, pred.time_to_cv_s, params.steering)
    return delta_v_cost_mps(plan, thrust_accel_mps2=params.nominal_thrust_accel_mps2,
                            ramp_accel_mps2=params.bias_max_accel_mps2, from_bias_ne_mps=s.bias_est_ne_mps)


def _over_budget(s: GuidanceState, cand: tuple[float, float], pred: ImpactPrediction,
                 params: GuidanceParams) -> tuple[float, float] | None:
    """(estimated kg with the new site, budget) if moving to `cand` breaks the budget, else None."""
    if params.divert_budget_kg <= 0.0 or s.site_ne_m is None or cand == s.site_ne_m:
        return None
    new = _plan_cost_mps(s, cand, pred, params)
    keep = _plan_cost_mps(s, s.site_ne_m, pred, params)
    total = extra_propellant_kg(s.extra_dv_mps + new, params)
    if total > params.divert_budget_kg and new > keep:
        return total, params.divert_budget_kg
    return None


def step(state: GuidanceState, inputs: GuidanceInputs,
         params: GuidanceParams) -> tuple[GuidanceState, Commands, tuple[Event, ...]]:
    """One guidance cycle at vehicle time `inputs.now_us`: the new state, the commands, the events."""
    cyc = _Cycle(inputs.now_us)
    s = replace(state, t_us=inputs.now_us, cycles=state.cycles + 1)
    if s.mode is Mode.LANDED:
        return s, cyc.commands(), ()
    vehicle = inputs.vehicle
    stale = _stale_reason(vehicle, inputs.now_us, params)
    if stale is None and vehicle is not None:
        s = replace(s, last_state_t_us=vehicle.t_us)
        alt = altitude_m(vehicle)
        s = _track_bias(s, inputs.now_us, alt, params, vehicle.vel_ned_mps)
        if s.mode is Mode.FALLBACK and s.fallback_reason == _NO_STATE and s.plan is not None:
            s = _to_mode(s, Mode.TRACK, cyc, "vehicle state back: the plan it flew on is taken up")
        if vehicle.landed or (params.landed_alt_m is not None and alt <= params.landed_alt_m):
            s = _to_mode(s, Mode.LANDED, cyc, "touchdown")
            s = replace(s, outstanding=None, outstanding_t_us=None, plan=None, plan_start_us=None,
                        bias_cmd_ne_mps=None)
            return s, cyc.commands(), tuple(cyc.events)
        if s.mode is not Mode.LOCKED and alt <= params.lock_alt_m:
            s = _to_mode(s, Mode.LOCKED, cyc, f"below the lock altitude ({alt:.1f} m)")
            s = replace(s, outstanding=None, outstanding_t_us=None, plan=None, plan_start_us=None)
        elif s.mode is Mode.STANDBY and alt <= params.activation_alt_m:
            s = _to_mode(s, Mode.ACQUIRE, cyc, f"activation altitude reached ({alt:.0f} m)")
    if s.mode is Mode.STANDBY:
        return s, cyc.commands(), tuple(cyc.events)
    if s.mode is Mode.LOCKED:
        zero = (0.0, 0.0) if params.steer else None
        cyc.bias = zero
        s = replace(s, bias_cmd_ne_mps=zero)
        return s, cyc.commands(), tuple(cyc.events)
    if stale is not None or vehicle is None:
        s = _fallback(s, cyc, stale or _NO_STATE, params)
        return s, cyc.commands(), tuple(cyc.events)
    s = _active(s, cyc, inputs, vehicle, params)
    return s, cyc.commands(), tuple(cyc.events)
