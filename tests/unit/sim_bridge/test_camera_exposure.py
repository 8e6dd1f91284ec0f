"""The dissector charged honestly: the aperture's angular blur, the zoom, the exposure's time, several rasters."""

import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import Raster, ScanRequest
from sim_bridge.camera import CameraParams, RadianceMap, ScanRefused, place_scan, take_scan
from sim_bridge.camera.fov import exposure_time_s, raster_start_times_s, raster_time_s
from sim_bridge.camera.render import raster_blur_samples
from sim_bridge.surface.model import Surface

NOMINAL = ScanRequest(1, (0.0, 0.0), math.tan(math.radians(10.0)))  # guidance's 20 deg, 3 x 3 x 100 x 100


def textured_scene(n: int = 400, seed: int = 3) -> RadianceMap:
    rad = np.random.default_rng(seed).uniform(0.2, 0.8, (n, n)).astype(np.float32)
    surface = Surface(np.zeros((n, n), np.float32), np.ones((n, n), np.float32), 0.1)
    return RadianceMap.build(surface, rad)


def shoot(req: ScanRequest, params: CameraParams, scene: RadianceMap, alt_m: float = 1000.0, seed: int = 7):
    return take_scan(req, (20.0, 20.0, -alt_m), NADIR_NORTH_UP_Q, scene, params, np.random.default_rng(seed),
                     frame_counter=1, t_exposure_us=0)


def test_the_nominal_scan_keeps_the_video_chains_blur_and_fits_the_cycle() -> None:
    p = CameraParams()
    assert raster_blur_samples(NOMINAL.raster0, p) == (p.psf_sigma_samples, p.psf_sigma_samples)
    assert exposure_time_s(NOMINAL, p) == pytest.approx(91_942 / 100e3)
    assert place_scan(NOMINAL, p).exposure_s < p.max_exposure_s


def test_a_finer_raster_is_no_free_zoom() -> None:
    """A raster ten times finer than the aperture at zoom 1 is blurred by the aperture; zoom 10 sharpens it."""
    p = CameraParams(shot_noise="off", electronic_noise_fs=0.0)
    scene = textured_scene()
    fine = ScanRequest(1, (0.0, 0.0), 0.005, grid=(1, 1), samples=(100, 100))  # pitch 0.1 mrad: 0.1 m at 1 km
    assert raster_blur_samples(fine.raster0, p)[0] == pytest.approx(3.0)
    zoomed = ScanRequest(1, (0.0, 0.0), 0.005, grid=(1, 1), samples=(100, 100), zoom=10.0)
    assert raster_blur_samples(zoomed.raster0, p)[0] == p.psf_sigma_samples
    sd_wide = float(np.std(shoot(fine, p, scene).subframes))
    sd_zoom = float(np.std(shoot(zoomed, p, scene).subframes))
    assert sd_wide < 0.6 * sd_zoom


def test_an_exposure_over_the_cycles_budget_is_refused() -> None:
    p = CameraParams()
    big = ScanRequest(1, (0.0, 0.0), 0.1, grid=(3, 3), samples=(110, 110))  # 1.1 s of samples
    with pytest.raises(ScanRefused, match="exceeds max_exposure_s"):
        place_scan(big, p)
    two = ScanRequest(1, (0.0, 0.0), 0.1, extra_rasters=(Raster((0.0, 0.0), 0.01, (1, 1), (100, 100)),))
    with pytest.raises(ScanRefused, match="2 rasters"):
        place_scan(two, p)  # the nominal survey and one fine raster: 1.02 s


def test_the_exposure_is_charged_samples_retraces_settles_and_zoom_changes() -> None:
    p = CameraParams()
    survey = ScanRequest(1, (0.0, 0.0), 0.1, grid=(3, 3), samples=(60, 60))
    fine = Raster((0.05, 0.0), 0.01, (1, 1), (100, 100), zoom=3.0)
    fine2 = Raster((-0.05, 0.0), 0.01, (1, 1), (100, 100), zoom=3.0)
    req = ScanRequest(1, (0.0, 0.0), 0.1, grid=(3, 3), samples=(60, 60), extra_rasters=(fine, fine2))
    t_survey = raster_time_s(survey.raster0, p)
    t_fine = raster_time_s(fine, p)
    assert t_survey == pytest.approx((9 * 3600 + 9 * 59 * 2 + 8 * 20) / 100e3)
    assert t_fine == pytest.approx((10_000 + 99 * 2) / 100e3)
    starts = raster_start_times_s(req, p)
    assert starts[1] == pytest.approx(t_survey + p.raster_settle_s + p.zoom_change_s)
    assert starts[2] == pytest.approx(starts[1] + t_fine + p.raster_settle_s)  # same zoom: no change
    # the last raster is at zoom 3, the first at 1: the zoom goes back before the next exposure
    assert exposure_time_s(req, p) == pytest.approx(starts[2] + t_fine + p.zoom_change_s)
    same = ScanRequest(1, (0.0, 0.0), 0.1, grid=(3, 3), samples=(60, 60), zoom=3.0, extra_rasters=(fine, fine2))
    assert exposure_time_s(same, p) == pytest.approx(exposure_time_s(req, p) - 2 * p.zoom_change_s)


