"""The guidance's types: its parameters, one cycle's inputs and commands, its events and its state.

Shared by the modules of the guidance step (`avgs_fsw.core.guidance`, the state
machine; `site`, the site choice; `planning`, the bias plan, the reach and the
bias estimate; `scanning`, the scan requests), which all import from here and
never from each other in a circle. Everything public here is also importable
from `avgs_fsw.core.guidance`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.geometry import CameraPose
from avgs_fsw.core.labrating import LabRatingParams
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q, quat_multiply
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.steering import BiasPlan, SteeringLimits
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import ParamError
from avgs_fsw.params import param

FootprintJudge = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]
"""Metres from each ground point (..., 2) to unsafe ground: a judge that knows the ground."""


_US = 1_000_000


_NO_STATE = "no vehicle state"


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
    """Everything the guidance step is configured with.

    The defaults are this project's guidance (the `guided` mode of `hil.sil.MODES`,
    docs/validation.md says what each setting is worth); the paper's two systems
    (`guided-digital`, `guided-lab`) are overrides of them (`hil.sil.PAPER_RULES`).
    """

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
    fom: str = param("gradient", choices=("digital", "lab", "gradient"),
                     doc="figure of merit (gradient: fine-texture contrast over the mean level, "
                         "avgs_fsw.core.texture; digital, lab: the paper's two systems)")
    rule: str = param("min", choices=("min", "row-column"),
                      doc="site choice rule (min: the lowest subframe; row-column: the paper's digital "
                          "simulation's)")
    hysteresis_margin: float = param(0.1, unit="1", min=0.0, max=10.0,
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
    point_gimbal: bool = param(True, doc="point a gimbal at each scan (false: place scans "
                                         "electronically in the total field of view, the paper's)")
    mount_q_wxyz: tuple[float, float, float, float] = param(
        NADIR_NORTH_UP_Q, unit="", min=-1.0, max=1.0,
        doc="camera-to-body rotation of a fixed camera (default: boresight along body z, "
            "image up along body x)")
    fallback_zero_bias: bool = param(True, doc="command a zero bias in fallback (false: send nothing)")
    scan_placement: str = param("centre", choices=("anchor", "centre"),
                                doc="anchor: the chosen subframe's centre stays where it was (the paper); "
                                    "centre: the next scan is centred on the site, so the site can move "
                                    "one subframe in any direction at each decision")
    site_bound: str = param("first-scan", choices=("none", "first-scan"),
                            doc="first-scan: sites only inside the ground the first decision's scan covered "
                                "(as the paper's laboratory runs); none: anywhere in view")
    site_step_max: float = param(1.5, unit="subframe", min=0.0, max=100.0,
                                 doc="a new site lies at most this many subframe pitches from the current "
                                     "one; a scan with none that near (one moved to stay in the total field "
                                     "of view) keeps the site (0: no limit, the paper's rules)")
    low_alt_m: float = param(300.0, unit="m", min=0.0, max=100000.0,
                             doc="at and below this altitude `fom_low` and `rule_low` replace `fom` and "
                                 "`rule` (two scales: what tells rough from smooth from high up is not "
                                 "what finds the rocks near the ground); 0: one figure of merit throughout")
    fom_low: str = param("digital", choices=("same", "digital", "lab", "gradient"),
                         doc="figure of merit at and below `low_alt_m` (where rocks are resolved, the "
                             "digital one finds them better); same: `fom`")
    rule_low: str = param("min", choices=("same", "min", "row-column"),
                          doc="site rule at and below `low_alt_m`; same: `rule`")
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
    spot_alt_m: float = param(200.0, unit="m", min=0.0, max=10000.0,
                              doc="at and below this altitude the site is the smoothest footprint-sized "
                                  "window of the whole scan the vehicle can reach, not a subframe centre "
                                  "(avgs_fsw.core.spot); 0: subframe centres down to the lock altitude")
    divert_weight: float = param(0.0, unit="1/subframe", min=0.0, max=100.0,
                                 doc="scores are raised by this fraction per subframe pitch of distance "
                                     "from where the vehicle lands if it changes nothing (stay near the "
                                     "PIP when the ground there is about as good); 0: off")
    spot_window_m: float = param(4.0, unit="m", min=0.1, max=1000.0,
                                 doc="width on the ground of the windows scored below `spot_alt_m` "
                                     "(the lander's footprint and a margin)")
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
    relief_level_m: float = param(3.0, unit="m", min=0.1, max=100.0,
                                  doc="with `spot_score = relief`: the ground over which the flat "
                                      "ground's brightness is taken")
    relief_highpass_m: float = param(3.0, unit="m", min=0.1, max=100.0,
                                     doc="with `spot_score = relief`: heights are relative to their mean "
                                         "over this length along the sun")
    shadow_cap_m: float = param(2.0, unit="m", min=0.1, max=100.0,
                                doc="with `spot_score = shadow`: clearances beyond this are equally good "
                                    "(then the texture decides)")
    survey_window_fraction: float = param(0.125, unit="1", min=0.0, max=0.5,
                                          doc="the first site is the smoothest reachable window this "
                                              "fraction of the first scan's width wide (a smooth area "
                                              "anywhere in the view, not one of nine subframe centres); "
                                              "0: the first site is a subframe centre")
    survey_distinct_ratio: float = param(0.76, unit="1", min=0.0, max=1.0,
                                         doc="the survey's window is taken only if its score is at most this "
                                             "fraction of the median window's (a distinctly smoother area in "
                                             "view); else the first site is a subframe centre; 0: always taken")
    survey_max_level: float = param(1.3, unit="1", min=0.0, max=100.0,
                                    doc="in the survey, no window brighter than this many times the median "
                                        "window counts (a slope facing a low sun is bright); 0: no limit")
    response_aware_steering: bool = param(True, doc="size each bias plan for the displacement the vehicle "
                                                   "will achieve (its lag, rate limit and envelope, from the "
                                                   "bias already applied), not for the ideal v0 T / 2")
    reachability: bool = param(True, doc="choose only among subframes the vehicle can still reach "
                                         "(an improvement on the paper's rules; false: the paper's)")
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
    # slopes
    slope_refusal: bool = param(True, doc="refuse candidate sites whose tilt along the sun, estimated from their "
                                          "brightness against the first scan's median (avgs_fsw.core.slope), exceeds "
                                          "`slope_limit_deg` less `slope_margin_deg`; needs `sun_elevation_deg` "
                                          "(false: the paper's, which has none)")
    slope_limit_deg: float = param(10.0, unit="deg", min=1.0, max=60.0,
                                   doc="steepest ground to touch down on (the hazard criterion's max_slope_deg)")
    slope_margin_deg: float = param(1.0, unit="deg", min=0.0, max=30.0,
                                    doc="candidates are refused from the limit less this (the estimate's error); "
                                        "at most half the limit counts")
    slope_window_m: float = param(10.0, unit="m", min=0.5, max=1000.0,
                                  doc="width of the ground at a subframe's centre whose mean brightness gives "
                                      "its slope (the windows of the footprint-scale choice use their own)")

    # adaptive scanning
    adaptive_scan: bool = param(False, doc="below `adaptive_alt_m`, each exposure is a coarse survey raster and "
                                           "fine rasters over the best candidate footprints of the last scan "
                                           "(the current site first), and the site is chosen on the fine "
                                           "samples (avgs_fsw.core.scanning); needs a camera that reads "
                                           "several rasters per exposure")
    adaptive_alt_m: float = param(400.0, unit="m", min=0.0, max=10000.0,
                                  doc="at and below this altitude, with a site chosen, exposures are adaptive")
    adaptive_survey_samples: tuple[int, int] = param((80, 80), unit="sample", min=2, max=4096,
                                                     doc="lines, elements of each survey subframe in an "
                                                         "adaptive exposure (fewer than `samples`: the fine "
                                                         "rasters take the rest of the cycle's samples)")
    adaptive_fine_count: int = param(3, min=1, max=8, doc="fine rasters per exposure: the current site and the "
                                                          "next-best footprints of the survey")
    adaptive_fine_samples: int = param(100, unit="sample", min=8, max=1024,
                                       doc="samples across each (square, one-subframe) fine raster")
    adaptive_fine_m: float = param(10.0, unit="m", min=1.0, max=1000.0,
                                   doc="ground width of each fine raster (the footprint window and room "
                                       "to move it)")
    adaptive_zoom: float = param(2.0, unit="1", min=1.0, max=100.0,
                                 doc="zoom of an adaptive exposure (all its rasters, so no zoom change), "
                                     "lowered to what keeps every raster inside the zoomed field of view")
    adaptive_sample_budget: int = param(88000, unit="sample", min=1, max=10_000_000,
                                        doc="samples an adaptive exposure may hold in all; fine rasters that "
                                            "do not fit are left out (0.88 s at 100 kHz leaves the camera's "
                                            "retraces and settles within its 0.95 s)")
    adaptive_fine_score: str = param("texture", choices=("texture", "peak"),
                                     doc="how a fine raster's footprint windows are scored: their mean fine "
                                         "texture (as the survey's), or their strongest local feature (the "
                                         "largest 3x3-smoothed departure from the local level, over the "
                                         "mean level: one rock or its shadow in the footprint counts)")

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
    """One of: state, decision, fallback, scan_rejected, site_refused, slope_refused, budget, request."""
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
    fallback_reason: str | None = None
    cycles: int = 0
    decisions: int = 0
    scans_requested: int = 0
    scans_accepted: int = 0
    scans_rejected: int = 0
    fallbacks: int = 0
    sites_refused: int = 0
    slope_reference_fs: float | None = None
    """The level ground's brightness for the slope refusal: the median of the first scan used (the widest
    view), kept for the landing, as the later, narrower scans may lie wholly on one slope."""

    # adaptive scanning
    fine_candidates_ne_m: tuple[tuple[float, float], ...] = ()
    """Ground points the next adaptive exposure puts its fine rasters on (the site first)."""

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


def _stale_reason(vehicle: VehicleState | None, now_us: int, params: GuidanceParams) -> str | None:
    if vehicle is None:
        return "no vehicle state"
    age_s = (now_us - vehicle.t_us) / _US
    if age_s > params.state_timeout_s:
        return f"vehicle state {age_s:.2f} s old (timeout {params.state_timeout_s:g} s)"
    if vehicle.oldest_part_t_us is not None and (now_us - vehicle.oldest_part_t_us) / _US > params.state_timeout_s:
        part_s = (now_us - vehicle.oldest_part_t_us) / _US
        return f"part of the vehicle state {part_s:.2f} s old (timeout {params.state_timeout_s:g} s)"
    values = (*vehicle.pos_ned_m, *vehicle.vel_ned_mps, *vehicle.att_q_wxyz)
    if not all(math.isfinite(v) for v in values):
        return "vehicle state not finite"
    if vehicle.alt_agl_m is not None and not math.isfinite(vehicle.alt_agl_m):
        return "vehicle altitude not finite"
    return None
