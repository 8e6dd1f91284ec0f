"""Named surfaces built from a seed: the paper's reference surfaces, a laboratory-like model, rock fields, DEMs.

`build_surface(preset, seed, overrides)` is the one entry point. Every preset
has a frozen parameter dataclass in `PRESETS`; overrides are checked against
it (unknown keys, wrong types and out-of-range values raise ParamError naming
the key). All surfaces are centred on the local NED origin. Each kind of
feature draws from its own random stream spawned from the seed, so the same
seed gives the same surface bit for bit, and changing, say, the rock count
does not move the craters.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.params import param, to_mapping, with_overrides
from sim_bridge.errors import SurfaceError
from sim_bridge.surface.features import (
    BedformField,
    Boulder,
    Canvas,
    Channel,
    Cone,
    Crater,
    Mound,
    Rill,
    Rock,
    golombek_diameters,
    smooth_noise,
    trask_diameters,
)
from sim_bridge.surface.model import Surface

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]

#: Largest grid a preset may build (samples), to keep memory in bounds (~0.3 GB per float32 array).
MAX_CELLS = 80_000_000

def _sun_elevation(default: float = 30.0, doc: str = "sun elevation above the horizon") -> Any:
    return param(default, unit="deg", min=1.0, max=90.0, doc=doc)


def _sun_azimuth(default: float = 270.0) -> Any:
    return param(default, unit="deg", min=0.0, max=360.0,
                 doc="sun azimuth, from north toward east (direction to the sun)")


def _gray_levels(default: int = 256) -> Any:
    return param(default, choices=(8, 256), doc="gray levels of the shaded image: 8 as the paper, or 256 (8-bit)")


def _check_grid(size_m: float, spacing_m: float) -> None:
    n = int(round(size_m / spacing_m)) + 1
    if n < 8:
        raise ValueError(f"size_m {size_m} m at spacing_m {spacing_m} m gives only {n} samples across (need 8)")
    if n * n > MAX_CELLS:
        raise ValueError(f"size_m {size_m} m at spacing_m {spacing_m} m gives {n} x {n} samples, "
                         f"more than the limit of {MAX_CELLS} cells")


@dataclass(frozen=True, slots=True)
class PaperDigitalParams:
    """The paper's 460 m digital reference surface, resolved finely enough to see its 22 cm rocks."""

    size_m: float = param(460.0, unit="m", min=10.0, max=5000.0, doc="side of the square surface")
    spacing_m: float = param(0.1, unit="m", min=0.02, max=5.0, doc="grid spacing")
    rill_count: int = param(1, min=0, max=20, doc="rills crossing the surface")
    rill_width_m: float = param(27.0, unit="m", min=0.5, max=500.0, doc="rill width, rim to rim")
    rill_depth_m: float = param(3.0, unit="m", min=0.0, max=100.0, doc="rill depth below the datum")
    large_crater_count: int = param(4, min=0, max=10000, doc="large craters (the paper: four)")
    large_crater_diameter_m: float = param(37.0, unit="m", min=0.5, max=2000.0, doc="their rim diameter")
    small_crater_count: int = param(20, min=0, max=100000, doc="small craters (the paper: twenty)")
    small_crater_diameter_m: float = param(7.0, unit="m", min=0.5, max=2000.0, doc="their rim diameter")
    crater_depth_ratio: float = param(0.16, min=0.0, max=0.5, doc="floor depth below the datum / diameter")
    crater_rim_ratio: float = param(0.036, min=0.001, max=0.2, doc="rim height above the datum / diameter")
    large_boulder_count: int = param(10, min=0, max=100000, doc="large boulders (the paper: ten)")
    large_boulder_diameter_m: float = param(7.0, unit="m", min=0.05, max=50.0, doc="their sphere diameter")
    boulder_count: int = param(282, min=0, max=1000000, doc="boulders (the paper: 282)")
    boulder_diameter_m: float = param(3.0, unit="m", min=0.05, max=50.0, doc="their sphere diameter")
    boulder_exposed_fraction: float = param(0.5, min=0.05, max=1.0,
                                            doc="part of a boulder's diameter above the ground")
    rock_count: int = param(4729, min=0, max=10000000, doc="small rocks (the paper: 4729)")
    rock_diameter_m: float = param(0.22, unit="m", min=0.01, max=5.0, doc="rock width at the ground")
    rock_height_m: float = param(0.25, unit="m", min=0.0, max=5.0,
                                 doc="rock height (0.25 m clears the 0.22 m hazard limit by 3 cm)")
    granularity_rms_m: float = param(0.01, unit="m", min=0.0, max=1.0, doc="fine height noise")
    granularity_scale_m: float = param(0.3, unit="m", min=0.01, max=100.0, doc="correlation length of it")
    albedo: float = param(0.8, min=0.0, max=1.0, doc="mean relative reflectance")
    albedo_variation: float = param(0.05, min=0.0, max=1.0, doc="rms of the albedo, relative to its mean")
    albedo_scale_m: float = param(20.0, unit="m", min=0.1, max=10000.0, doc="correlation length of it")
    sun_elevation_deg: float = _sun_elevation()
    sun_azimuth_deg: float = _sun_azimuth()
    gray_levels: int = _gray_levels()

    def __post_init__(self) -> None:
        _check_grid(self.size_m, self.spacing_m)