@pytest.mark.parametrize(("raster", "why"), [
    (Raster((math.nan, 0.0), 0.01), "finite"),
    (Raster((0.0, 0.0), math.inf), "finite"),
    (Raster((0.0, 0.0), -0.01), "positive"),
    (Raster((0.0, 0.0), 0.01, (0, 1)), "positive"),
    (Raster((0.0, 0.0), 0.01, zoom=0.5), "zoom"),
    (Raster((0.0, 0.0), 0.01, zoom=11.0), "zoom"),
    (Raster((0.0, 0.0), 0.01, zoom=math.nan), "zoom"),
])
def test_a_bad_extra_raster_is_refused_naming_it(raster: Raster, why: str) -> None:
    req = ScanRequest(4, (0.0, 0.0), 0.05, grid=(1, 1), samples=(10, 10), extra_rasters=(raster,))
    with pytest.raises(ScanRefused, match=f"raster 1: .*{why}"):
        place_scan(req, CameraParams())


def test_absurd_raster_counts_and_sizes_are_refused() -> None:
    p = CameraParams()
    many = tuple(Raster((0.0, 0.0), 0.01, (1, 1), (4, 4)) for _ in range(p.max_rasters))
    with pytest.raises(ScanRefused, match="max_rasters"):
        place_scan(ScanRequest(1, (0.0, 0.0), 0.01, grid=(1, 1), samples=(4, 4), extra_rasters=many), p)
    huge = (Raster((0.0, 0.0), 0.01, (15, 15), (4096, 4096)),)
    with pytest.raises(ScanRefused, match="max_scan_samples"):
        place_scan(ScanRequest(1, (0.0, 0.0), 0.01, grid=(1, 1), samples=(4, 4), extra_rasters=huge), p)


def test_the_zoom_narrows_the_field_of_view() -> None:
    """A raster that fits at zoom 1 reaches outside at zoom 4: clipped (or refused) like any other."""
    p = CameraParams()
    t = math.tan(math.radians(30.0))
    r = Raster((0.3, 0.0), 0.02, zoom=4.0)
    req = ScanRequest(1, (0.0, 0.0), 0.05, grid=(1, 1), samples=(10, 10), extra_rasters=(r,))
    placed = place_scan(req, p)
    assert placed.raster_clipped == (False, True)
    got = placed.request.extra_rasters[0]
    assert abs(got.center_tan[0]) + got.half_width_tan <= t / 4.0 + 1e-9
    with pytest.raises(ScanRefused, match="at zoom 4"):
        place_scan(req, CameraParams(tfv_policy="refuse"))


def test_extra_rasters_leave_raster_zero_as_it_was_and_come_back_in_order() -> None:
    p = CameraParams()
    scene = textured_scene()
    survey = ScanRequest(3, (0.0, 0.0), 0.008, grid=(3, 3), samples=(40, 40))
    fines = (Raster((0.004, 0.0), 0.001, (1, 1), (64, 64), zoom=5.0), Raster((-0.004, 0.002), 0.001, (1, 2), (32, 16)))
    alone = shoot(survey, p, scene)
    both = shoot(ScanRequest(3, (0.0, 0.0), 0.008, grid=(3, 3), samples=(40, 40), extra_rasters=fines), p, scene)
    assert np.array_equal(alone.subframes, both.subframes)  # the same noise draws: bit for bit
    assert alone.format_version == 2 and both.format_version == 3
    assert [a.shape for a in both.extra_subframes] == [(1, 1, 64, 64), (1, 2, 32, 16)]
    assert both.extra["rasters"] == 3.0 and both.extra["exposure_s"] == pytest.approx(exposure_time_s(both.request, p))
    assert 0.0 < both.extra["t_start_s_1"] < both.extra["t_start_s_2"]
    assert "exposure_s" in alone.extra and "rasters" not in alone.extra
