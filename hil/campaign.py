"""Monte Carlo campaigns: many software-in-the-loop landings, paired across guidance modes, resumable.

A campaign is `runs` x `modes` landings of one scenario. Run i uses the seed
`seed + i` for everything the simulator draws (start, wind, navigation and
camera noise), so every mode of run i starts from the same initial conditions
and meets the same noise: the comparisons are paired. The surface is one
surface for the whole campaign (`surface_seed`, default the campaign seed),
as the paper's laboratory Monte Carlo flew over one model; `surface_seed="run"`
builds a new surface for every run instead (slow: a surface each).

Each landing is a real lockstep SIL run: `avgs sim --serve` and
`avgs fsw --serve`, two processes talking MAVLink over UDP and Zenoh, a
`WorkerPair` kept across runs (a new world, links and guidance state per
run, not a new process). `workers` pairs fly in parallel; or the runs go as
chunks to a Dask cluster, each task with its own pair. Every finished run is
a row committed to `campaign.sqlite` (hil.campaign_db) at once; starting the
same campaign again flies only what is missing.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from avgs_fsw.params import merge_mappings
from hil import campaign_db
from hil.errors import HilError, UsageError
from hil.procs import free_port, python_command, remove_segments, zenoh_shm_segments
from hil.sil import MODES as SIL_MODES
from hil.sil import PAPER_RULES, scenario_guidance

log = logging.getLogger(__name__)

LB_PER_KG = 2.2046226218
PAPER = {
    "unguided": {"safe": 9, "runs": 48},
    "guided": {"safe": 47, "runs": 50},
    "extra_propellant_kg_max": 3.4 / LB_PER_KG,
    "nominal_propellant_kg": 126.5 / LB_PER_KG,
}
"""The paper's laboratory Monte Carlo and its digital simulation's propellant figure."""

#: The flight software's [guidance] settings of each campaign mode, over the scenario's [guidance].
#: `oracle` also gets an [oracle] table naming the true hazard map (see avgs_fsw.oracle).
CAMPAIGN_MODES: dict[str, dict[str, Any]] = {
    "unguided": dict(SIL_MODES["unguided"]),
    "guided-lab": dict(SIL_MODES["guided-lab"]),
    "guided-digital": dict(SIL_MODES["guided-digital"]),
    # the designator steers to its site and the step makes no scan-based choice; its settings are the
    # paper's rules it has always flown with (what it scans and refuses stays as it was)
    "oracle": {**PAPER_RULES, "steer": True},
    "guided": dict(SIL_MODES["guided"]),  # this project's best, the GuidanceParams defaults: see hil.sil.MODES
    # `guided` with the true clearance of each window in its footprint-scale stage (below 200 m): how
    # far a perfect judge of the footprints would take it (not a default mode)
    "guided-truth-low": dict(SIL_MODES["guided"]),
}
#: Modes that fly with the true hazard map, and their [oracle] settings beyond the mask and margin.
ORACLE_MODES: dict[str, dict[str, Any]] = {
    "oracle": {},
    "guided-truth-low": {"role": "judge"},
}
DEFAULT_MODES = ("unguided", "guided-lab", "guided-digital", "oracle", "guided")

#: Executive settings for campaign runs: in lockstep a late scan costs only waiting, so wait long
#: rather than let a loaded machine turn a slow frame into a different landing.
CAMPAIGN_EXECUTIVE = {"scan_timeout_s": 10.0, "link_timeout_s": 60.0}


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % by default); (0, 1) for n = 0."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (min(lo, p), max(hi, p))


# --------------------------------------------------------------------------- the campaign's identity


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """What a campaign is: the same spec gives the same rows."""

    scenario: str
    runs: int
    modes: tuple[str, ...] = DEFAULT_MODES
    seed: int = 1
    overrides: tuple[str, ...] = ()
    surface_seed: int | str | None = None
    """An integer, "run" (a surface per run), or None (the campaign seed)."""
    guidance: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Extra [guidance] settings per mode (over CAMPAIGN_MODES), e.g. for a study."""
    oracle_margin_m: float = 2.0
    signing_key_file: str | None = None
    """The MAVLink signing key both programs of every worker read (None: AVGS_SIGNING_KEY, else unsigned).
    Not part of the campaign's identity: signing changes no landing."""
    camera: str | None = None
    """The flight software's camera driver of every run, DRIVER[:options] (None: the scenario's [camera]
    driver, else the simulated camera over Zenoh). Part of the identity when given."""
    faults: str | None = None
    """Faults injected into every run (hil.faults.parse_fault_plan: `key=value` or `key=low:high` drawn per
    run). Part of the identity when given."""

    def __post_init__(self) -> None:
        if self.runs < 0:
            raise UsageError(f"--runs {self.runs}: must be non-negative")
        if self.seed < 0:
            raise UsageError(f"--seed {self.seed}: must be non-negative")
        if not self.modes:
            raise UsageError("--modes: give at least one mode")
        unknown = [m for m in self.modes if m not in CAMPAIGN_MODES]
        if unknown:
            raise UsageError(f"--modes: unknown mode {unknown[0]!r} (known: {', '.join(CAMPAIGN_MODES)})")
        if len(set(self.modes)) != len(self.modes):
            raise UsageError("--modes: a mode is given twice")
        if isinstance(self.surface_seed, str) and self.surface_seed != "run":
            raise UsageError(f"--surface-seed {self.surface_seed!r}: an integer or 'run'")
        if isinstance(self.surface_seed, int) and self.surface_seed < 0:
            raise UsageError(f"--surface-seed {self.surface_seed}: must be non-negative")
        if self.faults is not None:
            from hil.faults import parse_fault_plan

            parse_fault_plan(self.faults)

    def run_seed(self, i: int) -> int:
        return self.seed + i

    def surface_seed_of(self, i: int) -> int:
        if self.surface_seed == "run":
            return self.run_seed(i)
        return self.seed if self.surface_seed is None else int(self.surface_seed)

    def identity(self) -> dict[str, Any]:
        """What must match for a directory to be resumed (the run count may grow)."""
        return {"scenario": self.scenario, "seed": self.seed, "overrides": list(self.overrides),
                "surface_seed": self.surface_seed if self.surface_seed is not None else self.seed,
                "guidance": {m: dict(self.guidance.get(m, {})) for m in sorted(self.guidance)},
                "oracle_margin_m": self.oracle_margin_m, **({"camera": self.camera} if self.camera else {}),
                **({"faults": self.fault_plan().text} if self.fault_plan().any else {})}

    def fault_plan(self) -> Any:
        from hil.faults import parse_fault_plan

        return parse_fault_plan(self.faults)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["guidance"] = {k: dict(v) for k, v in self.guidance.items()}
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> CampaignSpec:
        return cls(scenario=d["scenario"], runs=int(d["runs"]), modes=tuple(d["modes"]), seed=int(d["seed"]),
                   overrides=tuple(d.get("overrides", ())), surface_seed=d.get("surface_seed"),
                   guidance=d.get("guidance", {}), oracle_margin_m=float(d.get("oracle_margin_m", 2.0)),
                   signing_key_file=d.get("signing_key_file"), camera=d.get("camera"), faults=d.get("faults"))


