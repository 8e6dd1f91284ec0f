"""Link quality from MAVLink sequence numbers: gaps are losses, late and duplicate packets are not, a silence
(a sender that restarted) starts the count again; over real UDP, the gaps both ends count are the datagrams a
lossy relay dropped."""

from __future__ import annotations

import time

import pytest

from avgs_fsw.core.rotation import quat_from_euler
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.mavlink import SequenceGaps

pytestmark = pytest.mark.timeout(60)


def state_at(t_us: int) -> VehicleState:
    return VehicleState(t_us=t_us, pos_ned_m=(12.5, -40.25, -812.0), vel_ned_mps=(3.5, -1.25, 42.0),
                        att_q_wxyz=quat_from_euler(0.05, -0.1, 0.7), alt_agl_m=809.5, landed=False)


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_gaps_are_losses_late_and_repeated_numbers_are_not() -> None:
    clock = _Clock()
    g = SequenceGaps(clock)
    src = (1, 1)
    for seq in (250, 251, 252, 255, 0, 1):  # 253, 254 lost; the numbers wrap at 256
        g.note(src, seq)
        clock.t += 0.01
    assert (g.received, g.lost, g.late) == (6, 2, 0)
    g.note(src, 1)   # a duplicate
    g.note(src, 0)   # one that was overtaken
    assert (g.lost, g.late) == (2, 2)
    g.note((1, 154), 77)  # another component numbers its own packets
    g.note((1, 154), 79)
    assert g.lost == 3
    assert g.loss_fraction == pytest.approx(3 / (3 + 10))


def test_a_silence_starts_the_count_again() -> None:
    clock = _Clock()
    g = SequenceGaps(clock, resync_s=1.0)
    g.note((1, 196), 100)
    clock.t += 0.5
    g.note((1, 196), 101)
    clock.t += 3.0  # the sender was gone (killed, restarted): it numbers from 0 again
    g.note((1, 196), 0)
    assert (g.lost, g.silences) == (0, 1)
    clock.t += 0.1
    g.note((1, 196), 3)
    assert g.lost == 2


def test_both_ends_count_what_a_lossy_relay_dropped() -> None:
    from avgs_fsw.link.mavlink import FswLink
    from hil.faults import DatagramRelay, parse_fault_spec
    from sim_bridge.link.mavlink_vehicle import VehicleLink

    vehicle = VehicleLink("udpin:127.0.0.1:0", None)
    port = vehicle.fsw_transport.local_address[1]  # type: ignore[index]
    relay = DatagramRelay(("127.0.0.1", port), parse_fault_spec("loss=0.25,seed=5")).start()
    fsw = FswLink(f"udpout:127.0.0.1:{relay.fsw_port}")
    try:
        deadline = time.monotonic() + 10.0
        while vehicle.fsw_heartbeat is None and time.monotonic() < deadline:
            fsw.send_heartbeat()
            vehicle.pump(0.05)
        assert vehicle.fsw_heartbeat is not None
        for k in range(1, 301):
            vehicle.publish_state(state_at(k * 10_000), force=True)
            fsw.send_link_quality()
            fsw.poll(0.002)
            vehicle.pump(0.0)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            fsw.poll(0.02)
            vehicle.pump(0.0)
        up, down = relay.stats.up, relay.stats.down
        fsw_side = fsw.link_quality()
        vehicle_side = vehicle.link_quality()
        # every datagram dropped between two that arrived is a gap the receiver counted (the ones lost
        # before the first or after the last arrival are not seen by anyone)
        assert down.lost > 300 and 0 <= down.lost - fsw_side["lost"] <= 20, (down, fsw_side)
        assert up.lost > 50 and 0 <= up.lost - vehicle_side["lost"] <= 5, (up, vehicle_side)
        assert fsw_side["loss_fraction"] == pytest.approx(0.25, abs=0.05)
    finally:
        fsw.close()
        vehicle.close()
        relay.stop()
