"""A guidance state survives a JSON snapshot exactly; a snapshot that does not fit is refused by field."""

from __future__ import annotations

import json
import math

import pytest

from avgs_fsw.core.geometry import CameraPose
from avgs_fsw.core.guidance import GuidanceState, Mode
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.core.snapshot import SnapshotError, from_plain, to_plain
from avgs_fsw.core.steering import BiasPlan


def _busy_state() -> GuidanceState:
    return GuidanceState(
        mode=Mode.TRACK, t_us=12_000_000, mode_since_us=9_000_000, last_state_t_us=12_000_000,
        last_scan_t_us=11_000_000, last_scan_key=(7, 7),
        outstanding=ScanRequest(request_id=8, center_tan=(0.1 / 3, -0.2), half_width_tan=0.0523,
                                t_request_us=12_000_000),
        outstanding_t_us=12_000_000,
        outstanding_pose=CameraPose((1.5, -2.25, -612.125), (0.5, 0.5, 0.5, 0.5)),
        outstanding_vel_ned_mps=(3.0, -1.0 / 7, 55.0), outstanding_site_index=(0, 2),
        outstanding_target_ne_m=(10.0, 20.0), outstanding_site_known=True, next_request_id=9,
        site_index=(1, 1), site_ne_m=(123.456789012345, -98.7654321),
        plan=BiasPlan((0.3, -0.4), 21.5, (3.0, -4.0), (3.2, -4.3), "accel"), plan_start_us=11_000_000,
        bias_cmd_ne_mps=(0.25, -0.35), bias_est_ne_mps=(0.2, -0.3), bias_est_t_us=12_000_000,
        extra_dv_mps=math.pi, gimbal_yaw_deg=float("nan"), site_bound_ne_m=(-1.0, 1.0, -2.0, 2.0),
        fallback_reason=None, cycles=12, decisions=9, scans_requested=10, scans_accepted=9, fallbacks=1)


def test_a_busy_guidance_state_round_trips_exactly_through_json() -> None:
    state = _busy_state()
    back = from_plain(GuidanceState, json.loads(json.dumps(to_plain(state))))
    assert math.isnan(back.gimbal_yaw_deg or 0.0)
    from dataclasses import replace
    assert replace(back, gimbal_yaw_deg=None) == replace(state, gimbal_yaw_deg=None)
    assert back.site_ne_m == state.site_ne_m  # bit for bit
    assert back.mode is Mode.TRACK and isinstance(back.plan, BiasPlan)


@pytest.mark.parametrize(("change", "word"), [
    ({"mode": "cruise"}, "mode"), ({"cycles": "12"}, "cycles"), ({"site_ne_m": [1.0]}, "site_ne_m"),
    ({"plan": {"v0_ne_mps": [0, 0]}}, "plan"), ({"bogus": 1}, "bogus"),
])
def test_a_snapshot_that_does_not_fit_is_refused_naming_the_field(change: dict[str, object], word: str) -> None:
    data = to_plain(_busy_state())
    data.update(change)
    with pytest.raises(SnapshotError, match=word):
        from_plain(GuidanceState, data)
