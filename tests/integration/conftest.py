"""Fixtures for tests that join real endpoints on loopback: UDP listeners and serial lines."""

from __future__ import annotations

import os
import select
import socket
import termios
import threading
import tty
from collections.abc import Iterator
from dataclasses import dataclass

import pytest


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (prefer binding port 0 where possible)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def udp_listener() -> Iterator[socket.socket]:
    """A UDP socket bound to a free port on 127.0.0.1 (a stand-in ground station)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    try:
        yield sock
    finally:
        sock.close()


@dataclass(frozen=True)
class PtyLink:
    """Two serial device paths joined like a null-modem cable."""

    a: str
    b: str


def _copy(src: int, dst: int, stop: threading.Event) -> None:
    pending = b""
    while not stop.is_set():
        if pending:
            _, writable, _ = select.select([], [dst], [], 0.05)
            if writable:
                try:
                    n = os.write(dst, pending)
                    pending = pending[n:]
                except BlockingIOError:
                    pass
                except OSError:
                    return
            continue
        readable, _, _ = select.select([src], [], [], 0.05)
        if readable:
            try:
                pending = os.read(src, 65536)
            except BlockingIOError:
                continue
            except OSError:  # EIO: the other side closed for good
                return


@pytest.fixture
def pty_link() -> Iterator[PtyLink]:
    """Two pseudo-terminals whose masters are bridged, so /dev/pts/A and /dev/pts/B talk.

    This is what `socat pty,raw pty,raw` makes: each program opens its own
    device path as a serial line. The slaves are set raw here and kept open
    so the lines survive a program closing and reopening them.
    """
    m1, s1 = os.openpty()
    m2, s2 = os.openpty()
    for fd in (s1, s2):
        tty.setraw(fd, termios.TCSANOW)
    for fd in (m1, m2):
        os.set_blocking(fd, False)
    stop = threading.Event()
    threads = [
        threading.Thread(target=_copy, args=(m1, m2, stop), daemon=True),
        threading.Thread(target=_copy, args=(m2, m1, stop), daemon=True),
    ]
    for t in threads:
        t.start()
    try:
        yield PtyLink(os.ttyname(s1), os.ttyname(s2))
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
        for fd in (m1, s1, m2, s2):
            os.close(fd)
