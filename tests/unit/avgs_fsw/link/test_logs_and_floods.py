"""The telemetry log reaches the disk at least once a second; one read of a flooded socket is bounded."""

from __future__ import annotations

import socket
from pathlib import Path

from avgs_fsw.link.mavlink import UDP_READ_MAX, TlogWriter, UdpTransport, parse_link_url


def test_the_tlog_is_on_disk_within_a_second_not_only_at_close(tmp_path: Path) -> None:
    now = [0.0]
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path, clock=lambda: now[0])
    try:
        for i in range(100):  # far less than the 64 KB buffer, within one second: still in memory
            tlog.write(b"\xfd" + bytes(20), 1_000_000 + i)
        assert path.stat().st_size == 0
        now[0] = 1.01
        tlog.write(b"\xfd" + bytes(20), 2_000_000)  # a second later: everything is on disk
        assert path.stat().st_size == 101 * (8 + 21)
    finally:
        tlog.close()


def test_one_read_of_a_flooded_socket_takes_a_bounded_number_of_datagrams() -> None:
    t = UdpTransport(parse_link_url("udpin:127.0.0.1:0"))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = t.local_address[1]
        for _ in range(UDP_READ_MAX + 500):
            sender.sendto(b"x", ("127.0.0.1", port))
        first = t.read_from()
        second = t.read_from()
        assert len(first) == UDP_READ_MAX
        assert 0 < len(second) <= 500
    finally:
        sender.close()
        t.close()
