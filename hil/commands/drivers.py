"""`avgs drivers`: the camera drivers installed (entry-point group `avgs.camera_drivers`) and their options."""

from __future__ import annotations

import argparse
import json
from typing import Any

from avgs_fsw.camera import registry


def register(sub: Any) -> None:
    p = sub.add_parser("drivers", help="list the installed camera drivers and their options",
                       description=__doc__)
    p.add_argument("names", nargs="*", help="show only these drivers")
    p.add_argument("--json", action="store_true", help="print the listing as JSON")
    p.set_defaults(func=run)


def _fmt(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def run(args: argparse.Namespace) -> int:
    entries = [registry.get(n) for n in args.names] if args.names else list(registry.available().values())
    if args.json:
        out = []
        for e in entries:
            out.append({
                "name": e.name, "target": e.target, "distribution": e.distribution, "summary": e.summary,
                "options": [{"name": k, "default": list(d) if isinstance(d, tuple) else d,
                             "unit": i.unit if i else "", "doc": i.doc if i else "",
                             "choices": list(i.choices) if i and i.choices else None}
                            for k, d, i in e.option_rows()],
            })
        print(json.dumps(out, indent=2))
        return 0
    if not entries:
        print(f"no camera drivers installed (entry-point group {registry.ENTRY_POINT_GROUP})")
        return 0
    for e in entries:
        origin = f"{e.target}" + (f" [{e.distribution}]" if e.distribution else "")
        print(f"{e.name}: {e.summary}")
        print(f"  from {origin}")
        for key, default, info in e.option_rows():
            unit = f" {info.unit}" if info and info.unit else ""
            choices = f" (one of {', '.join(map(str, info.choices))})" if info and info.choices else ""
            doc = f"  {info.doc}" if info and info.doc else ""
            print(f"  {key}={_fmt(default)}{unit}{choices}{doc}")
        print()
    print("use as --camera NAME[:key=value,key=value], e.g. --camera zenoh:endpoint=tcp/127.0.0.1:7447")
    return 0
