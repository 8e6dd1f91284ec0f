"""Campaigns with real worker processes: paired runs, the report, kill and resume, a Dask cluster.

A tiny scenario keeps it light: a 200 m rock field at 0.5 m and a descent from
about 150 m (a dozen cycles a landing). Every landing is a real lockstep SIL
run of `avgs sim --serve` and `avgs fsw --serve` over UDP and Zenoh.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from proctree import alive, children

from hil import campaign_db
from hil.campaign import CampaignSpec, RunTask, WorkerPair, _context, run_campaign
from hil.procs import zenoh_shm_segments

TINY = """
name = "tiny"
description = "A small rock field and a short descent, for tests."

[surface]
preset = "rock-field"
size_m = 200.0
spacing_m = 0.5
rock_abundance = 0.2

[initial]
on_contour = true
alt_m = [130.0, 170.0]
flight_path_angle_deg = [5.0, 15.0]
heading_deg = [0.0, 360.0]
aim_north_m = [-30.0, 30.0]
aim_east_m = [-30.0, 30.0]

[guidance]
activation_alt_m = 1000.0
"""

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The scenario file, with the surface cache in the test's own directory."""
    root = tmp_path_factory.mktemp("campaign")
    path = root / "tiny.toml"
    path.write_text(TINY)
    old = os.environ.get("AVGS_CACHE_DIR")
    os.environ["AVGS_CACHE_DIR"] = str(root / "cache")
    before = zenoh_shm_segments()
    try:
        yield path
    finally:
        if old is None:
            os.environ.pop("AVGS_CACHE_DIR", None)
        else:
            os.environ["AVGS_CACHE_DIR"] = old
        assert zenoh_shm_segments() - before == set()


def _campaign_cmd(scenario: Path, out: Path, runs: int, modes: str) -> list[str]:
    return [sys.executable, "-m", "hil", "campaign", "--scenario", str(scenario), "--runs", str(runs),
            "--modes", modes, "--workers", "1", "--out", str(out), "--no-report", "--no-progress"]


