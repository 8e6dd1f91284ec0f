"""The camera-driver contract: the clauses every driver must pass, and the rigs that set up a device for them.

Each clause is a function of a `ClauseContext` (the driver's name, its rig,
and the driver opened for it when the clause needs one) that raises
`ClauseFailed` saying what is wrong, or `ClauseSkipped` when the rig cannot
test it. `run_contract` runs them all against one driver and returns a
`ClauseResult` per clause; `avgs drivers --check NAME` prints those, and the
pytest plugin `avgs_fsw.camera.pytest_plugin` turns each into a test.

A rig sets up a device for the clauses. A driver's package registers one in
the entry-point group `avgs.camera_driver_rigs` under the driver's name: a
callable `rig(workdir: Path)` returning a context manager that yields a
`ContractRig` (the driver options that reach the device, and optional
checks). Without a rig, `AVGS_CAMERA_SPEC=NAME:key=value,...` names the
options of a device on the bench; with neither, the driver is skipped.

`START_CLAUSES` are the clauses the flight software runs when it opens a
driver (`check_at_start`, through `registry.open_checked`): the protocol and
a consistent description, no scan taken, so a start costs nothing.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from avgs_fsw.camera.driver import (
    CameraDriver,
    CameraError,
    CameraInfo,
    ContractError,
    DriverSpecError,
    SampleType,
    ScanRequestError,
    check_request,
)
from avgs_fsw.core.scan import Raster, Scan, ScanRequest

RIG_ENTRY_POINT_GROUP = "avgs.camera_driver_rigs"
SPEC_ENV = "AVGS_CAMERA_SPEC"
SPEC_TIMEOUT_ENV = "AVGS_CAMERA_TIMEOUT_S"

RigFactory = Callable[[Path], AbstractContextManager["ContractRig"]]


@dataclass(frozen=True)
class ContractRig:
    """A device ready for the contract suite.

    `options` build the driver (as `registry.create(name, options)`).
    `stall`, if given, is a context manager factory inside which the device
    does not answer (the suite checks scan() then returns None in time).
    `expected_means(request)`, if given, returns the (rows, cols) subframe
    means the scene should give, in 0..1 of full scale, within `mean_tolerance`.
    """

    options: Mapping[str, Any]
    stall: Callable[[], AbstractContextManager[None]] | None = None
    expected_means: Callable[[ScanRequest], npt.NDArray[np.float64]] | None = None
    mean_tolerance: float = 0.01
    timeout_s: float = 2.0
    notes: Mapping[str, Any] = field(default_factory=dict)


class ClauseFailed(AssertionError):
    """A clause found the driver breaking the contract; the message says how."""


class ClauseSkipped(Exception):
    """The rig cannot test this clause (or cannot be set up here); the message says why."""


@dataclass(frozen=True, slots=True)
class ClauseContext:
    """What a clause works with: the driver's name, its rig, and the driver opened for the clause."""

    name: str
    rig: ContractRig
    opened: CameraDriver | None = None

    @property
    def driver(self) -> CameraDriver:
        """The opened driver (clauses with `needs_open`)."""
        if self.opened is None:
            raise ClauseFailed("the clause needs an opened driver")
        return self.opened

    def new_driver(self) -> CameraDriver:
        """A new driver with the rig's options, not opened."""
        from avgs_fsw.camera import registry

        return registry.create(self.name, self.rig.options)


@dataclass(frozen=True, slots=True)
class Clause:
    """One clause of the contract."""

    name: str
    doc: str
    check: Callable[[ClauseContext], None]
    needs_open: bool


Outcome = Literal["pass", "fail", "skip"]


@dataclass(frozen=True, slots=True)
class ClauseResult:
    """How a driver did on one clause; `detail` is the failure or the reason for a skip."""

    clause: str
    outcome: Outcome
    detail: str = ""


def need(condition: bool, detail: str) -> None:
    """Raise ClauseFailed with `detail` unless `condition` holds."""
    if not condition:
        raise ClauseFailed(detail)


# -- helpers of the clauses ------------------------------------------------------------------

def nominal_request(info: CameraInfo, request_id: int = 1, t_us: int = 1_000_000) -> ScanRequest:
    """A centred scan of half the largest half-width, in the device's nominal raster."""
    hw = 0.5 * min(info.max_sfv_half_tan, *info.tfv_half_tan)
    return ScanRequest(request_id=request_id, center_tan=(0.0, 0.0), half_width_tan=hw,
                       grid=info.grid, samples=info.samples, t_request_us=t_us)


