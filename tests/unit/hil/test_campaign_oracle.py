"""The oracle site designator: nearest well-clear safe site within reach, chosen once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avgs_fsw.app import load_config
from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.steering import SteeringLimits
from avgs_fsw.errors import ParamError
from avgs_fsw.oracle import HazardOracle, OracleParams, max_divert_m, save_hazard_mask


def _mask() -> np.ndarray:
    """100 x 100 samples at 1 m, origin (-50, -50): all unsafe but a safe square and a safe sliver."""
    unsafe = np.ones((100, 100), dtype=bool)
    unsafe[60:80, 60:80] = False  # north 10..29 m, east 10..29 m: a 20 m square
    unsafe[45:48, 20:60] = False  # a 3 m wide strip at north -5..-3, east -30..9
    return unsafe


def test_nearest_site_with_the_clearance() -> None:
    o = HazardOracle(_mask(), (-50.0, -50.0), 1.0, OracleParams(margin_m=3.0))
    n, e = o.choose((0.0, 0.0), reach_m=100.0)
    # the strip is nearer but only 3 samples wide: the square's corner, 3 m from the nearest unsafe sample
    assert 12.0 <= n <= 27.0 and 12.0 <= e <= 27.0
    assert float(o.clearance_m[int(round(n + 50)), int(round(e + 50))]) >= 3.0
    assert (n, e) == (12.0, 12.0)
    # with no margin the strip wins (it is nearer the PIP)
    o0 = HazardOracle(_mask(), (-50.0, -50.0), 1.0, OracleParams(margin_m=0.0))
    n0, e0 = o0.choose((0.0, 0.0), reach_m=100.0)
    assert -5.0 <= n0 <= -3.0 and abs(e0) < 1.0


def test_out_of_reach_takes_the_most_clearance_within_reach() -> None:
    o = HazardOracle(_mask(), (-50.0, -50.0), 1.0, OracleParams(margin_m=3.0))
    n, e = o.choose((0.0, 0.0), reach_m=8.0)  # the square is 18 m away: only the strip is in reach
    assert -5.0 <= n <= -3.0 and abs(e) < 8.0
    # nothing at all in reach on the grid: the PIP itself
    assert o.choose((500.0, 500.0), reach_m=5.0) == (500.0, 500.0)


def test_designates_once_per_landing_and_resets() -> None:
    o = HazardOracle(_mask(), (-50.0, -50.0), 1.0, OracleParams(margin_m=2.0, reach_fraction=1.0))
    contour, limits = DescentContour(), SteeringLimits()
    assert o.designate(None, None, contour, limits) is None
    site = o.designate((0.0, 0.0), 30.0, contour, limits)
    assert site is not None
    assert o.designate((40.0, -40.0), 20.0, contour, limits) == site  # kept
    o.reset()
    assert o.designate((40.0, -40.0), 20.0, contour, limits) != site


def test_max_divert() -> None:
    lim = SteeringLimits(max_bias_speed_mps=25.0, max_bias_accel_mps2=1.5, min_time_to_go_s=1.0)
    assert max_divert_m(10.0, lim) == pytest.approx(0.5 * 15.0 * 10.0)  # accel bound
    assert max_divert_m(30.0, lim) == pytest.approx(0.5 * 25.0 * 30.0)  # speed bound
    assert max_divert_m(0.5, lim) == 0.0


def test_mask_file_round_trip_and_config(tmp_path: Path) -> None:
    path = save_hazard_mask(tmp_path / "m" / "unsafe.npz", _mask(), (-50.0, -50.0), 1.0)
    cfg = load_config(None, [f"oracle.mask={path}", "oracle.margin_m=3"])
    o = HazardOracle.from_file(cfg.oracle)
    assert o.shape == (100, 100) and o.spacing_m == 1.0 and o.origin_ne_m == (-50.0, -50.0)
    assert o.choose((0.0, 0.0), 100.0) == HazardOracle(_mask(), (-50.0, -50.0), 1.0,
                                                        OracleParams(margin_m=3.0)).choose((0.0, 0.0), 100.0)
    assert list((tmp_path / "m").iterdir()) == [path]  # no temporary left
    with pytest.raises(ParamError, match="no such file"):
        HazardOracle.from_file(OracleParams(mask=str(tmp_path / "none.npz")))
    np.savez(tmp_path / "bad.npz", heights=np.zeros((3, 3)))
    with pytest.raises(ParamError, match="not a hazard mask"):
        HazardOracle.from_file(OracleParams(mask=str(tmp_path / "bad.npz")))



def test_as_a_judge_it_designates_nothing_and_tells_the_clearance() -> None:
    o = HazardOracle(_mask(), (-50.0, -50.0), 1.0, OracleParams(role="judge"))
    assert o.designate((0.0, 0.0), 30.0, DescentContour(), SteeringLimits()) is None
    judge = o.footprint_judge
    assert judge is not None
    c = judge(np.array([[[20.0, 20.0], [0.0, 0.0]], [[-4.0, 0.0], [900.0, 0.0]]]))
    assert c.shape == (2, 2)
    assert c[0, 0] == pytest.approx(10.0, abs=0.5)  # the square's centre: 10 m to its edge
    assert c[0, 1] == 0.0 and c[1, 1] == 0.0  # unsafe ground; off the map
    assert 0.0 < c[1, 0] <= 2.0  # the 3 m strip
    assert HazardOracle(_mask(), (-50.0, -50.0), 1.0).footprint_judge is None  # the designator is no judge
