"""The supervisor and the faults around a landing: signals leave nothing behind, a killed flight software
resumes, a vehicle that is gone is said and given up on, faults are injected on the real wires."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from proctree import alive, children

from hil.procs import Supervisor, free_port, python_command
from hil.sil import SilOptions, run_sil

pytestmark = pytest.mark.timeout(240)

FAST = ("surface.spacing_m=0.25",)


def _ours(marker: str) -> list[int]:
    """Pids of live processes whose command line names `marker` (the run directory)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((ln for ln in (d / "status").read_text().splitlines() if ln.startswith("State:")), "")
        except OSError:
            continue
        if marker in cmd and "Z" not in state.split(":", 1)[-1][:3]:
            pids.append(int(d.name))
    return pids


def _wait_for(cond, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return bool(cond())


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGKILL])
def test_a_signal_to_sil_leaves_no_program_running(sig: int, tmp_path: Path, avgs_cache_dir: Path) -> None:
    out = tmp_path / f"run-{signal.Signals(sig).name}"
    env = {**os.environ, "AVGS_CACHE_DIR": str(avgs_cache_dir)}
    proc = subprocess.Popen([sys.executable, "-m", "hil", "sil", "--realtime", "--no-plots", "--gcs", "none",
                             "--out", str(out), *[a for o in FAST for a in ("--set", o)]],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=env, start_new_session=True)
    try:
        assert _wait_for(lambda: (out / "events.jsonl").exists()
                         and b'"kind":"cycle"' in (out / "events.jsonl").read_bytes(), 120), "no cycle flown"
        assert len(_ours(str(out))) >= 3  # sil, the simulator and the flight software
        assert json.loads((out / "state.json").read_text())["state"] == "running"
        proc.send_signal(sig)
        rc = proc.wait(timeout=60)
        assert _wait_for(lambda: not _ours(str(out)), 10.0), _ours(str(out))
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    state = json.loads((out / "state.json").read_text())
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL and state["state"] == "running"  # what it says: it never finished
        assert not (out / "summary.json").exists()
        return
    summary = json.loads((out / "summary.json").read_text())
    assert rc == 3 and state["state"] == "aborted"
    assert summary["verdict"] == "aborted" and signal.Signals(sig).name in summary["reasons"][0]


def test_a_flight_software_killed_mid_descent_resumes_guided_within_two_cycles(tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch,
                                                                              avgs_cache_dir: Path) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    s = run_sil(SilOptions(seed=0, overrides=FAST, out=tmp_path / "kill", gcs_url=None, plots=False,
                           save_scans=False, fault="kill_fsw_alt_m=400,restart_after_s=1"))
    assert s["failure"] is None and s["verdict"] in ("safe", "unsafe")
    faults = s["faults"]
    assert [e["fault"] for e in faults["events"]] == ["kill_fsw", "restart_fsw"] and faults["restarts"] == 1
    events = [json.loads(ln) for ln in (tmp_path / "kill" / "events.jsonl").read_text().splitlines()]
    starts = [i for i, e in enumerate(events) if e.get("kind") == "start"]
    assert len(starts) == 2
    after = events[starts[1]:]
    resumed = [e for e in after if e.get("event") == "resume"]
    assert resumed and "resumed TRACK" in resumed[0]["text"]
    cycles = [e for e in after if e.get("kind") == "cycle"]
    # guided again within two cycles of the restart: no STANDBY or ACQUIRE, a site and steering
    assert all(c["mode"] in ("track", "locked", "landed") for c in cycles)
    assert any(c["commands"]["bias_vel_ne_mps"] not in (None, [0.0, 0.0]) for c in cycles[:2])


def test_a_vehicle_that_is_gone_is_said_and_given_up_on(tmp_path: Path) -> None:
    port = free_port()
    argv = python_command(["fsw", "--mavlink", f"udpout:127.0.0.1:{port}", "--camera",
                           "replay:path=" + str(Path(__file__).parents[2] / "hil" / "examples" / "mars_patch.png"),
                           "--vehicle-timeout-s", "4"])
    with Supervisor() as sup:
        child = sup.start("flight software", argv, tmp_path / "fsw.log")
        rc = child.popen.wait(timeout=60)
    text = (tmp_path / "fsw.log").read_text()
    assert rc == 4, text
    assert "vehicle link lost" in text and "giving up" in text and "Traceback" not in text


def test_gcs_param_set_reaches_both_programs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             avgs_cache_dir: Path) -> None:
    import tomllib

    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    s = run_sil(SilOptions(seed=0, overrides=FAST, out=tmp_path / "p", gcs_url=None, plots=False, save_scans=False,
                           gcs_param_set=True))
    assert s["failure"] is None
    config = tomllib.loads((tmp_path / "p" / "fsw.toml").read_text())
    assert config["link"]["gcs_param_set"] is True


