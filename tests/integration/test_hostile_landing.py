"""Whole landings under attack: both programs as processes, fuzzed on both wires, signed end to end.

The attacker has no access to the processes, only to their UDP ports and the
Zenoh mesh: hil.fuzz sends random and framed MAVLink datagrams (valid CRCs,
random payloads, trusted identities claimed) to the simulator's vehicle port
and, as the ground station, to its ground-station link, and a rogue camera
on the flight software's Zenoh mesh answers its scan queries with bad frames
and asks the camera for scans of its own.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hil.fuzz import FuzzPlan, fuzz_landing
from hil.procs import Supervisor, free_port, python_command
from hil.sil import SilOptions, run_sil

FAST_SURFACE = ("surface.spacing_m=0.25",)  # as conftest's landings: a coarser surface, built in a second

pytestmark = pytest.mark.timeout(400)

SEED = 3


@pytest.fixture
def keyed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, avgs_cache_dir: Path) -> Path:
    """A signing key file of mode 0600; the programs keep their signing state under tmp_path."""
    monkeypatch.setenv("AVGS_STATE_DIR", str(tmp_path / "state"))
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    monkeypatch.delenv("AVGS_SIGNING_KEY", raising=False)
    path = tmp_path / "mavlink.key"
    path.write_text(os.urandom(32).hex() + "\n")
    path.chmod(0o600)
    return path


def _sent_while_flying(result: dict[str, Any], plan: FuzzPlan) -> int:
    """The framed packets sent at both links while the landing flew (the attack stops when it ends): at
    least a tenth of the plan's at each, whatever the machine's speed; their total."""
    for side in ("vehicle_port", "gcs_link"):
        sent = result["sent"][side]
        assert plan.framed // 10 <= sent["framed"] <= plan.framed, (side, sent["framed"])
        assert sent["random_bytes"] > 0 and len(sent["by_id"]) >= 20
    return int(result["sent"]["vehicle_port"]["framed"] + result["sent"]["gcs_link"]["framed"])


def _refused_total(integrity: dict[str, object]) -> int:
    return sum(int(v) for v in (integrity.get("disturbances") or {}).values())  # type: ignore[union-attr]


def test_a_signed_landing_under_fuzz_lands_exactly_where_the_undisturbed_one_does(keyed: Path,
                                                                                     tmp_path: Path) -> None:
    plan = FuzzPlan(framed=10_000, random_bytes=100_000, rate_per_s=20_000.0, rogue_queries=20, seed=11)
    result = fuzz_landing(tmp_path / "fuzz", seed=SEED, overrides=FAST_SURFACE, plan=plan,
                          signing_key_file=keyed)
    ref, fuzzed = result["reference"], result["fuzzed"]
    assert ref["failure"] is None and fuzzed["failure"] is None
    framed = _sent_while_flying(result, plan)
    assert result["identical"], (ref["touchdown"], fuzzed["touchdown"])
    unsigned = run_sil(SilOptions(seed=SEED, overrides=FAST_SURFACE, out=tmp_path / "unsigned", gcs_url=None,
                                  plots=False, save_scans=False))
    touchdown = unsigned["touchdown"]
    assert [touchdown["x_m"], touchdown["y_m"]] == ref["touchdown"]  # signing changes no landing
    assert unsigned["integrity"]["signing"] is False and not unsigned["integrity"]["disturbed"]
    assert fuzzed["missed_cycles"] == 0 and fuzzed["cycles"] == ref["cycles"]
    integrity = fuzzed["integrity"]
    assert integrity["signing"] is True and integrity["disturbed"] is True
    assert ref["integrity"]["disturbed"] is False, ref["integrity"]["disturbances"]
    assert _refused_total(integrity) >= framed // 2  # refused somewhere, and counted (UDP may drop some)
    assert sum(result["sent"]["rogue_replies"].values()) >= 10  # the rogue answered the camera queries
    assert result["sent"]["rogue_frames_got"] >= 1  # the camera served the stranger ...
    assert integrity["foreign_queries"] == result["sent"]["rogue_queries"] and ref["integrity"]["foreign_queries"] == 0
    # ... and the landing is the same all the same: the camera's noise depends on the exposure only


def test_an_unsigned_landing_under_fuzz_neither_crashes_nor_hangs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 avgs_cache_dir: Path) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    monkeypatch.delenv("AVGS_SIGNING_KEY", raising=False)
    plan = FuzzPlan(framed=10_000, random_bytes=100_000, rate_per_s=20_000.0, rogue_queries=20, seed=12)
    result = fuzz_landing(tmp_path / "fuzz", seed=SEED, overrides=FAST_SURFACE, plan=plan, reference=False)
    fuzzed = result["fuzzed"]
    assert fuzzed["failure"] is None, fuzzed["failure"]
    assert fuzzed["verdict"] in ("safe", "unsafe") and fuzzed["touchdown"][0] is not None
    assert fuzzed["fsw_cycles"] >= 20
    assert fuzzed["integrity"]["signing"] is False and fuzzed["integrity"]["disturbed"] is True
    _sent_while_flying(result, plan)


# --------------------------------------------------------------------------- keys


def _avgs(*args: str, env: dict[str, str] | None = None, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    full = {k: v for k, v in os.environ.items() if k != "AVGS_SIGNING_KEY"}
    full.update(env or {})
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, env=full,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)


BAD_KEYS = ["short", "not-hex", "mode", "missing", "directory", "env-short"]


@pytest.mark.parametrize(("command", "case"), [*(("fsw", c) for c in BAD_KEYS),
                                               *((cmd, c) for cmd in ("sil", "sim", "campaign")
                                                 for c in ("mode", "short"))])
def test_bad_keys_are_one_line_errors_naming_the_problem(case: str, command: str, tmp_path: Path) -> None:
    path = tmp_path / "k"
    env: dict[str, str] = {}
    want = {"short": "32 bytes", "not-hex": "hex", "mode": "chmod 600", "missing": "no such file",
            "directory": str(path), "env-short": "AVGS_SIGNING_KEY"}[case]
    if case == "short":
        path.write_text("00" * 16)
    elif case == "not-hex":
        path.write_text("zz" * 32)
    elif case == "mode":
        path.write_text("00" * 32)
        path.chmod(0o644)
    elif case == "directory":
        path.mkdir()
    if case == "short" or case == "not-hex":
        path.chmod(0o600)
    key_args = [] if case == "env-short" else ["--signing-key-file", str(path)]
    if case == "env-short":
        env["AVGS_SIGNING_KEY"] = "abcd"
    argv = {"sil": ["sil", "--out", str(tmp_path / "run"), "--no-plots"],
            "sim": ["sim", "--mavlink", "udpin:127.0.0.1:0", "--gcs", "none"],
            "fsw": ["fsw", "--mavlink", "udpout:127.0.0.1:9", "--camera", "replay:path=/nonexistent"],
            "campaign": ["campaign", "--scenario", "paper-digital", "--runs", "1", "--out", str(tmp_path / "c")],
            }[command]
    done = _avgs(*argv, *key_args, env=env)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert want in lines[0], lines[0]
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize("keyed_side", ["simulator", "flight software"])
def test_a_key_on_one_side_only_is_a_loud_error_not_a_silent_wait(keyed_side: str, keyed: Path,
                                                                   tmp_path: Path, avgs_cache_dir: Path) -> None:
    mav_port, zenoh_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    key = ["--signing-key-file", str(keyed)]
    sim_argv = python_command(["sim", "--mavlink", f"udpin:127.0.0.1:{mav_port}", "--gcs", "none",
                               "--zenoh-listen", endpoint, "--seed", str(SEED),
                               *[a for o in FAST_SURFACE for a in ("--set", o)],
                               *(key if keyed_side == "simulator" else [])])
    fsw_argv = python_command(["fsw", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
                               "--camera", f"zenoh:endpoint={endpoint},open_timeout_s=60",
                               *(key if keyed_side == "flight software" else [])])
    with Supervisor() as sup:
        sim = sup.start("simulator", sim_argv, tmp_path / "sim.log")
        fsw = sup.start("flight software", fsw_argv, tmp_path / "fsw.log")
        keyed_child = sim if keyed_side == "simulator" else fsw
        rc = keyed_child.popen.wait(timeout=120)
        assert rc != 0
        text = keyed_child.tail(5)
        assert "signing" in text.lower() and "Traceback" not in text, text
        assert text.strip().splitlines()[-1].startswith(f"avgs {'sim' if keyed_side == 'simulator' else 'fsw'}: error:")
