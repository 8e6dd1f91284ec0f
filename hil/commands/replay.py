"""`avgs replay RUN`: fly a recorded landing again on its recorded scans and say whether it took the same decisions.

RUN is a run directory `avgs sil` left (lockstep, with scans/). The landing is
flown again with the same scenario, overrides, seed and mode, the flight
software's camera being `replay:path=RUN/scans` (each request answered by the
scan recorded for it). Prints the summary, then one JSON object comparing the
two runs (every decision, the touchdown); exits 0 when they are identical, 1
when they differ.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="fly a recorded landing again on its recorded scans and compare",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, metavar="RUN", help="a run directory left by avgs sil")
    p.add_argument("--out", type=Path, default=None, help="run directory of the replay (default RUN-replay)")
    p.add_argument("--plots", action="store_true", help="draw the replay's pictures too")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.commands.sil import fly
    from hil.sil import compare_runs, replay_options

    if not args.timeout > 0:
        raise UsageError(f"--timeout {args.timeout:g}: must be positive")
    opts = replay_options(args.run_dir, args.out, plots=args.plots, timeout_s=args.timeout)
    if opts.out is not None and opts.out.resolve() == args.run_dir.resolve():
        raise UsageError(f"--out {args.out}: is the recorded run itself; give another directory")
    fly(opts)
    assert opts.out is not None
    result = compare_runs(args.run_dir, opts.out)
    print(json.dumps(result, indent=1))
    said = "the same decisions and touchdown as" if result["identical"] else "NOT the same landing as"
    print(f"replay {opts.out}: {said} {args.run_dir}", file=sys.stderr)
    return 0 if result["identical"] else 1
