"""The guidance parameters of the paper's rules, for the tests written against them.

`GuidanceParams()` is this project's guidance (the `guided` mode). The tests of
the state machine, the site rules and the scan placement mean the paper's digital
simulation: one figure of merit (the digital one) and the row-column rule down to
the lock altitude, each next scan anchored on the chosen subframe and placed in the
total field of view without a gimbal, and none of this project's additions
(hysteresis, step limit, first-scan bound, reachability, footprint-scale stage,
survey). They say so here, field by field, so that a change of a default cannot
change what they test. The slope refusal keeps its default (on): it needs a sun,
which these tests give only where they test it.
"""

from __future__ import annotations

from typing import Any

from avgs_fsw.core.guidance_types import GuidanceParams

PAPER_DIGITAL: dict[str, Any] = {
    "fom": "digital",
    "rule": "row-column",
    "scan_placement": "anchor",
    "site_step_max": 0.0,
    "hysteresis_margin": 0.0,
    "reachability": False,
    "low_alt_m": 0.0,
    "fom_low": "same",
    "rule_low": "same",
    "spot_alt_m": 0.0,
    "point_gimbal": False,
    "site_bound": "none",
    "survey_window_fraction": 0.0,
    "survey_distinct_ratio": 0.0,
    "survey_max_level": 0.0,
}
"""The paper's settings of every field where `GuidanceParams()` differs from them."""


def paper_digital_params(**changes: Any) -> GuidanceParams:
    """`GuidanceParams` with the paper digital simulation's rules, and `changes` over them."""
    return GuidanceParams(**{**PAPER_DIGITAL, **changes})
