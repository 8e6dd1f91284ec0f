"""Scenarios: the world of a run (surface, sun, lander, camera, noise), its start, and its timing.

A scenario is a TOML file. Shipped ones live in `sim_bridge/scenarios/` and
are named by their file stem (`paper-digital`, `paper-lab`, ...); any other
path is read as a file. Tables (every key optional unless marked):

    name, description
    [surface]    preset (required), seed (the surface's own; default: the run seed)
                 and that preset's parameters
    [sun]        elevation_deg, azimuth_deg
    [initial]    start: each value a number or a [low, high] uniform range
    [lander]     sim_bridge.lander.LanderParams
    [hazard]     sim_bridge.surface.hazard.HazardParams (also the touchdown limits)
    [touchdown]  sim_bridge.lander.TouchdownLimits
    [camera]     sim_bridge.camera.params.CameraParams, and `driver`: the flight
                 software's camera driver as DRIVER[:options] (default: this
                 simulated camera over Zenoh; see docs/camera-drivers.md)
    [gimbal]     sim_bridge.camera.params.GimbalParams
    [navigation] sim_bridge.lander.NavParams
    [run]        cycle period, state rate, limits
    [guidance]   passed to the flight software (avgs_fsw GuidanceParams), not used here

Every table is checked on load; a bad key or value is one error naming the
file, the table and the key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from avgs_fsw.errors import ParamError
from avgs_fsw.params import from_mapping, merge_mappings, param, to_mapping
from sim_bridge.camera.params import CameraParams, GimbalParams
from sim_bridge.errors import SimError
from sim_bridge.lander import LanderParams, NavParams, TouchdownLimits
from sim_bridge.surface.hazard import HazardParams
from sim_bridge.surface.presets import PRESETS, preset_params
from sim_bridge.surface.shading import Sun


class ScenarioError(SimError, ValueError):
    """A scenario cannot be found or read, or one of its values is wrong."""


@dataclass(frozen=True, slots=True)
class SunParams:
    """Where the sun is (the paper's lab runs: 60 deg from the normal, so 30 deg elevation)."""

    elevation_deg: float = param(30.0, unit="deg", min=0.5, max=90.0, doc="above the horizon")
    azimuth_deg: float = param(270.0, unit="deg", min=-360.0, max=360.0,
                               doc="direction to the sun, from north toward east")

    def sun(self) -> Sun:
        return Sun(self.elevation_deg, self.azimuth_deg)


Range = tuple[float, float]


@dataclass(frozen=True, slots=True)
class InitialRanges:
    """Distributions of the start state: uniform over [low, high] (equal ends: a fixed value).

    The start position is chosen so that the *unguided* lander would touch
    down at the aim point; aims are relative to the surface centre.
    """

    alt_m: Range = param((1500.0, 1500.0), unit="m", min=20.0, max=5000.0,
                         doc="start altitude above the ground")
    on_contour: bool = param(False, doc="start on the descent contour (speed from the contour); "
                                        "false: start at ignition with speed_mps")
    speed_mps: Range = param((60.0, 60.0), unit="m/s", min=0.0, max=200.0,
                             doc="start speed (ignored on the contour)")
    flight_path_angle_deg: Range = param((20.0, 20.0), unit="deg", min=0.0, max=80.0,
                                         doc="velocity angle from the vertical")
    heading_deg: Range = param((0.0, 360.0), unit="deg", min=-360.0, max=720.0,
                               doc="direction of the horizontal velocity, from north")
    aim_north_m: Range = param((-100.0, 100.0), unit="m", min=-1e5, max=1e5,
                               doc="unguided touchdown point, north of the surface centre")
    aim_east_m: Range = param((-100.0, 100.0), unit="m", min=-1e5, max=1e5,
                              doc="unguided touchdown point, east of the surface centre")


@dataclass(frozen=True, slots=True)
class RunParams:
    """Timing of a run."""

    cycle_s: float = param(1.0, unit="s", min=0.05, max=10.0, doc="guidance cycle period")
    state_rate_hz: float = param(20.0, unit="Hz", min=1.0, max=1000.0,
                                 doc="navigation state messages per second of vehicle time")
    max_sim_s: float = param(150.0, unit="s", min=1.0, max=3600.0, doc="give up after this long")
    lockstep_timeout_s: float = param(10.0, unit="s", min=0.05, max=600.0,
                                      doc="wall time to wait at a cycle boundary before a missed cycle")
    lockstep_resend_s: float = param(0.05, unit="s", min=0.01, max=60.0,
                                     doc="while a cycle's answer is awaited, the boundary's state set again this "
                                         "often (wall time), for a link that lost it or the answer")
    connect_timeout_s: float = param(60.0, unit="s", min=0.1, max=3600.0,
                                     doc="wall time to wait for the flight software's first heartbeat")
    bias_timeout_s: float = param(2.5, unit="s", min=0.0, max=60.0,
                                  doc="a bias without a decay not refreshed for this long (vehicle time) is dropped")
    bias_flyout_max_s: float = param(60.0, unit="s", min=0.0, max=600.0,
                                     doc="a decaying bias not refreshed for this long (vehicle time) is dropped, "
                                         "wherever its decay stands")
    record_rate_hz: float = param(10.0, unit="Hz", min=0.1, max=1000.0,
                                  doc="trajectory samples per second in the run record")


@dataclass(frozen=True, slots=True)
class Scenario:
    """A checked scenario."""

    name: str
    description: str
    source: str
    surface_preset: str
    surface_params: Any
    surface_seed: int | None
    """The surface's own seed; None: the run seed draws the surface too."""
    sun: SunParams
    initial: InitialRanges
    lander: LanderParams
    hazard: HazardParams
    touchdown: TouchdownLimits
    camera: CameraParams
    gimbal: GimbalParams
    navigation: NavParams
    run: RunParams
    guidance: Mapping[str, Any] = field(default_factory=dict)
    camera_driver: str = ""
    """The flight software's camera driver, `DRIVER[:options]` ([camera] driver; empty: the simulated camera)."""

    def to_mapping(self) -> dict[str, Any]:
        """The resolved scenario as plain data (what a run directory records)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "surface": {"preset": self.surface_preset,
                        **({"seed": self.surface_seed} if self.surface_seed is not None else {}),
                        **to_mapping(self.surface_params)},
            "sun": to_mapping(self.sun),
            "initial": to_mapping(self.initial),
            "lander": to_mapping(self.lander),
            "hazard": to_mapping(self.hazard),
            "touchdown": to_mapping(self.touchdown),
            "camera": {**to_mapping(self.camera), **({"driver": self.camera_driver} if self.camera_driver else {})},
            "gimbal": to_mapping(self.gimbal),
            "navigation": to_mapping(self.navigation),
            "run": to_mapping(self.run),
            "guidance": dict(self.guidance),
        }


_TABLES: dict[str, type[Any]] = {
    "sun": SunParams,
    "initial": InitialRanges,
    "lander": LanderParams,
    "hazard": HazardParams,
    "touchdown": TouchdownLimits,
    "camera": CameraParams,
    "gimbal": GimbalParams,
    "navigation": NavParams,
    "run": RunParams,
}
_KNOWN = {"name", "description", "source", "surface", "guidance", *_TABLES}


def shipped_names() -> list[str]:
    """Names of the scenarios that ship with the simulator."""
    root = resources.files("sim_bridge") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _ranges(table: Mapping[str, Any]) -> dict[str, Any]:
    """Let a single number stand for a fixed range."""
    out = dict(table)
    for k, v in table.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = [v, v]
        elif isinstance(v, str) and "," not in v and v.strip().lower() not in ("true", "false"):
            out[k] = [v, v]  # `--set initial.alt_m=500` fixes the value
    return out


def scenario_from_mapping(data: Mapping[str, Any], source: str) -> Scenario:
    """Check a parsed scenario and build it; errors name `source`, the table and the key."""
    unknown = sorted(set(data) - _KNOWN)
    if unknown:
        raise ScenarioError(f"{source}: unknown table or key {unknown[0]!r} "
                            f"(known: {', '.join(sorted(_KNOWN))})")
    surface = dict(data.get("surface", {}))
    preset = surface.pop("preset", None)
    surface_seed = surface.pop("seed", None)
    if surface_seed is not None:
        try:
            surface_seed = int(surface_seed)
        except (TypeError, ValueError):
            raise ScenarioError(f"{source}: surface.seed: expected a non-negative integer, "
                                f"got {surface_seed!r}") from None
        if surface_seed < 0:
            raise ScenarioError(f"{source}: surface.seed: expected a non-negative integer, got {surface_seed}")
    if preset is None:
        raise ScenarioError(f"{source}: [surface] needs a preset (one of {', '.join(PRESETS)})")
    camera_table = data.get("camera", {})
    camera_driver = camera_table.get("driver", "") if isinstance(camera_table, Mapping) else ""
    if not isinstance(camera_driver, str):
        raise ScenarioError(f"{source}: camera.driver: expected a string DRIVER[:options], got {camera_driver!r}")
    try:
        surface_params = preset_params(str(preset), surface)
        tables: dict[str, Any] = {}
        for key, cls in _TABLES.items():
            raw = data.get(key, {})
            if key == "initial":
                raw = _ranges(raw)
            if key == "camera" and isinstance(raw, Mapping):
                raw = {k: v for k, v in raw.items() if k != "driver"}
            tables[key] = from_mapping(cls, raw, where=key)
    except (ParamError, SimError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    for key in ("alt_m", "speed_mps", "flight_path_angle_deg", "heading_deg", "aim_north_m", "aim_east_m"):
        lo, hi = getattr(tables["initial"], key)
        if lo > hi:
            raise ScenarioError(f"{source}: initial.{key}: low {lo} is above high {hi}")
    guidance = data.get("guidance", {})
    if not isinstance(guidance, Mapping):
        raise ScenarioError(f"{source}: [guidance] must be a table")
    return Scenario(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        source=source,
        surface_preset=str(preset),
        surface_params=surface_params,
        surface_seed=surface_seed,
        guidance=dict(guidance),
        camera_driver=camera_driver.strip(),
        **tables,
    )


def load_scenario(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A shipped scenario by name, or a scenario file by path, with optional table overrides."""
    text: str
    source = str(name_or_path)
    path = Path(name_or_path)
    shipped = resources.files("sim_bridge") / "scenarios" / f"{source}.toml"
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ScenarioError(f"{source}: no such scenario file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{source}: cannot read: {exc}") from None
    elif shipped.is_file():
        text = shipped.read_text(encoding="utf-8")
    else:
        raise ScenarioError(f"{source}: no such scenario (shipped: {', '.join(shipped_names())}; "
                            "or give a .toml file)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    if overrides:
        data = merge_mappings(data, overrides)
    return scenario_from_mapping(data, source)


@dataclass(frozen=True, slots=True)
class Start:
    """One draw of the start: what the run's initial conditions were."""

    alt_m: float
    speed_mps: float
    flight_path_angle_deg: float
    heading_deg: float
    aim_ne_m: tuple[float, float]
    on_contour: bool

    def to_mapping(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["aim_ne_m"] = list(self.aim_ne_m)
        return d


def draw_start(initial: InitialRanges, center_ne_m: tuple[float, float], rng: np.random.Generator) -> Start:
    """Draw a start from the ranges (one uniform draw per quantity, in a fixed order)."""

    def u(r: Range) -> float:
        lo, hi = r
        x = float(rng.uniform(lo, hi))  # always drawn, so the stream does not depend on the ranges
        return lo if lo == hi else x

    alt = u(initial.alt_m)
    speed = u(initial.speed_mps)
    fpa = u(initial.flight_path_angle_deg)
    heading = u(initial.heading_deg) % 360.0
    aim = (center_ne_m[0] + u(initial.aim_north_m), center_ne_m[1] + u(initial.aim_east_m))
    if not all(math.isfinite(x) for x in (alt, speed, fpa, heading, *aim)):
        raise ScenarioError("initial conditions are not finite")
    return Start(alt, speed, fpa, heading, aim, initial.on_contour)
