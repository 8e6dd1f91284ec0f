"""Camera drivers by name, found through the entry-point group `avgs.camera_drivers`.

An entry point names a driver class (or factory) with an `Options` attribute,
a frozen dataclass declared with `avgs_fsw.params.param`; the driver is
built as `factory(options)`. A spec string `NAME[:key=value,key=value]`
selects a driver and its options, e.g. `zenoh:endpoint=tcp/127.0.0.1:7447,vehicle=lander1`.
A value may itself hold commas for list options: a piece without `=` is
appended to the previous value (`endpoint=tcp/a:1,tcp/b:2,vehicle=x`).

`create` refuses an object that lacks a method of the driver protocol
(ContractError naming the clause); `open_checked` also opens the driver and
runs the contract's start clauses on it (`contract.START_CLAUSES`: the
protocol and a consistent description; no scan is taken).
"""

from __future__ import annotations

import dataclasses
import inspect
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from avgs_fsw.camera.driver import CameraDriver, ContractError, DriverSpecError
from avgs_fsw.errors import ParamError
from avgs_fsw.params import ParamInfo, describe, from_mapping

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "avgs.camera_drivers"


@dataclass(frozen=True, slots=True)
class DriverEntry:
    """An installed driver: its name, where it comes from, and how to build it."""

    name: str
    target: str
    distribution: str | None
    factory: Callable[..., CameraDriver]
    options: type[Any] | None

    @property
    def summary(self) -> str:
        """The first line of the driver's docstring."""
        doc = inspect.getdoc(self.factory) or ""
        return doc.strip().splitlines()[0] if doc.strip() else ""

    def option_rows(self) -> list[tuple[str, Any, ParamInfo | None]]:
        """(name, default, info) of every option, for listings."""
        return describe(self.options) if self.options is not None else []


def _entry_points() -> dict[str, EntryPoint]:
    eps: dict[str, EntryPoint] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in eps and eps[ep.name].value != ep.value:
            log.warning("camera driver %s is registered twice (%s and %s); using the first",
                        ep.name, eps[ep.name].value, ep.value)
            continue
        eps[ep.name] = ep
    return eps


def installed_names() -> list[str]:
    """The names of the installed drivers, sorted."""
    return sorted(_entry_points())


def _load(ep: EntryPoint) -> DriverEntry:
    try:
        factory = ep.load()
    except Exception as exc:  # a broken third-party package must not hide the others
        raise DriverSpecError(f"camera driver {ep.name}: cannot load {ep.value}: {exc}") from exc
    options = getattr(factory, "Options", None)
    if options is not None and not dataclasses.is_dataclass(options):
        raise DriverSpecError(f"camera driver {ep.name}: {ep.value}.Options is not a dataclass")
    dist = getattr(ep, "dist", None)
    return DriverEntry(ep.name, ep.value, dist.name if dist is not None else None, factory,
                       options if isinstance(options, type) else None)


def get(name: str) -> DriverEntry:
    """The installed driver called `name`, or DriverSpecError listing what is installed."""
    eps = _entry_points()
    if name not in eps:
        have = ", ".join(sorted(eps)) or "none"
        raise DriverSpecError(f"unknown camera driver {name!r} (installed: {have}; see `avgs drivers`)")
    return _load(eps[name])


def available() -> dict[str, DriverEntry]:
    """Every installed driver that loads, by name (broken ones are logged and left out)."""
    out: dict[str, DriverEntry] = {}
    for name, ep in sorted(_entry_points().items()):
        try:
            out[name] = _load(ep)
        except DriverSpecError as exc:
            log.warning("%s", exc)
    return out


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split `NAME[:key=value,...]` into the name and its options (values as strings)."""
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if not name:
        raise DriverSpecError(f"camera spec {spec!r}: no driver name (expected NAME[:key=value,...])")
    options: dict[str, str] = {}
    last: str | None = None
    for piece in rest.split(",") if rest.strip() else []:
        key, sep, value = piece.partition("=")
        if sep and key.strip().isidentifier():
            last = key.strip()
            if last in options:
                raise DriverSpecError(f"camera spec {spec!r}: option {last} given twice")
            options[last] = value.strip()
        elif last is not None:
            options[last] += "," + piece.strip()
        else:
            raise DriverSpecError(f"camera spec {spec!r}: {piece!r} is not key=value")
    return name, options


def create(name: str, options: Mapping[str, Any] | None = None) -> CameraDriver:
    """A new, not yet opened, driver `name` with `options` checked against its Options."""
    entry = get(name)
    opts = dict(options or {})
    if entry.options is None:
        try:
            return _protocol_checked(name, entry.factory(**opts))
        except TypeError as exc:
            raise DriverSpecError(f"camera driver {name}: {exc}") from None
    return _protocol_checked(name, entry.factory(check_options(name, opts)))


def check_options(name: str, options: Mapping[str, Any] | None = None) -> Any:
    """The Options of installed driver `name` built from `options` (DriverSpecError naming a bad one);
    nothing is created or opened."""
    entry = get(name)
    opts = dict(options or {})
    if entry.options is None:
        return None
    known = [f.name for f in dataclasses.fields(entry.options)]
    unknown = sorted(set(opts) - set(known))
    if unknown:
        raise DriverSpecError(f"camera driver {name}: unknown option {unknown[0]!r} "
                              f"(options: {', '.join(known) or 'none'})")
    try:
        return from_mapping(entry.options, opts, where=name)
    except ParamError as exc:
        raise DriverSpecError(f"camera driver {exc}") from None


def check_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Parse `NAME[:key=value,...]` and check the driver is installed and its options are valid,
    without creating it; the name and the options."""
    name, options = parse_spec(spec)
    check_options(name, options)
    return name, options


def _protocol_checked(name: str, driver: Any) -> CameraDriver:
    missing = [m for m in ("open", "close", "describe", "scan") if not callable(getattr(driver, m, None))]
    if missing:
        raise ContractError(name, "driver_satisfies_the_protocol",
                            f"{type(driver).__name__} has no {', '.join(missing)}() method")
    return driver  # type: ignore[no-any-return]


def create_from_spec(spec: str) -> CameraDriver:
    """A new, not yet opened, driver from a spec string `NAME[:key=value,...]`."""
    name, options = parse_spec(spec)
    return create(name, options)


def open_checked(spec: str) -> CameraDriver:
    """The driver of `spec`, opened and through the contract's start clauses (closed again and
    ContractError naming the clause if it fails one)."""
    from avgs_fsw.camera.contract import check_at_start

    name, options = parse_spec(spec)
    driver = create(name, options)
    driver.open()
    try:
        check_at_start(name, driver)
    except BaseException:
        driver.close()
        raise
    return driver
