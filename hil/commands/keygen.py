"""`avgs keygen FILE`: a new MAVLink 2 signing key, written as 64 hex digits to a file of mode 0600."""

from __future__ import annotations

import argparse
import os
import secrets
from pathlib import Path
from typing import Any

from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("keygen", help="make a MAVLink 2 signing key file (mode 0600)", description=__doc__)
    p.add_argument("file", type=Path, help="where to write the key (refused if it exists)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path: Path = args.file
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise UsageError(f"{path}: exists; a key is never overwritten (remove it first)") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot create: {exc.strerror}") from None
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(secrets.token_hex(32) + "\n")
    os.chmod(path, 0o600)
    print(f"wrote a new signing key to {path} (mode 0600): give it to both ends with --signing-key-file {path}")
    return 0