def check_scan(scan: Scan | None, request: ScanRequest, info: CameraInfo) -> Scan:
    """`scan` answers `request` as the contract says (ClauseFailed otherwise); the scan."""
    need(scan is not None, f"scan() returned None for request {request.request_id} on a working device")
    assert scan is not None
    need(isinstance(scan, Scan), f"scan() returned a {type(scan).__name__}, not a Scan")
    got = scan.request
    need(got.request_id == request.request_id,
         f"the scan answers request {got.request_id}, asked {request.request_id}")
    need(got.t_request_us == request.t_request_us,
         f"the scan's request time is {got.t_request_us} us, asked {request.t_request_us} us")
    need(got.grid == request.grid and got.samples == request.samples,
         f"the scan has grid {got.grid} of {got.samples} samples, asked {request.grid} of {request.samples}")
    if (got.center_tan, got.half_width_tan) != (request.center_tan, request.half_width_tan):
        try:  # an adjusted placement must still be a valid one
            check_request(info, got)
        except ScanRequestError as exc:
            raise ClauseFailed(f"the scan's adjusted placement is not a valid one: {exc}") from None
    shape = tuple(np.shape(scan.subframes))
    need(shape == request.grid + request.samples,
         f"subframes of shape {shape}, expected {request.grid + request.samples}")
    try:
        st = SampleType.of_dtype(scan.subframes.dtype)
    except CameraError as exc:
        raise ClauseFailed(str(exc)) from None
    need(st is info.sample_type, f"samples of type {st.value}, described as {info.sample_type.value}")
    values = np.asarray(scan.subframes, dtype=np.float64) / info.sample_type.full_scale
    need(bool(np.isfinite(values).all()), "samples hold NaN or infinite values")
    need(values.min() >= -1e-6 and values.max() <= 1.0 + 1e-6,
         f"samples reach {values.min():.6g}..{values.max():.6g} of full scale, outside 0..1")
    need(isinstance(scan.frame_counter, int) and isinstance(scan.t_exposure_us, int),
         "frame_counter and t_exposure_us must be integers")
    return scan


def _means_match(ctx: ClauseContext, scan: Scan, info: CameraInfo) -> None:
    want_fn = ctx.rig.expected_means
    if want_fn is None:
        return
    got = np.asarray(scan.subframes, dtype=np.float64).mean(axis=(2, 3)) / info.sample_type.full_scale
    want = np.asarray(want_fn(scan.request), dtype=np.float64)
    worst = float(np.max(np.abs(got - want))) if got.shape == want.shape else math.inf
    need(worst <= ctx.rig.mean_tolerance,
         f"subframe means differ from the scene's by up to {worst:.3g} of full scale "
         f"(tolerance {ctx.rig.mean_tolerance:g}): the subframes are not where the request put them")


def _raises_camera_error(fn: Callable[[], object], what: str) -> None:
    try:
        fn()
    except CameraError:
        return
    except Exception as exc:  # noqa: BLE001 - the clause reports whatever came out
        raise ClauseFailed(f"{what} raised {type(exc).__name__} ({exc}), not a CameraError") from None
    raise ClauseFailed(f"{what} did not raise a CameraError")


# -- the clauses --------------------------------------------------------------------------------

def entry_point_names_a_documented_driver(ctx: ClauseContext) -> None:
    """The entry point names a class with a docstring and an Options dataclass whose every option has a doc."""
    from avgs_fsw.camera import registry

    try:
        entry = registry.get(ctx.name)
    except DriverSpecError as exc:
        raise ClauseFailed(str(exc)) from None
    need(bool(entry.summary), f"{entry.target} has no docstring to list in `avgs drivers`")
    need(entry.options is not None, f"{entry.target} has no Options dataclass")
    undocumented = [k for k, _, info in entry.option_rows() if info is None or not info.doc]
    need(not undocumented, f"option {', '.join(undocumented)} has no param(doc=...)")


def driver_satisfies_the_protocol(ctx: ClauseContext) -> None:
    """The driver has callable open(), close(), describe() and scan() (typing.Protocol CameraDriver)."""
    missing = [m for m in ("open", "close", "describe", "scan") if not callable(getattr(ctx.driver, m, None))]
    need(not missing, f"{type(ctx.driver).__name__} has no {', '.join(missing)}() method")
    need(isinstance(ctx.driver, CameraDriver), f"{type(ctx.driver).__name__} is not a CameraDriver")


