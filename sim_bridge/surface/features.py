"""Surface features as the 1975 paper and its laboratory model define them, and a canvas to stamp them on.

Each feature is a frozen dataclass holding its place and size in the local
frame (north, east in metres, heights up positive) and an analytic height
profile. The `Canvas` stamps features into local windows of one grid, so the
cost of a feature is the area it covers, not the area of the surface:

- relief features (craters, cones, knolls, outlets, bedform fields) add to the
  relief; troughs (the rill, channels) combine by minimum, so crossing
  channels do not dig twice;
- rocks and boulders sit on the relief (seated at the relief height under
  their centre) and combine by maximum, as solid bodies do.

Rock and boulder centres are snapped to grid nodes, so a rock narrower than
two grid spacings still has its crest sampled at its full height.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]

#: A feature's tail is cut where its height is below this (metres).
TAIL_CUT_M = 1e-3
#: The rill and channel profile falls to this fraction of the depth at the rim (half the width).
TROUGH_EDGE_FRACTION = 0.05


# ---------------------------------------------------------------- features


@dataclass(frozen=True, slots=True)
class Crater:
    """The paper's crater: Z = P1 exp(P2 r^2) outside the rim circle, 2H - Z inside.

    `rim_height_m` (H) is the rim's height above the datum, `depth_m` (d) the
    floor's depth below the datum, `diameter_m` (P5) the rim's diameter.
    P1 = 2H + d and P2 = ln(H / P1) / R^2 put the rim at H and the floor at -d,
    continuous at the rim, with P1 > 0 and P2 < 0 as the paper requires.
    """

    north_m: float
    east_m: float
    diameter_m: float
    rim_height_m: float
    depth_m: float

    def __post_init__(self) -> None:
        if not self.diameter_m > 0:
            raise ValueError(f"crater diameter must be positive, got {self.diameter_m}")
        if not self.rim_height_m > 0:
            raise ValueError(f"crater rim height must be positive, got {self.rim_height_m}")
        if not self.depth_m > -self.rim_height_m:
            raise ValueError(f"crater floor ({-self.depth_m} m) must lie below its rim ({self.rim_height_m} m)")

    @property
    def kind(self) -> str:
        return "crater"

    @property
    def coefficients(self) -> tuple[float, float]:
        """(P1, P2) of the paper's exponential crater function."""
        h, d, r = self.rim_height_m, self.depth_m, self.diameter_m / 2
        p1 = 2.0 * h + d
        return p1, math.log(h / p1) / (r * r)

    def profile(self, r_m: npt.ArrayLike) -> F32:
        """Height (m) at distance r from the centre."""
        r = np.asarray(r_m, dtype=np.float32)
        p1, p2 = self.coefficients
        rim = self.diameter_m / 2
        z = (p1 * np.exp(np.float32(p2) * r * r)).astype(np.float32)
        return np.where(r < rim, np.float32(2.0 * self.rim_height_m) - z, z).astype(np.float32)

    def extent_m(self) -> float:
        """Radius beyond which the outer tail is below TAIL_CUT_M."""
        p1, p2 = self.coefficients
        rim = self.diameter_m / 2
        if p1 <= TAIL_CUT_M:
            return rim
        return max(rim, math.sqrt(math.log(TAIL_CUT_M / p1) / p2))


def _trough_p2(width_m: float) -> float:
    return math.log(TROUGH_EDGE_FRACTION) / (width_m / 2) ** 2


def trough_profile(s_m: npt.ArrayLike, width_m: float, depth_m: float, floor_width_m: float = 0.0) -> F32:
    """The rill cross-section: z = P1 exp(P2 s^2) with P1 = -depth, s the distance from the axis
    beyond a flat floor of `floor_width_m`; the walls fall to 5 % of the depth at width/2."""
    s = np.maximum(np.asarray(s_m, dtype=np.float32) - np.float32(floor_width_m / 2), np.float32(0.0))
    p2 = np.float32(_trough_p2(width_m))
    return (np.float32(-depth_m) * np.exp(p2 * s * s)).astype(np.float32)


def trough_extent_m(width_m: float, depth_m: float, floor_width_m: float = 0.0) -> float:
    """Half-width beyond which a trough is shallower than TAIL_CUT_M."""
    if depth_m <= TAIL_CUT_M:
        return floor_width_m / 2
    return floor_width_m / 2 + math.sqrt(math.log(TAIL_CUT_M / depth_m) / _trough_p2(width_m))


