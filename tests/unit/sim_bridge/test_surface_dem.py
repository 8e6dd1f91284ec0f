"""Elevation models from files: .npy with a spacing, .npz, TIFF; unreadable files name themselves and why."""

import importlib.util

import cv2
import numpy as np
import pytest

from sim_bridge.errors import SurfaceError
from sim_bridge.surface.dem import load_dem
from sim_bridge.surface.presets import build_surface


def _heights(n: int = 40, m: int = 30) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(0, 1, (n, m)).astype(np.float32)


def test_npy_with_spacing(tmp_path) -> None:
    h = _heights()
    np.save(tmp_path / "a.npy", h)
    s = load_dem(tmp_path / "a.npy", 0.5)
    assert np.array_equal(s.heights_m, h) and s.spacing_m == 0.5
    assert s.size_m == (19.5, 14.5) and s.center_ne_m == (0.0, 0.0)


def test_npy_needs_a_spacing(tmp_path) -> None:
    np.save(tmp_path / "a.npy", _heights())
    with pytest.raises(SurfaceError, match=r"a\.npy: a \.npy file holds no spacing"):
        load_dem(tmp_path / "a.npy")


def test_npz_with_heights_spacing_and_albedo(tmp_path) -> None:
    h = _heights()
    alb = np.full(h.shape, 0.3, np.float32)
    np.savez(tmp_path / "b.npz", heights=h, spacing_m=2.0, albedo=alb)
    s = load_dem(tmp_path / "b.npz")
    assert s.spacing_m == 2.0 and np.array_equal(s.albedo, alb) and np.array_equal(s.heights_m, h)
    assert load_dem(tmp_path / "b.npz", 1.0).spacing_m == 1.0  # the argument wins


def test_npz_without_heights(tmp_path) -> None:
    np.savez(tmp_path / "c.npz", z=_heights(), spacing_m=1.0)
    with pytest.raises(SurfaceError, match=r"c\.npz: no 'heights' array \(has: z"):
        load_dem(tmp_path / "c.npz")


@pytest.mark.parametrize(("name", "content", "why"), [
    ("bad.npy", b"this is not numpy", "cannot read"),
    ("bad.npz", b"PK\x03\x04 broken zip", "cannot read"),
    ("bad.xyz", b"1 2 3", "unknown elevation model format"),
])
def test_unreadable_files_name_the_file_and_why(tmp_path, name: str, content: bytes, why: str) -> None:
    (tmp_path / name).write_bytes(content)
    with pytest.raises(SurfaceError, match=rf"{name.replace('.', chr(92) + '.')}: {why}"):
        load_dem(tmp_path / name, 1.0)


def test_missing_file_and_wrong_shapes(tmp_path) -> None:
    with pytest.raises(SurfaceError, match="no such file"):
        load_dem(tmp_path / "none.npy", 1.0)
    np.save(tmp_path / "v.npy", np.zeros(10))
    with pytest.raises(SurfaceError, match="2-D"):
        load_dem(tmp_path / "v.npy", 1.0)
    np.save(tmp_path / "z.npy", np.zeros((4, 4)))
    with pytest.raises(SurfaceError, match="spacing must be a positive"):
        load_dem(tmp_path / "z.npy", -1.0)


def test_missing_samples_are_filled_and_counted(tmp_path) -> None:
    h = np.ones((10, 10), np.float32)
    h[3, 4] = np.nan
    h[7, 7] = np.inf
    np.save(tmp_path / "n.npy", h)
    s = load_dem(tmp_path / "n.npy", 1.0)
    assert np.all(s.heights_m == 1.0) and s.meta["filled_samples"] == 2


@pytest.mark.skipif(importlib.util.find_spec("rasterio") is not None, reason="rasterio reads GeoTIFFs itself")
def test_tiff_without_rasterio_needs_a_spacing_and_is_flipped_north_up(tmp_path) -> None:
    h = _heights()
    assert cv2.imwrite(str(tmp_path / "t.tif"), h[::-1].copy())  # row 0 of the file is the north edge
    s = load_dem(tmp_path / "t.tif", 1.5)
    assert np.array_equal(s.heights_m, h)
    with pytest.raises(SurfaceError, match="rasterio is not installed"):
        load_dem(tmp_path / "t.tif")


def test_dem_preset_centres_and_scales(tmp_path) -> None:
    h = _heights()
    np.save(tmp_path / "d.npy", h)
    s = build_surface("dem", 0, {"path": str(tmp_path / "d.npy"), "spacing_m": 0.25, "height_scale": 2.0})
    assert np.allclose(s.heights_m, 2 * h) and s.spacing_m == 0.25
    assert s.center_ne_m == (0.0, 0.0) and s.meta["preset"] == "dem"
    assert np.all(s.albedo == 0.8)
