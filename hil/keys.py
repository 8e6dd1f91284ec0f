"""The signing-key options every command that opens a vehicle link shares.

A key is never a command-line value (`ps` would show it): it is a file of
mode 0600 (`--signing-key-file`) or the environment variable
`AVGS_SIGNING_KEY`; the ground-station link has its own
(`--gcs-signing-key-file` or `AVGS_GCS_SIGNING_KEY`). docs/security.md says
how to make one.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

SIGNING_KEY_ENV = "AVGS_SIGNING_KEY"
GCS_SIGNING_KEY_ENV = "AVGS_GCS_SIGNING_KEY"


def add_signing_arguments(parser: Any, *, gcs: bool) -> None:
    """--signing-key-file (and --gcs-signing-key-file where the command has a ground-station link)."""
    parser.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                        help=f"MAVLink 2 signing key of the vehicle link: a file of mode 0600 holding 64 hex "
                             f"digits (default: the {SIGNING_KEY_ENV} environment variable, else unsigned)")
    if gcs:
        parser.add_argument("--gcs-signing-key-file", type=Path, default=None, metavar="FILE",
                            help=f"signing key of the ground-station link (default: {GCS_SIGNING_KEY_ENV}, "
                                 f"else unsigned)")


def signing_keys(args: argparse.Namespace) -> tuple[bytes | None, bytes | None]:
    """The vehicle link's and the ground-station link's keys; SigningError names a bad file or variable."""
    from avgs_fsw.link.signing import load_signing_key

    key = load_signing_key(args.signing_key_file, env=SIGNING_KEY_ENV)
    gcs_file = getattr(args, "gcs_signing_key_file", None)
    gcs_key = load_signing_key(gcs_file, env=GCS_SIGNING_KEY_ENV) if hasattr(args, "gcs_signing_key_file") else None
    return key, gcs_key