@dataclass(frozen=True, slots=True)
class Rill:
    """The paper's rill: a trough of depth P1 along a line (here through a point at an azimuth).

    `width_m` is rim to rim (the walls fall to 5 % of the depth there);
    `length_m` None means the rill crosses the whole surface, as the paper's
    line y = P3 x + P4 does.
    """

    north_m: float
    east_m: float
    azimuth_deg: float
    width_m: float
    depth_m: float
    length_m: float | None = None
    floor_width_m: float = 0.0

    @property
    def kind(self) -> str:
        return "rill"


@dataclass(frozen=True, slots=True)
class Channel:
    """A sinuous channel of the lab model: the rill cross-section along a polyline."""

    points_ne_m: tuple[tuple[float, float], ...]
    width_m: float
    depth_m: float
    floor_width_m: float = 0.0

    @property
    def kind(self) -> str:
        return "channel"


@dataclass(frozen=True, slots=True)
class Mound:
    """An elliptical Gaussian mound: z = h exp(-(a/La)^2 - (c/Lc)^2), a along the azimuth.

    `diameter_m` is its size along the azimuth (where it falls to exp(-4) of
    its height), `width_m` across. A knoll is a round one; a channel outlet
    is a fan elongated along the flow.
    """

    north_m: float
    east_m: float
    diameter_m: float
    height_m: float
    width_m: float | None = None
    azimuth_deg: float = 0.0
    kind: str = "knoll"

    def extent_m(self) -> float:
        big = max(self.diameter_m, self.width_m or self.diameter_m) / 4
        if self.height_m <= TAIL_CUT_M:
            return big
        return big * math.sqrt(math.log(self.height_m / TAIL_CUT_M))


@dataclass(frozen=True, slots=True)
class Cone:
    """A volcanic cone: concave flanks from the base to the summit, a bowl-shaped summit crater."""

    north_m: float
    east_m: float
    base_diameter_m: float
    height_m: float
    summit_diameter_m: float
    crater_depth_m: float
    flank_exponent: float = 1.5

    def __post_init__(self) -> None:
        if not 0 <= self.summit_diameter_m < self.base_diameter_m:
            raise ValueError("a cone's summit must be narrower than its base")

    @property
    def kind(self) -> str:
        return "cone"

    def profile(self, r_m: npt.ArrayLike) -> F32:
        r = np.asarray(r_m, dtype=np.float32)
        rb, rs = self.base_diameter_m / 2, self.summit_diameter_m / 2
        flank = np.clip((rb - r) / np.float32(rb - rs), 0.0, 1.0) ** np.float32(self.flank_exponent)
        z = np.float32(self.height_m) * flank
        if rs > 0:
            bowl = np.float32(self.height_m) - np.float32(self.crater_depth_m) * (1 - (r / np.float32(rs)) ** 2)
            z = np.where(r < rs, bowl, z)
        return z.astype(np.float32)


@dataclass(frozen=True, slots=True)
class BedformField:
    """A field of dunes or ripples: asymmetric ridges (gentle stoss, steep lee) inside a disc.

    `azimuth_deg` is the wind direction (toward which the lee faces);
    `stoss_fraction` is the part of a wavelength on the gentle side. Crests
    wander by a tenth of a wavelength so they are not ruled lines. The field
    fades out over two wavelengths at its edge.
    """

    north_m: float
    east_m: float
    radius_m: float
    wavelength_m: float
    amplitude_m: float
    azimuth_deg: float
    stoss_fraction: float = 0.75
    kind: str = "dunes"


@dataclass(frozen=True, slots=True)
class Boulder:
    """The paper's boulder: a sphere of `diameter_m`, buried so `exposed_m` stands above the ground."""

    north_m: float
    east_m: float
    diameter_m: float
    exposed_m: float

    @property
    def kind(self) -> str:
        return "boulder"

    @property
    def radius_m(self) -> float:
        return self.diameter_m / 2


@dataclass(frozen=True, slots=True)
class Rock:
    """A small rock: a half-spheroid (dome) `diameter_m` across at the ground and `height_m` high."""

    north_m: float
    east_m: float
    diameter_m: float
    height_m: float

    @property
    def kind(self) -> str:
        return "rock"

    @property
    def radius_m(self) -> float:
        return self.diameter_m / 2


