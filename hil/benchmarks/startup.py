"""Start-up benchmarks: how soon each program is ready to fly after its process starts, and a whole `avgs sil`.

Every time is wall time from starting the process (`python -m hil ...`, the
interpreter's own start and every import included) to the moment the
benchmark sees the program ready:

- `startup.sim` / `sim_serving_s`: `avgs sim --serve` to its "serving" line
  (scenario loaded, camera server up).
- `startup.fsw` / `fsw_first_cycle_s`: `avgs fsw` started against a simulator
  already flying (`avgs sim --serve` with a run "ready", the vehicle's state
  streaming, as for a flight software restarted mid-descent) to the first
  "cycle" line of its events file; `fsw_serving_s`: `avgs fsw --serve`
  against a camera server already up to its "serving" line (camera open).
  Aim for both programs: ready in 0.5 s.
- `startup.sil` / `sil_wall_s`, `sil_plots_wall_s`: the whole
  `avgs sil --scenario paper-lab --seed 3`, with `--no-plots` and with the
  pictures, as a user runs it (start-up, surface from the cache, landing,
  summary). A first landing that is not counted fills the surface cache.

Medians of the repeats (`avgs bench startup.*`).
"""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from hil.bench import Benchmark, Target
from hil.errors import HilError
from hil.procs import free_port, python_command

VEHICLE = "bench"
SCENARIO = "paper-digital"
SIL_SCENARIO = "paper-lab"
SIL_SEED = 3
READY_TIMEOUT_S = 60.0


