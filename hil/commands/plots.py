"""`avgs plots RUN_DIR`: draw (again) the pictures of a landing's run directory."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("plots", help="draw the pictures of a run directory", description=__doc__)
    p.add_argument("run_dir", type=Path, help="a run directory left by avgs sil")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.plots import make_run_plots

    if not args.run_dir.is_dir():
        raise UsageError(f"{args.run_dir}: no such run directory")
    made = make_run_plots(args.run_dir)
    if not made:
        raise UsageError(f"{args.run_dir}: nothing to draw (no sim.json, events.jsonl or scans)")
    for path in made:
        print(path)
    return 0
