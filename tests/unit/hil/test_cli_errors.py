"""Every command's bad inputs end in one line on stderr naming the input, exit status 2, and no traceback.

The table walks the arguments `avgs CMD --help` documents, each with an
input that cannot be used: argparse's refusals, values out of range, files
that are empty, missing, of the wrong kind or under a file, URLs and specs
that do not parse, drivers that are not installed. Nothing may be created or
started for any of them (checked for the run and output directories). Last,
a run that never started has no verdict, and the flight software's line per
decision can be silenced.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import pytest

from hil.cli import main

pytestmark = pytest.mark.timeout(60)

MAV = "udpout:127.0.0.1:9"

CASES: list[tuple[list[str], str]] = [
    (["nope"], "invalid choice: 'nope'"),
    (["sil", "--seed", "x"], "argument --seed: invalid int value: 'x'"),
    # score
    (["score"], "required: IMAGE"),
    (["score", "empty.png"], "empty.png: empty file"),
    (["score", "notes.txt"], "notes.txt: not an image OpenCV can read"),
    (["score", "truncated.png"], "truncated.png: not an image OpenCV can read"),
    (["score", "missing.png"], "missing.png: no such file"),
    (["score", "adir"], "adir: not a file"),
    (["score", "example", "--grid", "0x3"], "--grid '0x3'"),
    (["score", "example", "--grid", "abc"], "--grid 'abc'"),
    (["score", "example", "--fom", "nope"], "argument --fom: invalid choice"),
    (["score", "example", "--rule", "nope"], "argument --rule: invalid choice"),
    (["score", "example", "--lab-param", "zz=1"], "--lab-param zz: unknown parameter"),
    (["score", "example", "--lab-param", "a=abc"], "--lab-param a: expected a number"),
    # sil
    (["sil", "--out", "afile"], "--out afile: exists and is not a directory"),
    (["sil", "--out", "afile/run"], "--out afile/run: cannot write a run directory there"),
    (["sil", "--out", "/proc/avgs-run"], "--out /proc/avgs-run: cannot write a run directory there"),
    (["sil", "--gcs", "garbage://x", "--out", "run"], "--gcs 'garbage://x'"),
    (["sil", "--seed", "-1", "--out", "run"], "--seed -1"),
    (["sil", "--mode", "nope"], "argument --mode: invalid choice"),
    (["sil", "--scenario", "nope", "--out", "run"], "nope: no such scenario"),
    (["sil", "--scenario", "bad.toml", "--out", "run"], "bad.toml: not valid TOML"),
    (["sil", "--set", "nokey", "--out", "run"], "'nokey': expected key=value"),
    (["sil", "--set", "surface.nope=1", "--out", "run"], "nope: unknown parameter"),
    (["sil", "--set", "camera.driver=nope", "--out", "run"], "camera.driver 'nope': unknown camera driver"),
    (["sil", "--timeout", "0", "--out", "run"], "--timeout 0"),
    (["sil", "--camera", "nope", "--out", "run"], "--camera 'nope': unknown camera driver 'nope'"),
    (["sil", "--camera", "replay:nope=1", "--out", "run"], "unknown option 'nope'"),
    (["sil", "--camera", "replay:path=missing", "--out", "run"], "no recorded frames"),
    (["sil", "--camera", "zenoh:endpoint=tcp/127.0.0.1:1", "--out", "run"], "endpoint is the run's own"),
    (["sil", "--zenoh-config", "missing.json5", "--out", "run"], "--zenoh-config missing.json5: no such file"),
    (["sil", "--signing-key-file", "missing.key", "--out", "run"], "signing key file missing.key"),
    (["sil", "--realtime", "--lockstep"], "not allowed with argument"),
    # replay
    (["replay"], "required: RUN"),
    (["replay", "missing"], "missing: no such run directory"),
    (["replay", "adir"], "adir: no scenario.json"),
    (["replay", "adir", "--timeout", "0"], "--timeout 0"),
    # fsw
    (["fsw", "--camera", "replay"], "required: --mavlink"),
    (["fsw", "--mavlink", "garbage://x", "--camera", "zenoh"], "--mavlink 'garbage://x'"),
    (["fsw", "--mavlink", "udpout:127.0.0.1:99999", "--camera", "zenoh"], "port 99999"),
    (["fsw", "--mavlink", MAV, "--camera", "nope"], "--camera 'nope': unknown camera driver"),
    (["fsw", "--mavlink", MAV, "--camera", "zenoh:port=1"], "unknown option 'port'"),
    (["fsw", "--mavlink", MAV, "--camera", "zenoh:open_timeout_s=-2"], "open_timeout_s"),
    (["fsw", "--mavlink", MAV, "--camera", "replay", "--config", "missing.toml"], "missing.toml: no such"),
    (["fsw", "--mavlink", MAV, "--camera", "replay", "--config", "bad.toml"], "bad.toml: not valid TOML"),
    (["fsw", "--mavlink", MAV, "--camera", "replay", "--set", "guidance.nope=1"], "nope: unknown parameter"),
    (["fsw", "--mavlink", MAV, "--camera", "replay", "--events", "adir"], "--events adir: is a directory"),
    (["fsw", "--mavlink", MAV, "--camera", "replay", "--events", "afile/e.jsonl"], "--events afile/e.jsonl"),
    (["fsw", "--mavlink", MAV, "--camera", "replay", "--max-wall-s", "0"], "--max-wall-s 0"),
    (["fsw", "--mavlink", MAV, "--camera", "replay:path=missing"], "no recorded frames"),
    # sim
    (["sim", "--mavlink", "garbage"], "--mavlink 'garbage'"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--gcs", "garbage://"], "--gcs 'garbage://'"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--seed", "-1"], "--seed -1"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--surface-seed", "-1"], "--surface-seed -1"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--scenario", "nope"], "nope: no such scenario"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--zenoh-listen", "garbage"], "--zenoh-listen 'garbage'"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--vehicle-id", "a/b"], "vehicle id 'a/b'"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--tlog", "adir"], "--tlog adir: is a directory"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--result", "afile/r.json"], "afile is not a directory"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--scans", "afile"], "--scans afile: exists and is not"),
    (["sim", "--mavlink", "udpin:127.0.0.1:0", "--zenoh-config", "missing.json5"], "no such file"),
    # campaign
    (["campaign", "--runs", "1"], "required: --scenario"),
    (["campaign", "--scenario", "nope", "--runs", "1", "--out", "camp"], "nope: no such scenario"),
    (["campaign", "--scenario", "paper-digital", "--runs", "-1", "--out", "camp"], "--runs -1"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--modes", "nope", "--out", "camp"], "'nope'"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--workers", "0", "--out", "camp"], "--workers 0"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--surface-seed", "x", "--out", "camp"], "'x'"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--guidance", "x", "--out", "camp"], "MODE.KEY"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--guidance", "guided.nope=1", "--out", "camp"],
     "nope: unknown parameter"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--chunk", "0", "--out", "camp"], "--chunk 0"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--oracle-margin", "-1", "--out", "camp"],
     "--oracle-margin -1"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--camera", "nope", "--out", "camp"],
     "--camera 'nope'"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--out", "afile"], "--out afile: exists"),
    (["campaign", "--scenario", "paper-digital", "--runs", "1", "--workers", "1", "--cluster", "x"],
     "not allowed with argument"),
    # calibrate
    (["calibrate"], "required: --scenario"),
    (["calibrate", "--scenario", "nope"], "nope: no such scenario"),
    (["calibrate", "--scenario", "paper-digital", "--points", "0"], "--points 0"),
    (["calibrate", "--scenario", "paper-digital", "--surface-seed", "-1"], "--surface-seed -1"),
    (["calibrate", "--scenario", "paper-digital", "--altitude", "-5"], "--altitude -5"),
    (["calibrate", "--scenario", "paper-digital", "--json", "afile/c.json"], "afile is not a directory"),
    (["calibrate", "--scenario", "paper-digital", "--set", "nope=1"], "unknown table or key 'nope'"),
    # terrain
    (["terrain"], "--preset is required"),
    (["terrain", "--preset", "nope"], "unknown preset 'nope'"),
    (["terrain", "--preset", "paper-digital"], "--out DIR is required"),
    (["terrain", "--preset", "paper-digital", "--out", "afile/t"], "afile is not a directory"),
    (["terrain", "--preset", "paper-digital", "--out", "t", "--seed", "-1"], "--seed -1"),
    (["terrain", "--preset", "paper-digital", "--out", "t", "--set", "nope=1"], "nope: unknown parameter"),
    (["terrain", "--preset", "paper-digital", "--out", "t", "--preview-px", "1"], "--preview-px 1"),
    # bench
    (["bench", "nope"], "no benchmark matches nope"),
    (["bench", "--repeats", "0"], "--repeats 0"),
    (["bench", "--json", "adir"], "--json adir: is a directory"),
    # keygen
    (["keygen"], "required: file"),
    (["keygen", "afile"], "afile: exists"),
    (["keygen", "afile/k"], "afile/k: cannot create"),
    # plots, report
    (["plots", "missing"], "missing: no such run directory"),
    (["plots", "adir"], "adir: nothing to draw"),
    (["report", "missing"], "missing: no such directory"),
    (["report", "adir"], "adir: no campaign.sqlite"),
    # fuzz
    (["fuzz"], "required: TARGET"),
    (["fuzz", "landing", "--framed", "-1"], "--framed -1"),
    (["fuzz", "landing", "--rate", "0"], "--rate 0"),
    (["fuzz", "landing", "--mode", "nope", "--no-reference", "--out", "fz"], "--mode 'nope'"),
    (["fuzz", "landing", "--scenario", "nope", "--no-reference", "--out", "fz"], "nope: no such scenario"),
    (["fuzz", "link", "--datagrams", "0"], "--datagrams 0"),
    (["fuzz", "link", "--framed-fraction", "2"], "--framed-fraction 2"),
    # drivers
    (["drivers", "nope"], "unknown camera driver 'nope'"),
    (["drivers", "--check", "nope"], "unknown camera driver 'nope'"),
]


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    for name in ("AVGS_SIGNING_KEY", "AVGS_GCS_SIGNING_KEY", "AVGS_CAMERA_SPEC"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path / "cache"))
    (tmp_path / "afile").write_text("a file, not a directory\n")
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "truncated.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (tmp_path / "notes.txt").write_text("not an image\n")
    (tmp_path / "bad.toml").write_text("x = [\n")
    (tmp_path / "adir").mkdir()
    return tmp_path


def _run(argv: list[str], capfd: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's refusals
        rc = int(exc.code or 0)
    err = capfd.readouterr().err
    assert "Traceback" not in err
    return rc, [line for line in err.splitlines() if line.strip()]


def test_every_command_is_walked() -> None:
    from hil.cli import build_parser

    commands = {a.dest: a for a in build_parser()._actions if a.dest == "command"}["command"].choices
    walked = {argv[0] for argv, _ in CASES}
    assert set(commands) <= walked, f"commands without bad inputs here: {sorted(set(commands) - walked)}"


@pytest.mark.parametrize(("argv", "fragment"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_a_bad_input_is_one_line_and_exit_2(argv: list[str], fragment: str, workdir: Path,
                                            capfd: pytest.CaptureFixture[str]) -> None:
    before = sorted(p.name for p in workdir.iterdir())
    rc, lines = _run(argv, capfd)
    assert rc == 2, lines
    assert len(lines) == 1, lines
    command = argv[0] if argv[0] != "nope" else ""
    assert lines[0].startswith(f"avgs {command}".strip() + ": error: "), lines[0]
    assert fragment in lines[0], lines[0]
    created = sorted(set(p.name for p in workdir.iterdir()) - set(before) - {"cache"})
    assert created == [], f"{argv} created {created} before refusing"


def test_a_run_that_never_started_has_no_verdict(workdir: Path, capfd: pytest.CaptureFixture[str]) -> None:
    # a ground-station address this machine does not have: the simulator cannot open its link
    rc, lines = _run(["sil", "--gcs", "udpin:203.0.113.1:14550", "--out", "never", "--no-plots", "--timeout",
                      "60"], capfd)
    assert rc == 2 and "the simulator stopped" in lines[-1] and "203.0.113.1" in lines[-1]
    summary = json.loads((workdir / "never" / "summary.json").read_text())
    assert summary["verdict"] is None and summary["touchdown"] is None
    assert "cannot open MAVLink link" in summary["failure"]


def test_the_flight_software_says_each_decision_unless_quiet(monkeypatch: pytest.MonkeyPatch,
                                                             capfd: pytest.CaptureFixture[str]) -> None:
    from hil.commands import fsw

    logger = logging.getLogger(fsw.EXECUTIVE_LOGGER)
    monkeypatch.setattr(logger, "handlers", [])
    monkeypatch.setattr(logger, "propagate", True)
    monkeypatch.setattr(logger, "level", logging.NOTSET)
    fsw.show_decisions(verbose=0, quiet=True)
    assert logger.handlers == []
    fsw.show_decisions(verbose=0, quiet=False)
    logger.info("%s: %s", "request", "scan 7 placed")
    logger.info("%s: %s", "decision", "alt 900 m: site 1,1")
    logger.info("%s: %s", "state", "acquire -> track")
    logger.warning("%s: %s", "fallback", "no scan")
    err = [line for line in capfd.readouterr().err.splitlines() if line]
    assert err == ["avgs fsw: decision: alt 900 m: site 1,1", "avgs fsw: state: acquire -> track",
                   "avgs fsw: fallback: no scan"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_run_directory_is_one_line(workdir: Path, capfd: pytest.CaptureFixture[str]) -> None:
    ro = workdir / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    rc, lines = _run(["sil", "--out", str(ro / "run")], capfd)
    assert rc == 2 and len(lines) == 1 and "cannot write a run directory there" in lines[0]
