"""Real elevation models from files: .npy, .npz and GeoTIFF.

Arrays in .npy and .npz files are in the surface's grid order: [i, j] with i
along north (row 0 is the southern edge) and j along east, heights in metres
up positive. A .npz holds `heights` and `spacing_m`, and may hold `albedo`.
A GeoTIFF (read with rasterio where it is installed, else as a plain TIFF
raster with the spacing given) has row 0 at the northern edge, so its rows
are flipped. Missing samples (NaN, or the GeoTIFF's nodata value) are filled
from the nearest valid sample and counted in `meta["filled_samples"]`.

A path of the form `synthetic:hills[,key=value...]` is no file: it names an
elevation model generated here from a seed (`HillsParams`, `synthetic_hills`;
`synthetic:tilted`, `TiltedParams`, is a tilted plane beside level ground),
so a scenario can fly an elevation model with slopes across the lander's
limit that any checkout rebuilds bit for bit, without a download.
"""

from __future__ import annotations

import logging
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.errors import ParamError
from avgs_fsw.params import param, to_mapping, with_overrides
from sim_bridge.errors import SurfaceError
from sim_bridge.surface.features import Canvas, Mound, golombek_diameters, smooth_noise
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
    if str(path).startswith(SYNTHETIC_PREFIX):
        return synthetic_dem(str(path), spacing_m)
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


# ---------------------------------------------------------------- synthetic elevation models

SYNTHETIC_PREFIX = "synthetic:"


def _check_size(size_m: float, spacing_m: float) -> None:
    """ParamError if a synthetic model of `size_m` at `spacing_m` holds more than 80 M samples."""
    n = int(round(size_m / spacing_m)) + 1
    if n * n > 80_000_000:
        raise ParamError(f"size_m {size_m} m at spacing_m {spacing_m} m: {n} x {n} samples, more than 80 M")


