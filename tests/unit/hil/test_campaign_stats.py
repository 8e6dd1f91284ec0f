"""Campaign bookkeeping without processes: seeds and pairing, the database, resume keys, statistics."""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import pytest

from hil import campaign_db
from hil.campaign import (
    CampaignSpec,
    RunTask,
    format_table,
    fsw_config,
    make_row,
    summarize,
    tasks_of,
    wilson_interval,
    write_summary,
)
from hil.commands.campaign import _parse_guidance, default_out
from hil.errors import UsageError


def test_wilson_interval_known_values() -> None:
    # the paper's lab result, 47 of 50, and 9 of 48 (reference values of the Wilson score interval)
    lo, hi = wilson_interval(47, 50)
    assert lo == pytest.approx(0.8378, abs=1e-4) and hi == pytest.approx(0.9794, abs=1e-4)
    lo, hi = wilson_interval(9, 48)
    assert lo == pytest.approx(0.1019, abs=1e-4) and hi == pytest.approx(0.3194, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    for k in range(0, 21):
        lo, hi = wilson_interval(k, 20)
        assert lo <= k / 20 <= hi


def test_run_seeds_pair_the_modes_and_resume_skips_what_is_done() -> None:
    spec = CampaignSpec("paper-lab", runs=3, modes=("unguided", "guided"), seed=7)
    tasks = tasks_of(spec)
    assert [(t.run_index, t.mode, t.seed) for t in tasks] == [
        (0, "unguided", 7), (0, "guided", 7), (1, "unguided", 8), (1, "guided", 8), (2, "unguided", 9),
        (2, "guided", 9)]
    assert {t.surface_seed for t in tasks} == {7}
    left = tasks_of(spec, {(0, "unguided"), (1, "guided")})
    assert [t.key for t in left] == [(0, "guided"), (1, "unguided"), (2, "unguided"), (2, "guided")]
    per_run = CampaignSpec("paper-lab", runs=2, modes=("unguided",), seed=3, surface_seed="run")
    assert [t.surface_seed for t in tasks_of(per_run)] == [3, 4]


@pytest.mark.parametrize("kwargs, match", [
    ({"runs": -1}, "--runs"), ({"seed": -2}, "--seed"), ({"modes": ()}, "at least one"),
    ({"modes": ("guided", "bogus")}, "bogus"), ({"modes": ("guided", "guided")}, "twice"),
    ({"surface_seed": "every"}, "surface-seed"), ({"surface_seed": -1}, "surface-seed"),
])
def test_spec_is_checked(kwargs: dict, match: str) -> None:
    args = {"scenario": "paper-lab", "runs": 2, **kwargs}
    with pytest.raises(UsageError, match=match):
        CampaignSpec(**args)


def test_mode_configuration() -> None:
    from avgs_fsw.core.guidance import GuidanceParams
    from avgs_fsw.params import from_mapping

    spec = CampaignSpec("paper-lab", runs=1, guidance={"guided": {"hysteresis_margin": 0.3}})
    g = fsw_config(spec, "guided", {"activation_alt_m": 900.0}, 1.0, None)["guidance"]
    assert g["hysteresis_margin"] == 0.3 and g["activation_alt_m"] == 900.0
    assert fsw_config(spec, "unguided", {}, 1.0, None)["guidance"]["steer"] is False
    lab = fsw_config(spec, "guided-lab", {}, 1.0, None)["guidance"]
    assert (lab["fom"], lab["rule"]) == ("lab", "min")
    dig = fsw_config(spec, "guided-digital", {}, 1.0, None)["guidance"]
    assert (dig["fom"], dig["rule"]) == ("digital", "row-column")
    orc = fsw_config(spec, "oracle", {}, 1.0, Path("/x/unsafe.npz"))
    assert orc["oracle"]["mask"] == "/x/unsafe.npz"
    with pytest.raises(Exception, match="hazard mask"):
        fsw_config(spec, "oracle", {}, 1.0, None)
    judged = fsw_config(spec, "guided-truth-low", {}, 1.0, Path("/x/unsafe.npz"))
    resolved = from_mapping(GuidanceParams, judged["guidance"])  # guided's footprint-scale stage
    assert judged["oracle"]["role"] == "judge" and resolved.spot_alt_m == from_mapping(GuidanceParams, g).spot_alt_m
    assert "role" not in orc["oracle"]  # the oracle itself designates
    assert _parse_guidance(["guided.hysteresis_margin=0.2", "guided.steering.max_bias_speed_mps=20"]) == {
        "guided": {"hysteresis_margin": "0.2", "steering": {"max_bias_speed_mps": "20"}}}
    with pytest.raises(UsageError):
        _parse_guidance(["nomode.x=1"])
    with pytest.raises(UsageError):
        _parse_guidance(["guided=1"])


def test_default_directory_is_the_same_for_the_same_command() -> None:
    a = CampaignSpec("paper-lab", runs=10, seed=1)
    assert default_out(a) == default_out(CampaignSpec("paper-lab", runs=500, seed=1)) == Path("campaigns/paper-lab-s1")
    b = CampaignSpec("paper-lab", runs=10, seed=1, overrides=("sun.elevation_deg=45",))
    assert default_out(b) != default_out(a) and default_out(b) == default_out(
        CampaignSpec("paper-lab", runs=3, seed=1, overrides=("sun.elevation_deg=45",)))


def _raw(i: int, mode: str, verdict: str, prop: float, td: tuple[float, float]) -> dict:
    return {
        "record": {"scenario": "paper-lab", "surface_seed": 1, "end": "touchdown", "verdict": verdict,
                   "reasons": [] if verdict == "safe" else ["obstacle"],
                   "start": {"alt_m": 700.0 + i, "speed_mps": 40.0, "flight_path_angle_deg": 10.0,
                             "heading_deg": 90.0, "aim_ne_m": [10.0 * i, 0.0], "on_contour": True},
                   "start_state": {"north_m": 1.0, "east_m": 2.0, "alt_m": 700.0},
                   "touchdown": {"x_m": td[0], "y_m": td[1], "vertical_speed_mps": 2.4,
                                 "horizontal_speed_mps": 0.0, "slope_deg": 1.0, "max_obstacle_m": 0.1},
                   "propellant_used_kg": prop, "cycles": 30, "missed_cycles": 0, "sim_time_s": 30.0,
                   "wall_time_s": 1.0, "setup_s": 0.1},
        "fsw": {"summary": {"cycles": 30, "decisions": 20, "scans": 20, "scans_missing": 0, "fallbacks": 0,
                            "overruns": 0},
                "observed": {"activation": {"alt_m": 700.0, "pip_ne_m": [10.0 * i, 0.0]},
                             "first_decision": {"alt_m": 700.0, "pip_ne_m": [10.0 * i, 0.0],
                                                "site_ne_m": [10.0 * i, 0.0]},
                             "at_pip_alt": {"alt_m": 95.0, "pip_ne_m": [10.0 * i, 0.0],
                                            "predicted_impact_ne_m": [td[0], td[1]]},
                             "site_changes": 3, "final_site_ne_m": [td[0], td[1]]}},
        "run_wall_s": 1.5, "worker": "w0"}


class _NoHazard:
    def safe(self, n: float | None, e: float | None) -> bool | None:
        return None if n is None else n < 15.0


def test_rows_summary_and_table(tmp_path: Path) -> None:
    spec = CampaignSpec("paper-lab", runs=3, modes=("unguided", "guided"), seed=1)
    db = campaign_db.connect(tmp_path)
    campaign_db.check_identity(db, spec.identity())
    plan = {(0, "unguided"): ("unsafe", 57.0, (0.0, 0.0)), (0, "guided"): ("safe", 58.0, (30.0, 40.0)),
            (1, "unguided"): ("safe", 57.2, (10.0, 0.0)), (1, "guided"): ("safe", 57.5, (10.0, 0.0)),
            (2, "unguided"): ("unsafe", 57.1, (20.0, 0.0)), (2, "guided"): ("unsafe", 57.9, (21.0, 0.0))}
    for (i, m), (v, p, td) in plan.items():
        row = make_row(spec, RunTask(i, m, 1 + i, 1), _raw(i, m, v, p, td), 20.0, _NoHazard())
        campaign_db.write_row(db, row)
    r0 = campaign_db.rows(db, "run_index = 0 AND mode = 'guided'")[0]
    assert r0["divert_m"] == pytest.approx(50.0)
    assert r0["first_fov_half_m"] == pytest.approx(700.0 * math.tan(math.radians(10.0)))
    assert r0["in_first_fov"] == 1 and r0["pip100_n_m"] == 30.0 and r0["pip100_safe"] == 0
    # unguided: the PIP recorded is the nominal one (a plan it does not fly is not its impact point)
    assert campaign_db.rows(db, "run_index = 0 AND mode = 'unguided'")[0]["pip100_n_m"] == 0.0
    s = summarize(db, spec)
    g = s["modes"]["guided"]
    assert (g["runs"], g["safe"]) == (3, 2) and g["rate"] == pytest.approx(2 / 3)
    assert (g["ci_low"], g["ci_high"]) == pytest.approx(wilson_interval(2, 3))
    assert g["extra_propellant_kg_median"] == pytest.approx(0.8) and g["extra_propellant_kg_max"] == pytest.approx(1.0)
    assert s["modes"]["unguided"]["safe"] == 1
    campaign_db.write_row(db, {"run_index": 3, "mode": "guided", "status": "error", "error": "boom"})
    assert (3, "guided") not in campaign_db.done_keys(db)
    assert summarize(db, spec)["modes"]["guided"]["errors"] == 1
    path = write_summary(tmp_path, s)
    data = json.loads(path.read_text())
    for key in ("runs", "safe", "rate", "ci_low", "ci_high", "extra_propellant_kg_median", "extra_propellant_kg_max"):
        assert key in data["guided"] and key in data["unguided"]
    text = format_table(s)
    assert "guided" in text and "66.7%" in text and "lb" in text
    db.close()


def test_a_directory_holds_one_campaign(tmp_path: Path) -> None:
    db = campaign_db.connect(tmp_path)
    campaign_db.check_identity(db, CampaignSpec("paper-lab", runs=3, seed=1).identity())
    campaign_db.check_identity(db, CampaignSpec("paper-lab", runs=30, seed=1).identity())  # more runs: fine
    with pytest.raises(UsageError, match="different campaign"):
        campaign_db.check_identity(db, CampaignSpec("paper-lab", runs=3, seed=2).identity())
    with pytest.raises(UsageError, match="different campaign"):
        campaign_db.check_identity(db, CampaignSpec("paper-digital", runs=3, seed=1).identity())
    db.close()


def test_rows_are_committed_one_by_one(tmp_path: Path) -> None:
    db = campaign_db.connect(tmp_path)
    campaign_db.write_row(db, {"run_index": 0, "mode": "guided", "status": "done", "verdict": "safe"})
    other = sqlite3.connect(tmp_path / campaign_db.DB_NAME)  # another reader sees it at once
    assert other.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 1
    campaign_db.write_row(db, {"run_index": 0, "mode": "guided", "status": "done", "verdict": "unsafe"})
    assert other.execute("SELECT verdict FROM runs").fetchall() == [("unsafe",)]
    with pytest.raises(KeyError):
        campaign_db.write_row(db, {"run_index": 1, "mode": "guided", "colour": "red"})
    other.close()
    db.close()


def test_a_mode_setting_inside_a_table_keeps_the_scenarios_other_keys() -> None:
    from avgs_fsw.core.guidance import GuidanceParams
    from avgs_fsw.params import from_mapping
    from hil.sil import guidance_for_mode, scenario_guidance
    from sim_bridge.scenario import load_scenario

    sc = load_scenario("paper-lab")  # its [guidance.lab]: the lab rating calibrated for its camera
    lab = from_mapping(GuidanceParams, guidance_for_mode(sc, "guided-lab")).lab
    assert (lab.a, lab.b, lab.d) == (0.0, 0.0051, 0.00805)
    spec = CampaignSpec("paper-lab", runs=1, guidance=_parse_guidance(["guided-lab.lab.a=1.0"]))
    g = fsw_config(spec, "guided-lab", scenario_guidance(sc), 1.0, None)["guidance"]
    got = from_mapping(GuidanceParams, g).lab
    assert (got.a, got.b, got.d) == (1.0, 0.0051, 0.00805)  # a replaced, b and d kept
    assert g["fom"] == "lab" and sc.guidance["lab"]["a"] == 0.0  # the scenario itself is not changed


def test_sil_set_guidance_wins_over_the_mode() -> None:
    from hil.sil import guidance_for_mode
    from sim_bridge.scenario import load_scenario

    sc = load_scenario("paper-lab", {"guidance": {"spot_alt_m": "120", "hysteresis_margin": "0.3"}})
    g = guidance_for_mode(sc, "guided-digital", ["spot_alt_m"])
    assert float(g["spot_alt_m"]) == 120.0  # given on the command line: over the mode's 0 m
    assert g["hysteresis_margin"] == 0.0  # only in the scenario table: the mode's setting stands
    assert guidance_for_mode(sc, "guided-digital")["spot_alt_m"] == 0.0
    # `guided` is the defaults and overrides nothing: the scenario's table tunes it
    assert {k: float(guidance_for_mode(sc, "guided")[k]) for k in ("spot_alt_m", "hysteresis_margin")} == {
        "spot_alt_m": 120.0, "hysteresis_margin": 0.3}
    with pytest.raises(UsageError, match="unknown"):
        guidance_for_mode(sc, "nomode")



def test_the_flight_software_is_told_where_the_sun_is() -> None:
    from hil.sil import guidance_for_mode, scenario_guidance
    from sim_bridge.scenario import load_scenario

    sc = load_scenario("paper-lab", {"sun": {"elevation_deg": "45", "azimuth_deg": "120"}})
    for mode in ("guided", "unguided"):
        g = guidance_for_mode(sc, mode)
        assert (float(g["sun_elevation_deg"]), float(g["sun_azimuth_deg"])) == (45.0, 120.0)
    # a sun set in the scenario's own [guidance] (a wrong ephemeris, say) stands
    wrong = load_scenario("paper-lab", {"guidance": {"sun_azimuth_deg": "90"}})
    assert float(scenario_guidance(wrong)["sun_azimuth_deg"]) == 90.0


def test_the_hazard_lookup_folds_points_off_the_grid_on_the_mirrored_world(tmp_path: Path) -> None:
    import numpy as np

    from avgs_fsw.oracle import save_hazard_mask
    from hil.campaign import HazardLookup

    unsafe = np.zeros((11, 21), dtype=bool)
    unsafe[8, 18] = True  # north 8 m, east 18 m on a 1 m grid from the origin
    path = save_hazard_mask(tmp_path / "mask.npz", unsafe, (0.0, 0.0), 1.0)
    grid, mirrored = HazardLookup(path), HazardLookup(path, mirror=True)
    assert grid.safe(8.0, 18.0) is False and mirrored.safe(8.0, 18.0) is False
    assert grid.safe(8.0, 22.0) is False  # off the grid: unsafe
    assert mirrored.safe(8.0, 22.0) is False  # the mirror image of (8, 18) about the east edge (20 m)
    assert mirrored.safe(8.0, 23.0) is True and mirrored.safe(-3.0, 5.0) is True
    assert mirrored.safe(12.0, 18.0) is False  # past the north edge (10 m), the image of (8, 18)
    assert grid.safe(None, 1.0) is None and mirrored.safe(math.nan, 1.0) is None