@dataclass(frozen=True, slots=True)
class PaperClassicParams(PaperDigitalParams):
    """The paper's own digital surface: a 500 x 500 grid at 0.914 m, shading in 8 gray levels, F = cos(theta)."""

    size_m: float = param(456.086, unit="m", min=10.0, max=5000.0, doc="side: 499 spacings of 0.914 m")
    spacing_m: float = param(0.914, unit="m", min=0.02, max=5.0, doc="grid spacing (3 ft)")
    granularity_rms_m: float = param(0.0, unit="m", min=0.0, max=1.0, doc="fine height noise")
    albedo: float = param(1.0, min=0.0, max=1.0, doc="relative reflectance (1: F = cos theta)")
    albedo_variation: float = param(0.0, min=0.0, max=1.0, doc="rms of the albedo, relative to its mean")
    gray_levels: int = _gray_levels(8)


@dataclass(frozen=True, slots=True)
class PaperLabParams:
    """A hazard-rich surface like the 1975 laboratory model (2.5 m octagon at 300:1) with a few smooth areas."""

    size_m: float = param(750.0, unit="m", min=50.0, max=5000.0, doc="side of the square (the octagon's width)")
    spacing_m: float = param(0.25, unit="m", min=0.05, max=5.0, doc="grid spacing")
    central_fraction: float = param(0.6, min=0.1, max=1.0,
                                    doc="central square (fraction of the side) where unguided landers touch down")
    smooth_area_count: int = param(4, min=0, max=50, doc="distinct smooth areas, inside the central square")
    smooth_area_radius_m: float = param(37.0, unit="m", min=2.0, max=500.0, doc="their mean radius")
    smooth_granularity_factor: float = param(0.3, min=0.0, max=1.0, doc="granularity in smooth areas / outside")
    smooth_albedo_delta: float = param(0.05, min=-0.5, max=0.5, doc="albedo change of the fine, screened material")
    knoll_count: int = param(12, min=0, max=1000, doc="knolls: elliptical Gaussian hills")
    knoll_diameter_m: float = param(60.0, unit="m", min=1.0, max=1000.0, doc="their mean size (x U(0.6, 1.4))")
    knoll_height_m: float = param(4.0, unit="m", min=0.0, max=200.0, doc="their mean height (x U(0.5, 1.5))")
    crater_count: int = param(120, min=0, max=100000, doc="craters, N(>D) ~ D^-2 between the limits")
    crater_min_diameter_m: float = param(4.0, unit="m", min=0.5, max=1000.0, doc="smallest crater")
    crater_max_diameter_m: float = param(70.0, unit="m", min=1.0, max=2000.0, doc="largest crater")
    crater_depth_ratio: float = param(0.16, min=0.0, max=0.5, doc="fresh crater floor depth / diameter")
    crater_rim_ratio: float = param(0.036, min=0.001, max=0.2, doc="fresh crater rim height / diameter")
    cone_count: int = param(2, min=0, max=100, doc="volcanic cones")
    cone_base_diameter_m: float = param(110.0, unit="m", min=2.0, max=2000.0, doc="(x U(0.8, 1.2))")
    cone_height_m: float = param(16.0, unit="m", min=0.1, max=500.0, doc="(x U(0.8, 1.2)); summit crater 0.3 base wide, 0.35 height deep")
    channel_count: int = param(3, min=0, max=100, doc="sinuous channels, each ending in an outlet fan")
    channel_length_m: float = param(280.0, unit="m", min=5.0, max=5000.0, doc="length along the channel")
    channel_width_m: float = param(18.0, unit="m", min=0.5, max=500.0, doc="rim to rim (rill profile)")
    channel_depth_m: float = param(2.5, unit="m", min=0.0, max=100.0, doc="depth; the outlet fan is 0.6 of it high")
    dune_field_count: int = param(2, min=0, max=100, doc="dune fields")
    dune_field_radius_m: float = param(70.0, unit="m", min=5.0, max=2000.0, doc="(x U(0.75, 1.25))")
    dune_wavelength_m: float = param(18.0, unit="m", min=1.0, max=500.0, doc="crest spacing")
    dune_amplitude_m: float = param(2.0, unit="m", min=0.0, max=100.0, doc="trough to crest")
    ripple_field_count: int = param(3, min=0, max=100, doc="ripple fields")
    ripple_field_radius_m: float = param(45.0, unit="m", min=2.0, max=2000.0, doc="(x U(0.75, 1.25))")
    ripple_wavelength_m: float = param(3.0, unit="m", min=0.2, max=100.0, doc="crest spacing")
    ripple_amplitude_m: float = param(0.15, unit="m", min=0.0, max=10.0, doc="trough to crest")
    wind_azimuth_deg: float = param(60.0, unit="deg", min=0.0, max=360.0, doc="direction the bedforms' lee faces")
    rock_abundance: float = param(0.38, min=0.05, max=0.40, doc="Golombek k of the rough ground")
    rock_abundance_variation: float = param(0.15, min=0.0, max=2.0, doc="rms of k relative to its mean")
    rock_abundance_scale_m: float = param(120.0, unit="m", min=1.0, max=10000.0, doc="correlation length of it")
    rock_min_diameter_m: float = param(0.25, unit="m", min=0.01, max=10.0, doc="smallest rock drawn")
    rock_max_diameter_m: float = param(4.0, unit="m", min=0.05, max=20.0, doc="largest rock drawn")
    rock_height_ratio: float = param(0.5, min=0.05, max=1.0, doc="rock height / diameter")
    granularity_rms_m: float = param(0.02, unit="m", min=0.0, max=1.0, doc="fine height noise")
    granularity_scale_m: float = param(0.6, unit="m", min=0.01, max=100.0, doc="correlation length of it")
    albedo: float = param(0.8, min=0.0, max=1.0, doc="mean relative reflectance")
    albedo_variation: float = param(0.12, min=0.0, max=1.0, doc="rms of the albedo, relative to its mean")
    albedo_scale_m: float = param(40.0, unit="m", min=0.1, max=10000.0, doc="correlation length of it")
    sun_elevation_deg: float = _sun_elevation(doc="sun elevation (the lab: 60 deg from the normal)")
    sun_azimuth_deg: float = _sun_azimuth()
    gray_levels: int = _gray_levels()

    def __post_init__(self) -> None:
        _check_grid(self.size_m, self.spacing_m)
        if self.crater_min_diameter_m >= self.crater_max_diameter_m:
            raise ValueError("crater_min_diameter_m must be below crater_max_diameter_m")
        if self.rock_min_diameter_m >= self.rock_max_diameter_m:
            raise ValueError("rock_min_diameter_m must be below rock_max_diameter_m")


