"""Scenarios: every shipped one loads, bad values are refused by name, the docs list every key."""

from pathlib import Path

import numpy as np
import pytest

from avgs_fsw.params import describe
from sim_bridge.scenario import (
    _TABLES,
    ScenarioError,
    draw_start,
    load_scenario,
    scenario_from_mapping,
    shipped_names,
)

DOCS = Path(__file__).resolve().parents[3] / "docs" / "scenarios.md"


@pytest.mark.parametrize("name", shipped_names())
def test_shipped_scenarios_load(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.to_mapping()["surface"]["preset"] == sc.surface_preset


def test_shipped_names() -> None:
    assert {"paper-digital", "paper-lab", "rock-field"} <= set(shipped_names())


def test_paper_lab_patches_is_paper_lab_with_its_smooth_ground_laid_out_again() -> None:
    lab, patches = load_scenario("paper-lab").to_mapping(), load_scenario("paper-lab-patches").to_mapping()
    layout = {"smooth_area_count", "smooth_area_radius_m"}
    assert {k: v for k, v in patches["surface"].items() if k not in layout} == \
        {k: v for k, v in lab["surface"].items() if k not in layout}
    # the same smooth area in all: thirty of 13.5 m against four of 37 m (within 1 %)
    area = {name: m["surface"]["smooth_area_count"] * m["surface"]["smooth_area_radius_m"] ** 2
            for name, m in (("lab", lab), ("patches", patches))}
    assert patches["surface"]["smooth_area_count"] > lab["surface"]["smooth_area_count"]
    assert area["patches"] == pytest.approx(area["lab"], rel=0.01)
    for table in set(lab) | set(patches):
        if table not in ("name", "description", "source", "surface"):
            assert patches.get(table) == lab.get(table), table


def test_unknown_scenario_names_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError, match="no such scenario .*paper-digital"):
        load_scenario("moon-base")


def test_bad_values_name_file_table_and_key(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"x\.toml: sun\.elevation_deg: 95\.0 deg is above the maximum"):
        scenario_from_mapping({"surface": {"preset": "paper-digital"}, "sun": {"elevation_deg": 95}}, "x.toml")
    with pytest.raises(ScenarioError, match="unknown table or key 'sunn'"):
        scenario_from_mapping({"surface": {"preset": "paper-digital"}, "sunn": {}}, "x.toml")
    with pytest.raises(ScenarioError, match="needs a preset"):
        scenario_from_mapping({"surface": {}}, "x.toml")
    with pytest.raises(ScenarioError, match="unknown preset 'venus'"):
        scenario_from_mapping({"surface": {"preset": "venus"}}, "x.toml")
    with pytest.raises(ScenarioError, match=r"initial\.alt_m: low 900\.0 is above high 500\.0"):
        scenario_from_mapping({"surface": {"preset": "paper-lab"}, "initial": {"alt_m": [900, 500]}}, "x.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[surface\n")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")


def test_overrides_apply() -> None:
    sc = load_scenario("paper-lab", {"sun": {"elevation_deg": "45"}, "surface": {"spacing_m": "0.5"}})
    assert sc.sun.elevation_deg == 45.0
    assert sc.surface_params.spacing_m == 0.5


def test_draw_start_is_seeded_and_within_ranges() -> None:
    sc = load_scenario("paper-lab")
    a = draw_start(sc.initial, (0.0, 0.0), np.random.default_rng(7))
    b = draw_start(sc.initial, (0.0, 0.0), np.random.default_rng(7))
    c = draw_start(sc.initial, (0.0, 0.0), np.random.default_rng(8))
    assert a == b and a != c
    assert 500.0 <= a.alt_m <= 900.0 and a.on_contour
    assert abs(a.aim_ne_m[0]) <= 225.0 and abs(a.aim_ne_m[1]) <= 225.0


def test_docs_list_every_key() -> None:
    text = DOCS.read_text()
    for table, cls in _TABLES.items():
        assert f"[{table}]" in text
        for key, _, _ in describe(cls):
            assert f"`{key}`" in text, f"docs/scenarios.md misses {table}.{key}"


def test_surface_seed_is_its_own() -> None:
    sc = load_scenario("paper-lab")
    assert sc.surface_seed == 1
    assert sc.to_mapping()["surface"]["seed"] == 1
    free = load_scenario("paper-lab", {"surface": {"seed": "7"}})
    assert free.surface_seed == 7
    with pytest.raises(ScenarioError, match="surface.seed: expected a non-negative integer"):
        load_scenario("paper-lab", {"surface": {"seed": "-2"}})


def test_a_range_set_from_the_command_line_as_one_value_fixes_it() -> None:
    sc = load_scenario("paper-lab", {"initial": {"alt_m": "500", "heading_deg": "10,20", "on_contour": "true"}})
    assert sc.initial.alt_m == (500.0, 500.0)
    assert sc.initial.heading_deg == (10.0, 20.0)
    assert sc.initial.on_contour is True