# ---------------------------------------------------------------- random fields


def smooth_noise(shape: tuple[int, int], spacing_m: float, scale_m: float,
                 rng: np.random.Generator) -> F32:
    """Gaussian noise of unit rms (zero mean in expectation) correlated over about `scale_m`.

    Drawn on a coarse grid of `scale_m / 2` cells and interpolated up, so it
    costs the coarse grid, not the fine one.
    """
    n_i, n_j = shape
    cell = max(scale_m / 2, spacing_m)
    ci = int(math.ceil((n_i - 1) * spacing_m / cell)) + 4
    cj = int(math.ceil((n_j - 1) * spacing_m / cell)) + 4
    coarse = rng.standard_normal((ci, cj), dtype=np.float32)
    import cv2  # here: reading a scenario's [surface] needs no OpenCV

    coarse = cv2.GaussianBlur(coarse, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)
    if cell <= spacing_m:
        fine = coarse[:n_i, :n_j]
    else:
        # coarse sample k sits at (k - 1.5) * cell from the first fine sample: one coarse cell of margin
        f = cell / spacing_m
        m = np.array([[1 / f, 0.0, 1.5], [0.0, 1 / f, 1.5]], dtype=np.float64)
        # map fine (x=j, y=i) to coarse coordinates
        fine = cv2.warpAffine(coarse, m, (n_j, n_i), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REFLECT)
    fine = np.ascontiguousarray(fine, dtype=np.float32)
    rms = float(np.sqrt(np.mean(fine[::3, ::3].astype(np.float64) ** 2)))
    if rms > 0:
        fine *= np.float32(1.0 / rms)
    return fine


def golombek_diameters(k: float, d_min_m: float, d_max_m: float, area_m2: float,
                       rng: np.random.Generator, q: float | None = None) -> npt.NDArray[np.float64]:
    """Rock diameters for an area from the Golombek law.

    The cumulative fractional area covered by rocks of diameter >= D is
    F_k(D) = k exp(-q D), q = 1.79 + 0.152 / k. The number per m^2 per metre
    of diameter is then n(D) = k q exp(-q D) / (pi D^2 / 4). The count is
    Poisson about the expected number between d_min and d_max. `q` overrides
    q(k) (the size law's shape) when the abundance is scaled for thinning.
    """
    if not 0 < d_min_m < d_max_m:
        raise ValueError(f"rock diameters need 0 < d_min < d_max, got {d_min_m}, {d_max_m}")
    if q is None:
        q = 1.79 + 0.152 / k
    d = np.geomspace(d_min_m, d_max_m, 4096)
    n = k * q * np.exp(-q * d) / (math.pi * d * d / 4)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (n[1:] + n[:-1]) * np.diff(d))])
    count = int(rng.poisson(area_m2 * cdf[-1]))
    u = rng.random(count) * cdf[-1]
    return np.interp(u, cdf, d)