@dataclass(frozen=True, slots=True)
class RockFieldParams:
    """Rocks from the Golombek law with abundance k, craters from the lunar equilibrium law."""

    size_m: float = param(100.0, unit="m", min=5.0, max=5000.0, doc="side of the square surface")
    spacing_m: float = param(0.1, unit="m", min=0.02, max=5.0, doc="grid spacing")
    rock_abundance: float = param(0.10, min=0.05, max=0.40,
                                  doc="Golombek k: fraction of the area covered by rocks")
    rock_min_diameter_m: float = param(0.1, unit="m", min=0.01, max=10.0, doc="smallest rock drawn")
    rock_max_diameter_m: float = param(3.0, unit="m", min=0.05, max=20.0, doc="largest rock drawn")
    rock_height_ratio: float = param(0.5, min=0.05, max=1.0, doc="rock height / diameter")
    crater_density_scale: float = param(1.0, min=0.0, max=10.0,
                                        doc="multiplier of N(>D) = 10^-1.1 D^-2 per m^2")
    crater_min_diameter_m: float = param(2.0, unit="m", min=0.2, max=1000.0, doc="smallest crater drawn")
    crater_max_diameter_m: float = param(40.0, unit="m", min=0.5, max=5000.0, doc="largest crater drawn")
    crater_depth_ratio: float = param(0.16, min=0.0, max=0.5, doc="fresh crater floor depth / diameter")
    crater_rim_ratio: float = param(0.036, min=0.001, max=0.2, doc="fresh crater rim height / diameter")
    crater_min_freshness: float = param(0.2, min=0.0, max=1.0,
                                        doc="craters' depth and rim scale by U(this, 1): degraded to fresh")
    granularity_rms_m: float = param(0.01, unit="m", min=0.0, max=1.0, doc="fine height noise")
    granularity_scale_m: float = param(0.3, unit="m", min=0.01, max=100.0, doc="correlation length of it")
    albedo: float = param(0.8, min=0.0, max=1.0, doc="mean relative reflectance")
    albedo_variation: float = param(0.1, min=0.0, max=1.0, doc="rms of the albedo, relative to its mean")
    albedo_scale_m: float = param(20.0, unit="m", min=0.1, max=10000.0, doc="correlation length of it")
    sun_elevation_deg: float = _sun_elevation()
    sun_azimuth_deg: float = _sun_azimuth()
    gray_levels: int = _gray_levels()

    def __post_init__(self) -> None:
        _check_grid(self.size_m, self.spacing_m)
        if self.crater_min_diameter_m >= self.crater_max_diameter_m:
            raise ValueError("crater_min_diameter_m must be below crater_max_diameter_m")
        if self.rock_min_diameter_m >= self.rock_max_diameter_m:
            raise ValueError("rock_min_diameter_m must be below rock_max_diameter_m")