def test_campaign_pairs_modes_and_reports(tiny: Path, tmp_path: Path) -> None:
    spec = CampaignSpec(str(tiny), runs=2, modes=("unguided", "guided-digital", "oracle"), seed=3)
    result = run_campaign(spec, tmp_path / "c", workers=1, progress=False, report=True)
    assert result.errors == 0 and result.flown == 6
    db = sqlite3.connect(tmp_path / "c" / campaign_db.DB_NAME)
    db.row_factory = sqlite3.Row
    rows = [dict(r) for r in db.execute("SELECT * FROM runs ORDER BY run_index, mode")]
    db.close()
    assert len(rows) == 6 and {r["status"] for r in rows} == {"done"}
    for i in range(2):
        same = [r for r in rows if r["run_index"] == i]
        assert {r["seed"] for r in same} == {3 + i}
        # paired: every mode of run i starts from the same drawn initial conditions
        for key in ("start_alt_m", "start_heading_deg", "aim_n_m", "aim_e_m", "start_n_m", "start_e_m"):
            assert len({r[key] for r in same}) == 1, key
        assert all(r["end"] == "touchdown" and r["td_n_m"] is not None for r in same)
        assert all(r["pip100_alt_m"] is not None and r["pip100_alt_m"] <= 100.0 for r in same)
        unguided = next(r for r in same if r["mode"] == "unguided")
        assert unguided["divert_m"] < 5.0  # it lands where it was aimed
        assert unguided["decisions"] > 0  # it observes, it does not steer
    assert all(r["verdict"] == "safe" for r in rows if r["mode"] == "oracle")
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    for mode in spec.modes:
        for key in ("runs", "safe", "rate", "ci_low", "ci_high", "extra_propellant_kg_median",
                    "extra_propellant_kg_max"):
            assert key in summary[mode]
        assert summary[mode]["runs"] == 2
    assert summary["oracle"]["rate"] == 1.0 and summary["oracle"]["extra_propellant_kg_max"] is not None
    page = (tmp_path / "c" / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 4 and "Wilson" in page and "oracle" in page
    # what each mode's flight software was set to, for the reader of the report
    assert "Settings per mode" in page and "rule = row-column" in page and "steer = False" in page
    for png in ("rates.png", "sites.png", "propellant.png", "divert.png"):
        assert (tmp_path / "c" / png).stat().st_size > 5000
    # nothing more to do: the same campaign again flies no run and keeps the rows
    again = run_campaign(spec, tmp_path / "c", workers=1, progress=False, report=False)
    assert again.flown == 0


def test_a_surface_per_run_keeps_the_surface_cache_within_its_bound(tiny: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    # an entry of the tiny surface is about 2.1 MB (heights, albedo, shading, hazard mask): room for one
    cache = tmp_path / "cache"
    monkeypatch.setenv("AVGS_CACHE_DIR", str(cache))
    monkeypatch.setenv("AVGS_CACHE_MAX_GB", "0.0035")
    monkeypatch.setenv("AVGS_CACHE_MIN_FREE_GB", "0")
    spec = CampaignSpec(str(tiny), runs=3, modes=("unguided",), seed=5, surface_seed="run")
    result = run_campaign(spec, tmp_path / "c", workers=1, progress=False, report=True)
    assert result.errors == 0 and result.flown == 3
    db = sqlite3.connect(tmp_path / "c" / campaign_db.DB_NAME)
    seeds = {r[0] for r in db.execute("SELECT surface_seed FROM runs WHERE status = 'done'")}
    db.close()
    assert seeds == {5, 6, 7}
    files = [f for f in cache.rglob("*") if f.is_file()]
    assert files and sum(f.stat().st_size for f in files) <= 3.5e6
    assert len({f.parent for f in files if f.name == "surface.json"}) == 1  # the newest surface only


def test_killed_campaign_resumes_to_the_same_database(tiny: Path, tmp_path: Path) -> None:
    modes = "unguided,guided-digital"
    ref = subprocess.run(_campaign_cmd(tiny, tmp_path / "ref", 2, modes), capture_output=True, text=True,
                         timeout=150)
    assert ref.returncode == 0, ref.stderr[-2000:]
    assert "guided-digital" in ref.stdout

    out = tmp_path / "killed"
    proc = subprocess.Popen(_campaign_cmd(tiny, out, 2, modes), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    db_path = out / campaign_db.DB_NAME
    deadline = time.monotonic() + 120.0
    done = 0
    workers: set[int] = set()
    while time.monotonic() < deadline and proc.poll() is None:
        workers |= children(proc.pid)
        if db_path.is_file():
            with sqlite3.connect(db_path, timeout=10) as db:
                try:
                    done = db.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
                except sqlite3.OperationalError:
                    done = 0
            if done >= 1:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the campaign ended before it could be killed"
    assert 1 <= done < 4
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    # its worker processes do not outlive it
    deadline = time.monotonic() + 30.0
    while alive(workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(workers)

    resumed = subprocess.run(_campaign_cmd(tiny, out, 2, modes), capture_output=True, text=True, timeout=150)
    assert resumed.returncode == 0, resumed.stderr[-2000:]

    def rows(d: Path) -> list[tuple]:
        with sqlite3.connect(d / campaign_db.DB_NAME) as db:
            db.row_factory = sqlite3.Row
            return campaign_db.comparable([dict(r) for r in db.execute("SELECT * FROM runs")])

    a, b = rows(tmp_path / "ref"), rows(out)
    assert len(a) == 4 and a == b
    with sqlite3.connect(out / campaign_db.DB_NAME) as db:
        sessions = db.execute("SELECT runs FROM sessions").fetchall()
    assert sum(n for (n,) in sessions) == 4 - done  # the resumed session flew only what was missing


def test_runs_do_not_depend_on_what_the_worker_flew_before(tiny: Path, tmp_path: Path) -> None:
    spec = CampaignSpec(str(tiny), runs=2, modes=("guided", "oracle"), seed=11)
    ctx = _context(spec, tmp_path, False)

    def key(raw: dict) -> str:
        # wall-clock facts aside: times, and how often the lockstep exchange re-sent (a slow cycle can cause one)
        rec = {k: v for k, v in raw["record"].items() if k not in ("wall_time_s", "setup_s", "timing", "link_quality")}
        # a late copy of an answer (sent again after a re-send that crossed a slow cycle) counts as stale
        rec["integrity"] = json.loads(json.dumps(rec["integrity"]))
        rec["integrity"]["vehicle_link"].pop("stale_markers", None)
        summ = {k: v for k, v in raw["fsw"]["summary"].items() if k not in ("reanswers", "link_quality")}
        return json.dumps([rec, summ, raw["fsw"]["observed"]], sort_keys=True)

    first = RunTask(1, "guided", 12, 11)
    with WorkerPair(spec, tmp_path / "workers", "a") as pair:
        fresh = key(pair.fly(first, ctx.config_for(first)))
    with WorkerPair(spec, tmp_path / "workers", "b") as pair:
        other = RunTask(0, "oracle", 11, 11)
        pair.fly(other, ctx.config_for(other))
        pair.fly(RunTask(0, "guided", 11, 11), ctx.config_for(first))
        tenth = key(pair.fly(first, ctx.config_for(first)))
    assert fresh == tenth


def test_campaign_on_a_local_dask_cluster(tiny: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    spec = CampaignSpec(str(tiny), runs=2, modes=("unguided", "oracle"), seed=3)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        result = run_campaign(spec, tmp_path / "dask", cluster=cluster.scheduler_address, progress=False,
                              report=False, chunk_size=2)
    assert result.errors == 0 and result.flown == 4
    # the same rows as a local campaign of the same spec would give (compare with a local run of one mode)
    local = run_campaign(CampaignSpec(str(tiny), runs=2, modes=("unguided",), seed=3), tmp_path / "local",
                         workers=1, progress=False, report=False)
    assert local.flown == 2

    def rows(d: Path, mode: str) -> list[tuple]:
        with sqlite3.connect(d / campaign_db.DB_NAME) as db:
            db.row_factory = sqlite3.Row
            return campaign_db.comparable([dict(r) for r in db.execute("SELECT * FROM runs WHERE mode = ?",
                                                                         (mode,))])

    assert rows(tmp_path / "dask", "unguided") == rows(tmp_path / "local", "unguided")
    summary = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert summary["oracle"]["runs"] == 2 and summary["_throughput"]["landings"] == 4


def test_a_faulted_campaign_records_its_faults_and_every_restart_is_guided_again_within_two_cycles(
        tiny: Path, tmp_path: Path) -> None:
    out = tmp_path / "faulted"
    faults = "loss=0.2,kill_fsw_alt_m=70:110,restart_after_s=0.5"
    res = subprocess.run([*_campaign_cmd(tiny, out, 2, "guided"), "--faults", faults], capture_output=True,
                         text=True, timeout=170)
    assert res.returncode == 0, res.stderr[-2000:]
    with sqlite3.connect(out / campaign_db.DB_NAME) as db:
        db.row_factory = sqlite3.Row
        rows = [dict(r) for r in db.execute("SELECT * FROM runs ORDER BY run_index")]
    assert len(rows) == 2 and all(r["status"] == "done" for r in rows)
    heights = []
    for r in rows:
        spec = dict(kv.split("=") for kv in r["faults"].split(","))
        heights.append(float(spec["kill_fsw_alt_m"]))
        assert spec["loss"] == "0.2" and spec["seed"] == str(r["seed"])
        record = json.loads(r["fault_record"])
        assert [e["fault"] for e in record["events"]] == ["kill_fsw", "restart_fsw"]
        assert r["restarts"] == 1 and r["resume_failed"] == 0 and 1 <= r["resume_cycles"] <= 2
        assert r["stale_steering"] == 0
        assert r["link_lost_up"] > 0 and r["link_lost_down"] > 0  # both ends counted the relay's drops
        assert record["relay"]["up"]["lost"] > 0
    assert len(set(heights)) == 2 and all(70.0 <= h <= 110.0 for h in heights)  # drawn per run
    identity = json.loads((out / "campaign.json").read_text())
    assert identity["faults"] == faults
    # the same directory with other faults is another campaign
    other = subprocess.run([*_campaign_cmd(tiny, out, 2, "guided"), "--faults", "loss=0.1"], capture_output=True,
                           text=True, timeout=60)
    assert other.returncode == 2 and "faults" in other.stderr
