"""The complementary filter on the navigation position: less noise, no lag, restarts when time jumps."""

from __future__ import annotations

import numpy as np
import pytest

from avgs_fsw.core.navfilter import PositionFilter
from avgs_fsw.errors import InputError

DT_US = 50_000  # 20 Hz, as the simulator sends LOCAL_POSITION_NED


def _fly(f: PositionFilter, n: int, rng: np.random.Generator, sigma_p: float, sigma_v: float,
         accel: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Raw and filtered errors (north) over n fixes of a vehicle accelerating north at `accel`."""
    raw, est = [], []
    for k in range(n):
        t = k * DT_US / 1e6
        p_true = (30.0 * t + 0.5 * accel * t * t, -2.0 * t, -500.0 + 10.0 * t)
        v_true = (30.0 + accel * t, -2.0, 10.0)
        z = tuple(p + sigma_p * rng.standard_normal() for p in p_true)
        v = tuple(x + sigma_v * rng.standard_normal() for x in v_true)
        e = f.update(k * DT_US, z, v)  # type: ignore[arg-type]
        raw.append(z[0] - p_true[0])
        est.append(e[0] - p_true[0])
    return np.array(raw), np.array(est)


def test_it_averages_the_fix_noise_as_its_time_constant_says() -> None:
    raw, est = _fly(PositionFilter(2.0), 2000, np.random.default_rng(1), 0.5, 0.05)
    settled = est[200:]
    # alpha = 0.025: sqrt((alpha^2 0.25 + 0.05^2 0.05^2) / (2 alpha)) = 0.057 m
    assert np.std(raw) == pytest.approx(0.5, rel=0.1)
    assert np.std(settled) == pytest.approx(0.057, rel=0.25)
    assert abs(np.mean(settled)) < 0.03


def test_it_does_not_lag_an_acceleration_the_velocity_shows() -> None:
    _, est = _fly(PositionFilter(2.0), 400, np.random.default_rng(2), 0.0, 0.0, accel=2.0)
    assert np.max(np.abs(est)) < 1e-6  # exact fixes and velocities stay exact while accelerating


def test_it_starts_again_on_a_clock_reset_or_a_gap_and_keeps_a_repeated_fix() -> None:
    f = PositionFilter(2.0, max_gap_s=1.0)
    assert f.update(1_000_000, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)) == (1.0, 2.0, 3.0)  # the first fix as it is
    pulled = f.update(1_050_000, (2.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    assert pulled[0] == pytest.approx(1.0 + 0.025 * 1.0)
    assert f.update(1_050_000, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0)) == pulled  # the same time again: unchanged
    assert f.update(500_000, (7.0, 7.0, 7.0), (0.0, 0.0, 0.0)) == (7.0, 7.0, 7.0)  # the clock went back
    assert f.update(2_000_000, (5.0, 5.0, 5.0), (0.0, 0.0, 0.0)) == (5.0, 5.0, 5.0)  # 1.5 s gap
    f.reset()
    assert f.update(2_050_000, (4.0, 4.0, 4.0), (0.0, 0.0, 0.0)) == (4.0, 4.0, 4.0)


@pytest.mark.parametrize(("tau", "gap"), [(0.0, 1.0), (-1.0, 1.0), (float("nan"), 1.0), (2.0, 0.0)])
def test_bad_time_constants_are_named(tau: float, gap: float) -> None:
    with pytest.raises(InputError, match="position filter"):
        PositionFilter(tau, max_gap_s=gap)