@dataclass(frozen=True, slots=True)
class DemParams:
    """A real elevation model from a file (.npy, .npz, GeoTIFF)."""

    path: str = param("", doc="the file (required)")
    spacing_m: float | None = param(None, unit="m", min=1e-4, max=1e5,
                                    doc="grid spacing (required for .npy; else from the file)")
    height_scale: float = param(1.0, min=-1e3, max=1e3, doc="multiplier of the file's heights")
    albedo: float = param(0.8, min=0.0, max=1.0, doc="albedo where the file gives none")
    sun_elevation_deg: float = _sun_elevation()
    sun_azimuth_deg: float = _sun_azimuth()
    gray_levels: int = _gray_levels()


PRESETS: dict[str, type[Any]] = {
    "paper-digital": PaperDigitalParams,
    "paper-classic": PaperClassicParams,
    "paper-lab": PaperLabParams,
    "rock-field": RockFieldParams,
    "dem": DemParams,
}


# ---------------------------------------------------------------- helpers


def grid_for(size_m: float, spacing_m: float) -> tuple[tuple[int, int], tuple[float, float]]:
    """Shape and origin of a square grid of about `size_m` centred on the origin.

    The grid has round(size / spacing) + 1 samples a side, so its first and
    last samples sit at -size/2 and +size/2 (to the nearest spacing).
    """
    n = int(round(size_m / spacing_m)) + 1
    o = -(n - 1) * spacing_m / 2
    return (n, n), (o, o)


_STREAMS = ("relief", "rill", "large_craters", "small_craters", "large_boulders", "boulders", "rocks",
            "granularity", "albedo", "smooth", "abundance", "channels", "bedforms", "cones", "knolls")


def _streams(seed: int) -> dict[str, np.random.Generator]:
    """One generator per kind of feature, spawned from the seed."""
    kids = np.random.SeedSequence(seed).spawn(len(_STREAMS))
    return {name: np.random.default_rng(kid) for name, kid in zip(_STREAMS, kids, strict=True)}


def _albedo(shape: tuple[int, int], spacing_m: float, mean: float, variation: float, scale_m: float,
            rng: np.random.Generator) -> F32:
    if variation <= 0:
        return np.full(shape, mean, dtype=np.float32)
    a = smooth_noise(shape, spacing_m, scale_m, rng)
    a *= np.float32(mean * variation)
    a += np.float32(mean)
    return np.clip(a, 0.0, 1.0, out=a)


def _add_granularity(ground: F32, spacing_m: float, rms_m: float, scale_m: float,
                     rng: np.random.Generator, factor: F32 | None = None) -> None:
    if rms_m <= 0:
        return
    g = smooth_noise(ground.shape, spacing_m, scale_m, rng)
    g *= np.float32(rms_m)
    if factor is not None:
        g *= factor
    ground += g


def _crater(n: float, e: float, d: float, depth_ratio: float, rim_ratio: float, fresh: float = 1.0) -> Crater:
    return Crater(float(n), float(e), float(d), rim_ratio * d * fresh, depth_ratio * d * fresh)


def _feature_classes(classes: Sequence[tuple[str, float, int]]) -> list[dict[str, Any]]:
    return [{"kind": k, "diameter_m": float(d), "count": int(c)} for k, d, c in classes]


def _meta(name: str, seed: int, params: Any, **extra: Any) -> dict[str, Any]:
    return {
        "preset": name,
        "seed": int(seed),
        "params": to_mapping(params),
        "sun": {"elevation_deg": float(params.sun_elevation_deg), "azimuth_deg": float(params.sun_azimuth_deg)},
        "gray_levels": int(params.gray_levels),
        **extra,
    }


