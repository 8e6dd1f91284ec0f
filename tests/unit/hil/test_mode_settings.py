"""The modes' guidance settings: `guided` is the defaults, the paper's modes are pinned field by field.

The paper's modes are overrides of the `GuidanceParams` defaults; what they must
be is written out here, not taken from the defaults or from `hil.sil.PAPER_RULES`,
so that a change of a default cannot move them without a test failing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from avgs_fsw.core.guidance import GuidanceParams
from avgs_fsw.params import from_mapping
from hil.campaign import CAMPAIGN_MODES, CampaignSpec, fsw_config
from hil.sil import MODES, guidance_for_mode, scenario_guidance
from sim_bridge.scenario import load_scenario, shipped_names

PAPER = {
    "fom": "digital", "rule": "row-column",   # one figure of merit and rule down to the lock altitude
    "low_alt_m": 0.0, "fom_low": "same", "rule_low": "same",
    "scan_placement": "anchor",                # the chosen subframe's centre stays where it was
    "point_gimbal": False,                     # scans placed electronically in the total field of view
    "hysteresis_margin": 0.0,                  # the paper's rules have none of the rest
    "site_step_max": 0.0,
    "site_bound": "none",
    "reachability": False,
    "spot_alt_m": 0.0,
    "survey_window_fraction": 0.0, "survey_distinct_ratio": 0.0, "survey_max_level": 0.0,
    "hold_alt_m": 0.0, "divert_weight": 0.0, "divert_budget_kg": 0.0, "nav_filter_tau_s": 0.0,
    "first_scan_sfv_full_deg": 0.0, "adaptive_scan": False,
}
"""The paper's rules, as the paper's modes (and those that observe or designate with them) fly them."""

EXPECTED: dict[str, dict[str, Any]] = {
    "guided-digital": {**PAPER, "steer": True, "slope_refusal": False},
    "guided-lab": {**PAPER, "fom": "lab", "rule": "min", "steer": True, "slope_refusal": False},
    "unguided": {**PAPER, "steer": False, "slope_refusal": True},
    "oracle": {**PAPER, "steer": True, "slope_refusal": True},  # campaign only
}


def _sil(scenario: str, mode: str) -> GuidanceParams:
    return from_mapping(GuidanceParams, guidance_for_mode(load_scenario(scenario), mode), where=mode)


def _campaign(scenario: str, mode: str) -> GuidanceParams:
    sc = load_scenario(scenario)
    spec = CampaignSpec(scenario, runs=1, modes=(mode,))
    cfg = fsw_config(spec, mode, scenario_guidance(sc), sc.run.cycle_s, Path("hazard.npz"))
    return from_mapping(GuidanceParams, cfg["guidance"], where=mode)


def _pinned(params: GuidanceParams, expected: dict[str, Any]) -> dict[str, Any]:
    got = dataclasses.asdict(params)
    return {k: got[k] for k in expected}


@pytest.mark.parametrize("scenario", shipped_names())
def test_the_paper_modes_fly_the_papers_rules_whatever_the_defaults(scenario: str) -> None:
    for mode in ("guided-digital", "guided-lab", "unguided"):
        assert _pinned(_sil(scenario, mode), EXPECTED[mode]) == EXPECTED[mode], mode
        assert _campaign(scenario, mode) == _sil(scenario, mode), mode
    assert _pinned(_campaign(scenario, "oracle"), EXPECTED["oracle"]) == EXPECTED["oracle"]


@pytest.mark.parametrize("scenario", shipped_names())
def test_guided_is_the_defaults_under_the_scenarios_table(scenario: str) -> None:
    sc = load_scenario(scenario)
    assert MODES["guided"] == {} and CAMPAIGN_MODES["guided"] == CAMPAIGN_MODES["guided-truth-low"] == {}
    under = from_mapping(GuidanceParams, scenario_guidance(sc))  # the scenario's table over the defaults
    assert _sil(scenario, "guided") == _campaign(scenario, "guided") == _campaign(scenario, "guided-truth-low") == under
    defaults = dataclasses.asdict(GuidanceParams())
    moved = {k for k, v in dataclasses.asdict(under).items() if v != defaults[k]}
    assert moved <= {*sc.guidance, "sun_elevation_deg", "sun_azimuth_deg"}  # nothing but the scenario's


def test_the_paper_modes_differ_from_guided_where_the_paper_does() -> None:
    guided = dataclasses.asdict(_sil("paper-digital", "guided"))
    digital = dataclasses.asdict(_sil("paper-digital", "guided-digital"))
    differ = {k for k in guided if guided[k] != digital[k]}
    assert differ == {"fom", "rule", "low_alt_m", "fom_low", "rule_low", "scan_placement", "point_gimbal",
                      "hysteresis_margin", "site_step_max", "site_bound", "reachability", "spot_alt_m",
                      "survey_window_fraction", "survey_distinct_ratio", "survey_max_level", "slope_refusal"}
