"""Scan rendering: footprint size, orientation, the paper's resolution model, prefiltering, parallax."""

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q, quat_from_euler
from avgs_fsw.core.scan import Scan, ScanRequest
from sim_bridge.camera import (
    CameraParams,
    GimbalParams,
    GimbalState,
    RadianceMap,
    camera_attitude,
    ground_points,
    render_mosaic,
    render_scan,
    subframes_to_mosaic,
    take_scan,
)
from sim_bridge.surface.model import Surface

SPACING = 0.1
IDEAL = CameraParams(shot_noise="off", electronic_noise_fs=0.0, psf_sigma_samples=0.0)


def flat_scene(radiance: np.ndarray, heights: np.ndarray | None = None) -> RadianceMap:
    h = np.zeros(radiance.shape, np.float32) if heights is None else heights.astype(np.float32)
    surface = Surface(h, np.ones(radiance.shape, np.float32), SPACING)
    return RadianceMap.build(surface, radiance.astype(np.float32))


def paint(rad: np.ndarray, north_m: float, east_m: float, size_m: float, value: float = 1.0
          ) -> tuple[float, float]:
    """A square of side size_m near (north, east), snapped to grid cells; returns its exact centre."""
    n = round(size_m / SPACING)
    i0 = round(north_m / SPACING - n / 2)
    j0 = round(east_m / SPACING - n / 2)
    rad[i0:i0 + n, j0:j0 + n] = value
    return (i0 + (n - 1) / 2) * SPACING, (j0 + (n - 1) / 2) * SPACING


def centroid(img: np.ndarray) -> tuple[float, float]:
    """Brightness-weighted (row, column) of an image."""
    r, c = np.indices(img.shape)
    w = img.astype(np.float64) / img.sum()
    return float((w * r).sum()), float((w * c).sum())


def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_nadir_footprint_has_the_expected_size() -> None:
    rad = np.zeros((1000, 1000), np.float32)
    paint(rad, 50.0, 50.0, 5.0)
    scene = flat_scene(rad)
    for alt_m, hw in ((100.0, 0.25), (200.0, 0.25), (137.0, 0.2)):
        req = ScanRequest(1, (0.0, 0.0), hw)
        img, info = render_mosaic(req, (50.0, 50.0, -alt_m), NADIR_NORTH_UP_Q, scene, IDEAL, rng())
        pitch_m = 2 * hw * alt_m / 300  # ground per sample
        expect = 5.0 / pitch_m
        assert info.footprint_m == pytest.approx(pitch_m, rel=1e-3)
        assert img.sum() == pytest.approx(expect ** 2, rel=0.02)  # light is conserved
        across = np.count_nonzero(img[150] > 0.5)
        assert abs(across - expect) <= 1.5, (alt_m, across, expect)
    n, e = ground_points(ScanRequest(1, (0.0, 0.0), 0.25), (50.0, 50.0, -100.0), NADIR_NORTH_UP_Q, scene, IDEAL)
    assert n.shape == (300, 300)
    # Top-left sample centre: north of the camera by (hw - half a sample) * H, west by the same.
    assert n[0, 0] == pytest.approx(50.0 + (0.25 - 0.25 / 300) * 100.0, abs=1e-3)
    assert e[0, 0] == pytest.approx(50.0 - (0.25 - 0.25 / 300) * 100.0, abs=1e-3)


def test_a_spot_north_east_of_nadir_is_upper_right() -> None:
    rad = np.zeros((1000, 1000), np.float32)
    cn, ce = paint(rad, 50.0 + 20.0, 50.0 + 20.0, 3.0)  # 20 m north, 20 m east of nadir
    scene = flat_scene(rad)
    req = ScanRequest(1, (0.0, 0.0), 0.3)
    sub = render_scan(req, (50.0, 50.0, -100.0), NADIR_NORTH_UP_Q, scene, IDEAL, rng())
    assert sub.shape == (3, 3, 100, 100) and sub.dtype == np.float32
    sums = sub.sum(axis=(2, 3))
    assert np.unravel_index(np.argmax(sums), sums.shape) == (0, 2)  # top row, right column
    assert sums.sum() == pytest.approx(sums[0, 2])
    # Inside the mosaic: u = east / H, v = -north / H; column (u + 0.3) / 0.002 - 0.5, row likewise.
    row, col = centroid(subframes_to_mosaic(sub))
    assert col == pytest.approx(((ce - 50.0) / 100.0 + 0.3) / 0.002 - 0.5, abs=0.01)
    assert row == pytest.approx((-(cn - 50.0) / 100.0 + 0.3) / 0.002 - 0.5, abs=0.01)
    # The same spot for a body facing east: image up = east, image right = south -> upper left.
    q = camera_attitude(quat_from_euler(0.0, 0.0, math.radians(90.0)), GimbalState(), GimbalParams())
    sums = render_scan(req, (50.0, 50.0, -100.0), q, scene, IDEAL, rng()).sum(axis=(2, 3))
    assert np.unravel_index(np.argmax(sums), sums.shape) == (0, 0)