# ---------------------------------------------------------------- paper-digital / paper-classic


def paper_digital_features(p: PaperDigitalParams, seed: int) -> list[Any]:
    """The feature list of the paper's reference surface: the rill, craters, boulders and rocks.

    Positions are uniform over the square (no distinctly superior area); the
    rill's axis passes through the central half at a random azimuth.
    """
    g = _streams(seed)
    half = p.size_m / 2
    out: list[Any] = []
    for _ in range(p.rill_count):
        n, e = g["rill"].uniform(-half / 2, half / 2, 2)
        az = g["rill"].uniform(0.0, 180.0)
        out.append(Rill(float(n), float(e), float(az), p.rill_width_m, p.rill_depth_m))
    for key, count, d in (("large_craters", p.large_crater_count, p.large_crater_diameter_m),
                          ("small_craters", p.small_crater_count, p.small_crater_diameter_m)):
        for n, e in g[key].uniform(-half, half, (count, 2)):
            out.append(_crater(n, e, d, p.crater_depth_ratio, p.crater_rim_ratio))
    for key, count, d in (("large_boulders", p.large_boulder_count, p.large_boulder_diameter_m),
                          ("boulders", p.boulder_count, p.boulder_diameter_m)):
        for n, e in g[key].uniform(-half, half, (count, 2)):
            out.append(Boulder(float(n), float(e), d, p.boulder_exposed_fraction * d))
    for n, e in g["rocks"].uniform(-half, half, (p.rock_count, 2)):
        out.append(Rock(float(n), float(e), p.rock_diameter_m, p.rock_height_m))
    return out


def _build_paper_digital(name: str, p: PaperDigitalParams, seed: int) -> Surface:
    shape, origin = grid_for(p.size_m, p.spacing_m)
    g = _streams(seed)
    canvas = Canvas(shape, p.spacing_m, origin)
    features = paper_digital_features(p, seed)
    bodies = [f for f in features if isinstance(f, (Rock, Boulder))]
    for f in features:
        if not isinstance(f, (Rock, Boulder)):
            canvas.add(f)
    ground = canvas.take_ground()
    _add_granularity(ground, p.spacing_m, p.granularity_rms_m, p.granularity_scale_m, g["granularity"])
    heights = canvas.place_bodies(ground, bodies)
    albedo = _albedo(shape, p.spacing_m, p.albedo, p.albedo_variation, p.albedo_scale_m, g["albedo"])
    classes = _feature_classes([
        ("rill", p.rill_width_m, p.rill_count),
        ("crater", p.large_crater_diameter_m, p.large_crater_count),
        ("crater", p.small_crater_diameter_m, p.small_crater_count),
        ("boulder", p.large_boulder_diameter_m, p.large_boulder_count),
        ("boulder", p.boulder_diameter_m, p.boulder_count),
        ("rock", p.rock_diameter_m, p.rock_count),
    ])
    return Surface(heights, albedo, p.spacing_m, origin, dict(canvas.counts),
                   _meta(name, seed, p, feature_classes=classes))


# ---------------------------------------------------------------- paper-lab


