"""The camera's noise depends on the run seed and the exposure only, never on how many queries came first.

Before, every render drew from one camera stream: a foreign scan query in
lockstep used up noise, and the flight software's own scan (and so the
landing) changed while the run reported nothing wrong.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.params import parse_overrides
from sim_bridge.app import World, exposure_rng
from sim_bridge.scenario import load_scenario

OWN = ScanRequest(request_id=7, center_tan=(0.0, 0.0), half_width_tan=0.1, t_request_us=0)
FOREIGN = ScanRequest(request_id=999, center_tan=(0.05, -0.02), half_width_tan=0.05, t_request_us=0)


@pytest.fixture
def world(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> World:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path))
    sc = load_scenario("paper-digital", parse_overrides(("surface.spacing_m=1.0",)))
    return World(sc, 5)


def test_foreign_queries_before_a_scan_do_not_change_its_noise(world: World, tmp_path: Path) -> None:
    other = World(world.scenario, 5)
    undisturbed = np.array(world.render(OWN).subframes)
    for _ in range(5):  # a rogue asks first, at the same instant
        other.render(FOREIGN)
    disturbed = np.array(other.render(OWN).subframes)
    np.testing.assert_array_equal(disturbed, undisturbed)


def test_the_noise_differs_from_one_exposure_to_the_next_and_from_seed_to_seed() -> None:
    a = exposure_rng(5, 1_000_000).standard_normal(8)
    assert not np.array_equal(a, exposure_rng(5, 2_000_000).standard_normal(8))
    assert not np.array_equal(a, exposure_rng(6, 1_000_000).standard_normal(8))
    np.testing.assert_array_equal(a, exposure_rng(5, 1_000_000).standard_normal(8))