def _albedo_field(shape: tuple[int, int], spacing_m: float, mean: float, variation: float, scale_m: float,
                  rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """A synthetic model's albedo: `mean` with a correlated relative variation (rms `variation` over
    `scale_m`), clipped to 0..1; uniform when `variation` is 0."""
    if variation <= 0:
        return np.full(shape, mean, dtype=np.float32)
    albedo = smooth_noise(shape, spacing_m, scale_m, rng)
    albedo *= np.float32(mean * variation)
    albedo += np.float32(mean)
    np.clip(albedo, 0.0, 1.0, out=albedo)
    return albedo


@dataclass(frozen=True, slots=True)
class HillsParams:
    """A synthetic elevation model: rolling plains, rock-free hills with flanks across the slope limit, rocks.

    The hills are elliptical Gaussian mounds, each one's steepest flank drawn
    uniformly between the two slope bounds (a round mound of height h and
    size D is steepest at 0.858 h / (D / 4), at a quarter of D from its top).
    They are mantled (fine material: no rocks where a hill stands more than
    `mantle_m`), so their flanks are as smooth as their tops and an image's
    texture cannot tell a flank from level ground. The plains carry rocks from
    the Golombek law in patches (abundance `rock_abundance` times a smooth
    field clipped to 0..1), with rock-free ground between them.
    """

    seed: int = param(1, min=0, max=2**63 - 1, doc="the model's seed")
    size_m: float = param(700.0, unit="m", min=50.0, max=5000.0, doc="side of the square model")
    spacing_m: float = param(0.25, unit="m", min=0.05, max=10.0, doc="grid spacing")
    hill_count: int = param(32, min=0, max=10000, doc="hills")
    hill_min_diameter_m: float = param(70.0, unit="m", min=2.0, max=5000.0, doc="smallest hill (along its axis)")
    hill_max_diameter_m: float = param(220.0, unit="m", min=2.0, max=5000.0, doc="largest hill")
    hill_min_slope_deg: float = param(5.0, unit="deg", min=0.1, max=60.0, doc="gentlest steepest flank")
    hill_max_slope_deg: float = param(20.0, unit="deg", min=0.1, max=60.0, doc="steepest steepest flank")
    mantle_m: float = param(0.3, unit="m", min=0.0, max=100.0, doc="no rocks where a hill stands higher than this")
    undulation_rms_m: float = param(0.8, unit="m", min=0.0, max=100.0, doc="rolling relief of the plains")
    undulation_scale_m: float = param(200.0, unit="m", min=1.0, max=10000.0, doc="its correlation length")
    rock_abundance: float = param(0.2, min=0.05, max=0.4, doc="Golombek k of the rockiest plains")
    rock_patch_scale_m: float = param(60.0, unit="m", min=1.0, max=10000.0,
                                      doc="correlation length of the rock patches")
    rock_min_diameter_m: float = param(0.25, unit="m", min=0.01, max=10.0, doc="smallest rock drawn")
    rock_max_diameter_m: float = param(3.0, unit="m", min=0.05, max=20.0, doc="largest rock drawn")
    rock_height_ratio: float = param(0.5, min=0.05, max=1.0, doc="rock height / diameter")
    granularity_rms_m: float = param(0.02, unit="m", min=0.0, max=1.0, doc="fine height noise")
    granularity_scale_m: float = param(0.6, unit="m", min=0.01, max=100.0, doc="its correlation length")
    albedo: float = param(0.8, min=0.0, max=1.0, doc="mean albedo")
    albedo_variation: float = param(0.05, min=0.0, max=1.0, doc="rms of the albedo, relative to its mean")
    albedo_scale_m: float = param(50.0, unit="m", min=0.1, max=10000.0, doc="its correlation length")

    def __post_init__(self) -> None:
        if self.hill_min_diameter_m > self.hill_max_diameter_m:
            raise ParamError("hill_min_diameter_m must not exceed hill_max_diameter_m")
        if self.hill_min_slope_deg > self.hill_max_slope_deg:
            raise ParamError("hill_min_slope_deg must not exceed hill_max_slope_deg")
        if self.rock_min_diameter_m >= self.rock_max_diameter_m:
            raise ParamError("rock_min_diameter_m must be below rock_max_diameter_m")
        _check_size(self.size_m, self.spacing_m)


_HILL_STREAMS = ("hills", "undulation", "patches", "rocks", "granularity", "albedo")


def synthetic_hills(p: HillsParams) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], dict[str, Any]]:
    """Heights and albedo (grid order, centred on the origin) of `HillsParams`, and what was placed."""
    g = dict(zip(_HILL_STREAMS, (np.random.default_rng(k) for k in
                                 np.random.SeedSequence(p.seed).spawn(len(_HILL_STREAMS))), strict=True))
    n = int(round(p.size_m / p.spacing_m)) + 1
    o = -(n - 1) * p.spacing_m / 2
    shape = (n, n)
    canvas = Canvas(shape, p.spacing_m, (o, o))
    half = (n - 1) * p.spacing_m / 2
    rng = g["hills"]
    slopes: list[float] = []
    for _ in range(p.hill_count):
        d = float(rng.uniform(p.hill_min_diameter_m, p.hill_max_diameter_m))
        w = d * float(rng.uniform(0.6, 1.0))
        steep = float(rng.uniform(p.hill_min_slope_deg, p.hill_max_slope_deg))
        # steepest flank across the narrow axis: 0.858 h / (w / 4)
        h = math.tan(math.radians(steep)) * (w / 4) / (math.sqrt(2.0) * math.exp(-0.5))
        at = rng.uniform(-half, half, 2)
        canvas.add(Mound(float(at[0]), float(at[1]), d, h, w, float(rng.uniform(0.0, 180.0)), kind="hill"))
        slopes.append(steep)
    hills = canvas.take_ground()
    ground = hills.copy()
    if p.undulation_rms_m > 0:
        ground += smooth_noise(shape, p.spacing_m, p.undulation_scale_m, g["undulation"]) * np.float32(
            p.undulation_rms_m)
    if p.granularity_rms_m > 0:
        ground += smooth_noise(shape, p.spacing_m, p.granularity_scale_m, g["granularity"]) * np.float32(
            p.granularity_rms_m)
    # rocks: drawn at the peak abundance, kept where the local abundance (patches, none on the hills) allows
    cover = np.clip(0.5 + 0.5 * smooth_noise(shape, p.spacing_m, p.rock_patch_scale_m, g["patches"]), 0.0, 1.0)
    cover[hills > np.float32(p.mantle_m)] = 0.0
    rng = g["rocks"]
    dia = golombek_diameters(p.rock_abundance, p.rock_min_diameter_m, p.rock_max_diameter_m,
                             float((n - 1) * p.spacing_m) ** 2, rng)
    rn, re = rng.uniform(-half, half, (2, dia.size))
    keep_u = rng.random(dia.size)
    ii = np.clip(np.rint((rn - o) / p.spacing_m).astype(np.int64), 0, n - 1)
    jj = np.clip(np.rint((re - o) / p.spacing_m).astype(np.int64), 0, n - 1)
    keep = keep_u < cover[ii, jj]
    canvas.place_body_arrays(ground, rn[keep], re[keep], dia[keep], p.rock_height_ratio * dia[keep], sphere=False)
    albedo = _albedo_field(shape, p.spacing_m, p.albedo, p.albedo_variation, p.albedo_scale_m, g["albedo"])
    info = {"hill": p.hill_count, "rock": int(np.count_nonzero(keep)),
            "hills_over_limit": int(sum(1 for x in slopes if x > 10.0))}
    return np.ascontiguousarray(ground, dtype=np.float32), albedo.astype(np.float32), info