def golombek_area_fraction(k: float, d_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """F_k(D): the fraction of the area covered by rocks of diameter >= D."""
    q = 1.79 + 0.152 / k
    return k * np.exp(-q * np.asarray(d_m, dtype=np.float64))


def trask_diameters(d_min_m: float, d_max_m: float, area_m2: float, rng: np.random.Generator,
                    density_scale: float = 1.0) -> npt.NDArray[np.float64]:
    """Crater diameters from the lunar equilibrium law N(>D) = 10^-1.1 D^-2 per m^2."""
    if not 0 < d_min_m < d_max_m:
        raise ValueError(f"crater diameters need 0 < d_min < d_max, got {d_min_m}, {d_max_m}")
    c = 10 ** -1.1 * density_scale
    a, b = d_min_m ** -2.0, d_max_m ** -2.0
    count = int(rng.poisson(area_m2 * c * (a - b)))
    u = rng.random(count)
    return np.asarray((a - u * (a - b)) ** -0.5, dtype=np.float64)


# ---------------------------------------------------------------- the canvas


class Canvas:
    """A grid under construction: relief (additive), troughs (by minimum) and a count of features."""

    def __init__(self, shape: tuple[int, int], spacing_m: float, origin_ne_m: tuple[float, float]) -> None:
        self.shape = (int(shape[0]), int(shape[1]))
        self.spacing_m = float(spacing_m)
        self.origin_ne_m = (float(origin_ne_m[0]), float(origin_ne_m[1]))
        self.relief: F32 = np.zeros(self.shape, dtype=np.float32)
        self.trough: F32 = np.zeros(self.shape, dtype=np.float32)
        self.counts: Counter[str] = Counter()

    # -- geometry
    def north_of(self, i: npt.ArrayLike) -> npt.NDArray[np.float64]:
        return self.origin_ne_m[0] + np.asarray(i, dtype=np.float64) * self.spacing_m

    def east_of(self, j: npt.ArrayLike) -> npt.NDArray[np.float64]:
        return self.origin_ne_m[1] + np.asarray(j, dtype=np.float64) * self.spacing_m

    @property
    def extent_ne_m(self) -> tuple[float, float, float, float]:
        """(north min, north max, east min, east max) of the sample centres."""
        n0, e0 = self.origin_ne_m
        return (n0, n0 + (self.shape[0] - 1) * self.spacing_m, e0, e0 + (self.shape[1] - 1) * self.spacing_m)

    def window(self, north_m: float, east_m: float, radius_m: float
               ) -> tuple[slice, slice, F32, F32] | None:
        """Index slices of the grid within `radius_m` (a square) of a point, and the sample offsets
        from it (north as a column, east as a row), or None when it misses the grid."""
        s = self.spacing_m
        i0 = max(int(math.ceil((north_m - radius_m - self.origin_ne_m[0]) / s)), 0)
        i1 = min(int(math.floor((north_m + radius_m - self.origin_ne_m[0]) / s)), self.shape[0] - 1)
        j0 = max(int(math.ceil((east_m - radius_m - self.origin_ne_m[1]) / s)), 0)
        j1 = min(int(math.floor((east_m + radius_m - self.origin_ne_m[1]) / s)), self.shape[1] - 1)
        if i1 < i0 or j1 < j0:
            return None
        dn = (self.north_of(np.arange(i0, i1 + 1)) - north_m).astype(np.float32)[:, None]
        de = (self.east_of(np.arange(j0, j1 + 1)) - east_m).astype(np.float32)[None, :]
        return slice(i0, i1 + 1), slice(j0, j1 + 1), dn, de

    # -- relief
    def add_crater(self, c: Crater) -> None:
        self.counts[c.kind] += 1
        w = self.window(c.north_m, c.east_m, c.extent_m())
        if w is None:
            return
        si, sj, dn, de = w
        r = np.sqrt(dn * dn + de * de)
        self.relief[si, sj] += c.profile(r)

    def add_cone(self, c: Cone) -> None:
        self.counts[c.kind] += 1
        w = self.window(c.north_m, c.east_m, c.base_diameter_m / 2)
        if w is None:
            return
        si, sj, dn, de = w
        self.relief[si, sj] += c.profile(np.sqrt(dn * dn + de * de))

    def add_mound(self, m: Mound) -> None:
        self.counts[m.kind] += 1
        w = self.window(m.north_m, m.east_m, m.extent_m())
        if w is None:
            return
        si, sj, dn, de = w
        az = math.radians(m.azimuth_deg)
        a = dn * np.float32(math.cos(az)) + de * np.float32(math.sin(az))
        c = -dn * np.float32(math.sin(az)) + de * np.float32(math.cos(az))
        la = np.float32(m.diameter_m / 4)
        lc = np.float32((m.width_m or m.diameter_m) / 4)
        self.relief[si, sj] += np.float32(m.height_m) * np.exp(-(a / la) ** 2 - (c / lc) ** 2)

    def add_bedforms(self, b: BedformField) -> None:
        self.counts[b.kind + "_field"] += 1
        w = self.window(b.north_m, b.east_m, b.radius_m)
        if w is None:
            return
        si, sj, dn, de = w
        az = math.radians(b.azimuth_deg)
        a = dn * np.float32(math.cos(az)) + de * np.float32(math.sin(az))
        c = -dn * np.float32(math.sin(az)) + de * np.float32(math.cos(az))
        lam = np.float32(b.wavelength_m)
        wander = np.float32(0.1) * lam * np.sin(np.float32(2 * math.pi) * c / (np.float32(4.0) * lam))
        phase = np.mod((a + wander) / lam, np.float32(1.0))
        f = np.float32(b.stoss_fraction)
        ridge = np.where(phase < f, phase / f, (np.float32(1.0) - phase) / (np.float32(1.0) - f))
        r = np.sqrt(dn * dn + de * de)
        fade = np.clip((np.float32(b.radius_m) - r) / (np.float32(2.0) * lam), 0.0, 1.0)
        fade = fade * fade * (np.float32(3.0) - np.float32(2.0) * fade)
        self.relief[si, sj] += np.float32(b.amplitude_m) * (ridge - np.float32(0.5)) * fade

    # -- troughs
    def _trough_segment(self, p0: tuple[float, float], p1: tuple[float, float],
                        width_m: float, depth_m: float, floor_width_m: float) -> None:
        ext = trough_extent_m(width_m, depth_m, floor_width_m)
        (n0, e0), (n1, e1) = p0, p1
        cn, ce = (n0 + n1) / 2, (e0 + e1) / 2
        half = math.hypot(n1 - n0, e1 - e0) / 2
        w = self.window(cn, ce, half + ext)
        if w is None:
            return
        si, sj, dn, de = w
        length = 2 * half
        if length <= 0:
            s = np.sqrt(dn * dn + de * de)
        else:
            un, ue = (n1 - n0) / length, (e1 - e0) / length
            # offsets from the segment start
            an = dn + np.float32(cn - n0)
            ae = de + np.float32(ce - e0)
            t = np.clip(an * np.float32(un) + ae * np.float32(ue), 0.0, np.float32(length))
            pn = an - t * np.float32(un)
            pe = ae - t * np.float32(ue)
            s = np.sqrt(pn * pn + pe * pe)
        z = trough_profile(s, width_m, depth_m, floor_width_m)
        np.minimum(self.trough[si, sj], z, out=self.trough[si, sj])

    def add_polyline_trough(self, points: Sequence[tuple[float, float]], width_m: float, depth_m: float,
                            floor_width_m: float = 0.0) -> None:
        """Stamp a trough along a polyline, cutting long segments so windows stay local."""
        ext = trough_extent_m(width_m, depth_m, floor_width_m)
        piece = max(2 * ext, 4 * self.spacing_m)
        for p0, p1 in zip(points[:-1], points[1:], strict=True):
            seg = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
            k = max(1, int(math.ceil(seg / piece)))
            for m in range(k):
                a = (p0[0] + (p1[0] - p0[0]) * m / k, p0[1] + (p1[1] - p0[1]) * m / k)
                b = (p0[0] + (p1[0] - p0[0]) * (m + 1) / k, p0[1] + (p1[1] - p0[1]) * (m + 1) / k)
                self._trough_segment(a, b, width_m, depth_m, floor_width_m)

    def add_rill(self, r: Rill) -> None:
        self.counts[r.kind] += 1
        az = math.radians(r.azimuth_deg)
        un, ue = math.cos(az), math.sin(az)
        if r.length_m is None:
            n_lo, n_hi, e_lo, e_hi = self.extent_ne_m
            half = math.hypot(n_hi - n_lo, e_hi - e_lo) + trough_extent_m(r.width_m, r.depth_m)
        else:
            half = r.length_m / 2
        p0 = (r.north_m - un * half, r.east_m - ue * half)
        p1 = (r.north_m + un * half, r.east_m + ue * half)
        self.add_polyline_trough([p0, p1], r.width_m, r.depth_m, r.floor_width_m)

    def add_channel(self, c: Channel) -> None:
        self.counts[c.kind] += 1
        self.add_polyline_trough(list(c.points_ne_m), c.width_m, c.depth_m, c.floor_width_m)

    def add(self, feature: object) -> None:
        """Stamp any relief or trough feature."""
        if isinstance(feature, Crater):
            self.add_crater(feature)
        elif isinstance(feature, Cone):
            self.add_cone(feature)
        elif isinstance(feature, Mound):
            self.add_mound(feature)
        elif isinstance(feature, BedformField):
            self.add_bedforms(feature)
        elif isinstance(feature, Rill):
            self.add_rill(feature)
        elif isinstance(feature, Channel):
            self.add_channel(feature)
        else:
            raise TypeError(f"not a relief feature: {feature!r}")

    def ground(self) -> F32:
        """Relief plus troughs (the ground rocks sit on), as a new array."""
        return self.relief + self.trough

    def take_ground(self) -> F32:
        """Relief plus troughs, added in place into the relief array, which is handed over.

        The canvas keeps counting bodies placed afterwards but holds no grids.
        """
        ground = self.relief
        ground += self.trough
        self.relief = np.zeros((0, 0), dtype=np.float32)
        self.trough = np.zeros((0, 0), dtype=np.float32)
        return ground

    # -- bodies
    def place_bodies(self, heights: F32, bodies: Iterable[Rock | Boulder]) -> F32:
        """Seat rocks and boulders on `heights` and combine by maximum (see `place_body_arrays`)."""
        items = list(bodies)
        if not items:
            return heights
        for b in items:
            self.counts[b.kind] += 1
        return self.place_body_arrays(
            heights,
            np.array([b.north_m for b in items]), np.array([b.east_m for b in items]),
            np.array([b.diameter_m for b in items]),
            np.array([b.height_m if isinstance(b, Rock) else b.exposed_m for b in items]),
            np.array([isinstance(b, Boulder) for b in items]),
        )

    def place_body_arrays(self, heights: F32, north_m: npt.ArrayLike, east_m: npt.ArrayLike,
                          diameter_m: npt.ArrayLike, height_m: npt.ArrayLike,
                          sphere: npt.ArrayLike | bool = False, batch: int = 65536) -> F32:
        """Seat bodies on `heights` at the height under each centre and combine by maximum.

        A body is a dome (half-spheroid, `height_m` high: a Rock) or, where
        `sphere`, a sphere of `diameter_m` with `height_m` of it exposed (a
        Boulder). Seats are read before any body is placed, so a rock never
        sits on another. Centres are snapped to the nearest grid node. Bodies
        are grouped by window size and stamped in vectorised batches; the
        caller counts them. Modifies and returns `heights`.
        """
        n = np.atleast_1d(np.asarray(north_m, dtype=np.float64))
        if n.size == 0:
            return heights
        e = np.broadcast_to(np.asarray(east_m, dtype=np.float64), n.shape)
        radius = np.broadcast_to(np.asarray(diameter_m, dtype=np.float64), n.shape) / 2
        height = np.broadcast_to(np.asarray(height_m, dtype=np.float64), n.shape)
        is_sphere = np.broadcast_to(np.asarray(sphere, dtype=bool), n.shape)
        s = self.spacing_m
        ci = np.rint((n - self.origin_ne_m[0]) / s).astype(np.int64)
        cj = np.rint((e - self.origin_ne_m[1]) / s).astype(np.int64)
        seat = heights[np.clip(ci, 0, self.shape[0] - 1), np.clip(cj, 0, self.shape[1] - 1)].astype(np.float64)
        half = np.maximum(np.ceil(radius / s - 1e-9), 0).astype(np.int64)
        for k in np.unique(half):
            group = np.nonzero(half == k)[0]
            d = np.arange(-k, k + 1)
            di, dj = np.meshgrid(d, d, indexing="ij")
            r2 = ((di * di + dj * dj) * (s * s)).astype(np.float64)[None, :, :]
            for start in range(0, group.size, max(1, batch // (2 * int(k) + 1) ** 2)):
                sel = group[start:start + max(1, batch // (2 * int(k) + 1) ** 2)]
                rad = radius[sel][:, None, None]
                hgt = height[sel][:, None, None]
                frac = np.sqrt(np.clip(1.0 - r2 / (rad * rad), 0.0, None))
                # dome: h * sqrt(1 - r^2/R^2); sphere: centre h - R above the seat
                z = np.where(is_sphere[sel][:, None, None], (hgt - rad) + rad * frac, hgt * frac)
                keep = (r2 < rad * rad) & (z > 0)
                ii = ci[sel][:, None, None] + di[None]
                jj = cj[sel][:, None, None] + dj[None]
                keep &= (ii >= 0) & (ii < self.shape[0]) & (jj >= 0) & (jj < self.shape[1])
                top = (z + seat[sel][:, None, None])[keep].astype(np.float32)
                np.maximum.at(heights, (ii[keep], jj[keep]), top)
        return heights
