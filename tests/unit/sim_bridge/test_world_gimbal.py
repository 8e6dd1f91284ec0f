"""The simulator's gimbal manager holds an earth-frame pointing while the lander tilts under it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import rotate
from avgs_fsw.params import parse_overrides
from sim_bridge.app import World
from sim_bridge.scenario import load_scenario


def _boresight_ned(world: World) -> np.ndarray:
    q = world.camera_q(world.lander.state.q_wxyz)
    return np.asarray(rotate(q, np.array([0.0, 0.0, 1.0])))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    mp = pytest.MonkeyPatch()
    mp.setenv("AVGS_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    try:
        sc = load_scenario("paper-digital", parse_overrides(("surface.spacing_m=0.25", "initial.alt_m=900")))
        return World(sc, 3)
    finally:
        mp.undo()


def test_an_earth_frame_pointing_is_held_while_the_body_tilts(world: World) -> None:
    pitch, yaw = math.radians(-75.0), math.radians(40.0)
    want = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)])
    world.point_gimbal(pitch, yaw)
    q0 = world.lander.state.q_wxyz
    t = world.lander.state.t_s
    world.advance_to(t + 1.5, None, 0.05)  # slew in
    assert _angle_deg(_boresight_ned(world), want) < 0.5
    # a hard divert tilts the body by many degrees; the camera keeps looking the same way
    for k in range(1, 6):
        world.advance_to(t + 1.5 + k, (25.0, -20.0), 0.05)
        assert _angle_deg(_boresight_ned(world), want) < 1.0
    body_z0 = np.asarray(rotate(q0, np.array([0.0, 0.0, 1.0])))
    body_z1 = np.asarray(rotate(world.lander.state.q_wxyz, np.array([0.0, 0.0, 1.0])))
    assert _angle_deg(body_z0, body_z1) > 5.0  # the body did turn under it
