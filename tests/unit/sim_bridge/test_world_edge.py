"""Past the edge of the surface grid the lander flies over the ground the camera shows."""

from __future__ import annotations

import pytest

from avgs_fsw.params import parse_overrides
from sim_bridge.app import World
from sim_bridge.scenario import load_scenario


@pytest.mark.parametrize("outside", ["mirror", "constant"])
def test_the_lander_s_ground_beyond_the_grid_follows_the_camera(outside: str, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path))
    sc = load_scenario("paper-digital", parse_overrides(("surface.spacing_m=1.0", f"camera.outside={outside}")))
    world = World(sc, 3)
    surf = world.surface
    n0, e0 = surf.origin_ne_m
    size_n, size_e = surf.size_m
    beyond = (n0 + size_n + 37.3, e0 - 12.6)
    assert not surf.contains(*beyond)
    want = surf.mirrored_height_at(*beyond) if outside == "mirror" else surf.height_at(*beyond)
    assert world.height_at(*beyond) == pytest.approx(want)
    assert world.lander.height_at(*beyond) == pytest.approx(want)  # what the dynamics and the radar use
    assert world.mirror is (outside == "mirror")
    if outside == "mirror":  # the mirrored ground is not the edge sample's
        assert surf.mirrored_height_at(*beyond) != pytest.approx(surf.height_at(*beyond), abs=1e-3)
