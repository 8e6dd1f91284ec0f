"""Sensor noise scales as configured and repeats with the seed; the pyramid is the paper's block mean."""

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.errors import InputError
from sim_bridge.camera import CameraParams, RadianceMap, render_scan
from sim_bridge.camera.radiance_map import build_pyramid
from sim_bridge.camera.sensor import apply_psf, apply_sensor, normal_deviates
from sim_bridge.surface.model import Surface

FLAT = np.full((256, 256), 0.5, np.float32)


def noisy(params: CameraParams, seed: int = 1, level: float = 0.5) -> np.ndarray:
    return apply_sensor(np.full((300, 300), level, np.float32), params, np.random.default_rng(seed))


@pytest.mark.parametrize("model", ["gaussian", "poisson"])
def test_noise_follows_shot_and_electronic_terms(model: str) -> None:
    for n_e, e in ((2000.0, 0.003), (500.0, 0.0), (1e6, 0.02)):
        p = CameraParams(full_scale_photoelectrons=n_e, electronic_noise_fs=e, shot_noise=model)
        out = noisy(p)
        expect = math.sqrt(0.5 / n_e + e * e)
        assert out.std() == pytest.approx(expect, rel=0.03), (n_e, e)
        assert out.mean() == pytest.approx(0.5, abs=4 * expect / 300)
    off = noisy(CameraParams(shot_noise="off", electronic_noise_fs=0.01))
    assert off.std() == pytest.approx(0.01, rel=0.03)
    # Shot noise grows as the square root of the signal.
    p = CameraParams(electronic_noise_fs=0.0, shot_noise=model)
    assert noisy(p, level=0.8).std() / noisy(p, level=0.2).std() == pytest.approx(2.0, rel=0.05)


def test_same_seed_same_bits_and_other_seed_other_noise() -> None:
    p = CameraParams()
    surface = Surface(np.zeros(FLAT.shape, np.float32), np.ones(FLAT.shape, np.float32), 0.1)
    scene = RadianceMap.build(surface, FLAT)
    req = ScanRequest(1, (0.0, 0.0), 0.2)
    pose = ((12.8, 12.8, -40.0), NADIR_NORTH_UP_Q)
    a = render_scan(req, *pose, scene, p, np.random.default_rng(42))
    b = render_scan(req, *pose, scene, p, np.random.default_rng(42))
    c = render_scan(req, *pose, scene, p, np.random.default_rng(43))
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


def test_normal_deviates_are_standard_normal() -> None:
    z = normal_deviates(np.random.default_rng(0), (400_000,)).astype(np.float64)
    assert z.mean() == pytest.approx(0.0, abs=0.01)
    assert z.std() == pytest.approx(1.0, rel=0.01)
    assert np.mean(np.abs(z) > 1.96) == pytest.approx(0.05, abs=0.003)
    assert np.mean(z ** 4) == pytest.approx(3.0, rel=0.05)  # Gaussian kurtosis


def test_saturation_and_gain() -> None:
    out = noisy(CameraParams(gain=2.5, shot_noise="off", electronic_noise_fs=0.0))
    assert out.max() == 1.0
    out = noisy(CameraParams(gain=0.5, dark_level_fs=0.1, shot_noise="off", electronic_noise_fs=0.0))
    assert out.mean() == pytest.approx(0.35)


def test_psf_is_a_gaussian_of_the_configured_sigma() -> None:
    img = np.zeros((61, 61), np.float32)
    img[30, 30] = 1.0
    out = apply_psf(img, 2.0).astype(np.float64)
    r, c = np.indices(out.shape)
    assert out.sum() == pytest.approx(1.0, rel=1e-4)
    assert math.sqrt((out * (c - 30) ** 2).sum()) == pytest.approx(2.0, rel=0.02)
    assert apply_psf(img, 0.0) is img


def test_pyramid_levels_are_block_means_with_odd_edges_repeated() -> None:
    a = np.random.default_rng(5).random((37, 20)).astype(np.float32)
    levels = build_pyramid(a)
    assert [lv.shape for lv in levels] == [(37, 20), (19, 10), (10, 5), (5, 3)]
    np.testing.assert_allclose(levels[1][:18], a[:36].reshape(18, 2, 10, 2).mean(axis=(1, 3)), atol=1e-6)
    np.testing.assert_allclose(levels[1][18], a[36].reshape(10, 2).mean(axis=1), atol=1e-6)
    np.testing.assert_allclose(levels[2][:9, :5], a[:36].reshape(9, 4, 5, 4).mean(axis=(1, 3)), atol=1e-6)


def test_radiance_map_refuses_mismatched_or_integer_radiance() -> None:
    surface = Surface(np.zeros((10, 10), np.float32), np.ones((10, 10), np.float32), 1.0)
    with pytest.raises(InputError, match="differs"):
        RadianceMap.build(surface, np.zeros((10, 11), np.float32))
    with pytest.raises(InputError, match="float"):
        RadianceMap.build(surface, np.zeros((10, 10), np.uint8))


def test_the_noise_table_is_scipys_inverse_normal_cdf_to_the_bit() -> None:
    """The table computed without scipy is scipy.special.ndtri's at every bin centre, as float32: every
    scan's noise, and so every landing, is the same as when the table came from scipy."""
    from scipy.special import ndtri

    from sim_bridge.camera.sensor import normal_table

    table = normal_table()
    expected = ndtri((np.arange(65536, dtype=np.float64) + 0.5) / 65536.0).astype(np.float32)
    assert table.dtype == np.float32 and table.shape == (65536,)
    assert int(np.count_nonzero(table != expected)) == 0
    assert np.array_equal(table, -table[::-1])  # symmetric, as the bin centres are
    assert not table.flags.writeable