def test_gimbal_pitch_brings_a_forward_spot_to_the_centre() -> None:
    rad = np.zeros((1200, 1200), np.float32)
    cn, ce = paint(rad, 30.0 + 60.0 * math.tan(math.radians(25.0)), 60.0, 0.4)  # small: no perspective bias
    scene = flat_scene(rad)
    pitch = math.atan2(cn - 30.0, 60.0)  # exactly at the painted centre
    q = camera_attitude((1.0, 0.0, 0.0, 0.0), GimbalState(pitch, 0.0), GimbalParams())
    img, _ = render_mosaic(ScanRequest(1, (0.0, 0.0), 0.1), (30.0, ce, -60.0), q, scene, IDEAL, rng())
    row, col = centroid(img)
    assert row == pytest.approx(149.5, abs=0.1)
    assert col == pytest.approx(149.5, abs=0.05)


def test_samples_are_block_means_of_the_grid_as_in_the_paper() -> None:
    """Ground resolution r = 4 d: each sample is the mean of the 4 x 4 grid points it covers."""
    g = np.random.default_rng(3)
    rad = g.random((1024, 1024), dtype=np.float32)
    scene = flat_scene(rad)
    # 100 x 100 samples over 40 m at 100 m: 0.4 m per sample; camera placed so that sample
    # centres fall on the centres of 4 x 4 blocks (north = (4k + 1.5) d).
    pn, pe = 0.4 * 150 - 19.65, 0.4 * 50 + 19.95
    req = ScanRequest(1, (0.0, 0.0), 0.2, grid=(1, 1), samples=(100, 100))
    img, info = render_mosaic(req, (pn, pe, -100.0), NADIR_NORTH_UP_Q, scene, IDEAL, rng())
    assert info.lod_min == pytest.approx(2.0, abs=1e-3)
    r = np.arange(100)
    north = pn + 19.8 - 0.4 * r  # row r, top = north
    east = pe - 19.8 + 0.4 * r
    ki = np.rint((north / SPACING - 1.5) / 4).astype(int)
    kj = np.rint((east / SPACING - 1.5) / 4).astype(int)
    blocks = rad.reshape(256, 4, 256, 4).mean(axis=(1, 3))
    np.testing.assert_allclose(img, blocks[np.ix_(ki, kj)], atol=2e-3)


def test_a_fine_checkerboard_seen_from_high_averages_to_its_mean() -> None:
    ii, jj = np.indices((1600, 1600))
    rad = ((ii + jj) % 2).astype(np.float32)  # 0.1 m squares
    scene = flat_scene(rad)
    req = ScanRequest(1, (0.0, 0.0), 0.2)
    pose = ((80.0, 80.0, -300.0), quat_from_euler(0.0, 0.0, 0.37))  # rotated: no lucky alignment
    q = camera_attitude(pose[1], GimbalState(), GimbalParams())
    img, info = render_mosaic(req, pose[0], q, scene, IDEAL, rng())
    assert info.footprint_m == pytest.approx(0.4, rel=0.01)
    assert img.mean() == pytest.approx(0.5, abs=0.01)
    assert img.std() < 0.01
    # Point sampling (no prefilter) aliases the same checkerboard into strong false contrast.
    raw, _ = render_mosaic(req, pose[0], q, scene, CameraParams(shot_noise="off", electronic_noise_fs=0.0,
                                                                psf_sigma_samples=0.0, prefilter=False), rng())
    assert raw.std() > 0.1


def test_relief_shows_parallax_only_with_height_refinement() -> None:
    rad = np.zeros((1000, 1000), np.float32)
    heights = np.zeros((1000, 1000), np.float32)
    heights[350:650, 650:950] = 20.0  # a 30 m x 30 m, 20 m high plateau centred 30 m east
    paint(rad, 50.0, 80.0, 2.0)  # a mark on its top, 30 m east of nadir
    scene = flat_scene(rad, heights)
    req = ScanRequest(1, (0.0, 0.0), 0.45)
    pose = ((50.0, 50.0, -100.0), NADIR_NORTH_UP_Q)
    img, _ = render_mosaic(req, *pose, scene, IDEAL, rng())
    du = 0.9 / 300
    u = -0.45 + (np.nonzero(img > 0.5)[1].mean() + 0.5) * du
    assert u == pytest.approx(30.0 / (100.0 - 20.0), abs=1.5 * du)
    flat, info = render_mosaic(req, *pose, scene, CameraParams(shot_noise="off", electronic_noise_fs=0.0,
                                                                psf_sigma_samples=0.0, refine_iterations=0), rng())
    u_flat = -0.45 + (np.nonzero(flat > 0.5)[1].mean() + 0.5) * du
    assert u_flat == pytest.approx(30.0 / (100.0 - info.ground_height_m), abs=1.5 * du)
    assert abs(u_flat - u) > 5 * du