def scan_before_open_raises(ctx: ClauseContext) -> None:
    """scan() on a driver never opened raises a CameraError; close() on it is fine."""
    d = ctx.new_driver()
    _raises_camera_error(lambda: d.scan(ScanRequest(1, (0.0, 0.0), 0.1), 1.0), "scan() before open()")
    d.close()  # closing a driver never opened is fine


def describe_is_consistent(ctx: ClauseContext) -> None:
    """describe() gives a CameraInfo whose every field is in range, and the same one each time."""
    info = ctx.driver.describe()
    need(isinstance(info, CameraInfo), f"describe() returned a {type(info).__name__}, not a CameraInfo")
    need(bool(info.driver) and bool(info.model), "CameraInfo.driver and .model must be non-empty")
    need(len(info.grid) == 2 and min(info.grid) >= 1, f"grid {info.grid}: two counts of at least 1")
    need(len(info.samples) == 2 and min(info.samples) >= 1, f"samples {info.samples}: two counts of at least 1")
    need(isinstance(info.sample_type, SampleType), f"sample_type {info.sample_type!r} is not a SampleType")
    need(info.tfv_shape in ("rectangle", "circle"), f"tfv_shape {info.tfv_shape!r}: rectangle or circle")
    need(len(info.tfv_half_tan) == 2 and all(t > 0 and math.isfinite(t) for t in info.tfv_half_tan),
         f"tfv_half_tan {info.tfv_half_tan}: two finite positive half-widths")
    need(0 < info.max_sfv_half_tan <= max(info.tfv_half_tan) * (1 + 1e-9),
         f"max_sfv_half_tan {info.max_sfv_half_tan} must be positive and within the TFV {info.tfv_half_tan}")
    need(info.pixel_clock_hz is None or info.pixel_clock_hz > 0,
         f"pixel_clock_hz {info.pixel_clock_hz}: positive or None")
    need(ctx.driver.describe() == info, "describe() gave a different CameraInfo the second time")


def nominal_scan_answers_the_request(ctx: ClauseContext) -> None:
    """A centred scan in the nominal raster answers its request in time: id, time, raster, samples."""
    info = ctx.driver.describe()
    req = nominal_request(info, request_id=41, t_us=2_000_000)
    t0 = time.monotonic()
    scan = ctx.driver.scan(req, ctx.rig.timeout_s)
    elapsed = time.monotonic() - t0
    need(elapsed < ctx.rig.timeout_s + 1.0, f"scan() took {elapsed:.2f} s with a {ctx.rig.timeout_s:g} s timeout")
    check_scan(scan, req, info)


def frame_counter_increases_and_ids_echo(ctx: ClauseContext) -> None:
    """Four scans in a row echo their ids and times, with a frame counter that goes up."""
    info = ctx.driver.describe()
    counters = []
    for i in range(4):
        req = nominal_request(info, request_id=100 + i, t_us=3_000_000 + i * 1_000_000)
        counters.append(check_scan(ctx.driver.scan(req, ctx.rig.timeout_s), req, info).frame_counter)
    need(all(b > a for a, b in zip(counters, counters[1:], strict=False)),
         f"frame counters {counters} do not increase")


def off_centre_scan_places_the_subframes(ctx: ClauseContext) -> None:
    """An off-centre scan looks where it was placed (checked against the rig's scene when it knows it)."""
    info = ctx.driver.describe()
    tu, tv = info.tfv_half_tan
    hw = 0.25 * min(info.max_sfv_half_tan, tu, tv)
    req = ScanRequest(request_id=7, center_tan=(0.4 * tu, -0.3 * tv), half_width_tan=hw,
                      grid=info.grid, samples=info.samples, t_request_us=5_000_000)
    _means_match(ctx, check_scan(ctx.driver.scan(req, ctx.rig.timeout_s), req, info), info)


