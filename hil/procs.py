"""Starting, watching and stopping the programs of a run: free ports, child processes, leftovers.

Every child is started in its own process group so that stopping it stops
whatever it started; `Supervisor` stops all of them on exit, whatever
happened, and removes the Zenoh shared-memory segments they left.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO

log = logging.getLogger(__name__)

SHM_DIR = Path("/dev/shm")


def free_port(kind: int = socket.SOCK_DGRAM, host: str = "127.0.0.1") -> int:
    """A port on `host` that nothing is bound to right now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_ports(n: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """`n` distinct free ports (sockets held open together so they differ)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def zenoh_shm_segments() -> set[Path]:
    """The Zenoh shared-memory segments present now."""
    if not SHM_DIR.is_dir():
        return set()
    return set(SHM_DIR.glob("*.zenoh"))


def remove_segments(paths: set[Path]) -> int:
    """Remove the given segments; returns how many were removed."""
    n = 0
    for p in paths:
        with contextlib.suppress(FileNotFoundError, PermissionError):
            p.unlink()
            n += 1
    return n


@dataclass
class Child:
    """One started program."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path | None = None
    log_file: IO[bytes] | None = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return int(self.popen.pid)

    def poll(self) -> int | None:
        return self.popen.poll()

    def tail(self, lines: int = 20) -> str:
        """The last lines of its log, for an error message."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        text = self.log_path.read_text(errors="replace").splitlines()
        return "\n".join(text[-lines:])


def die_with_parent(parent_pid: int | None = None) -> None:
    """In a child before exec: be killed (SIGKILL) when the process that started it goes, whatever killed it.

    Linux's PR_SET_PDEATHSIG: a supervisor that is itself killed -9 leaves no
    program flying on its own. Elsewhere this does nothing (the process group
    and the supervisor's own signal handlers still stop the children).
    """
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if parent_pid is not None and os.getppid() != parent_pid:  # it went before the call
            os.kill(os.getpid(), signal.SIGKILL)


def python_command(module_args: Sequence[str]) -> list[str]:
    """The command that runs `avgs ARGS` with this interpreter (no reliance on PATH)."""
    return [sys.executable, "-m", "hil", *module_args]


class Supervisor:
    """Starts children and guarantees they are gone, with their shm segments, on exit."""

    def __init__(self, stop_timeout_s: float = 5.0) -> None:
        self.children: list[Child] = []
        self.stop_timeout_s = stop_timeout_s
        self._shm_before = zenoh_shm_segments()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()

    def start(self, name: str, argv: Sequence[str], log_path: Path | None = None,
              env: dict[str, str] | None = None, cwd: Path | None = None) -> Child:
        """Start `argv` in a new process group, its output to `log_path` (or discarded)."""
        log_file: IO[bytes] | None = None
        if log_path is not None:
            log_path.parent.mkdir(parents=True, exist_ok=True)
            log_file = open(log_path, "ab")  # noqa: SIM115 - closed in stop()
        full_env = dict(os.environ)
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        if env:
            full_env.update(env)
        popen = subprocess.Popen(
            list(argv),
            stdout=log_file if log_file is not None else subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=full_env,
            cwd=cwd,
            preexec_fn=functools.partial(die_with_parent, os.getpid()),
        )
        child = Child(name, popen, log_path, log_file)
        self.children.append(child)
        log.debug("started %s pid %d: %s", name, popen.pid, " ".join(argv))
        return child

    def stop(self, child: Child, sig: int = signal.SIGTERM) -> int | None:
        """Ask the child's process group to stop; kill it if it does not within the timeout."""
        if child.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.pid, sig)
            try:
                child.popen.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.1f s, killing it", child.name, self.stop_timeout_s)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGKILL)
                child.popen.wait(timeout=self.stop_timeout_s)
        # the group may hold grandchildren even after the leader exited
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.pid, signal.SIGKILL)
        if child.log_file is not None:
            child.log_file.close()
            child.log_file = None
        return child.popen.returncode

    def stop_all(self) -> None:
        for child in reversed(self.children):
            self.stop(child)
        left = zenoh_shm_segments() - self._shm_before
        if left:
            log.debug("removing %d zenoh shm segments", remove_segments(left))

    def wait_any(self, timeout_s: float, poll_s: float = 0.02) -> Child | None:
        """The first child to exit within `timeout_s`, or None."""
        deadline = time.monotonic() + timeout_s
        while True:
            for c in self.children:
                if c.poll() is not None:
                    return c
            if time.monotonic() >= deadline:
                return None
            time.sleep(poll_s)


@contextlib.contextmanager
def supervised(stop_timeout_s: float = 5.0) -> Iterator[Supervisor]:
    """A Supervisor as a context manager that also stops children on SIGTERM."""
    sup = Supervisor(stop_timeout_s)
    previous = signal.getsignal(signal.SIGTERM)

    def _term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    in_main = True
    try:
        signal.signal(signal.SIGTERM, _term)
    except ValueError:  # not the main thread
        in_main = False
    try:
        yield sup
    finally:
        sup.stop_all()
        if in_main:
            signal.signal(signal.SIGTERM, previous)
