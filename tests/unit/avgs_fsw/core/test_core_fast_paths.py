"""The guidance step's faster forms give the numbers of what they replace, to the last bit: the work arrays,
the direct filter and box sums, the plan loop and the prediction's throttle law."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from scipy import signal

from avgs_fsw.core import labrating, planning, spot
from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.guidance import GuidanceParams, achieved_displacements
from avgs_fsw.core.impact import predict_impact, throttle_law
from avgs_fsw.core.labrating import lab_filter
from avgs_fsw.core.workspace import work_array, work_f64
from avgs_fsw.errors import InputError


def _bits(x: float) -> str:
    return "nan" if math.isnan(x) else float(x).hex()


def _prediction(alt_m: float = 400.0):  # type: ignore[no-untyped-def]
    contour = DescentContour()
    return predict_impact((0.0, 0.0, -alt_m), (20.0, -5.0, contour.reference_speed_mps(alt_m)), alt_m, contour,
                          keep_path=True, path_spacing_s=1.0)


def test_plans_from_the_ground_fly_nothing() -> None:
    pred = _prediction(10.0)  # already in the constant-velocity phase
    assert achieved_displacements((1.0, 2.0), [(3.0, 4.0), (5.0, 6.0)], 10.0, pred, GuidanceParams()) == \
        [(0.0, 0.0), (0.0, 0.0)]


def _signals(n_signals: int = 9, n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(11)
    return 0.3 + 0.2 * rng.random((n_signals, n)) + 0.1 * np.sin(np.arange(n) / 37.0)


@pytest.mark.parametrize("kind, corners", [("lowpass", (30e3,)), ("lowpass", (20.0,)), ("bandpass", (30.0, 9e3)),
                                           ("bandpass", (1e3, 30e3))])
def test_lab_filter_is_sosfilt_settled_on_the_first_sample(kind: str, corners: tuple[float, ...]) -> None:
    sos = labrating._sos(kind, 2, corners, 100e3)
    assert sos is not None
    x = _signals()
    zi = signal.sosfilt_zi(sos)[:, None, :] * x[None, :, :1]
    want, _ = signal.sosfilt(sos, x, axis=-1, zi=zi)
    assert np.array_equal(lab_filter(sos, x), want)


def test_lab_filter_refuses_one_signal_without_a_batch_axis() -> None:
    sos = labrating._sos("lowpass", 2, (20.0,), 100e3)
    assert sos is not None
    with pytest.raises(InputError, match="batch, time"):
        lab_filter(sos, np.ones(100))


def _integral_box_sums(a: np.ndarray, w: int, step: int) -> np.ndarray:
    s = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    s[1:, 1:] = a.cumsum(axis=0).cumsum(axis=1)
    out: np.ndarray = (s[w:, w:] - s[:-w, w:] - s[w:, :-w] + s[:-w, :-w])[::step, ::step]
    return out


@pytest.mark.parametrize("w, step", [(40, 10), (37, 9), (13, 3), (2, 1), (300, 75), (8, 8), (5, 7)])
def test_box_sums_are_the_integral_images(w: int, step: int) -> None:
    rng = np.random.default_rng(w * 100 + step)
    scan = rng.random((300, 300), dtype=np.float32).astype(np.float64)  # a camera's samples: exact sums
    assert np.array_equal(spot._box_sums(scan, w, step), _integral_box_sums(scan, w, step))
    wide = rng.normal(size=(300, 300)) * 1e3
    np.testing.assert_allclose(spot._box_sums(wide, w, step), _integral_box_sums(wide, w, step), rtol=0, atol=1e-7)


def test_nanmedian_is_numpys() -> None:
    rng = np.random.default_rng(5)
    for n in range(1, 14):
        v = rng.normal(size=n)
        v[rng.random(n) < 0.3] = np.nan
        want = float(np.nanmedian(v)) if not np.isnan(v).all() else math.nan
        assert _bits(planning._nanmedian(v)) == _bits(want)


def test_work_arrays_are_kept_per_name_shape_dtype_and_thread() -> None:
    a = work_f64("test.a", (4, 5))
    assert work_f64("test.a", (4, 5)) is a
    assert work_f64("test.b", (4, 5)) is not a and work_f64("test.a", (5, 4)) is not a
    assert work_array("test.a", (4, 5), np.float32).dtype == np.float32
    other: list[np.ndarray] = []
    t = threading.Thread(target=lambda: other.append(work_f64("test.a", (4, 5))))
    t.start()
    t.join()
    assert other[0] is not a


@pytest.mark.parametrize("limits", [(0.0, math.inf), (0.0, 20.0), (2.0, 6.0)])
def test_the_predictions_throttle_law_is_the_contours(limits: tuple[float, float]) -> None:
    contour = DescentContour()
    law = throttle_law(contour, *limits)
    rng = np.random.default_rng(2)
    for v, psi, h in zip(rng.uniform(0.0, 80.0, 3000), rng.uniform(0.0, 1.6, 3000), rng.uniform(-5.0, 1500.0, 3000),
                         strict=True):
        want = contour.thrust_accel_mps2(float(v), float(psi), float(h), *limits)
        assert _bits(law(float(v), math.cos(float(psi)), float(h))) == _bits(want)
    assert law(10.0, 1.0, contour.const_velocity_alt_m) == contour.thrust_accel_mps2(10.0, 0.0, 15.0, *limits)

