"""`avgs bench`: run the benchmarks and report medians, spreads and how they compare with their aims."""

from __future__ import annotations

import argparse
import fnmatch
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

from hil.bench import discover, summarize
from hil.commands.checks import output_file
from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="run the benchmarks (medians over repeats)",
                       description=__doc__)
    p.add_argument("patterns", nargs="*", help="benchmark names or glob patterns (default: all)")
    p.add_argument("--repeats", type=int, default=None, help="repeats per benchmark (default: each one's own)")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    benches = discover()
    if args.list:
        for b in benches:
            print(f"{b.name:40s} {b.group}")
        return 0
    if args.patterns:
        chosen = [b for b in benches if any(fnmatch.fnmatch(b.name, p) for p in args.patterns)]
        if not chosen:
            raise UsageError(f"no benchmark matches {' '.join(args.patterns)} (see avgs bench --list)")
    else:
        chosen = benches
    if args.repeats is not None and args.repeats < 1:
        raise UsageError(f"--repeats {args.repeats}: must be at least 1")
    output_file("--json", args.json)
    results: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "processor": platform.processor()},
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "benchmarks": {},
    }
    for b in chosen:
        repeats = args.repeats or b.default_repeats
        print(f"{b.name} ({repeats} repeats)...", file=sys.stderr, flush=True)
        samples = b.run(repeats)
        entry: dict[str, Any] = {}
        for metric, values in samples.items():
            stats = summarize(values)
            unit = b.units.get(metric, "")
            row: dict[str, Any] = {"unit": unit, **stats}
            target = b.targets.get(metric)
            line = f"  {b.name}.{metric}: median {stats.get('median', float('nan')):.4g} {unit}"
            line += f" (p10 {stats.get('p10', float('nan')):.4g}, p90 {stats.get('p90', float('nan')):.4g}"
            line += f", p99 {stats.get('p99', float('nan')):.4g}, n={int(stats['n'])})"
            if target is not None:
                got = stats[target.statistic]
                ratio = got / target.value if target.value else float("nan")
                met = got <= target.value if target.lower_is_better else got >= target.value
                row["target"] = {"value": target.value, "statistic": target.statistic,
                                 "ratio": ratio, "met": met}
                aim = "<=" if target.lower_is_better else ">="
                how = f"ratio {ratio:.2f}" if target.value else f"{got:.4g}"
                line += f"  aim {target.statistic} {aim} {target.value:g}: {how} ({'met' if met else 'NOT met'})"
            entry[metric] = row
            print(line, flush=True)
        results["benchmarks"][b.name] = entry
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0