@dataclass(frozen=True, slots=True)
class RunTask:
    """One landing to fly."""

    run_index: int
    mode: str
    seed: int
    surface_seed: int

    @property
    def key(self) -> tuple[int, str]:
        return (self.run_index, self.mode)


def tasks_of(spec: CampaignSpec, done: Collection[tuple[int, str]] = ()) -> list[RunTask]:
    """The runs still to fly, run by run, the modes of a run together."""
    return [RunTask(i, m, spec.run_seed(i), spec.surface_seed_of(i))
            for i in range(spec.runs) for m in spec.modes if (i, m) not in done]


# --------------------------------------------------------------------------- hazard truth for the oracle


def hazard_mask_path(campaign_dir: Path, surface_seed: int) -> Path:
    return campaign_dir / "hazard" / f"unsafe-s{surface_seed}.npz"


def ensure_hazard_mask(spec: CampaignSpec, surface_seed: int, campaign_dir: Path) -> Path:
    """The true unsafe mask of the campaign's surface as the oracle reads it (written once)."""
    path = hazard_mask_path(campaign_dir, surface_seed)
    if path.is_file():
        return path
    from avgs_fsw.oracle import save_hazard_mask
    from sim_bridge.surface.cache import cached_surface, cached_unsafe

    scenario = load_spec_scenario(spec)
    surface = cached_surface(scenario.surface_preset, scenario.surface_params, surface_seed)
    unsafe = cached_unsafe(surface, scenario.surface_preset, scenario.surface_params, surface_seed,
                           scenario.hazard)
    return save_hazard_mask(path, unsafe, surface.origin_ne_m, surface.spacing_m)


class HazardLookup:
    """Safe or not at a point, from a saved mask (nearest grid node).

    With `mirror` (the scenario's camera sees, and the lander flies over, the
    terrain mirrored beyond the grid) a point off the grid is looked up at the
    grid point it mirrors; without, it is unsafe.
    """

    def __init__(self, path: Path, mirror: bool = False) -> None:
        with np.load(path) as z:
            self.unsafe = np.asarray(z["unsafe"], dtype=bool)
            self.origin = (float(z["origin_ne_m"][0]), float(z["origin_ne_m"][1]))
            self.spacing = float(z["spacing_m"])
        self.mirror = mirror

    def safe(self, n: float | None, e: float | None) -> bool | None:
        if n is None or e is None or not (math.isfinite(n) and math.isfinite(e)):
            return None
        i = int(round((n - self.origin[0]) / self.spacing))
        j = int(round((e - self.origin[1]) / self.spacing))
        if self.mirror:
            from sim_bridge.surface.model import reflect_indices

            i = int(reflect_indices(i, self.unsafe.shape[0]))
            j = int(reflect_indices(j, self.unsafe.shape[1]))
        if not (0 <= i < self.unsafe.shape[0] and 0 <= j < self.unsafe.shape[1]):
            return False
        return not bool(self.unsafe[i, j])


def load_spec_scenario(spec: CampaignSpec) -> Any:
    from avgs_fsw.params import parse_overrides
    from sim_bridge.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(spec.scenario, parse_overrides(spec.overrides))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def fsw_config(spec: CampaignSpec, mode: str, scenario_guidance: Mapping[str, Any], cycle_s: float,
               mask: Path | None) -> dict[str, Any]:
    """The flight software's configuration tables for one run of `mode`."""
    # tables (such as [guidance.lab]) merge key by key: one key given for a mode keeps the scenario's others
    guidance = merge_mappings(merge_mappings(scenario_guidance, CAMPAIGN_MODES[mode]), spec.guidance.get(mode, {}))
    config: dict[str, Any] = {"guidance": guidance, "executive": {**CAMPAIGN_EXECUTIVE, "cycle_s": cycle_s}}
    if mode in ORACLE_MODES:
        if mask is None:
            raise HilError(f"the {mode} mode needs the hazard mask")
        config["oracle"] = {"mask": str(mask), "margin_m": spec.oracle_margin_m, **ORACLE_MODES[mode]}
    return config


# --------------------------------------------------------------------------- a pair of worker processes


class WorkerError(HilError):
    """A worker process died, hung or answered nonsense."""