@dataclass(frozen=True, slots=True)
class SmoothArea:
    """A distinct smooth area of the lab surface: no features, no rocks, fine granularity.

    Its edge is a lobed circle, r(phi) = R (1 + sum a_k sin(k phi + phase_k)) for k = 2, 3,
    so the areas are not ruled discs.
    """

    north_m: float
    east_m: float
    radius_m: float
    lobes: tuple[tuple[float, float], ...] = ()  # (amplitude, phase) for k = 2, 3, ...

    def edge_radius_m(self, phi: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r = np.ones_like(phi)
        for k, (amp, phase) in enumerate(self.lobes, start=2):
            r = r + amp * np.sin(k * phi + phase)
        return self.radius_m * r


def _smooth_areas(p: PaperLabParams, rng: np.random.Generator) -> list[SmoothArea]:
    half_c = p.central_fraction * p.size_m / 2
    areas: list[SmoothArea] = []
    for _ in range(5000):
        if len(areas) >= p.smooth_area_count:
            break
        r = p.smooth_area_radius_m * float(rng.uniform(0.75, 1.25))
        lim = max(half_c - 0.5 * r, 0.0)
        n, e = (float(v) for v in rng.uniform(-lim, lim, 2))
        lobes = tuple((float(rng.uniform(0.0, 0.12)), float(rng.uniform(0, 2 * math.pi))) for _ in range(2))
        if all(math.hypot(n - a.north_m, e - a.east_m) > 1.5 * (r + a.radius_m) for a in areas):
            areas.append(SmoothArea(n, e, r, lobes))
    return areas


def _smooth_distance(areas: Sequence[SmoothArea], n: npt.ArrayLike, e: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Distance (m) from points to the nearest smooth area's edge (negative inside)."""
    n = np.asarray(n, dtype=np.float64)
    e = np.asarray(e, dtype=np.float64)
    d = np.full(np.broadcast(n, e).shape, np.inf)
    for a in areas:
        dn, de = n - a.north_m, e - a.east_m
        d = np.minimum(d, np.hypot(dn, de) - a.edge_radius_m(np.arctan2(de, dn)))
    return d


def _place(rng: np.random.Generator, half: float, areas: Sequence[SmoothArea], reach: float,
           tries: int = 200) -> tuple[float, float] | None:
    """A uniform point at least `reach` outside every smooth area, or None."""
    for _ in range(tries):
        n, e = (float(v) for v in rng.uniform(-half, half, 2))
        if float(_smooth_distance(areas, n, e)) > reach:
            return n, e
    return None


def _channel(p: PaperLabParams, rng: np.random.Generator, half: float,
             areas: Sequence[SmoothArea]) -> tuple[Channel, Mound] | None:
    step = max(p.channel_width_m, 5.0)
    steps = max(2, int(math.ceil(p.channel_length_m / step)))
    reach = p.channel_width_m
    for _ in range(100):
        start = _place(rng, half, areas, reach)
        if start is None:
            return None
        heading = float(rng.uniform(0, 2 * math.pi))
        pts = [start]
        turn = rng.normal(0.0, math.radians(15.0), steps)
        ok = True
        for t in turn:
            heading += float(t)
            n, e = pts[-1][0] + step * math.cos(heading), pts[-1][1] + step * math.sin(heading)
            if abs(n) > half or abs(e) > half or float(_smooth_distance(areas, n, e)) <= reach:
                ok = False
                break
            pts.append((n, e))
        if not ok:
            continue
        fan_len = 3.0 * p.channel_width_m
        fn, fe = pts[-1][0] + 0.4 * fan_len * math.cos(heading), pts[-1][1] + 0.4 * fan_len * math.sin(heading)
        if float(_smooth_distance(areas, fn, fe)) <= fan_len / 2:
            continue
        fan = Mound(fn, fe, fan_len, 0.6 * p.channel_depth_m, 2.5 * p.channel_width_m,
                    math.degrees(heading) % 360.0, kind="outlet")
        return Channel(tuple(pts), p.channel_width_m, p.channel_depth_m), fan
    return None


def paper_lab_features(p: PaperLabParams, seed: int) -> tuple[list[SmoothArea], list[Any]]:
    """Smooth areas and the relief features of the lab-like surface (rocks are drawn at build time)."""
    g = _streams(seed)
    half = p.size_m / 2
    areas = _smooth_areas(p, g["smooth"])
    feats: list[Any] = []
    rng = g["knolls"]
    for _ in range(p.knoll_count):
        d = p.knoll_diameter_m * float(rng.uniform(0.6, 1.4))
        h = p.knoll_height_m * float(rng.uniform(0.5, 1.5))
        at = _place(rng, half, areas, d / 2)
        if at is not None:
            feats.append(Mound(at[0], at[1], d, h, d * float(rng.uniform(0.6, 1.0)),
                               float(rng.uniform(0, 180)), kind="knoll"))
    rng = g["large_craters"]
    a, b = p.crater_min_diameter_m ** -2.0, p.crater_max_diameter_m ** -2.0
    for u in rng.random(p.crater_count):
        d = float((a - u * (a - b)) ** -0.5)  # N(>D) ~ D^-2 between the limits
        fresh = float(rng.uniform(0.4, 1.0))
        at = _place(rng, half, areas, 0.8 * d)
        if at is not None:
            feats.append(_crater(at[0], at[1], d, p.crater_depth_ratio, p.crater_rim_ratio, fresh))
    rng = g["cones"]
    for _ in range(p.cone_count):
        d = p.cone_base_diameter_m * float(rng.uniform(0.8, 1.2))
        h = p.cone_height_m * float(rng.uniform(0.8, 1.2))
        at = _place(rng, half, areas, d / 2)
        if at is not None:
            feats.append(Cone(at[0], at[1], d, h, 0.3 * d, 0.35 * h))
    rng = g["channels"]
    for _ in range(p.channel_count):
        ch = _channel(p, rng, half, areas)
        if ch is not None:
            feats.extend(ch)
    rng = g["bedforms"]
    for kind, count, radius, lam, amp in (
            ("dunes", p.dune_field_count, p.dune_field_radius_m, p.dune_wavelength_m, p.dune_amplitude_m),
            ("ripples", p.ripple_field_count, p.ripple_field_radius_m, p.ripple_wavelength_m,
             p.ripple_amplitude_m)):
        for _ in range(count):
            r = radius * float(rng.uniform(0.75, 1.25))
            at = _place(rng, half, areas, r)
            if at is not None:
                az = (p.wind_azimuth_deg + float(rng.normal(0.0, 15.0))) % 360.0
                feats.append(BedformField(at[0], at[1], r, lam * float(rng.uniform(0.85, 1.15)),
                                          amp * float(rng.uniform(0.8, 1.2)), az, kind=kind))
    return areas, feats


def _build_paper_lab(name: str, p: PaperLabParams, seed: int) -> Surface:
    shape, origin = grid_for(p.size_m, p.spacing_m)
    g = _streams(seed)
    half = p.size_m / 2
    areas, feats = paper_lab_features(p, seed)
    canvas = Canvas(shape, p.spacing_m, origin)
    for f in feats:
        canvas.add(f)
    ground = canvas.take_ground()

    # screened material: a coarse field of rock abundance and roughness, clear in the smooth areas
    cs = 2.0
    cshape, corigin = grid_for(p.size_m, cs)
    cn = corigin[0] + np.arange(cshape[0]) * cs
    ce = corigin[1] + np.arange(cshape[1]) * cs
    dist = _smooth_distance(areas, cn[:, None], ce[None, :]) if areas else np.full(cshape, np.inf)
    edge = 8.0  # m over which the smooth area blends into the rough ground
    rough = np.clip(dist / edge, 0.0, 1.0)
    rough = (rough * rough * (3 - 2 * rough)).astype(np.float32)
    modulation = 1.0 + p.rock_abundance_variation * smooth_noise(cshape, cs, p.rock_abundance_scale_m,
                                                                 g["abundance"])
    # local Golombek k, within the law's range, zero in the smooth areas
    k_field = (np.clip(p.rock_abundance * modulation, 0.1 * p.rock_abundance, 0.40) * rough).astype(np.float32)

    import cv2  # here: reading a scenario's [surface] needs no OpenCV

    def up(coarse: F32) -> F32:
        return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)

    factor = up(p.smooth_granularity_factor + (1.0 - p.smooth_granularity_factor) * rough)
    _add_granularity(ground, p.spacing_m, p.granularity_rms_m, p.granularity_scale_m, g["granularity"], factor)
    del factor

    # rocks: Golombek sizes at the peak abundance, thinned to the local abundance; the size law's
    # shape q(k) is that of the mean abundance, so only the number of rocks varies from place to place
    rng = g["rocks"]
    k_max = float(k_field.max()) if k_field.size else 0.0
    n_rocks = 0
    if k_max > 0:
        q = 1.79 + 0.152 / p.rock_abundance
        d = golombek_diameters(k_max, p.rock_min_diameter_m, p.rock_max_diameter_m, p.size_m ** 2, rng, q=q)
        rn, re = rng.uniform(-half, half, (2, d.size))
        ii = np.clip(np.rint((rn - corigin[0]) / cs).astype(np.int64), 0, cshape[0] - 1)
        jj = np.clip(np.rint((re - corigin[1]) / cs).astype(np.int64), 0, cshape[1] - 1)
        keep = rng.random(d.size) * k_max < k_field[ii, jj]
        rn, re, d = rn[keep], re[keep], d[keep]
        n_rocks = int(d.size)
        canvas.place_body_arrays(ground, rn, re, d, p.rock_height_ratio * d, sphere=False)
    canvas.counts["rock"] += n_rocks
    canvas.counts["smooth_area"] = len(areas)
    heights = ground

    albedo = _albedo(shape, p.spacing_m, p.albedo, p.albedo_variation, p.albedo_scale_m, g["albedo"])
    if areas and p.smooth_albedo_delta:
        albedo += np.float32(p.smooth_albedo_delta) * (np.float32(1.0) - up(rough))
        np.clip(albedo, 0.0, 1.0, out=albedo)
    half_c = p.central_fraction * half
    meta = _meta(name, seed, p,
                 smooth_areas=[{"north_m": a.north_m, "east_m": a.east_m, "radius_m": a.radius_m,
                               "lobes": [list(x) for x in a.lobes]} for a in areas],
                 central_half_width_m=half_c, octagon_across_m=p.size_m)
    return Surface(heights, albedo, p.spacing_m, origin, dict(canvas.counts), meta)


# ---------------------------------------------------------------- rock-field


def _build_rock_field(name: str, p: RockFieldParams, seed: int) -> Surface:
    shape, origin = grid_for(p.size_m, p.spacing_m)
    g = _streams(seed)
    half = p.size_m / 2
    area = p.size_m ** 2
    canvas = Canvas(shape, p.spacing_m, origin)
    rng = g["large_craters"]
    if p.crater_density_scale > 0:
        dmax = min(p.crater_max_diameter_m, p.size_m)
        if dmax > p.crater_min_diameter_m:
            # centres over the square and a margin, so craters reaching in from outside are there too
            margin = dmax / 2
            cd = trask_diameters(p.crater_min_diameter_m, dmax, (p.size_m + 2 * margin) ** 2, rng,
                                 p.crater_density_scale)
            pos = rng.uniform(-half - margin, half + margin, (cd.size, 2))
            fresh = rng.uniform(p.crater_min_freshness, 1.0, cd.size)
            for (n, e), d, f in zip(pos, cd, fresh, strict=True):
                canvas.add(_crater(n, e, float(d), p.crater_depth_ratio, p.crater_rim_ratio, float(f)))
    ground = canvas.take_ground()
    _add_granularity(ground, p.spacing_m, p.granularity_rms_m, p.granularity_scale_m, g["granularity"])
    rng = g["rocks"]
    d = golombek_diameters(p.rock_abundance, p.rock_min_diameter_m, p.rock_max_diameter_m, area, rng)
    rn, re = rng.uniform(-half, half, (2, d.size))
    canvas.place_body_arrays(ground, rn, re, d, p.rock_height_ratio * d, sphere=False)
    canvas.counts["rock"] += int(d.size)
    albedo = _albedo(shape, p.spacing_m, p.albedo, p.albedo_variation, p.albedo_scale_m, g["albedo"])
    hazard_d = float(np.count_nonzero(p.rock_height_ratio * d > 0.22))
    meta = _meta(name, seed, p, rocks_over_0_22m_high=int(hazard_d))
    return Surface(ground, albedo, p.spacing_m, origin, dict(canvas.counts), meta)


# ---------------------------------------------------------------- dem


def _build_dem(name: str, p: DemParams, seed: int) -> Surface:
    from sim_bridge.surface.dem import load_dem

    if not p.path:
        raise SurfaceError("dem: the path parameter is required (--set path=FILE)")
    s = load_dem(p.path, p.spacing_m)
    heights = s.heights_m if p.height_scale == 1.0 else (s.heights_m * np.float32(p.height_scale))
    albedo = s.albedo if s.meta.get("albedo_from_file") else np.full(s.shape, p.albedo, dtype=np.float32)
    origin = (-s.size_m[0] / 2, -s.size_m[1] / 2)
    meta = _meta(name, seed, p, **{k: v for k, v in s.meta.items() if k not in ("preset",)})
    return Surface(np.ascontiguousarray(heights, dtype=np.float32), albedo, s.spacing_m, origin, {}, meta)


_BUILDERS: dict[type[Any], Callable[[str, Any, int], Surface]] = {
    PaperDigitalParams: _build_paper_digital,
    PaperClassicParams: _build_paper_digital,
    PaperLabParams: _build_paper_lab,
    RockFieldParams: _build_rock_field,
    DemParams: _build_dem,
}


def preset_params(preset: str, overrides: Mapping[str, Any] | Sequence[str] | None = None) -> Any:
    """The checked parameter set of a preset with overrides applied."""
    cls = PRESETS.get(preset)
    if cls is None:
        raise SurfaceError(f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    return with_overrides(cls(), overrides or {}, where=preset)


def build_from_params(preset: str, params: Any, seed: int) -> Surface:
    """Build a surface from an already-checked parameter set."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SurfaceError(f"seed must be a non-negative integer, got {seed!r}")
    builder = _BUILDERS.get(type(params))
    if builder is None:
        raise SurfaceError(f"no builder for parameters of type {type(params).__name__}")
    t0 = time.perf_counter()
    surface = builder(preset, params, int(seed))
    log.info("built %s seed %d: %d x %d at %.3g m in %.2f s", preset, seed, *surface.shape,
             surface.spacing_m, time.perf_counter() - t0)
    return surface


def build_surface(preset: str, seed: int, overrides: Mapping[str, Any] | None = None) -> Surface:
    """Build the named preset surface from a seed, with parameter overrides (checked, keys named)."""
    return build_from_params(preset, preset_params(preset, overrides), seed)
