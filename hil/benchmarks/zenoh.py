"""Zenoh scan round trip: a 3 x 3 x 100 x 100 float32 scan asked for and received, server in another process.

The time is that of `ZenohCameraDriver.scan()`: request encoding, the query,
the synthetic server's reply (its render is cached, so this is the link, not
the scene), decoding and every check. `zenoh.scan_round_trip` uses the
default configuration (TCP on loopback, no shared memory);
`zenoh.scan_round_trip_shm` turns Zenoh's shared-memory transport on, with the
client in a process of its own too, and afterwards lets Zenoh reclaim the
segments the finished processes left in /dev/shm.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence

from avgs_fsw.camera.zenoh_driver import ZenohCameraDriver, ZenohCameraOptions
from avgs_fsw.core.scan import ScanRequest
from hil.bench import Benchmark, Target
from hil.errors import HilError
from sim_bridge.camera_server import synthetic_server_process

log = logging.getLogger(__name__)

VEHICLE = "bench"
WARMUP = 5


def _endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def measure(endpoint: str, n: int, *, shm: bool = False) -> list[float]:
    """Round-trip times in ms of `n` full scans from the camera server at `endpoint`."""
    cam = ZenohCameraDriver(ZenohCameraOptions(endpoint=(endpoint,), vehicle=VEHICLE, shm=shm,
                                               open_timeout_s=20.0))
    out: list[float] = []
    with cam:
        for rid in range(1, n + WARMUP + 1):
            req = ScanRequest(request_id=rid, center_tan=(0.02, -0.01), half_width_tan=0.3,
                              grid=(3, 3), samples=(100, 100), t_request_us=rid * 1_000_000)
            t0 = time.perf_counter()
            scan = cam.scan(req, 5.0)
            dt = time.perf_counter() - t0
            if scan is None:
                raise HilError(f"zenoh benchmark: scan {rid} failed ({cam.counters.last_rejection or 'timeout'})")
            if rid > WARMUP:
                out.append(1e3 * dt)
    return out


def run_default(repeats: int) -> Mapping[str, Sequence[float]]:
    ep = _endpoint()
    with synthetic_server_process(ep, vehicle=VEHICLE):
        return {"round_trip_ms": measure(ep, repeats)}


def run_shm(repeats: int) -> Mapping[str, Sequence[float]]:
    ep = _endpoint()
    with synthetic_server_process(ep, vehicle=VEHICLE, args=["--shm"]):
        done = subprocess.run([sys.executable, "-m", "hil.benchmarks.zenoh", "--endpoint", ep,
                               "--n", str(repeats), "--shm"], capture_output=True, text=True, timeout=300)
    _reclaim_shm()
    if done.returncode != 0:
        raise HilError(f"zenoh shm benchmark client failed: {done.stderr.strip()[-500:]}")
    return {"round_trip_ms": json.loads(done.stdout)}


def _reclaim_shm() -> None:
    """Open (and close) a shared-memory session: Zenoh then removes the segments of ended processes."""
    code = ("import zenoh; c = zenoh.Config(); "
            "c.insert_json5('transport/shared_memory/enabled', 'true'); "
            "c.insert_json5('scouting/multicast/enabled', 'false'); "
            "c.insert_json5('listen/endpoints', '[]'); zenoh.open(c).close()")
    subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60, check=False)


BENCHMARKS = [
    Benchmark("zenoh.scan_round_trip", run_default, units={"round_trip_ms": "ms"},
              targets={"round_trip_ms": Target(5.0, statistic="p99")}, default_repeats=200, group="zenoh"),
    Benchmark("zenoh.scan_round_trip_shm", run_shm, units={"round_trip_ms": "ms"},
              targets={"round_trip_ms": Target(5.0, statistic="p99")}, default_repeats=200, group="zenoh"),
]


def main(argv: Sequence[str] | None = None) -> int:
    """The measuring client as a program of its own (prints the round trips as a JSON list)."""
    p = argparse.ArgumentParser(prog="python -m hil.benchmarks.zenoh")
    p.add_argument("--endpoint", required=True)
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--shm", action="store_true")
    args = p.parse_args(argv)
    sys.stdout.write(json.dumps(measure(args.endpoint, args.n, shm=args.shm)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
