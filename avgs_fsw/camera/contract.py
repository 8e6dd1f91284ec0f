"""What the camera-driver contract suite needs from a driver's package to test it.

`tests/contract/test_camera_drivers.py` runs against every driver in the
`avgs.camera_drivers` group. To set up a device for it, a package registers a
rig in the `avgs.camera_driver_rigs` group under the driver's name: a callable
`rig(workdir: Path)` returning a context manager that yields a `ContractRig`
(the driver options that reach the device, and optional checks). Without a
rig, the suite uses `AVGS_CAMERA_SPEC=NAME:key=value,...` for that driver
(a real device on the bench), or skips it saying so.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.camera.registry import parse_spec
from avgs_fsw.core.scan import ScanRequest

RIG_ENTRY_POINT_GROUP = "avgs.camera_driver_rigs"
SPEC_ENV = "AVGS_CAMERA_SPEC"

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


def installed_rigs() -> dict[str, RigFactory]:
    """Rigs registered by installed packages, by driver name."""
    return {ep.name: ep.load() for ep in entry_points(group=RIG_ENTRY_POINT_GROUP)}


@contextlib.contextmanager
def spec_rig(name: str) -> Iterator[ContractRig | None]:
    """A rig from AVGS_CAMERA_SPEC when it names driver `name`, else None."""
    spec = os.environ.get(SPEC_ENV, "")
    if spec:
        spec_name, options = parse_spec(spec)
        if spec_name == name:
            yield ContractRig(options=options, timeout_s=float(os.environ.get("AVGS_CAMERA_TIMEOUT_S", "5")))
            return
    yield None
