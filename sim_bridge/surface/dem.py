"""Real elevation models from files: .npy, .npz and GeoTIFF.

Arrays in .npy and .npz files are in the surface's grid order: [i, j] with i
along north (row 0 is the southern edge) and j along east, heights in metres
up positive. A .npz holds `heights` and `spacing_m`, and may hold `albedo`.
A GeoTIFF (read with rasterio where it is installed, else as a plain TIFF
raster with the spacing given) has row 0 at the northern edge, so its rows
are flipped. Missing samples (NaN, or the GeoTIFF's nodata value) are filled
from the nearest valid sample and counted in `meta["filled_samples"]`.
"""

from __future__ import annotations

import logging
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sim_bridge.errors import SurfaceError
from sim_bridge.surface.model import Surface

log = logging.getLogger(__name__)


def _fill_missing(h: npt.NDArray[np.float32], where: str) -> tuple[npt.NDArray[np.float32], int]:
    bad = ~np.isfinite(h)
    count = int(np.count_nonzero(bad))
    if count == 0:
        return h, 0
    if count == h.size:
        raise SurfaceError(f"{where}: no valid height in the file")
    from scipy import ndimage

    idx = ndimage.distance_transform_edt(bad, return_distances=False, return_indices=True)
    return h[tuple(idx)].astype(np.float32), count


def _check_heights(arr: Any, where: str) -> npt.NDArray[np.float32]:
    a = np.asarray(arr)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise SurfaceError(f"{where}: heights must be a 2-D array, got shape {a.shape}")
    if min(a.shape) < 2:
        raise SurfaceError(f"{where}: heights of shape {a.shape} are too small (need 2 x 2 or more)")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise SurfaceError(f"{where}: heights must be numbers, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float32)


def _check_spacing(value: Any, where: str) -> float:
    try:
        s = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError):
        raise SurfaceError(f"{where}: spacing {value!r} is not a number") from None
    if not (math.isfinite(s) and s > 0):
        raise SurfaceError(f"{where}: spacing must be a positive number of metres, got {s}")
    return s


def _read_geotiff(path: Path, spacing_m: float | None) -> tuple[npt.NDArray[np.float32], float, dict[str, Any]]:
    where = str(path)
    try:
        import rasterio
    except ImportError:
        rasterio = None
    if rasterio is not None:
        try:
            with rasterio.open(path) as ds:
                band = ds.read(1, masked=True)
                h = np.ma.filled(band.astype(np.float32), np.nan)
                tr = ds.transform
                sx, sy = abs(float(tr.a)), abs(float(tr.e))
                crs = str(ds.crs) if ds.crs else None
        except Exception as exc:  # rasterio raises its own family
            raise SurfaceError(f"{where}: cannot read as GeoTIFF: {exc}") from None
        if spacing_m is None:
            if not math.isclose(sx, sy, rel_tol=1e-3):
                raise SurfaceError(f"{where}: pixels are not square ({sx} x {sy}); give spacing_m to resample")
            spacing_m = sx
        return np.flipud(h).copy(), spacing_m, {"crs": crs, "reader": "rasterio"}
    if spacing_m is None:
        raise SurfaceError(f"{where}: rasterio is not installed, so the GeoTIFF's spacing cannot be read; "
                           "give spacing_m")
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SurfaceError(f"{where}: cannot read as a TIFF raster")
    return np.flipud(np.asarray(img)).astype(np.float32), spacing_m, {"reader": "opencv"}


def load_dem(path: str | Path, spacing_m: float | None = None) -> Surface:
    """A surface from an elevation model file; `spacing_m` overrides (or, for .npy, supplies) the spacing."""
    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise SurfaceError(f"{where}: no such file" if not p.exists() else f"{where}: not a file")
    if spacing_m is not None:
        spacing_m = _check_spacing(spacing_m, where)
    suffix = p.suffix.lower()
    albedo: npt.NDArray[np.float32] | None = None
    meta: dict[str, Any] = {"dem_path": str(p)}
    try:
        if suffix == ".npy":
            h = _check_heights(np.load(p, allow_pickle=False), where)
            if spacing_m is None:
                raise SurfaceError(f"{where}: a .npy file holds no spacing; give spacing_m")
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                if "heights" not in z.files:
                    raise SurfaceError(f"{where}: no 'heights' array (has: {', '.join(z.files) or 'nothing'})")
                h = _check_heights(z["heights"], where)
                if spacing_m is None:
                    if "spacing_m" not in z.files:
                        raise SurfaceError(f"{where}: no 'spacing_m' array and no spacing_m given")
                    spacing_m = _check_spacing(z["spacing_m"], where)
                if "albedo" in z.files:
                    albedo = _check_heights(z["albedo"], where + " (albedo)")
                    if albedo.shape != h.shape:
                        raise SurfaceError(f"{where}: albedo shape {albedo.shape} != heights shape {h.shape}")
                    albedo = np.clip(albedo, 0.0, 1.0)
                    meta["albedo_from_file"] = True
        elif suffix in (".tif", ".tiff"):
            h, spacing_m, extra = _read_geotiff(p, spacing_m)
            h = _check_heights(h, where)
            meta.update(extra)
        else:
            raise SurfaceError(f"{where}: unknown elevation model format {suffix or '(none)'} "
                               "(use .npy, .npz, .tif)")
    except SurfaceError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise SurfaceError(f"{where}: cannot read: {exc}") from None
    assert spacing_m is not None
    h, filled = _fill_missing(h, where)
    meta["filled_samples"] = filled
    if filled:
        log.warning("%s: filled %d missing samples from their nearest neighbours", where, filled)
    if albedo is None:
        albedo = np.full(h.shape, 0.8, dtype=np.float32)
    size = ((h.shape[0] - 1) * spacing_m, (h.shape[1] - 1) * spacing_m)
    return Surface(h, albedo.astype(np.float32), float(spacing_m), (-size[0] / 2, -size[1] / 2), {}, meta)
