"""A stand-in ground station as a program of its own: binds a UDP port, decodes MAVLink and reports.

    python gcs_listener.py --port N --out heard.json --ready ready.txt

It binds 127.0.0.1:N, writes `--ready` once bound, decodes every datagram with
pymavlink's generated MAVLink 2 common dialect (its own parser, independent of
the project's adapters) and on SIGTERM (or after --max-s) writes what it heard
to `--out` as JSON: packet counts per source and type, the HEARTBEAT sources,
the STATUSTEXTs (chunks joined) and the scores (DEBUG_FLOAT_ARRAY "AVGS_FOM",
NAMED_VALUE_FLOAT "FOM_ij"), the flight software's link loss (NAMED_VALUE_FLOAT
"AVGS_LOSS") and the vehicle's SYS_STATUS drop_rate_comm.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2


def _text(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs_listener")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--ready", type=Path, required=True)
    p.add_argument("--max-s", type=float, default=300.0)
    args = p.parse_args(argv)

    stop = False

    def _stop(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", args.port))
    sock.settimeout(0.05)
    args.ready.write_text("ready\n")

    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    datagrams = 0
    bad = 0
    by_type: Counter[str] = Counter()
    heartbeats: Counter[str] = Counter()
    chunks: dict[tuple[int, int, int], list[tuple[int, str]]] = {}
    texts: list[dict[str, Any]] = []
    fom_arrays: list[dict[str, Any]] = []
    fom_named: Counter[str] = Counter()
    link_loss: list[float] = []  # the flight software's NAMED_VALUE_FLOAT "AVGS_LOSS"
    drop_rate: list[int] = []  # the vehicle's SYS_STATUS drop_rate_comm (c%)
    deadline = time.monotonic() + args.max_s
    while not stop and time.monotonic() < deadline:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        except InterruptedError:
            continue
        datagrams += 1
        for msg in parser.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                bad += 1
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            by_type[f"{src[0]}/{src[1]}/{kind}"] += 1
            if kind == "HEARTBEAT":
                heartbeats[f"{src[0]}/{src[1]}"] += 1
            elif kind == "STATUSTEXT":
                text = _text(msg.text)
                if msg.id == 0:
                    texts.append({"src": list(src), "severity": int(msg.severity), "text": text})
                else:
                    chunks.setdefault((src[0], src[1], int(msg.id)), []).append((int(msg.chunk_seq), text))
            elif kind == "DEBUG_FLOAT_ARRAY" and _text(msg.name) == "AVGS_FOM":
                fom_arrays.append({"src": list(src), "time_usec": int(msg.time_usec),
                                   "array_id": int(msg.array_id), "data": [float(v) for v in msg.data[:13]]})
            elif kind == "NAMED_VALUE_FLOAT" and _text(msg.name).startswith("FOM_"):
                fom_named[_text(msg.name)] += 1
            elif kind == "NAMED_VALUE_FLOAT" and _text(msg.name) == "AVGS_LOSS":
                link_loss.append(float(msg.value))
            elif kind == "SYS_STATUS" and src == (1, 1):
                drop_rate.append(int(msg.drop_rate_comm))
    for (s, c, _), parts in sorted(chunks.items()):
        texts.append({"src": [s, c], "severity": None, "text": "".join(t for _, t in sorted(parts))})
    heard = {"datagrams": datagrams, "bad": bad, "by_type": dict(by_type), "heartbeats": dict(heartbeats),
             "statustext": texts, "fom_arrays": fom_arrays, "fom_named": dict(fom_named), "link_loss": link_loss, "drop_rate_comm": drop_rate}
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(heard))
    tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