def other_rasters_when_flexible(ctx: ClauseContext) -> None:
    """A flexible device serves another grid and sample count; a fixed one refuses them (ScanRequestError)."""
    info = ctx.driver.describe()
    if not info.flexible_raster:
        req = ScanRequest(8, (0.0, 0.0), 0.5 * info.max_sfv_half_tan,
                          grid=(info.grid[0] + 1, info.grid[1]), samples=info.samples)
        try:
            ctx.driver.scan(req, ctx.rig.timeout_s)
        except ScanRequestError:
            return
        raise ClauseFailed("a fixed-raster device served another grid instead of raising ScanRequestError")
    hw = 0.3 * min(info.max_sfv_half_tan, *info.tfv_half_tan)
    req = ScanRequest(request_id=9, center_tan=(-0.2 * info.tfv_half_tan[0], 0.25 * info.tfv_half_tan[1]),
                      half_width_tan=hw, grid=(2, 3), samples=(12, 20), t_request_us=6_000_000)
    _means_match(ctx, check_scan(ctx.driver.scan(req, ctx.rig.timeout_s), req, info), info)


def several_rasters_when_described(ctx: ClauseContext) -> None:
    """A device that reads one raster per exposure (`max_rasters` 1, a version 2 camera) refuses a
    request of several with ScanRequestError; one that reads more answers it: raster 0 as a single scan,
    each extra raster's samples in `extra_subframes`, in its own grid, sample type and range."""
    info = ctx.driver.describe()
    need(isinstance(info.max_rasters, int) and info.max_rasters >= 1 and info.zoom_max >= 1.0,
         f"max_rasters {info.max_rasters} and zoom_max {info.zoom_max}: at least 1")
    hw = 0.3 * min(info.max_sfv_half_tan, *info.tfv_half_tan)
    tu, tv = info.tfv_half_tan
    fine = (Raster((0.1 * tu, 0.1 * tv), 0.2 * hw, (1, 1), (8, 8)), Raster((-0.1 * tu, 0.0), 0.1 * hw, (1, 2), (6, 4)))
    req = ScanRequest(request_id=12, center_tan=(0.0, 0.0), half_width_tan=hw, grid=(2, 2), samples=(10, 10),
                      t_request_us=7_000_000, extra_rasters=fine)
    if info.max_rasters < 3 or not info.flexible_raster:
        try:
            ctx.driver.scan(req, ctx.rig.timeout_s)
        except ScanRequestError:
            return
        raise ClauseFailed(f"a device that reads {info.max_rasters} raster(s) per exposure served 3 "
                           "instead of raising ScanRequestError")
    scan = check_scan(ctx.driver.scan(req, ctx.rig.timeout_s), req, info)
    need(len(scan.extra_subframes) == 2 and len(scan.request.extra_rasters) == 2,
         f"{len(scan.extra_subframes)} extra rasters of samples came back, asked for 2")
    for k, (r, a) in enumerate(zip(fine, scan.extra_subframes, strict=True), start=1):
        need(tuple(np.shape(a)) == r.grid + r.samples, f"raster {k} of shape {np.shape(a)}, asked {r.grid + r.samples}")
        need(SampleType.of_dtype(np.asarray(a).dtype) is info.sample_type, f"raster {k} samples of another type")
        v = np.asarray(a, dtype=np.float64) / info.sample_type.full_scale
        need(bool(np.isfinite(v).all()) and v.min() >= -1e-6 and v.max() <= 1.0 + 1e-6,
             f"raster {k} samples outside 0..1 of full scale or not finite")


def request_outside_the_field_of_view_is_clipped_or_refused(ctx: ClauseContext) -> None:
    """A scan reaching outside the TFV is refused (ScanRequestError) or taken inside it and flagged so;
    malformed requests (negative half-width, NaN centre, empty grid) are refused."""
    info = ctx.driver.describe()
    tu, _ = info.tfv_half_tan
    req = ScanRequest(10, (tu, 0.0), 0.5 * info.max_sfv_half_tan, grid=info.grid, samples=info.samples,
                      t_request_us=7_000_000)
    try:
        scan = ctx.driver.scan(req, ctx.rig.timeout_s)
    except ScanRequestError:
        pass
    else:
        # a device may take the square it can instead, inside its field of view, and say so
        need(scan is not None, "scan() returned None for a request outside the field of view "
                               "(clip it or raise ScanRequestError)")
        assert scan is not None
        need(scan.request.center_tan[0] < tu, "the scan kept a centre on the edge of the field of view")
        check_scan(scan, scan.request, info)
        need(scan.request.request_id == req.request_id, "the clipped scan answers another request")
        try:
            check_request(info, scan.request)
        except ScanRequestError as exc:
            raise ClauseFailed(f"the clipped placement still reaches outside: {exc}") from None
        _means_match(ctx, scan, info)
    for bad, what in ((ScanRequest(11, (0.0, 0.0), -0.1, grid=info.grid, samples=info.samples), "negative half-width"),
                      (ScanRequest(12, (math.nan, 0.0), 0.1, grid=info.grid, samples=info.samples), "NaN centre"),
                      (ScanRequest(13, (0.0, 0.0), 0.1, grid=(0, 3), samples=info.samples), "empty grid")):
        try:
            ctx.driver.scan(bad, ctx.rig.timeout_s)
        except ScanRequestError:
            continue
        except Exception as exc:  # noqa: BLE001 - reported as the failure
            raise ClauseFailed(f"a request with a {what} raised {type(exc).__name__}, "
                               "not ScanRequestError") from None
        raise ClauseFailed(f"a request with a {what} was not refused with ScanRequestError")


