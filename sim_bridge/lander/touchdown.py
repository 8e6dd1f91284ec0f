"""The touchdown judge: where the lander came down, how fast, on what, and whether it survived.

The verdict is "safe" only if every limit holds; the report names every limit
that does not, each as "<what> <measured> > <limit>". The limits are documented
assumptions (docs/simulator.md), all configurable. The slope and the largest
obstacle under the footprint come from the surface's hazard truth for the
Viking footprint (`sim_bridge.surface.hazard.footprint_metrics` by default).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

from avgs_fsw.params import param
from sim_bridge.errors import SimError
from sim_bridge.lander.dynamics import LanderState, Touchdown


class FootprintMetricsLike(Protocol):
    """What the judge reads from the hazard truth at the touchdown point."""

    @property
    def slope_deg(self) -> float: ...

    @property
    def max_obstacle_m(self) -> float: ...


MetricsFn = Callable[[Any, float, float, Any], FootprintMetricsLike]
"""(surface, north_m, east_m, hazard_params) -> slope and largest obstacle under the footprint."""


@dataclass(frozen=True, slots=True)
class TouchdownLimits:
    """What the lander survives (assumptions; Viking's gear limits are not in the sources)."""

    vertical_speed_limit_mps: float = param(3.0, unit="m/s", min=0.0, max=100.0,
                                            doc="largest downward speed at touchdown")
    horizontal_speed_limit_mps: float = param(1.0, unit="m/s", min=0.0, max=100.0,
                                              doc="largest horizontal speed at touchdown")
    slope_limit_deg: float = param(10.0, unit="deg", min=0.0, max=90.0,
                                   doc="steepest ground plane under the footprint")
    obstacle_limit_m: float = param(0.22, unit="m", min=0.0, max=10.0,
                                    doc="highest obstacle above the ground plane under the footprint (paper: 22 cm)")


@dataclass(frozen=True, slots=True)
class TouchdownReport:
    """Where and how the lander touched down, and the verdict with every reason."""

    north_m: float
    east_m: float
    vertical_speed_mps: float
    horizontal_speed_mps: float
    slope_deg: float
    max_obstacle_m: float
    verdict: str
    """"safe" or "unsafe"."""
    reasons: tuple[str, ...]
    t_s: float | None = None
    propellant_kg: float | None = None
    """Propellant left at touchdown."""

    @property
    def safe(self) -> bool:
        return self.verdict == "safe"

    def summary(self) -> dict[str, float]:
        """The `touchdown` table of a run's summary (x north, y east)."""
        return {"x_m": self.north_m, "y_m": self.east_m,
                "vertical_speed_mps": self.vertical_speed_mps,
                "horizontal_speed_mps": self.horizontal_speed_mps,
                "slope_deg": self.slope_deg, "max_obstacle_m": self.max_obstacle_m}


def _hazard_metrics(surface: Any, north_m: float, east_m: float, hazard_params: Any,
                    mirror: bool = False) -> FootprintMetricsLike:
    from sim_bridge.surface.hazard import HazardParams, footprint_metrics

    hp = hazard_params if hazard_params is not None else HazardParams()
    result: FootprintMetricsLike = footprint_metrics(surface, north_m, east_m, hp, mirror=mirror)
    return result


def judge_touchdown(touchdown: Touchdown | LanderState, surface: Any,
                    limits: TouchdownLimits | None = None, *, hazard_params: Any = None,
                    metrics_fn: MetricsFn | None = None, mirror: bool = False) -> TouchdownReport:
    """Judge a touchdown on `surface` against `limits`; every limit violated is a reason.

    With `mirror` the world beyond the surface grid is its terrain mirrored at
    the edges (what the camera renders with ``camera.outside = "mirror"`` and
    the lander flies over): a touchdown there is judged on that ground, and
    being off the grid is no reason. Without it, the grid is all the world
    there is and a touchdown off it, or a footprint partly off it, is unsafe.
    """
    if isinstance(touchdown, LanderState):
        if touchdown.touchdown is None:
            raise SimError("judge_touchdown: the lander has not touched down")
        td = touchdown.touchdown
    else:
        td = touchdown
    lim = limits if limits is not None else TouchdownLimits()
    fn = metrics_fn if metrics_fn is not None else partial(_hazard_metrics, mirror=mirror)
    north, east = td.pos_ned_m[0], td.pos_ned_m[1]
    reasons: list[str] = []
    try:
        m = fn(surface, north, east, hazard_params)
        slope, obstacle = float(m.slope_deg), float(m.max_obstacle_m)
        complete = bool(getattr(m, "complete", True))
    except SimError as exc:
        slope = obstacle = math.nan
        complete = True
        reasons.append(f"no hazard truth: {exc}")
    vz, vh = td.vertical_speed_mps, td.horizontal_speed_mps
    if vz > lim.vertical_speed_limit_mps:
        reasons.append(f"vertical speed {vz:.2f} m/s > {lim.vertical_speed_limit_mps:.2f} m/s")
    if vh > lim.horizontal_speed_limit_mps:
        reasons.append(f"horizontal speed {vh:.2f} m/s > {lim.horizontal_speed_limit_mps:.2f} m/s")
    known = not reasons
    if known and not math.isfinite(slope):
        reasons.append("slope unknown")
    elif slope > lim.slope_limit_deg:
        reasons.append(f"slope {slope:.1f} deg > {lim.slope_limit_deg:.1f} deg")
    if known and not math.isfinite(obstacle):
        reasons.append("obstacle unknown")
    elif obstacle > lim.obstacle_limit_m:
        reasons.append(f"obstacle {obstacle:.2f} m > {lim.obstacle_limit_m:.2f} m")
    if not mirror:  # the grid is the whole world: off it there is nothing to stand on
        contains = getattr(surface, "contains", None)
        if contains is not None and not contains(north, east):
            reasons.append(f"outside the surface at north {north:.1f} m, east {east:.1f} m")
        elif not complete:
            reasons.append("footprint partly off the surface")
    if td.propellant_kg <= 0.0:
        reasons.append("propellant exhausted before touchdown")
    return TouchdownReport(
        north_m=north, east_m=east, vertical_speed_mps=vz, horizontal_speed_mps=vh,
        slope_deg=slope, max_obstacle_m=obstacle, verdict="unsafe" if reasons else "safe",
        reasons=tuple(reasons), t_s=td.t_s, propellant_kg=td.propellant_kg,
    )
