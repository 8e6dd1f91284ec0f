"""The camera-driver contract as pytest tests, for a driver package's own test suite (entry point `pytest11`).

Installed with avgs, so a driver's package needs no checkout of avgs: a test
that asks for the `avgs_camera_clause` fixture is run once per (driver,
clause), and each run checks that clause of `avgs_fsw.camera.contract`:

    def test_avgs_camera_contract(avgs_camera_clause):
        avgs_camera_clause.run()

`pytest --avgs-camera-driver NAME` (repeatable) picks the drivers (default:
every installed one). Rigs come from the entry-point group
`avgs.camera_driver_rigs` or `AVGS_CAMERA_SPEC`, as for `avgs drivers
--check`; a test module may add rigs of its own by overriding the
session fixture `avgs_camera_rigs` (a mapping of driver name to rig
factory). A rig is set up once per session, when its driver's first clause runs.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from avgs_fsw.camera.contract import (
    CLAUSES,
    Clause,
    ClauseContext,
    ClauseSkipped,
    ContractRig,
    RigFactory,
    no_rig_reason,
    rig_for,
)
from avgs_fsw.camera.driver import CameraDriver

FIXTURE = "avgs_camera_clause"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("avgs", "avgs camera-driver contract")
    group.addoption("--avgs-camera-driver", action="append", default=[], dest="avgs_camera_driver",
                    metavar="NAME", help="run the camera-driver contract on this driver (repeatable; "
                                         "default: every installed driver)")


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if FIXTURE not in metafunc.fixturenames:
        return
    from avgs_fsw.camera.registry import installed_names

    names = list(metafunc.config.getoption("avgs_camera_driver") or installed_names())
    cases = [(n, c.name) for n in names for c in CLAUSES]
    metafunc.parametrize(FIXTURE, cases, ids=[f"{n}-{c}" for n, c in cases], indirect=True)


class RigCache:
    """The rigs of a session, each set up once, all torn down at the end."""

    def __init__(self, extra: Mapping[str, RigFactory], root: Path) -> None:
        self.extra = dict(extra)
        self.root = root
        self._stack = contextlib.ExitStack()
        self._rigs: dict[str, ContractRig | str | BaseException] = {}

    def get(self, name: str) -> ContractRig:
        """The rig of driver `name` (pytest.skip when there is none or it cannot be set up here)."""
        if name not in self._rigs:
            workdir = self.root / f"rig_{name}"
            workdir.mkdir(parents=True, exist_ok=True)
            try:
                rig = self._stack.enter_context(rig_for(name, workdir, self.extra))
                self._rigs[name] = rig if rig is not None else no_rig_reason(name)
            except ClauseSkipped as exc:
                self._rigs[name] = str(exc)
            except Exception as exc:  # noqa: BLE001 - every clause of the driver reports it
                self._rigs[name] = exc
        got = self._rigs[name]
        if isinstance(got, str):
            pytest.skip(got)
        if isinstance(got, BaseException):
            raise got
        return got

    def close(self) -> None:
        self._stack.close()


@dataclass(frozen=True)
class ContractCase:
    """One clause against one driver: `run()` checks it (a failure is an AssertionError)."""

    name: str
    clause: Clause
    rigs: RigCache

    def run(self) -> None:
        rig = self.rigs.get(self.name)
        opened: CameraDriver | None = None
        try:
            if self.clause.needs_open:
                from avgs_fsw.camera import registry

                opened = registry.create(self.name, rig.options)
                opened.open()
            self.clause.check(ClauseContext(self.name, rig, opened))
        except ClauseSkipped as exc:
            pytest.skip(str(exc))
        finally:
            if opened is not None:
                opened.close()


@pytest.fixture(scope="session")
def avgs_camera_rigs() -> Mapping[str, RigFactory]:
    """Rigs to use besides the installed ones (override in a test module or conftest)."""
    return {}


@pytest.fixture(scope="session")
def avgs_camera_rig_cache(avgs_camera_rigs: Mapping[str, RigFactory],
                          tmp_path_factory: pytest.TempPathFactory) -> Iterator[RigCache]:
    cache = RigCache(avgs_camera_rigs, tmp_path_factory.mktemp("avgs_camera_rigs"))
    try:
        yield cache
    finally:
        cache.close()


@pytest.fixture
def avgs_camera_clause(request: Any, avgs_camera_rig_cache: RigCache) -> ContractCase:
    """One (driver, clause) of the contract; parametrized by this plugin."""
    name, clause_name = request.param
    by_name = {c.name: c for c in CLAUSES}
    return ContractCase(name, by_name[clause_name], avgs_camera_rig_cache)
