"""The surface cache: entries reused, and the cache kept within its size and the disk's free space."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.errors import SurfaceError
from sim_bridge.surface.cache import cache_limits, cached_radiance, cached_surface, surface_key
from sim_bridge.surface.presets import build_from_params, preset_params
from sim_bridge.surface.shading import Sun

PRESET = "paper-classic"  # 500 x 500: 1 MB an array, 2 MB an entry


def _entries(root: Path) -> set[str]:
    return {d.name for d in (root / "surfaces").iterdir() if d.is_dir()}


def _key(seed: int) -> str:
    return surface_key(PRESET, preset_params(PRESET), seed)


@pytest.fixture()
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("AVGS_CACHE_MIN_FREE_GB", "0")
    monkeypatch.delenv("AVGS_CACHE_MAX_GB", raising=False)
    return tmp_path


def test_an_entry_is_written_once_and_read_back_the_same(cache: Path) -> None:
    params = preset_params(PRESET)
    built = cached_surface(PRESET, params, 3)
    assert _entries(cache) == {_key(3)}
    again = cached_surface(PRESET, params, 3)
    assert isinstance(again.heights_m, np.memmap)  # read from the cache, not built again
    np.testing.assert_array_equal(np.asarray(again.heights_m), np.asarray(built.heights_m))
    np.testing.assert_array_equal(np.asarray(again.albedo), np.asarray(built.albedo))


def test_the_least_recently_used_entries_make_room(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # room for two entries of 2 MB, not three
    monkeypatch.setenv("AVGS_CACHE_MAX_GB", str(4.5e-3))
    params = preset_params(PRESET)
    cached_surface(PRESET, params, 1)
    cached_surface(PRESET, params, 2)
    assert _entries(cache) == {_key(1), _key(2)}
    old = (cache / "surfaces" / _key(1) / "surface.json").stat().st_mtime - 100.0
    os.utime(cache / "surfaces" / _key(2) / "surface.json", (old - 100.0, old - 100.0))
    os.utime(cache / "surfaces" / _key(1) / "surface.json", (old, old))
    cached_surface(PRESET, params, 1)  # used again: now the more recent of the two
    cached_surface(PRESET, params, 3)
    assert _entries(cache) == {_key(1), _key(3)}
    total = sum(f.stat().st_size for f in (cache / "surfaces").rglob("*") if f.is_file())
    assert total <= 4.5e6


def test_an_entry_that_cannot_fit_is_not_cached_and_the_surface_is_still_given(
        cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_MIN_FREE_GB", "1e9")  # more free space than any disk has
    params = preset_params(PRESET)
    surface = cached_surface(PRESET, params, 4)
    np.testing.assert_array_equal(np.asarray(surface.heights_m),
                                  np.asarray(build_from_params(PRESET, params, 4).heights_m))
    rad = cached_radiance(surface, PRESET, params, 4, Sun(elevation_deg=30.0, azimuth_deg=270.0))
    assert rad.shape == surface.shape
    assert not (cache / "surfaces").exists() or not any((cache / "surfaces").rglob("*.npy"))


@pytest.mark.parametrize(("name", "value"), [("AVGS_CACHE_MAX_GB", "lots"), ("AVGS_CACHE_MIN_FREE_GB", "-1")])
def test_a_bad_limit_is_refused_naming_the_variable(cache: Path, monkeypatch: pytest.MonkeyPatch,
                                                     name: str, value: str) -> None:
    monkeypatch.setenv(name, value)
    with pytest.raises(SurfaceError, match=name):
        cache_limits()