def test_thirty_percent_loss_in_lockstep_misses_no_cycle_lands_the_same_twice_and_is_counted(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, avgs_cache_dir: Path, gcs_listener: Any) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    gcs = gcs_listener()
    a = run_sil(SilOptions(seed=0, overrides=FAST, out=tmp_path / "a", gcs_url=gcs.url, plots=False,
                           save_scans=False, fault="loss=0.3"))
    heard = gcs.finish()
    b = run_sil(SilOptions(seed=0, overrides=FAST, out=tmp_path / "b", gcs_url=None, plots=False,
                           save_scans=False, fault="loss=0.3"))
    for s in (a, b):
        assert s["failure"] is None and s["missed_cycles"] == 0 and s["fallbacks"] == 0, s
    assert a["touchdown"] == b["touchdown"]  # the loss is seeded and the lockstep exchange makes up for it
    relay = a["faults"]["relay"]
    assert relay["up"]["lost"] > 50 and relay["down"]["lost"] > 100
    lq = a["link_quality"]
    # both ends count the relay's drops from the sequence numbers (not those before the first packet it
    # heard or after the last)
    assert 0 <= relay["up"]["lost"] - lq["vehicle"]["lost"] <= 10, (relay["up"], lq)
    assert 0 <= relay["down"]["lost"] - lq["flight_software"]["lost"] <= 40, (relay["down"], lq)
    assert lq["vehicle"]["resent_state_sets"] > 0
    # and the ground station sees it while it flies: the flight software's AVGS_LOSS, the vehicle's SYS_STATUS
    assert heard["link_loss"] and max(heard["link_loss"]) == pytest.approx(0.3, abs=0.1)
    assert heard["drop_rate_comm"] and max(heard["drop_rate_comm"]) > 1500


def test_a_blackout_is_logged_by_the_simulator_and_never_steered_through(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, avgs_cache_dir: Path) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    s = run_sil(SilOptions(seed=0, overrides=FAST, out=tmp_path / "bo", gcs_url=None, plots=False,
                           save_scans=False, fault="blackout_s=5,blackout_alt_m=500"))
    assert s["failure"] is None
    outages = s["link_quality"]["vehicle"]["outages"]
    assert len(outages) == 1 and outages[0]["to_t_s"] is not None
    assert 4.0 <= outages[0]["to_t_s"] - outages[0]["from_t_s"] <= 7.0
    log_text = (tmp_path / "bo" / "sim.log").read_text()
    assert "no packet from the flight software" in log_text and "heard again" in log_text
    from hil.faults import fault_outcomes

    events = [json.loads(ln) for ln in (tmp_path / "bo" / "events.jsonl").read_text().splitlines()]
    assert fault_outcomes(events)["stale_steering"] == 0
    # back from the lost link, the first cycle takes up the scan the guidance still wanted and decides
    back = next(e["t_us"] for e in events if e.get("event") == "link" and "back" in e["text"])
    first = next(e for e in events if e.get("kind") == "cycle" and e["t_us"] >= back)
    assert first["mode"] == "track" and first["commands"]["landing_target_ne_m"] is not None, first
    assert any(e.get("kind") == "cycle" and (e.get("state_age_ms") or 0) > 500 for e in events) or \
        any(e.get("event") == "link" for e in events)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_to_a_campaign_leaves_no_program_running(sig: int, tmp_path: Path, avgs_cache_dir: Path) -> None:
    out = tmp_path / f"campaign-{signal.Signals(sig).name}"
    env = {**os.environ, "AVGS_CACHE_DIR": str(avgs_cache_dir)}
    proc = subprocess.Popen([sys.executable, "-m", "hil", "campaign", "--scenario", "paper-digital", "--runs", "4",
                             "--modes", "guided", "--workers", "2", "--out", str(out), "--no-report",
                             "--no-progress", *[a for o in FAST for a in ("--set", o)]],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=env, start_new_session=True)
    seen: set[int] = set()
    try:
        def workers_up() -> bool:
            seen.update(children(proc.pid, live_only=True))
            return len(seen) >= 4  # two pairs of a simulator and a flight software
        assert _wait_for(workers_up, 120), "the worker pairs did not start"
        proc.send_signal(sig)
        proc.wait(timeout=60)
        assert _wait_for(lambda: not alive(seen), 15.0), alive(seen)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for p in alive(seen):
            os.kill(p, signal.SIGKILL)