def test_optics_blur_has_the_configured_width() -> None:
    rad = np.zeros((800, 800), np.float32)
    rad[:, 400:] = 1.0  # an edge along north at east = 40 m
    scene = flat_scene(rad)
    req = ScanRequest(1, (0.0, 0.0), 0.15, grid=(1, 1), samples=(100, 100))
    pose = ((40.0, 40.0 + 0.05, -100.0), NADIR_NORTH_UP_Q)  # 0.3 m samples, edge on a sample border

    def edge_sigma(sigma: float) -> float:
        p = CameraParams(shot_noise="off", electronic_noise_fs=0.0, psf_sigma_samples=sigma)
        img, _ = render_mosaic(req, *pose, scene, p, rng())
        d = np.diff(img.mean(axis=0).astype(np.float64))
        x = np.arange(d.size)
        m = (d * x).sum() / d.sum()
        return float(math.sqrt((d * (x - m) ** 2).sum() / d.sum()))

    s0, s3 = edge_sigma(0.0), edge_sigma(3.0)
    assert s0 < 1.0
    assert math.sqrt(s3 ** 2 - s0 ** 2) == pytest.approx(3.0, rel=0.1)


def test_take_scan_fills_the_frame() -> None:
    rad = np.full((500, 500), 0.4, np.float32)
    scene = flat_scene(rad)
    req = ScanRequest(9, (0.0, 0.0), 0.2, grid=(2, 3), samples=(20, 30))
    scan = take_scan(req, (25.0, 25.0, -80.0), NADIR_NORTH_UP_Q, scene, CameraParams(), rng(),
                     frame_counter=12, t_exposure_us=3_000_000)
    assert isinstance(scan, Scan)
    assert scan.subframes.shape == (2, 3, 20, 30) and scan.subframes.dtype == np.float32
    assert scan.frame_counter == 12 and scan.t_exposure_us == 3_000_000
    assert scan.request == req and scan.extra["clipped"] == 0.0
    assert scan.camera_pos_ned_m == (25.0, 25.0, -80.0)
    assert scan.pixel_clock_hz == CameraParams().pixel_clock_hz
    assert scan.subframes.mean() == pytest.approx(0.4, abs=0.01)


def test_off_the_surface_is_the_outside_radiance() -> None:
    rad = np.full((200, 200), 0.8, np.float32)
    scene = flat_scene(rad)
    p = CameraParams(shot_noise="off", electronic_noise_fs=0.0, psf_sigma_samples=0.0, outside_radiance=0.1,
                     outside="constant")
    img, info = render_mosaic(ScanRequest(1, (0.0, 0.0), 0.15), (10.0, 0.0, -50.0), NADIR_NORTH_UP_Q, scene,
                              p, rng())
    assert info.outside_fraction == pytest.approx(0.5, abs=0.02)  # the western half is off the grid
    assert img[:, :140].max() == pytest.approx(0.1, abs=1e-6)
    assert img[:, 160:].min() == pytest.approx(0.8, abs=1e-6)
    # Looking above the horizon sees nothing either.
    q = camera_attitude((1.0, 0.0, 0.0, 0.0), GimbalState(math.radians(90.0), 0.0), GimbalParams())
    img, _ = render_mosaic(ScanRequest(1, (0.0, -0.3), 0.1), (10.0, 10.0, -50.0), q, scene, p, rng())
    assert img.max() == pytest.approx(0.1, abs=1e-6)


def test_off_the_surface_mirrors_the_terrain_by_default() -> None:
    """The world goes on past the map: a half-bright map seen across its west edge shows its mirror."""
    rad = np.full((200, 200), 0.8, np.float32)
    rad[:, :20] = 0.3  # a dark strip along the west edge
    scene = flat_scene(rad)
    p = CameraParams(shot_noise="off", electronic_noise_fs=0.0, psf_sigma_samples=0.0)
    assert p.outside == "mirror"
    img, info = render_mosaic(ScanRequest(1, (0.0, 0.0), 0.15), (10.0, 0.0, -50.0), NADIR_NORTH_UP_Q, scene,
                              p, rng())
    assert info.outside_fraction == pytest.approx(0.5, abs=0.02)
    # no black void: beyond the edge the dark strip appears again, then the bright ground
    assert img.min() > 0.25
    cols = img.mean(axis=0)
    assert cols[:60].max() == pytest.approx(0.8, abs=0.02)
    assert (cols[100:200] < 0.5).any()