def _die_with_parent() -> None:
    """In the child before exec: be killed when the process that started it goes away.

    SIGKILL, not SIGTERM: an orphaned worker may be blocked in a lockstep wait or a
    camera query and would linger; it holds nothing the campaign needs (the parent
    commits every run to the database), so nothing recorded is lost.
    """
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class _Proc:
    """A serving child: requests on its stdin, JSON answers read from its stdout by a thread."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path) -> None:
        self.name = name
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 - closed in close()
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.popen = subprocess.Popen(list(argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._log, start_new_session=True, env=env,
                                      preexec_fn=_die_with_parent, text=True, bufsize=1)
        self.answers: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name=f"{name}-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            line = line.strip()
            if not line:
                continue
            try:
                obj = json.loads(line)
            except ValueError:
                log.debug("%s: %s", self.name, line)
                continue
            if isinstance(obj, dict):
                self.answers.put(obj)
        self.answers.put(None)

    def send(self, obj: Mapping[str, Any]) -> None:
        assert self.popen.stdin is not None
        try:
            self.popen.stdin.write(json.dumps(obj) + "\n")
            self.popen.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise WorkerError(f"the {self.name} is gone ({exc}){self.tail()}") from None

    def expect(self, status: str, rid: Any, timeout_s: float) -> dict[str, Any]:
        """The next answer for `rid` with `status` (an "error" answer raises)."""
        got = self.poll(status, rid, timeout_s)
        if got is None:
            raise WorkerError(f"the {self.name} did not answer {status!r} for run {rid} "
                              f"within {timeout_s:g} s{self.tail()}")
        return got

    def poll(self, status: str, rid: Any, timeout_s: float) -> dict[str, Any] | None:
        """As `expect`, but None when nothing came within `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                obj = self.answers.get(timeout=min(remaining, 0.5))
            except queue.Empty:
                if self.popen.poll() is not None and self.answers.empty():
                    raise WorkerError(f"the {self.name} exited with status {self.popen.returncode}"
                                      f"{self.tail()}") from None
                continue
            if obj is None:
                self.popen.wait(timeout=5.0)
                raise WorkerError(f"the {self.name} exited with status {self.popen.returncode}{self.tail()}")
            if obj.get("status") == "error" and (obj.get("id") in (rid, None)):
                raise WorkerError(f"the {self.name} refused run {rid}: {obj.get('error')}")
            if obj.get("id") == rid and obj.get("status") == status:
                return obj
            log.debug("%s: ignoring %s", self.name, obj)

    def tail(self, lines: int = 6) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()[-lines:]
        except OSError:
            return ""
        return (": " + " | ".join(text)) if text else ""

    def close(self, timeout_s: float = 5.0) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(WorkerError):
                self.send({"op": "quit"})
            with contextlib.suppress(OSError):
                assert self.popen.stdin is not None
                self.popen.stdin.close()
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.popen.pid, signal.SIGTERM)
                try:
                    self.popen.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(self.popen.pid, signal.SIGKILL)
                    self.popen.wait(timeout=timeout_s)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, signal.SIGKILL)
        with contextlib.suppress(OSError):
            if self.popen.stdout is not None:
                self.popen.stdout.close()
        self._log.close()


class WorkerPair:
    """`avgs sim --serve` and `avgs fsw --serve` on free loopback ports, flying landing after landing.

    With faults (`spec.faults`) the flight software's MAVLink goes through a
    `DatagramRelay` and its camera through a `ScanProxy` kept for the pair's
    life and re-armed for each run with that run's faults; a run that kills
    the flight software starts a new one (`--serve`) after the delay and asks
    it to resume the run from its checkpoint.
    """

    def __init__(self, spec: CampaignSpec, log_dir: Path, name: str = "w0", start_timeout_s: float = 180.0,
                 run_timeout_s: float = 600.0) -> None:
        from hil.faults import DatagramRelay, FaultSpec, ScanProxy

        self.spec = spec
        self.name = name
        self.log_dir = log_dir
        self.run_timeout_s = run_timeout_s
        self.start_timeout_s = start_timeout_s
        self.runs = 0
        self._plan = spec.fault_plan()
        self._shm_before = zenoh_shm_segments()
        self.relay: DatagramRelay | None = None
        self.proxy: ScanProxy | None = None
        self.sim: _Proc | None = None
        self.fsw: _Proc | None = None
        self._lives = 0
        self._fault_lock = threading.Lock()
        self._fault_events: list[dict[str, Any]] = []
        self._killed_at: float | None = None
        self._timers: list[threading.Timer] = []
        mav_port = free_port()
        zenoh_port = free_port(kind=socket.SOCK_STREAM)
        endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        overrides = list(spec.overrides)
        if self._plan.any and not any(o.startswith("run.lockstep_timeout_s=") for o in overrides):
            # under faults a lost marker or a dead flight software costs the lockstep wait: about a cycle, as
            # the vehicle would fly on for a cycle in real time (as avgs sil --fault)
            overrides.append("run.lockstep_timeout_s=1.0")
        sets = [a for o in overrides for a in ("--set", o)]
        keys = ["--signing-key-file", spec.signing_key_file] if spec.signing_key_file else []
        camera = spec.camera or load_spec_scenario(spec).camera_driver or "zenoh"
        try:
            upper = self._plan.upper if self._plan.any else FaultSpec()
            fsw_url = f"udpout:127.0.0.1:{mav_port}"
            if upper.needs_relay:
                self.relay = DatagramRelay(("127.0.0.1", mav_port), FaultSpec()).start()
                fsw_url = f"udpout:127.0.0.1:{self.relay.fsw_port}"
            camera_endpoint = endpoint
            if upper.needs_proxy:
                camera_endpoint = f"tcp/127.0.0.1:{free_port(kind=socket.SOCK_STREAM)}"
                self.proxy = ScanProxy("lander1", endpoint, camera_endpoint, FaultSpec())
            if camera.partition(":")[0].strip() == "zenoh":  # the simulated camera, on this pair's endpoint
                camera = f"zenoh:endpoint={camera_endpoint},open_timeout_s={start_timeout_s:g}"
            self.sim = _Proc(f"simulator {name}", python_command([
                "sim", "--serve", "--scenario", spec.scenario, *sets, "--mavlink", f"udpin:127.0.0.1:{mav_port}",
                "--gcs", "none", "--zenoh-listen", endpoint, *keys]), log_dir / f"{name}-sim.log")
            self.sim.expect("serving", None, start_timeout_s)
            self._fsw_argv = python_command(["fsw", "--serve", "--mavlink", fsw_url, "--camera", camera, *keys])
            self._start_fsw()
        except BaseException:
            self.close()
            raise

    def _start_fsw(self) -> None:
        """A flight software (`--serve`), ready; from the pair's own thread (its parent-death signal follows it)."""
        self._lives += 1
        suffix = "" if self._lives == 1 else f"-{self._lives}"
        self.fsw = _Proc(f"flight software {self.name}", self._fsw_argv, self.log_dir / f"{self.name}-fsw{suffix}.log")
        self.fsw.expect("serving", None, self.start_timeout_s)

    # -- faults --------------------------------------------------------------------

    def _note(self, kind: str, **data: Any) -> None:
        with self._fault_lock:
            self._fault_events.append({"fault": kind, "wall": time.time(), **data})

    def _on_trigger(self, name: str, alt_m: float, t_s: float) -> None:
        """The relay's thread: an altitude that triggers a process fault was crossed."""
        if name == "kill_fsw" and self.fsw is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.fsw.popen.pid, signal.SIGKILL)
            with self._fault_lock:
                self._killed_at = time.monotonic()
            self._note("kill_fsw", alt_m=alt_m, t_s=t_s)
        elif name == "stall_sim" and self.sim is not None:
            pid = self.sim.popen.pid
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGSTOP)
            self._note("stall_sim", alt_m=alt_m, t_s=t_s)

            def go_on() -> None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGCONT)
                self._note("continue_sim")

            t = threading.Timer(self._run_spec.stall_s, go_on)
            t.daemon = True
            self._timers.append(t)
            t.start()

    def _restart_due(self) -> bool:
        with self._fault_lock:
            killed = self._killed_at
        after = self._run_spec.restart_after_s if self._run_spec is not None else None
        return killed is not None and after is not None and time.monotonic() - killed >= after

    # -- a landing -----------------------------------------------------------------

    _run_spec: Any = None

    def fly(self, task: RunTask, fsw_config_: Mapping[str, Any], *, keep_dir: Path | None = None,
            events_path: Path | None = None) -> dict[str, Any]:
        """One landing: the simulator's run record (without the trajectory) and the flight software's answer.

        `events_path` (or `keep_dir`) is where the flight software writes the
        run's events; a faulted run also gets a checkpoint beside them.
        """
        assert self.fsw is not None and self.sim is not None
        rid = f"{self.name}-{self.runs}"
        self.runs += 1
        t0 = time.perf_counter()
        run_spec = self._plan.for_run(task.seed) if self._plan.any else None
        self._run_spec = run_spec
        with self._fault_lock:
            self._fault_events = []
            self._killed_at = None
        if self.relay is not None and run_spec is not None:
            self.relay.reset(run_spec, on_trigger=self._on_trigger)
        if self.proxy is not None and run_spec is not None:
            self.proxy.reset(run_spec)
        sim_req: dict[str, Any] = {"op": "run", "id": rid, "seed": task.seed, "surface_seed": task.surface_seed,
                                   "trajectory": False}
        fsw_req: dict[str, Any] = {"op": "run", "id": rid, "config": dict(fsw_config_)}
        if keep_dir is not None:
            keep_dir.mkdir(parents=True, exist_ok=True)
            sim_req.update(tlog=str(keep_dir / "flight.tlog"), result=str(keep_dir / "sim.json"))
            events_path = keep_dir / "events.jsonl"
            (keep_dir / "fsw.json").write_text(json.dumps(fsw_config_, indent=1))
        if events_path is not None:
            events_path.parent.mkdir(parents=True, exist_ok=True)
            events_path.unlink(missing_ok=True)
            fsw_req["events"] = str(events_path)
        if run_spec is not None and run_spec.kill_fsw_alt_m is not None:
            base = events_path if events_path is not None else self.log_dir / f"{self.name}-events.jsonl"
            checkpoint = base.with_name(base.stem + ".checkpoint.json")
            checkpoint.unlink(missing_ok=True)
            fsw_req["checkpoint"] = str(checkpoint)
        self.sim.send(sim_req)
        self.sim.expect("ready", rid, self.run_timeout_s)
        self.fsw.send(fsw_req)
        restarts = 0
        deadline = time.monotonic() + self.run_timeout_s
        sim_done: dict[str, Any] | None = None
        while sim_done is None:
            if time.monotonic() > deadline:
                raise WorkerError(f"the {self.sim.name} did not answer 'done' for run {rid} within "
                                  f"{self.run_timeout_s:g} s{self.sim.tail()}")
            sim_done = self.sim.poll("done", rid, 0.1)
            if self._restart_due():
                with self._fault_lock:
                    self._killed_at = None
                self.fsw.close()
                self._start_fsw()
                assert self.fsw is not None
                self.fsw.send(fsw_req)
                restarts += 1
                self._note("restart_fsw", after_s=run_spec.restart_after_s if run_spec is not None else None)
        for t in self._timers:
            t.cancel()
        self._timers.clear()
        fsw_done: dict[str, Any] = {}
        if self.fsw.popen.poll() is None:
            # the landing is over: the flight software need not linger for a last answer the vehicle might
            # ask again (a run it has already ended ignores this)
            self.fsw.send({"op": "stop"})
            fsw_done = self.fsw.expect("done", rid, 15.0)
        else:  # killed and not started again: the vehicle flew on without it; the next run gets a new one
            self.fsw.close()
            self._start_fsw()
        raw: dict[str, Any] = {"record": sim_done["record"], "fsw": fsw_done, "run_wall_s": time.perf_counter() - t0,
                               "worker": self.name}
        if run_spec is not None:
            with self._fault_lock:
                events = list(self._fault_events)
            raw["faults"] = {"spec": run_spec.to_text(), "events": events, "restarts": restarts,
                             **({"relay": self.relay.stats.to_json()} if self.relay is not None else {}),
                             **({"scans": asdict(self.proxy.stats)} if self.proxy is not None else {})}
        if events_path is not None:
            raw["events_path"] = str(events_path)
        from avgs_fsw.core.guidance import GuidanceParams

        raw["state_timeout_s"] = float((fsw_config_.get("guidance") or {}).get(
            "state_timeout_s", GuidanceParams().state_timeout_s))
        return raw

    def close(self) -> None:
        for t in self._timers:
            t.cancel()
        for p in (self.fsw, self.sim):
            if p is not None:
                p.close()
        if self.relay is not None:
            self.relay.stop()
        if self.proxy is not None:
            self.proxy.close()
        left = zenoh_shm_segments() - self._shm_before
        if left:
            remove_segments(left)

    def __enter__(self) -> WorkerPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- rows


def fault_columns(raw: Mapping[str, Any]) -> dict[str, Any]:
    """The fault and link-quality columns of a row: what was injected, what both sides counted, the outcomes.

    Stale means older than the run's own guidance state timeout (`raw["state_timeout_s"]`, from the
    configuration the flight software flew with).
    """
    from hil.faults import fault_outcomes

    rec = raw.get("record") or {}
    summ = (raw.get("fsw") or {}).get("summary") or {}
    out: dict[str, Any] = {
        "link_lost_up": (rec.get("link_quality") or {}).get("lost"),
        "link_lost_down": (summ.get("link_quality") or {}).get("lost"),
    }
    faults = raw.get("faults")
    if faults is None:
        return out
    out["faults"] = faults.get("spec")
    out["fault_record"] = json.dumps(faults, default=str)
    events: list[dict[str, Any]] = []
    path = raw.get("events_path")
    if path:
        with contextlib.suppress(OSError):
            for line in Path(path).read_text().splitlines():
                with contextlib.suppress(ValueError):
                    events.append(json.loads(line))
    if events:
        outcome = fault_outcomes(events, float(raw.get("state_timeout_s", 0.5)))
        out["restarts"] = outcome["restarts"]
        resumed = outcome["resume_cycles"]
        out["resume_cycles"] = (None if not resumed or any(r is None for r in resumed)
                                else max(int(r) for r in resumed if r is not None))
        out["resume_failed"] = sum(1 for r in resumed if r is None)
        out["stale_steering"] = outcome["stale_steering"]
    return out


def make_row(spec: CampaignSpec, task: RunTask, raw: Mapping[str, Any], sfv_full_deg: float,
             lookup: HazardLookup | None) -> dict[str, Any]:
    """The database row of one flown landing."""
    rec = raw["record"]
    fsw = raw["fsw"]
    summ = fsw.get("summary") or {}
    obs = fsw.get("observed") or {}
    start = rec.get("start") or {}
    st = rec.get("start_state") or {}
    aim = start.get("aim_ne_m") or [None, None]
    td = rec.get("touchdown") or {}
    row: dict[str, Any] = {
        "run_index": task.run_index, "mode": task.mode, "scenario": rec.get("scenario"),
        "seed": task.seed, "surface_seed": rec.get("surface_seed", task.surface_seed),
        "status": "done", "error": None, "end": rec.get("end"), "verdict": rec.get("verdict"),
        "reasons": json.dumps(rec.get("reasons", [])),
        "start_alt_m": start.get("alt_m"), "start_speed_mps": start.get("speed_mps"),
        "start_fpa_deg": start.get("flight_path_angle_deg"), "start_heading_deg": start.get("heading_deg"),
        "start_n_m": st.get("north_m"), "start_e_m": st.get("east_m"), "aim_n_m": aim[0], "aim_e_m": aim[1],
        "td_n_m": td.get("x_m"), "td_e_m": td.get("y_m"), "td_vertical_mps": td.get("vertical_speed_mps"),
        "td_horizontal_mps": td.get("horizontal_speed_mps"), "td_slope_deg": td.get("slope_deg"),
        "td_obstacle_m": td.get("max_obstacle_m"),
        "propellant_kg": rec.get("propellant_used_kg"),
        "site_changes": obs.get("site_changes"),
        "cycles": rec.get("cycles"), "missed_cycles": rec.get("missed_cycles"),
        "fsw_cycles": summ.get("cycles"), "decisions": summ.get("decisions"), "scans": summ.get("scans"),
        "scans_missing": summ.get("scans_missing"), "fallbacks": summ.get("fallbacks"),
        "overruns": summ.get("overruns"),
        "sim_time_s": rec.get("sim_time_s"), "wall_time_s": rec.get("wall_time_s"),
        "run_wall_s": raw.get("run_wall_s"), "setup_s": rec.get("setup_s"), "worker": raw.get("worker"),
        "finished_at": time.time(),
    }
    if row["td_n_m"] is not None and aim[0] is not None:
        row["divert_m"] = math.hypot(row["td_n_m"] - aim[0], row["td_e_m"] - aim[1])
    row.update(fault_columns(raw))
    act = obs.get("activation") or {}
    if act:
        row["act_alt_m"] = act.get("alt_m")
        row["act_pip_n_m"], row["act_pip_e_m"] = (act.get("pip_ne_m") or [None, None])[:2]
    first = obs.get("first_decision") or {}
    centre = first.get("pip_ne_m") or (act.get("pip_ne_m") if act else None)
    alt_first = first.get("alt_m") if first else act.get("alt_m") if act else None
    if alt_first is not None:
        half = alt_first * math.tan(math.radians(sfv_full_deg) / 2.0)
        row["first_fov_half_m"] = half
        if centre is not None and row["td_n_m"] is not None:
            row["in_first_fov"] = int(max(abs(row["td_n_m"] - centre[0]), abs(row["td_e_m"] - centre[1])) <= half)
    p100 = obs.get("at_pip_alt") or {}
    if p100:
        steering = bool({**CAMPAIGN_MODES.get(task.mode, {}), **dict(spec.guidance.get(task.mode, {}))}
                        .get("steer", True))
        # not steering, the bias plan is never flown: the PIP is the nominal one
        pred = (p100.get("predicted_impact_ne_m") if steering else p100.get("pip_ne_m")) or [None, None]
        row["pip100_alt_m"] = p100.get("alt_m")
        row["pip100_n_m"], row["pip100_e_m"] = pred[0], pred[1]
        if lookup is not None:
            ok = lookup.safe(pred[0], pred[1])
            row["pip100_safe"] = None if ok is None else int(ok)
    final = obs.get("final_site_ne_m")
    if final:
        row["final_site_n_m"], row["final_site_e_m"] = final[0], final[1]
    return row


def error_row(spec: CampaignSpec, task: RunTask, error: str, worker: str) -> dict[str, Any]:
    return {"run_index": task.run_index, "mode": task.mode, "scenario": Path(spec.scenario).stem,
            "seed": task.seed, "surface_seed": task.surface_seed, "status": "error", "error": error[:2000],
            "worker": worker, "finished_at": time.time()}


# --------------------------------------------------------------------------- flying tasks


@dataclass
class _Context:
    """What every run of a campaign needs, prepared once."""

    spec: CampaignSpec
    campaign_dir: Path
    scenario_guidance: dict[str, Any]
    cycle_s: float
    sfv_full_deg: float
    keep_logs: bool = False

    def config_for(self, task: RunTask) -> dict[str, Any]:
        mask = None
        if task.mode in ORACLE_MODES:
            mask = ensure_hazard_mask(self.spec, task.surface_seed, self.campaign_dir)
        return fsw_config(self.spec, task.mode, self.scenario_guidance, self.cycle_s, mask)


def _context(spec: CampaignSpec, campaign_dir: Path, keep_logs: bool) -> _Context:
    from avgs_fsw.app import FswConfig
    from avgs_fsw.params import from_mapping

    scenario = load_spec_scenario(spec)
    guidance = scenario_guidance(scenario)
    # refuse a bad configuration before starting any process
    for m in spec.modes:
        cfg = fsw_config(spec, m, guidance, scenario.run.cycle_s, Path("/nonexistent") if m in ORACLE_MODES else None)
        cfg.pop("oracle", None)
        from_mapping(FswConfig, cfg, where=f"mode {m}")
    sfv = float(from_mapping(FswConfig, {"guidance": guidance}).guidance.sfv_full_deg)
    return _Context(spec, campaign_dir, guidance, scenario.run.cycle_s, sfv, keep_logs)


def fly_tasks(ctx: _Context, tasks: Iterable[RunTask], name: str, log_dir: Path,
              out: Callable[[RunTask, dict[str, Any] | None, str | None], None],
              should_stop: Callable[[], bool] = lambda: False) -> None:
    """Fly `tasks` on one worker pair, calling `out(task, raw, error)` after each; restart the pair on failure."""
    pair: WorkerPair | None = None
    try:
        for task in tasks:
            if should_stop():
                return
            error: str | None = None
            for attempt in range(2):
                try:
                    if pair is None:
                        pair = WorkerPair(ctx.spec, log_dir, name)
                    keep = (ctx.campaign_dir / "runs" / f"r{task.run_index:05d}-{task.mode}") if ctx.keep_logs else None
                    # a faulted run's flight-software events are kept: what the faults did is read from them
                    events = (ctx.campaign_dir / "events" / f"r{task.run_index:05d}-{task.mode}.jsonl"
                              if ctx.spec.faults and keep is None else None)
                    raw = pair.fly(task, ctx.config_for(task), keep_dir=keep, events_path=events)
                    out(task, raw, None)
                    error = None
                    break
                except WorkerError as exc:
                    error = str(exc)
                    log.warning("%s: run %d %s failed (attempt %d): %s", name, task.run_index, task.mode,
                                attempt + 1, exc)
                    if pair is not None:
                        pair.close()
                        pair = None
                    if should_stop():
                        return
            if error is not None:
                out(task, None, error)
    finally:
        if pair is not None:
            pair.close()


def fly_chunk(spec_json: Mapping[str, Any], tasks_json: Sequence[Mapping[str, Any]], campaign_dir: str,
              keep_logs: bool = False) -> list[dict[str, Any]]:
    """A Dask task: fly a chunk of runs on a worker pair of its own; [{task, raw, error}] back."""
    spec = CampaignSpec.from_json(spec_json)
    cdir = Path(campaign_dir)
    ctx = _context(spec, cdir, keep_logs)
    tasks = [RunTask(**t) for t in tasks_json]
    results: list[dict[str, Any]] = []

    def out(task: RunTask, raw: dict[str, Any] | None, error: str | None) -> None:
        results.append({"task": asdict(task), "raw": raw, "error": error})

    name = f"dask-{os.getpid()}-{threading.get_ident() % 10000}-{tasks[0].run_index if tasks else 0}"
    fly_tasks(ctx, tasks, name, cdir / "workers", out)
    return results


# --------------------------------------------------------------------------- the campaign


@dataclass
class CampaignResult:
    campaign_dir: Path
    flown: int
    errors: int
    wall_s: float
    summary: dict[str, Any]


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def run_campaign(spec: CampaignSpec, campaign_dir: Path, *, workers: int | None = None,
                 cluster: str | None = None, keep_logs: bool = False, progress: bool = True,
                 report: bool = True, chunk_size: int | None = None,
                 stream: IO[str] | None = None) -> CampaignResult:
    """Fly what is missing of the campaign into `campaign_dir`, then write summary.json (and the report)."""
    stream = stream if stream is not None else sys.stderr
    ctx = _context(spec, campaign_dir, keep_logs)
    db = campaign_db.connect(campaign_dir)
    try:
        campaign_db.check_identity(db, spec.identity())
        (campaign_dir / "campaign.json").write_text(json.dumps(spec.to_json(), indent=1))
        todo = tasks_of(spec, campaign_db.done_keys(db))
        lookups: dict[int, HazardLookup] = {}

        def lookup_for(surface_seed: int) -> HazardLookup:
            if surface_seed not in lookups:
                mirror = load_spec_scenario(spec).camera.outside == "mirror"
                lookups[surface_seed] = HazardLookup(ensure_hazard_mask(spec, surface_seed, campaign_dir), mirror)
            return lookups[surface_seed]

        if todo:
            lookup_for(todo[0].surface_seed)  # the mask before the workers start (the oracle reads it)
        bar = _bar(len(todo), progress, stream, spec)
        counts = {"flown": 0, "errors": 0, "sim_s": 0.0}
        safe_by_mode: dict[str, list[int]] = {m: [0, 0] for m in spec.modes}

        def record(task: RunTask, raw: dict[str, Any] | None, error: str | None) -> None:
            if raw is not None:
                row = make_row(spec, task, raw, ctx.sfv_full_deg, lookup_for(task.surface_seed))
                counts["flown"] += 1
                counts["sim_s"] += float(row.get("sim_time_s") or 0.0)
                safe_by_mode[task.mode][1] += 1
                safe_by_mode[task.mode][0] += int(row.get("verdict") == "safe")
            else:
                row = error_row(spec, task, error or "unknown error", "")
                counts["errors"] += 1
            campaign_db.write_row(db, row)
            if bar is not None:
                bar.set_postfix_str(" ".join(f"{m} {k}/{n}" for m, (k, n) in safe_by_mode.items() if n), refresh=False)
                bar.update(1)

        t0 = time.perf_counter()
        started = time.time()
        n_workers = 0
        try:
            if todo and cluster is not None:
                n_workers = _run_on_cluster(spec, ctx, todo, cluster, record, chunk_size)
            elif todo:
                n_workers = min(workers or default_workers(), len(todo))
                left = _run_local(ctx, todo, n_workers, record)
                if left:
                    log.error("%d runs were not flown: every worker pair stopped (see %s)", left,
                              campaign_dir / "workers")
                    counts["errors"] += left
        finally:
            if bar is not None:
                bar.close()
            wall = time.perf_counter() - t0
            if counts["flown"] or counts["errors"]:
                campaign_db.add_session(db, started, n_workers, counts["flown"], wall, counts["sim_s"],
                                        cluster or "local")
        summary = summarize(db, spec)
        write_summary(campaign_dir, summary)
    finally:
        db.close()
    if report:
        try:
            from hil.report import write_report

            write_report(campaign_dir)
        except Exception as exc:  # noqa: BLE001 - the report must never lose a campaign
            log.warning("report failed: %s", exc)
    return CampaignResult(campaign_dir, counts["flown"], counts["errors"], wall, summary)


def _bar(total: int, enabled: bool, stream: IO[str], spec: CampaignSpec) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="landing", file=stream, dynamic_ncols=True, smoothing=0.1,
                desc=f"{Path(spec.scenario).stem}", mininterval=1.0)


def _run_local(ctx: _Context, todo: Sequence[RunTask], n_workers: int,
               record: Callable[[RunTask, dict[str, Any] | None, str | None], None]) -> int:
    """`n_workers` threads, each with its worker pair, pull tasks; this thread writes the results.

    Returns how many tasks no worker took (all of them gave up).
    """
    tasks: queue.Queue[RunTask] = queue.Queue()
    for t in todo:
        tasks.put(t)
    results: queue.Queue[tuple[RunTask, dict[str, Any] | None, str | None] | None] = queue.Queue()
    stop = threading.Event()
    log_dir = ctx.campaign_dir / "workers"

    def pull() -> Iterator[RunTask]:
        while not stop.is_set():
            try:
                yield tasks.get_nowait()
            except queue.Empty:
                return

    def worker(name: str) -> None:
        try:
            fly_tasks(ctx, pull(), name, log_dir, lambda t, r, e: results.put((t, r, e)), stop.is_set)
        except Exception as exc:  # noqa: BLE001 - reported, the others go on
            log.error("%s: %s", name, exc)
        finally:
            results.put(None)

    threads = [threading.Thread(target=worker, args=(f"w{k}",), name=f"campaign-w{k}", daemon=True)
               for k in range(n_workers)]
    previous = _install_term_handler()
    try:
        for th in threads:
            th.start()
        alive = len(threads)
        while alive:
            item = results.get()
            if item is None:
                alive -= 1
                continue
            record(*item)
    finally:
        stop.set()
        _restore_term_handler(previous)
        for th in threads:
            th.join(timeout=20.0)
    return tasks.qsize()


def _install_term_handler() -> Any:
    def _term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, _term)
    except ValueError:  # not the main thread
        return None


def _restore_term_handler(previous: Any) -> None:
    if previous is not None:
        with contextlib.suppress(ValueError):
            signal.signal(signal.SIGTERM, previous)


def _run_on_cluster(spec: CampaignSpec, ctx: _Context, todo: Sequence[RunTask], address: str,
                    record: Callable[[RunTask, dict[str, Any] | None, str | None], None],
                    chunk_size: int | None) -> int:
    """Chunks of runs as Dask tasks on the scheduler at `address`; rows written here as chunks come back."""
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - dask is a dependency
        raise UsageError("--cluster needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise UsageError(f"--cluster {address}: cannot reach the scheduler: {exc}") from None
    previous = _install_term_handler()
    try:
        n = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
        size = chunk_size or max(1, min(20, math.ceil(len(todo) / (2 * n))))
        chunks = [todo[k:k + size] for k in range(0, len(todo), size)]
        futures = [client.submit(fly_chunk, spec.to_json(), [asdict(t) for t in c], str(ctx.campaign_dir),
                                 ctx.keep_logs, pure=False, key=f"avgs-chunk-{c[0].run_index}-{c[0].mode}-{os.getpid()}")
                   for c in chunks]
        try:
            for fut in as_completed(futures):
                for item in fut.result():
                    record(RunTask(**item["task"]), item["raw"], item["error"])
        finally:
            for fut in futures:
                fut.cancel()
        return n
    finally:
        _restore_term_handler(previous)
        client.close()


# --------------------------------------------------------------------------- statistics


def summarize(db: Any, spec: CampaignSpec | None = None) -> dict[str, Any]:
    """Per mode: runs, safe, rate, Wilson 95 % interval, extra propellant over the paired unguided run."""
    all_rows = campaign_db.rows(db)
    ident = campaign_db.identity(db)
    modes = list(spec.modes) if spec is not None else sorted({r["mode"] for r in all_rows}, key=_mode_order)
    by_mode: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    for r in all_rows:
        by_mode.setdefault(r["mode"], []).append(r)
    unguided = {r["run_index"]: r for r in by_mode.get("unguided", [])}
    errors = db.execute("SELECT mode, COUNT(*) FROM runs WHERE status = 'error' GROUP BY mode").fetchall()
    err = {m: int(n) for m, n in errors}
    out: dict[str, Any] = {}
    for m, rs in by_mode.items():
        n = len(rs)
        k = sum(1 for r in rs if r["verdict"] == "safe")
        lo, hi = wilson_interval(k, n)
        extra = [r["propellant_kg"] - unguided[r["run_index"]]["propellant_kg"] for r in rs
                 if r["run_index"] in unguided and r["propellant_kg"] is not None
                 and unguided[r["run_index"]]["propellant_kg"] is not None]
        extra_fov = [r["propellant_kg"] - unguided[r["run_index"]]["propellant_kg"] for r in rs
                     if r["run_index"] in unguided and r.get("in_first_fov") == 1 and r["propellant_kg"] is not None
                     and unguided[r["run_index"]]["propellant_kg"] is not None]
        p100 = [r["pip100_safe"] for r in rs if r.get("pip100_safe") is not None]
        diverts = [r["divert_m"] for r in rs if r.get("divert_m") is not None]
        prop = [r["propellant_kg"] for r in rs if r["propellant_kg"] is not None]
        out[m] = {
            "runs": n, "safe": k, "rate": k / n if n else None, "ci_low": lo if n else None,
            "ci_high": hi if n else None,
            "extra_propellant_kg_median": float(np.median(extra)) if extra else None,
            "extra_propellant_kg_max": float(np.max(extra)) if extra else None,
            "extra_propellant_kg_max_in_first_fov": float(np.max(extra_fov)) if extra_fov else None,
            "in_first_fov": len(extra_fov),
            "propellant_kg_median": float(np.median(prop)) if prop else None,
            "divert_m_median": float(np.median(diverts)) if diverts else None,
            "divert_m_max": float(np.max(diverts)) if diverts else None,
            "pip100_safe": int(sum(p100)), "pip100_runs": len(p100),
            "missed_cycles": int(sum(r.get("missed_cycles") or 0 for r in rs)),
            "errors": err.get(m, 0),
        }
        faulted = [r for r in rs if r.get("faults")]
        if faulted:
            out[m]["faults"] = fault_summary(faulted)
    sess = campaign_db.sessions(db)
    wall = sum(s["wall_s"] or 0.0 for s in sess)
    runs = sum(s["runs"] or 0 for s in sess)
    sim = sum(s["sim_s"] or 0.0 for s in sess)
    return {
        "campaign": ident, "modes": out,
        "throughput": {"landings": runs, "wall_s": wall, "landings_per_s": runs / wall if wall > 0 else None,
                       "sim_s": sim, "real_time_factor": sim / wall if wall > 0 else None,
                       "workers": max((s["workers"] or 0 for s in sess), default=0)},
        "paper": PAPER,
    }


def fault_summary(rows_: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """What the faults of a mode's runs did: restarts and how soon each was guided again, stale steering, links."""
    restarts = sum(int(r.get("restarts") or 0) for r in rows_)
    resumed = [int(r["resume_cycles"]) for r in rows_ if r.get("resume_cycles") is not None]
    return {
        "runs": len(rows_), "restarts": restarts,
        "restarts_guided_within_2_cycles": sum(1 for c in resumed if c <= 2),
        "resume_cycles_max": max(resumed, default=None),
        "resume_failed": sum(int(r.get("resume_failed") or 0) for r in rows_),
        "stale_steering_cycles": sum(int(r.get("stale_steering") or 0) for r in rows_),
        "missed_cycles": sum(int(r.get("missed_cycles") or 0) for r in rows_),
        "link_lost_up": sum(int(r.get("link_lost_up") or 0) for r in rows_),
        "link_lost_down": sum(int(r.get("link_lost_down") or 0) for r in rows_),
    }


def _mode_order(m: str) -> tuple[int, str]:
    return (DEFAULT_MODES.index(m) if m in DEFAULT_MODES else len(DEFAULT_MODES), m)


def write_summary(campaign_dir: Path, summary: Mapping[str, Any]) -> Path:
    """summary.json: the modes' numbers flat at the top (as the issue asks), the rest beside them."""
    flat: dict[str, Any] = {m: v for m, v in summary["modes"].items()}
    flat["_campaign"] = summary["campaign"]
    flat["_throughput"] = summary["throughput"]
    path = campaign_dir / "summary.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(flat, indent=1))
    tmp.replace(path)
    return path


def format_table(summary: Mapping[str, Any]) -> str:
    """The per-mode table as text."""
    head = (f"{'mode':16s} {'runs':>5s} {'safe':>5s} {'rate':>7s} {'95% CI (Wilson)':>17s} "
            f"{'extra propellant median / max':>32s}")
    lines = [head, "-" * len(head)]
    for m, v in summary["modes"].items():
        if not v["runs"]:
            lines.append(f"{m:16s} {0:5d}")
            continue
        ci = f"{100 * v['ci_low']:5.1f}-{100 * v['ci_high']:5.1f} %"
        if v["extra_propellant_kg_median"] is None or m == "unguided":
            prop = "-" if m != "unguided" else "(reference)"
        else:
            med, mx = v["extra_propellant_kg_median"], v["extra_propellant_kg_max"]
            prop = f"{med:5.2f} / {mx:5.2f} kg ({med * LB_PER_KG:4.1f} / {mx * LB_PER_KG:4.1f} lb)"
        lines.append(f"{m:16s} {v['runs']:5d} {v['safe']:5d} {100 * v['rate']:6.1f}% {ci:>17s} {prop:>32s}")
    for m, v in summary["modes"].items():
        f = v.get("faults")
        if f:
            lines.append(f"{m}: faults in {f['runs']} runs: {f['restarts']} restarts, "
                         f"{f['restarts_guided_within_2_cycles']} guided again within 2 cycles "
                         f"(most {f['resume_cycles_max']}), {f['stale_steering_cycles']} cycles steered on stale data, "
                         f"{f['missed_cycles']} missed cycles")
    t = summary.get("throughput") or {}
    if t.get("landings_per_s"):
        lines.append(f"throughput: {t['landings_per_s']:.3f} landings/s, real-time factor "
                     f"{t['real_time_factor']:.1f} ({t['landings']} landings in {t['wall_s']:.0f} s, "
                     f"{t['workers']} worker pairs)")
    return "\n".join(lines)
