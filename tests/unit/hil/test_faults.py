"""The fault relay on real UDP sockets: what it drops, delays, duplicates and blacks out, and that it is seeded."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hil.errors import UsageError
from hil.faults import DatagramRelay, FaultSpec, fault_outcomes, parse_fault_plan, parse_fault_spec

pytestmark = pytest.mark.timeout(60)


def test_specs_parse_and_bad_ones_name_the_key() -> None:
    s = parse_fault_spec("loss=0.3,delay_ms=20,seed=4")
    assert (s.up_loss, s.down_loss, s.delay_ms, s.seed) == (0.3, 0.3, 20.0, 4)
    assert parse_fault_spec("loss=0.1,loss_up=0.5").up_loss == 0.5
    assert parse_fault_spec("kill_fsw_alt_m=400,restart_after_s=1").kill_fsw_alt_m == 400.0
    assert parse_fault_spec("none") == FaultSpec() and parse_fault_spec("") == FaultSpec()
    assert parse_fault_spec(s.to_text()) == s
    for bad, word in (("loss=2", "loss=2 is outside 0..1"), ("los=0.1", "unknown key 'los'"),
                      ("loss", "not key=value"), ("loss=x", "not a number"), ("loss=0.1,loss=0.2", "twice"),
                      ("blackout_s=5", "needs blackout_alt_m"), ("restart_after_s=1", "needs kill_fsw_alt_m"),
                      ("delay_ms=nan", "outside")):
        with pytest.raises(UsageError, match=word):
            parse_fault_spec(bad)


class _Ends:
    """A vehicle socket and a flight-software socket joined through a relay."""

    def __init__(self, spec: FaultSpec, quiet_s: float = 0.05) -> None:
        """`quiet_s`: how long a silence ends a read (longer than any delay the spec adds)."""
        self.vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle.bind(("127.0.0.1", 0))
        self.vehicle.settimeout(quiet_s)
        self.relay = DatagramRelay(self.vehicle.getsockname(), spec).start()
        self.fsw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fsw.bind(("127.0.0.1", 0))
        self.fsw.connect(("127.0.0.1", self.relay.fsw_port))
        self.fsw.settimeout(0.05)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def up(self, payloads: list[bytes]) -> list[bytes]:
        got: list[bytes] = []
        for i in range(0, len(payloads), 100):  # in batches the socket buffers hold
            for p in payloads[i:i + 100]:
                self.fsw.send(p)
            got += _drain(self.vehicle, 100)
        quiet = self.vehicle.gettimeout()
        self.vehicle.settimeout(max(quiet or 0.0, 0.5))  # the last ones, however busy the machine
        got += _drain(self.vehicle, len(payloads))
        self.vehicle.settimeout(quiet)
        return got

    def close(self) -> None:
        self.relay.stop()
        self.vehicle.close()
        self.fsw.close()


def _drain(sock: socket.socket, most: int) -> list[bytes]:
    """What arrives until a quiet moment (at most twice `most` datagrams)."""
    got: list[bytes] = []
    while len(got) < 2 * most:
        try:
            got.append(sock.recv(65535))
        except TimeoutError:
            break
    return got


def _packets(n: int) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=196)
    return [mav.named_value_int_encode(i, b"AVGS_CYC", i).pack(mav) for i in range(n)]


def test_loss_drops_about_the_fraction_asked_and_the_same_datagrams_every_time() -> None:
    packets = _packets(2000)
    kept = []
    for _ in range(2):
        ends = _Ends(parse_fault_spec("loss=0.3,seed=9"))
        try:
            got = ends.up(packets)
            kept.append({bytes(p[10:]) for p in got})
            assert ends.relay.stats.up.lost + len(got) == len(packets)
        finally:
            ends.close()
    assert 0.25 < 1 - len(kept[0]) / len(packets) < 0.35
    assert kept[0] == kept[1]  # seeded from the content: the same datagrams are lost
    ends = _Ends(parse_fault_spec("loss=0.3,seed=10"))
    try:
        assert {bytes(p[10:]) for p in ends.up(packets)} != kept[0]
    finally:
        ends.close()


def test_duplicates_and_one_way_loss() -> None:
    ends = _Ends(parse_fault_spec("duplicate=1,loss_down=1"))
    try:
        got = ends.up(_packets(50))
        assert len(got) == 100 and ends.relay.stats.up.duplicated == 50
        ends.vehicle.sendto(b"\xfdhello", ("127.0.0.1", ends.relay._veh_sock.getsockname()[1]))
        time.sleep(0.1)
        assert _drain(ends.fsw, 1) == [] and ends.relay.stats.down.lost == 1
    finally:
        ends.close()


def test_a_blackout_starts_at_the_height_and_lasts_its_vehicle_time() -> None:
    ends = _Ends(parse_fault_spec("blackout_s=3,blackout_alt_m=400"))
    relay_addr = ("127.0.0.1", ends.relay._veh_sock.getsockname()[1])
    try:
        ends.fsw.send(b"hello")  # the relay learns where the flight software is
        _drain(ends.vehicle, 1)
        passed = []
        for t in range(10):  # one second of vehicle time each, from 500 m down 30 m a second
            alt = 500.0 - 30.0 * t
            msg = ends.mav.altitude_encode(t * 1_000_000, alt, alt, alt, alt, alt, alt).pack(ends.mav)
            ends.vehicle.sendto(msg, relay_addr)
            passed.append(bool(_drain(ends.fsw, 1)))
        # 410 m at t=3 still passes; 380 m at t=4 starts it; t=4,5,6 dark; t=7 through again
        assert passed == [True, True, True, True, False, False, False, True, True, True]
        assert ends.relay.stats.blackouts[0]["start_t_s"] == 4.0
    finally:
        ends.close()


def test_delay_holds_datagrams_without_losing_them() -> None:
    ends = _Ends(parse_fault_spec("delay_ms=50,jitter_ms=20,reorder=0.5"), quiet_s=0.5)
    try:
        got = ends.up(_packets(100))
        assert len(got) == 100 and ends.relay.stats.up.reordered > 0
    finally:
        ends.close()


def test_a_campaign_plan_draws_each_range_per_run_the_same_for_every_mode() -> None:
    plan = parse_fault_plan("kill_fsw_alt_m=150:600,restart_after_s=1,loss=0.1")
    specs = [plan.for_run(seed) for seed in range(1, 201)]
    heights = [s.kill_fsw_alt_m for s in specs]
    assert all(h is not None and 150.0 <= h <= 600.0 for h in heights)
    assert min(heights) < 200.0 and max(heights) > 550.0  # spread over the range
    assert all(s.restart_after_s == 1.0 and s.loss == 0.1 for s in specs)
    assert [s.seed for s in specs] == list(range(1, 201))  # each run's decisions seeded by the run
    assert plan.for_run(7) == plan.for_run(7)  # every mode of run 7 meets the same faults
    assert plan.upper.kill_fsw_alt_m == 600.0 and plan.upper.needs_relay and not plan.upper.needs_proxy
    assert parse_fault_plan("scan_loss=0:0.2").upper.needs_proxy
    assert parse_fault_plan("loss=0.3,seed=9").for_run(3).seed == 9
    assert not parse_fault_plan(None).any and not parse_fault_plan("none").any
    for bad, word in (("kill_fsw_alt_m=600:150", "low end is above"), ("loss=0:2", "outside 0..1"),
                      ("seed=1:4", "one value"), ("loss=a:b", "not a number"), ("los=0:1", "unknown key"),
                      ("restart_after_s=0:1", "needs kill_fsw_alt_m"), ("blackout_s=5", "needs blackout_alt_m")):
        with pytest.raises(UsageError, match=word):
            parse_fault_plan(bad)


def _cycle(mode: str, bias: list[float] | None, age_ms: float | None, target: bool = True) -> dict[str, object]:
    return {"kind": "cycle", "mode": mode, "state_age_ms": age_ms,
            "commands": {"bias_vel_ne_mps": bias, "landing_target_ne_m": [1.0, 2.0] if target else None}}


def test_fault_outcomes_count_restarts_cycles_to_guided_and_stale_steering() -> None:
    start = {"kind": "start"}
    events = [start, _cycle("acquire", None, 0.0, False), _cycle("track", [1.0, 0.0], 0.0),
              start, _cycle("track", [1.0, 0.0], 0.0),  # resumed guided at its first cycle
              start, _cycle("acquire", None, 0.0, False), _cycle("track", [0.5, 0.5], 0.0)]  # at its second
    out = fault_outcomes(events, 0.5)
    assert out == {"restarts": 2, "resume_cycles": [1, 2], "stale_steering": 0}
    stale = [start, _cycle("track", [1.0, 0.0], 600.0), _cycle("fallback", [0.0, 0.0], 2000.0),
             _cycle("track", [1.0, 0.0], 500.0), start, _cycle("fallback", None, 900.0, False)]
    out = fault_outcomes(stale, 0.5)
    assert out["stale_steering"] == 1  # steering on a 0.6 s old state; zero bias or none is not steering
    assert out["resume_cycles"] == [None]  # that restart never got back to a guided decision
