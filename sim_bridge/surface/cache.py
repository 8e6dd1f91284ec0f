"""A disk cache of built surfaces and their shading, so repeated runs start fast.

A surface is keyed by its preset, its checked parameters and its seed (and a
format number bumped whenever generation changes); its radiance also by the
sun. Entries live under `$AVGS_CACHE_DIR` (default `~/.cache/avgs`), are
written to a temporary name and renamed, so a crash never leaves half an
entry, and are loaded memory-mapped. `AVGS_CACHE_DIR=off` turns the cache off.

The cache is bounded: it holds at most `$AVGS_CACHE_MAX_GB` (default 10) and
never writes the disk below `$AVGS_CACHE_MIN_FREE_GB` free (default 2). To
make room for a new entry the least recently used ones are removed (a
campaign with a surface per run would otherwise keep a 112 MB entry per
run); an entry that still does not fit is not cached, and the surface is
used all the same.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.params import to_mapping
from sim_bridge.errors import SurfaceError
from sim_bridge.surface.model import Surface
from sim_bridge.surface.presets import build_from_params
from sim_bridge.surface.shading import Sun, shade

log = logging.getLogger(__name__)

#: Bump when surface generation or shading changes, so old entries are not reused.
FORMAT = 1


def cache_dir() -> Path | None:
    """Where entries live, or None when the cache is off."""
    env = os.environ.get("AVGS_CACHE_DIR")
    if env is not None and env.strip().lower() in ("off", "0", "none", ""):
        return None
    return Path(env) if env else Path.home() / ".cache" / "avgs"


DEFAULT_MAX_GB = 10.0
DEFAULT_MIN_FREE_GB = 2.0
_GB = 1e9


def _gb_setting(name: str, default: float) -> float:
    raw = os.environ.get(name)
    if raw is None or not raw.strip():
        return default
    try:
        value = float(raw)
    except ValueError:
        raise SurfaceError(f"{name}={raw!r}: not a number of gigabytes") from None
    if not value >= 0.0:
        raise SurfaceError(f"{name}={raw!r}: must be zero or more gigabytes")
    return value


def cache_limits() -> tuple[int, int]:
    """(largest size of the cache, least free space to leave on its disk), in bytes."""
    return (int(_gb_setting("AVGS_CACHE_MAX_GB", DEFAULT_MAX_GB) * _GB),
            int(_gb_setting("AVGS_CACHE_MIN_FREE_GB", DEFAULT_MIN_FREE_GB) * _GB))


def _entry_size(d: Path) -> int:
    total = 0
    with contextlib.suppress(OSError):
        for f in d.iterdir():
            with contextlib.suppress(OSError):
                total += f.stat().st_size
    return total


def _last_used(d: Path) -> float:
    for p in (d / "surface.json", d):
        with contextlib.suppress(OSError):
            return p.stat().st_mtime
    return 0.0


def _mark_used(d: Path) -> None:
    with contextlib.suppress(OSError):
        os.utime(d / "surface.json")


def _make_room(entry: Path, nbytes: int) -> bool:
    """Remove least recently used entries (never `entry`) until `nbytes` more fit; False if they cannot."""
    max_bytes, min_free = cache_limits()
    surfaces = entry.parent
    try:
        others = [d for d in surfaces.iterdir() if d.is_dir() and d.name != entry.name]
        free = shutil.disk_usage(surfaces).free
    except OSError:
        return False
    sizes = {d: _entry_size(d) for d in others}
    used = sum(sizes.values()) + _entry_size(entry)
    for d in sorted(others, key=_last_used):
        if used + nbytes <= max_bytes and free - nbytes >= min_free:
            break
        shutil.rmtree(d, ignore_errors=True)
        log.info("surface cache: removed %s (least recently used) to make room", d)
        used -= sizes[d]
        free += sizes[d]
    if used + nbytes <= max_bytes and free - nbytes >= min_free:
        return True
    log.warning("surface cache at %s: no room for %.0f MB within AVGS_CACHE_MAX_GB=%.3g and "
                "AVGS_CACHE_MIN_FREE_GB=%.3g: not cached", surfaces, nbytes / 1e6, max_bytes / _GB,
                min_free / _GB)
    return False


def surface_key(preset: str, params: Any, seed: int) -> str:
    blob = json.dumps({"format": FORMAT, "preset": preset, "params": to_mapping(params), "seed": int(seed)},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _save_npy(path: Path, arr: npt.NDArray[Any]) -> bool:
    """Write `arr` to `path` atomically once the cache has room for it; False if it has none."""
    if not _make_room(path.parent, int(arr.nbytes) + 4096):
        return False
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, arr)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return True


def cached_surface(preset: str, params: Any, seed: int) -> Surface:
    """The surface for (preset, params, seed), built once and then read from the cache."""
    root = cache_dir()
    if root is None:
        return build_from_params(preset, params, seed)
    d = root / "surfaces" / surface_key(preset, params, seed)
    meta_path = d / "surface.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
            heights = np.load(d / "heights.npy", mmap_mode="r")
            albedo = np.load(d / "albedo.npy", mmap_mode="r")
            _mark_used(d)
            return Surface(heights, albedo, float(meta["spacing_m"]), tuple(meta["origin_ne_m"]),
                           meta["feature_counts"], meta["meta"])
        except (OSError, ValueError, KeyError) as exc:
            log.warning("surface cache entry %s unreadable (%s): rebuilding", d, exc)
    surface = build_from_params(preset, params, seed)
    try:
        d.mkdir(parents=True, exist_ok=True)
        if not (_save_npy(d / "heights.npy", np.asarray(surface.heights_m, dtype=np.float32))
                and _save_npy(d / "albedo.npy", np.asarray(surface.albedo, dtype=np.float32))):
            shutil.rmtree(d, ignore_errors=True)
            return surface
        meta = {"preset": preset, "seed": int(seed), "spacing_m": surface.spacing_m,
                "origin_ne_m": list(surface.origin_ne_m), "feature_counts": dict(surface.feature_counts),
                "meta": json.loads(json.dumps(dict(surface.meta), default=str))}
        tmp = meta_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(meta))
        tmp.replace(meta_path)
    except OSError as exc:
        log.warning("cannot write the surface cache at %s: %s", d, exc)
    return surface


def cached_radiance(surface: Surface, preset: str, params: Any, seed: int, sun: Sun) -> npt.NDArray[np.float32]:
    """The shading of a cached surface under `sun`, computed once."""
    root = cache_dir()
    if root is None:
        return shade(surface, sun)
    d = root / "surfaces" / surface_key(preset, params, seed)
    path = d / f"radiance_el{sun.elevation_deg:.6g}_az{sun.azimuth_deg:.6g}.npy"
    if path.is_file():
        try:
            arr = np.load(path, mmap_mode="r")
            if arr.shape == surface.shape:
                return arr  # type: ignore[no-any-return]
        except (OSError, ValueError) as exc:
            log.warning("radiance cache entry %s unreadable (%s): recomputing", path, exc)
    rad = shade(surface, sun)
    try:
        d.mkdir(parents=True, exist_ok=True)
        _save_npy(path, rad)
    except OSError as exc:
        log.warning("cannot write the radiance cache at %s: %s", path, exc)
    return rad


def cached_unsafe(surface: Surface, preset: str, params: Any, seed: int,
                  hazard: Any) -> npt.NDArray[np.bool_]:
    """The hazard map's unsafe mask of a cached surface for `hazard` (HazardParams), computed once."""
    from sim_bridge.surface.hazard import hazard_map

    root = cache_dir()
    if root is None:
        return hazard_map(surface, hazard).unsafe
    d = root / "surfaces" / surface_key(preset, params, seed)
    hkey = hashlib.sha256(json.dumps(to_mapping(hazard), sort_keys=True).encode()).hexdigest()[:12]
    path = d / f"unsafe_{hkey}.npy"
    if path.is_file():
        try:
            arr = np.load(path, mmap_mode="r")
            if arr.shape == surface.shape:
                return arr  # type: ignore[no-any-return]
        except (OSError, ValueError) as exc:
            log.warning("hazard cache entry %s unreadable (%s): recomputing", path, exc)
    unsafe = hazard_map(surface, hazard).unsafe
    try:
        d.mkdir(parents=True, exist_ok=True)
        _save_npy(path, unsafe)
    except OSError as exc:
        log.warning("cannot write the hazard cache at %s: %s", path, exc)
    return unsafe
