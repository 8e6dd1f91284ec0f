"""The renderer's shortcuts give what the plain computations give, bit for bit.

The sensor's 16-bit uniforms are `Generator.integers`' numbers with the generator
left as it leaves it; the ground-plane and footprint rays, cast as one small
set, are what separate sets give; the rays' depth check made from the row and
column parts finds exactly the rays a pass over the mosaic finds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import quat_from_euler
from sim_bridge.camera import RadianceMap
from sim_bridge.camera.render import _MIN_DD, _PLANE, _pose, _Probes, _Rays
from sim_bridge.camera.sensor import normal_deviates, uniform_u16
from sim_bridge.surface.model import Surface

SHAPES = [(300, 300), (306, 306), (4,), (8,), (2, 2), (3, 5), (7, 7), (1,), (2, 3, 4)]


def _generator(kind: str, seed: int, half_kept: bool) -> np.random.Generator:
    bit_gen = {"pcg64": np.random.PCG64, "philox": np.random.Philox, "mt": np.random.MT19937}[kind](seed)
    g = np.random.Generator(bit_gen)
    g.random(seed % 5)
    if half_kept:  # PCG64 keeps the unused half of a 64-bit output for the next 32-bit draw
        g.integers(0, 2**32, 1, dtype=np.uint32)
    return g


def _same(a: object, b: object) -> bool:
    """Equal generator states (dicts of ints and arrays)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))  # type: ignore[arg-type]
    return a == b


@pytest.mark.parametrize("kind", ["pcg64", "philox", "mt"])
def test_uniform_u16_draws_what_integers_draws(kind: str) -> None:
    for seed in range(6):
        for half_kept in (False, True):
            for shape in SHAPES:
                a, b = _generator(kind, seed, half_kept), _generator(kind, seed, half_kept)
                want = a.integers(0, 65536, size=shape, dtype=np.uint16)
                got = uniform_u16(b, shape)
                assert got.dtype == np.uint16 and got.shape == want.shape
                assert np.array_equal(got, want), (seed, half_kept, shape)
                assert _same(a.bit_generator.state, b.bit_generator.state), (seed, half_kept, shape)
                assert a.integers(0, 2**32, 3, dtype=np.uint32).tolist() == \
                    b.integers(0, 2**32, 3, dtype=np.uint32).tolist()


def test_normal_deviates_come_from_the_table_at_the_drawn_index() -> None:
    from sim_bridge.camera.sensor import normal_table

    k = np.random.default_rng(4).integers(0, 65536, size=(300, 300), dtype=np.uint16)
    z = normal_deviates(np.random.default_rng(4), (300, 300))
    assert np.array_equal(z, normal_table()[k])


def _scene() -> RadianceMap:
    rng = np.random.default_rng(2)
    h = rng.normal(0.0, 2.0, (200, 200)).astype(np.float32)
    s = Surface(h, np.ones(h.shape, np.float32), 0.5, (-50.0, -50.0))
    return RadianceMap.build(s, rng.random(h.shape, dtype=np.float32))


POSES = [((0.0, 0.0, -80.0), (0.0, 0.0, 0.0)), ((3.0, -7.0, -25.0), (10.0, 25.0, 40.0)),
         ((0.0, 0.0, -30.0), (0.0, 80.0, 0.0)),  # grazing: some rays above the horizon
         ((0.0, 0.0, -30.0), (35.0, 70.0, 20.0)), ((1.0, 2.0, -30.0), (-50.0, -40.0, 0.0)),
         ((0.0, 0.0, -30.0), (0.0, 120.0, 0.0)), ((0.0, 0.0, 5.0), (0.0, 0.0, 0.0))]


@pytest.mark.parametrize("pose", POSES)
def test_probe_rays_are_what_separate_rays_give(pose: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
    scene = _scene()
    p, r = _pose(pose[0], quat_from_euler(*(math.radians(x) for x in pose[1])))
    u = np.linspace(-0.3, 0.35, 306)
    v = np.linspace(-0.25, 0.3, 306)
    probes = _Probes(u, v, p, r, scene)
    uc = u[0] + ((np.arange(12) + 0.5) * u.size / 12 - 0.5) * (u[1] - u[0])
    vc = v[0] + ((np.arange(12) + 0.5) * v.size / 12 - 0.5) * (v[1] - v[0])
    for h in (0.0, 1.7, -3.2, 100.0):
        plane = _Rays(np.linspace(u[0], u[-1], _PLANE), np.linspace(v[0], v[-1], _PLANE), p, r, scene).at_heights(h)
        base = _Rays(uc, vc, p, r, scene).at_heights(h)
        step_u = _Rays(uc + (u[1] - u[0]), vc, p, r, scene).at_heights(h)
        step_v = _Rays(uc, vc + (v[1] - v[0]), p, r, scene).at_heights(h)
        got_plane = probes.plane(h)
        got = probes.footprint(h)
        for want_ij, got_ij in zip((plane, base, step_u, step_v), (got_plane, *got), strict=True):
            assert all(w.tobytes() == np.ascontiguousarray(g).tobytes() for w, g in zip(want_ij, got_ij, strict=True)), h


@pytest.mark.parametrize("pose", POSES)
def test_rays_find_the_rays_that_miss_the_ground(pose: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
    scene = _scene()
    p, r = _pose(pose[0], quat_from_euler(*(math.radians(x) for x in pose[1])))
    u = np.linspace(-0.5, 0.5, 97)
    v = np.linspace(-0.6, 0.4, 83)
    f = np.float32
    d_d = np.add.outer(f(r[2, 1]) * v.astype(f) + f(r[2, 2]), f(r[2, 0]) * u.astype(f))
    rays = _Rays(u, v, p, r, scene)
    if bool((d_d > _MIN_DD).all()):
        assert rays.valid is None
    else:
        assert rays.valid is not None and np.array_equal(rays.valid, d_d > _MIN_DD)
