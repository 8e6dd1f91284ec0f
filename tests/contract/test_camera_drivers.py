"""One contract suite for every camera driver found in the `avgs.camera_drivers` entry-point group.

The clauses live in the installed package (avgs_fsw.camera.contract) and reach
pytest through the plugin avgs_fsw.camera.pytest_plugin, so that a driver's
own package runs the same suite. Each driver gets a rig that sets up its
device: the shipped ones (hil.camera_rigs: a synthetic camera server in a
separate process for zenoh, ramp images for replay, a ramp video for opencv),
a rig registered by the driver's package in `avgs.camera_driver_rigs`, or
`AVGS_CAMERA_SPEC=NAME:options` for a device on the bench. Drivers with none
are skipped with the reason.
"""

from __future__ import annotations

from collections.abc import Mapping

import pytest

from avgs_fsw.camera.contract import RigFactory
from avgs_fsw.camera.pytest_plugin import ContractCase
from hil.camera_rigs import SHIPPED_RIGS

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="session")
def avgs_camera_rigs() -> Mapping[str, RigFactory]:
    """The shipped drivers' rigs, also when the installed metadata does not list them yet."""
    return SHIPPED_RIGS


def test_camera_contract(avgs_camera_clause: ContractCase) -> None:
    avgs_camera_clause.run()