def _start(argv: Sequence[str], stderr: IO[bytes] | int = subprocess.DEVNULL) -> subprocess.Popen[bytes]:
    return subprocess.Popen(list(argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr,
                            start_new_session=True)


def _stop(proc: subprocess.Popen[bytes], timeout_s: float = 10.0, *, terminate: bool = False) -> None:
    """End `proc` (its stdin closed first, or at once with `terminate`; then SIGTERM, then SIGKILL) and reap it."""
    if terminate and proc.poll() is None:
        proc.terminate()
    if proc.stdin is not None and not proc.stdin.closed:
        try:
            proc.stdin.close()
        except OSError:
            pass
    try:
        proc.wait(timeout=timeout_s)
        return
    except subprocess.TimeoutExpired:
        pass
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _send(proc: subprocess.Popen[bytes], obj: Mapping[str, object]) -> None:
    """One request line to `proc` (nothing if it is gone: stopping it says how it ended)."""
    assert proc.stdin is not None
    try:
        proc.stdin.write((json.dumps(obj) + "\n").encode())
        proc.stdin.flush()
    except OSError:
        pass


def _read_status(proc: subprocess.Popen[bytes], status: str, timeout_s: float = READY_TIMEOUT_S) -> dict[str, object]:
    """The next JSON line of `proc`'s stdout whose status is `status` (HilError on end of output or timeout)."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    fd = proc.stdout.fileno()
    buf = b""
    while True:
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if isinstance(msg, dict) and msg.get("status") == status:
                if buf:
                    raise HilError(f"startup benchmark: unexpected output after {status!r}: {buf[:80]!r}")
                return msg
            if isinstance(msg, dict) and msg.get("status") == "error":
                raise HilError(f"startup benchmark: {msg.get('error')}")
        left = deadline - time.monotonic()
        if left <= 0:
            raise HilError(f"startup benchmark: no {status!r} within {timeout_s:g} s")
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                raise HilError(f"startup benchmark: the program ended (status {proc.wait()}) before {status!r}")
            buf += chunk


def _sim_argv(mav_port: int, zenoh_port: int) -> list[str]:
    return python_command(["sim", "--serve", "--scenario", SCENARIO, "--mavlink", f"udpin:127.0.0.1:{mav_port}",
                           "--gcs", "none", "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}",
                           "--vehicle-id", VEHICLE])


def _camera(zenoh_port: int) -> str:
    return f"zenoh:endpoint=tcp/127.0.0.1:{zenoh_port},vehicle={VEHICLE},open_timeout_s=30"


def _first_cycle(events: Path, proc: subprocess.Popen[bytes], timeout_s: float = READY_TIMEOUT_S) -> None:
    """Wait until `events` holds a "cycle" line (HilError if `proc` ends first or on timeout)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if events.exists():
            for line in events.read_text().splitlines():
                if '"kind":"cycle"' in line:
                    return
        if proc.poll() is not None:
            raise HilError(f"startup benchmark: the flight software ended (status {proc.returncode}) "
                           "before its first cycle")
        time.sleep(0.002)
    raise HilError(f"startup benchmark: no first cycle of the flight software within {timeout_s:g} s")


def _sim_serving(repeats: int) -> Mapping[str, Sequence[float]]:
    out: list[float] = []
    for _ in range(repeats):
        argv = _sim_argv(free_port(), free_port(kind=socket.SOCK_STREAM))
        t0 = time.perf_counter()
        sim = _start(argv)
        try:
            _read_status(sim, "serving")
            out.append(time.perf_counter() - t0)
        finally:
            _stop(sim)
    return {"sim_serving_s": out}


def _fsw(repeats: int) -> Mapping[str, Sequence[float]]:
    first_cycle: list[float] = []
    serving: list[float] = []
    mav_port, zenoh_port = free_port(), free_port(kind=socket.SOCK_STREAM)
    sim = _start(_sim_argv(mav_port, zenoh_port))
    try:
        _read_status(sim, "serving")
        with tempfile.TemporaryDirectory(prefix="avgs-bench-startup-") as tmp:
            for i in range(repeats):
                # the flight software's --serve: ready once its camera is open
                t0 = time.perf_counter()
                fsw = _start(python_command(["fsw", "--serve", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
                                             "--camera", _camera(zenoh_port)]))
                try:
                    _read_status(fsw, "serving")
                    serving.append(time.perf_counter() - t0)
                finally:
                    _send(fsw, {"op": "quit"})
                    _stop(fsw)
                # a flight software joining a vehicle in flight: ready at its first cycle
                _send(sim, {"op": "run", "id": i, "seed": 0})
                _read_status(sim, "ready")
                events = Path(tmp) / f"events{i}.jsonl"
                t0 = time.perf_counter()
                fsw = _start(python_command(["fsw", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
                                             "--camera", _camera(zenoh_port), "--events", str(events),
                                             "--vehicle-timeout-s", "2", "-q"]))
                try:
                    _first_cycle(events, fsw)
                    first_cycle.append(time.perf_counter() - t0)
                    _read_status(sim, "done")  # the landing flown to the end
                finally:
                    _stop(fsw, terminate=sim.poll() is not None)  # landed, it exits by itself
        _send(sim, {"op": "quit"})
    finally:
        _stop(sim)
    return {"fsw_first_cycle_s": first_cycle, "fsw_serving_s": serving}


def _sil_once(out: Path, plots: bool) -> float:
    argv = python_command(["sil", "--scenario", SIL_SCENARIO, "--seed", str(SIL_SEED), "--out", str(out),
                           *([] if plots else ["--no-plots"])])
    t0 = time.perf_counter()
    done = subprocess.run(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          timeout=600)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise HilError(f"startup benchmark: avgs sil exited {done.returncode}: "
                       f"{done.stderr.decode(errors='replace').strip()[-300:]}")
    return wall


def _sil(repeats: int) -> Mapping[str, Sequence[float]]:
    with tempfile.TemporaryDirectory(prefix="avgs-bench-sil-") as tmp:
        root = Path(tmp)
        _sil_once(root / "warmup", plots=False)
        no_plots = [_sil_once(root / f"run{i}", plots=False) for i in range(repeats)]
        with_plots = [_sil_once(root / f"plots{i}", plots=True) for i in range(repeats)]
    return {"sil_wall_s": no_plots, "sil_plots_wall_s": with_plots}


BENCHMARKS = [
    Benchmark("startup.sim", _sim_serving, units={"sim_serving_s": "s"},
              targets={"sim_serving_s": Target(0.5)}, default_repeats=5, group="startup"),
    Benchmark("startup.fsw", _fsw, units={"fsw_first_cycle_s": "s", "fsw_serving_s": "s"},
              targets={"fsw_first_cycle_s": Target(0.5), "fsw_serving_s": Target(0.5)},
              default_repeats=5, group="startup"),
    Benchmark("startup.sil", _sil, units={"sil_wall_s": "s", "sil_plots_wall_s": "s"},
              default_repeats=3, group="startup"),
]


if __name__ == "__main__":  # pragma: no cover - `avgs bench startup.*` is the way in
    which = {b.name: b for b in BENCHMARKS}
    for name in sys.argv[1:] or list(which):
        print(name, json.dumps({k: list(v) for k, v in which[name].run(which[name].default_repeats).items()}))