def close_is_idempotent_and_reopen_works(ctx: ClauseContext) -> None:
    """open() twice is harmless, close() twice too, scan() after close() raises, and a reopened driver scans."""
    d = ctx.new_driver()
    d.open()
    d.open()  # opening twice is harmless
    info = d.describe()
    d.close()
    d.close()
    _raises_camera_error(lambda: d.scan(nominal_request(info), ctx.rig.timeout_s), "scan() after close()")
    d.open()
    try:
        req = nominal_request(d.describe(), request_id=12)
        check_scan(d.scan(req, ctx.rig.timeout_s), req, d.describe())
    finally:
        d.close()


def stalled_device_times_out_with_none(ctx: ClauseContext) -> None:
    """A device that does not answer makes scan() return None within its timeout; it answers again after."""
    stall = ctx.rig.stall
    if stall is None:
        raise ClauseSkipped(f"camera driver {ctx.name}: its rig cannot stall the device")
    info = ctx.driver.describe()
    with stall():
        t0 = time.monotonic()
        scan = ctx.driver.scan(nominal_request(info, request_id=13), 0.3)
        elapsed = time.monotonic() - t0
    need(scan is None, "scan() returned a scan from a stalled device")
    need(elapsed < 1.5, f"scan() took {elapsed:.2f} s with a 0.3 s timeout")
    deadline = time.monotonic() + 10.0  # the device answers again afterwards
    while True:
        req = nominal_request(info, request_id=14, t_us=9_000_000)
        got = ctx.driver.scan(req, ctx.rig.timeout_s)
        if got is not None or time.monotonic() > deadline:
            break
    check_scan(got, req, info)


def _clause(fn: Callable[[ClauseContext], None], needs_open: bool) -> Clause:
    doc = (fn.__doc__ or "").strip()
    return Clause(fn.__name__, " ".join(doc.split()), fn, needs_open)


CLAUSES: tuple[Clause, ...] = (
    _clause(entry_point_names_a_documented_driver, False),
    _clause(driver_satisfies_the_protocol, True),
    _clause(scan_before_open_raises, False),
    _clause(describe_is_consistent, True),
    _clause(nominal_scan_answers_the_request, True),
    _clause(frame_counter_increases_and_ids_echo, True),
    _clause(off_centre_scan_places_the_subframes, True),
    _clause(other_rasters_when_flexible, True),
    _clause(several_rasters_when_described, True),
    _clause(request_outside_the_field_of_view_is_clipped_or_refused, True),
    _clause(close_is_idempotent_and_reopen_works, False),
    _clause(stalled_device_times_out_with_none, True),
)
CLAUSE_NAMES = tuple(c.name for c in CLAUSES)

START_CLAUSES = ("driver_satisfies_the_protocol", "describe_is_consistent")
"""What the flight software checks when it opens a driver: no scan is taken, nothing waits."""


def clause(name: str) -> Clause:
    """The clause called `name`; DriverSpecError listing them if there is none."""
    for c in CLAUSES:
        if c.name == name:
            return c
    raise DriverSpecError(f"no contract clause {name!r} (clauses: {', '.join(CLAUSE_NAMES)})")


# -- running the clauses -------------------------------------------------------------------------

def run_clause(c: Clause, name: str, rig: ContractRig) -> ClauseResult:
    """Run one clause against driver `name` set up by `rig` (opened for it when it needs it)."""
    opened: CameraDriver | None = None
    try:
        if c.needs_open:
            opened = _open(name, rig)
        c.check(ClauseContext(name, rig, opened))
    except ClauseFailed as exc:
        return ClauseResult(c.name, "fail", str(exc) or "failed")
    except ClauseSkipped as exc:
        return ClauseResult(c.name, "skip", str(exc))
    except Exception as exc:  # noqa: BLE001 - a driver's own error is a failure of the clause
        return ClauseResult(c.name, "fail", f"raised {type(exc).__name__}: {exc}")
    finally:
        if opened is not None:
            with contextlib.suppress(Exception):
                opened.close()
    return ClauseResult(c.name, "pass")