@dataclass(frozen=True, slots=True)
class TiltedParams:
    """A synthetic model for the slope test: a smooth tilted plane beside smooth level ground.

    West of `edge_east_m` (east coordinate below it) a plane tilted by
    `tilt_deg` falls toward the west (`facing` west: it faces a sun in the
    west) or rises toward it (`facing` east), over `width_m` or to the model's
    edge; the rest is level, at the heights the plane reaches at its edges. Both carry
    the same fine granularity and albedo, and no rocks: texture cannot tell
    them apart, and a plane facing a low sun is brighter, so it reads the
    smoother. Only the slope (above a 10 deg limit) makes the plane unsafe.
    """

    seed: int = param(1, min=0, max=2**63 - 1, doc="the model's seed (granularity and albedo)")
    size_m: float = param(600.0, unit="m", min=50.0, max=5000.0, doc="side of the square model")
    spacing_m: float = param(0.25, unit="m", min=0.05, max=10.0, doc="grid spacing")
    tilt_deg: float = param(15.0, unit="deg", min=0.0, max=60.0, doc="the plane's slope")
    facing: str = param("west", choices=("west", "east"),
                        doc="where the plane's normal leans: west (downhill to the west, facing a sun in "
                            "the west, as the shipped scenarios have it) or east")
    edge_east_m: float = param(0.0, unit="m", min=-5000.0, max=5000.0,
                               doc="where the plane meets the level ground (east coordinate)")
    width_m: float = param(0.0, unit="m", min=0.0, max=5000.0,
                           doc="the plane's width west of the edge, level ground beyond it again at the "
                               "height the plane reaches there (0: the plane runs to the model's edge)")
    granularity_rms_m: float = param(0.01, unit="m", min=0.0, max=1.0, doc="fine height noise")
    granularity_scale_m: float = param(0.6, unit="m", min=0.01, max=100.0, doc="its correlation length")
    albedo: float = param(0.8, min=0.0, max=1.0, doc="mean albedo")
    albedo_variation: float = param(0.03, min=0.0, max=1.0, doc="rms of the albedo, relative to its mean")
    albedo_scale_m: float = param(50.0, unit="m", min=0.1, max=10000.0, doc="its correlation length")

    def __post_init__(self) -> None:
        _check_size(self.size_m, self.spacing_m)


def synthetic_tilted(p: TiltedParams) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], dict[str, Any]]:
    """Heights and albedo (grid order, centred on the origin) of `TiltedParams`."""
    g_gran, g_albedo = (np.random.default_rng(k) for k in np.random.SeedSequence(p.seed).spawn(2))
    n = int(round(p.size_m / p.spacing_m)) + 1
    o = -(n - 1) * p.spacing_m / 2
    x = o + np.arange(n) * p.spacing_m
    _, east = np.meshgrid(x, x, indexing="ij")
    grade = math.tan(math.radians(p.tilt_deg)) * (1.0 if p.facing == "west" else -1.0)
    west = p.edge_east_m - p.width_m if p.width_m > 0 else -math.inf
    on_plane = (east < p.edge_east_m) & (east >= west)
    ground = (grade * (np.clip(east, west, None) - p.edge_east_m) * (east < p.edge_east_m)).astype(np.float32)
    if p.granularity_rms_m > 0:
        ground += smooth_noise((n, n), p.spacing_m, p.granularity_scale_m, g_gran) * np.float32(p.granularity_rms_m)
    albedo = _albedo_field((n, n), p.spacing_m, p.albedo, p.albedo_variation, p.albedo_scale_m, g_albedo)
    info = {"plane_fraction": float(np.count_nonzero(on_plane)) / on_plane.size}
    return np.ascontiguousarray(ground, dtype=np.float32), albedo.astype(np.float32), info


_SYNTHETIC = {"hills": (HillsParams, synthetic_hills), "tilted": (TiltedParams, synthetic_tilted)}


def synthetic_dem(spec: str, spacing_m: float | None = None) -> Surface:
    """The elevation model a `synthetic:NAME[,key=value...]` path names (`spacing_m` overrides the spec's)."""
    body = spec[len(SYNTHETIC_PREFIX):] if spec.startswith(SYNTHETIC_PREFIX) else spec
    name, *items = [x.strip() for x in body.split(",")]
    if name not in _SYNTHETIC:
        raise SurfaceError(f"{spec}: unknown synthetic elevation model {name!r} (known: {', '.join(_SYNTHETIC)})")
    cls, build = _SYNTHETIC[name]
    try:
        params = with_overrides(cls(), [x for x in items if x], where=spec)
        if spacing_m is not None:
            params = with_overrides(params, {"spacing_m": _check_spacing(spacing_m, spec)}, where=spec)
    except ParamError as exc:
        raise SurfaceError(str(exc)) from None
    heights, albedo, counts = build(params)
    size = (heights.shape[0] - 1) * params.spacing_m
    meta = {"dem_path": spec, "synthetic": name, "synthetic_params": to_mapping(params), "filled_samples": 0,
            "albedo_from_file": True}
    log.info("%s: generated %d x %d at %.3g m", spec, *heights.shape, params.spacing_m)
    return Surface(heights, albedo, float(params.spacing_m), (-size / 2, -size / 2), counts, meta)
