"""Fixtures for tests that join real endpoints on loopback: UDP listeners, serial lines and the two programs."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from avgs_fsw.params import parse_overrides
from hil.procs import Child, Supervisor, free_port, python_command
from hil.sil import guidance_for_mode, to_toml
from sim_bridge.scenario import load_scenario


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (prefer binding port 0 where possible)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def udp_listener() -> Iterator[socket.socket]:
    """A UDP socket bound to a free port on 127.0.0.1 (a stand-in ground station)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    try:
        yield sock
    finally:
        sock.close()


@dataclass(frozen=True)
class PtyLink:
    """Two serial device paths joined like a null-modem cable."""

    a: str
    b: str


def _copy(src: int, dst: int, stop: threading.Event) -> None:
    pending = b""
    while not stop.is_set():
        if pending:
            _, writable, _ = select.select([], [dst], [], 0.05)
            if writable:
                try:
                    n = os.write(dst, pending)
                    pending = pending[n:]
                except BlockingIOError:
                    pass
                except OSError:
                    return
            continue
        readable, _, _ = select.select([src], [], [], 0.05)
        if readable:
            try:
                pending = os.read(src, 65536)
            except BlockingIOError:
                continue
            except OSError:  # EIO: the other side closed for good
                return


@pytest.fixture
def pty_link() -> Iterator[PtyLink]:
    """Two pseudo-terminals whose masters are bridged, so /dev/pts/A and /dev/pts/B talk.

    This is what `socat pty,raw pty,raw` makes: each program opens its own
    device path as a serial line. The slaves are set raw here and kept open
    so the lines survive a program closing and reopening them.
    """
    m1, s1 = os.openpty()
    m2, s2 = os.openpty()
    for fd in (s1, s2):
        tty.setraw(fd, termios.TCSANOW)
    for fd in (m1, m2):
        os.set_blocking(fd, False)
    stop = threading.Event()
    threads = [
        threading.Thread(target=_copy, args=(m1, m2, stop), daemon=True),
        threading.Thread(target=_copy, args=(m2, m1, stop), daemon=True),
    ]
    for t in threads:
        t.start()
    try:
        yield PtyLink(os.ttyname(s1), os.ttyname(s2))
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
        for fd in (m1, s1, m2, s2):
            os.close(fd)


# ---------------------------------------------------------------------------
# the landing loop: the simulator and the flight software as programs on loopback

LISTENER_SCRIPT = Path(__file__).with_name("gcs_listener.py")

#: A coarser paper-digital surface (0.25 m instead of 0.1 m): built in about a second, same features.
FAST_SURFACE = ("surface.spacing_m=0.25",)


@pytest.fixture(scope="session")
def sil_overrides() -> tuple[str, ...]:
    """Scenario overrides of the landings the integration tests fly."""
    return FAST_SURFACE


@pytest.fixture(scope="session")
def avgs_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A surface cache shared by the tests of one session (AVGS_CACHE_DIR of the programs they start)."""
    return tmp_path_factory.mktemp("avgs-cache")


@dataclass
class LandingPrograms:
    """Starts `avgs sim` and `avgs fsw` as separate processes the way `avgs sil` does, under a Supervisor.

    The argument lists follow hil/sil.py; the test picks the links (UDP, serial,
    through a proxy) and the faults. Everything started is stopped at teardown.
    """

    sup: Supervisor
    cache_dir: Path
    overrides: tuple[str, ...] = FAST_SURFACE

    def env(self) -> dict[str, str]:
        return {"AVGS_CACHE_DIR": str(self.cache_dir)}

    def write_config(self, out: Path, *, scenario: str = "paper-digital", mode: str = "guided",
                     executive: Mapping[str, Any] | None = None) -> Path:
        """The flight software's TOML for `mode` (as run_sil writes it), with extra [executive] values."""
        sc = load_scenario(scenario, parse_overrides(self.overrides))
        out.mkdir(parents=True, exist_ok=True)
        path = out / "fsw.toml"
        path.write_text(to_toml({"guidance": guidance_for_mode(sc, mode),
                                 "executive": {"cycle_s": sc.run.cycle_s, **(executive or {})}}))
        return path

    def start_sim(self, out: Path, *, mavlink: str, zenoh_port: int, seed: int = 1,
                  scenario: str = "paper-digital", gcs: str | None = None, sets: Sequence[str] = (),
                  save_scans: bool = False) -> Child:
        argv = python_command([
            "sim", "--scenario", scenario, "--seed", str(seed), "--mavlink", mavlink,
            "--gcs", gcs or "none", "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}",
            "--tlog", str(out / "flight.tlog"), "--result", str(out / "sim.json"), "--lockstep",
            *(["--scans", str(out / "scans")] if save_scans else []),
            *[a for o in (*self.overrides, *sets) for a in ("--set", o)],
        ])
        return self.sup.start("simulator", argv, out / "sim.log", env=self.env())

    def start_fsw(self, out: Path, *, mavlink: str, zenoh_port: int, config: Path,
                  sets: Sequence[str] = ()) -> Child:
        argv = python_command([
            "fsw", "--mavlink", mavlink,
            "--camera", f"zenoh:endpoint=tcp/127.0.0.1:{zenoh_port},open_timeout_s=60",
            "--config", str(config), "--events", str(out / "events.jsonl"),
            *[a for o in sets for a in ("--set", o)],
        ])
        return self.sup.start("flight software", argv, out / "fsw.log", env=self.env())

    @staticmethod
    def wait(child: Child, timeout_s: float) -> int:
        """The child's exit status; AssertionError with the tail of its log if it runs on."""
        try:
            return int(child.popen.wait(timeout=timeout_s))
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the {child.name} did not exit within {timeout_s:g} s:\n{child.tail()}") from None


@pytest.fixture
def landing_programs(avgs_cache_dir: Path) -> Iterator[LandingPrograms]:
    """Start the two programs; whatever is still running at teardown is stopped (and its shm removed)."""
    with Supervisor(stop_timeout_s=5.0) as sup:
        yield LandingPrograms(sup, avgs_cache_dir)


@dataclass
class GcsListener:
    """A ground-station stand-in running as its own process on a UDP port (see gcs_listener.py)."""

    port: int
    proc: subprocess.Popen[bytes]
    out: Path

    @property
    def url(self) -> str:
        """What the simulator's --gcs takes to send to it."""
        return f"udpout:127.0.0.1:{self.port}"

    def finish(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """Stop it and return what it heard."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=timeout_s)
        heard: dict[str, Any] = json.loads(self.out.read_text())
        return heard


@pytest.fixture(scope="module")
def gcs_listener(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[[], GcsListener]]:
    """A factory of listener processes, each on a free port and ready (bound) when returned."""
    started: list[GcsListener] = []

    def start() -> GcsListener:
        d = tmp_path_factory.mktemp("gcs")
        ready = d / "ready"
        for _ in range(5):  # the port may be taken between choosing and binding it: choose again
            port = free_port()
            proc = subprocess.Popen([sys.executable, str(LISTENER_SCRIPT), "--port", str(port),
                                     "--out", str(d / "heard.json"), "--ready", str(ready)],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, start_new_session=True)
            deadline = time.monotonic() + 30.0
            while not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            if ready.exists():
                listener = GcsListener(port, proc, d / "heard.json")
                started.append(listener)
                return listener
            _kill_group(proc)
        raise AssertionError("the ground-station listener did not start")

    try:
        yield start
    finally:
        for listener in started:
            _kill_group(listener.proc)


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10.0)