def _open(name: str, rig: ContractRig) -> CameraDriver:
    from avgs_fsw.camera import registry

    d = registry.create(name, rig.options)
    d.open()
    return d


def run_contract(name: str, rig: ContractRig, clauses: Sequence[Clause] = CLAUSES,
                 on_result: Callable[[ClauseResult], None] | None = None) -> list[ClauseResult]:
    """Every clause against driver `name` set up by `rig`, in order; `on_result` hears each as it ends."""
    results = []
    for c in clauses:
        r = run_clause(c, name, rig)
        results.append(r)
        if on_result is not None:
            on_result(r)
    return results


def check_at_start(name: str, driver: CameraDriver) -> None:
    """The start clauses (`START_CLAUSES`) on an opened driver; ContractError naming the first that fails."""
    ctx = ClauseContext(name, ContractRig(options={}), driver)
    for c in CLAUSES:
        if c.name not in START_CLAUSES:
            continue
        try:
            c.check(ctx)
        except ClauseFailed as exc:
            raise ContractError(name, c.name, str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - the driver's own error fails the clause
            raise ContractError(name, c.name, f"raised {type(exc).__name__}: {exc}") from None


# -- rigs -------------------------------------------------------------------------------------------

def installed_rigs() -> dict[str, RigFactory]:
    """Rigs registered by installed packages, by driver name (a rig that cannot be loaded is left out)."""
    out: dict[str, RigFactory] = {}
    for ep in entry_points(group=RIG_ENTRY_POINT_GROUP):
        if ep.name in out:
            continue
        with contextlib.suppress(Exception):
            out[ep.name] = ep.load()
    return out


def installed_rig(name: str) -> RigFactory | None:
    """The rig an installed package registers for driver `name`; DriverSpecError if it cannot be loaded."""
    for ep in entry_points(group=RIG_ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                factory: RigFactory = ep.load()
            except Exception as exc:  # noqa: BLE001 - a broken third-party package, named
                raise DriverSpecError(f"contract rig of {name}: cannot load {ep.value}: {exc}") from None
            return factory
    return None


def spec_options(name: str) -> dict[str, str] | None:
    """The options AVGS_CAMERA_SPEC gives driver `name`, if it names it."""
    from avgs_fsw.camera.registry import parse_spec

    spec = os.environ.get(SPEC_ENV, "")
    if not spec:
        return None
    spec_name, options = parse_spec(spec)
    return options if spec_name == name else None


@contextlib.contextmanager
def spec_rig(name: str) -> Iterator[ContractRig | None]:
    """A rig from AVGS_CAMERA_SPEC when it names driver `name`, else None."""
    options = spec_options(name)
    if options is None:
        yield None
        return
    try:
        timeout_s = float(os.environ.get(SPEC_TIMEOUT_ENV, "5"))
    except ValueError:
        raise DriverSpecError(f"{SPEC_TIMEOUT_ENV}={os.environ.get(SPEC_TIMEOUT_ENV)!r}: not a number") from None
    yield ContractRig(options=options, timeout_s=timeout_s)


@contextlib.contextmanager
def rig_for(name: str, workdir: Path, fallback: Mapping[str, RigFactory] | None = None
            ) -> Iterator[ContractRig | None]:
    """The rig of driver `name`: AVGS_CAMERA_SPEC when it names it, else the installed rig, else the one in
    `fallback`; None when there is none. ClauseSkipped from the rig (it cannot be set up here) goes through."""
    with spec_rig(name) as from_env:
        if from_env is not None:
            yield from_env
            return
    factory = installed_rig(name) or (fallback or {}).get(name)
    if factory is None:
        yield None
        return
    with factory(workdir) as rig:
        if not isinstance(rig, ContractRig):
            raise DriverSpecError(f"contract rig of {name} yields a {type(rig).__name__}, not a ContractRig")
        yield rig


def no_rig_reason(name: str) -> str:
    """Why driver `name` cannot be checked: it has no rig and AVGS_CAMERA_SPEC does not name it."""
    return (f"camera driver {name}: no contract rig registered ({RIG_ENTRY_POINT_GROUP}) "
            f"and {SPEC_ENV} does not name it")
