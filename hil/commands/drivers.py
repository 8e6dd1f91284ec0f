"""`avgs drivers`: the camera drivers installed (entry-point group `avgs.camera_drivers`) and their options.

`avgs drivers --check NAME ...` runs the driver contract (avgs_fsw.camera.contract)
against each named driver (default: every installed one) on its rig: the one its
package registers in `avgs.camera_driver_rigs`, or `AVGS_CAMERA_SPEC=NAME:options`
for a device on the bench. It prints each clause as pass, FAIL or skip and exits
1 if any clause failed, 2 if a driver cannot be checked (no rig, unknown name).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from avgs_fsw.camera import registry
from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("drivers", help="list the installed camera drivers and their options; check one",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("names", nargs="*", help="show (or check) only these drivers")
    p.add_argument("--json", action="store_true", help="print the listing (or the check's results) as JSON")
    p.add_argument("--check", action="store_true",
                   help="run the driver contract against the named drivers on their rigs")
    p.set_defaults(func=run)


def _fmt(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def run(args: argparse.Namespace) -> int:
    if args.check:
        return check(args.names or registry.installed_names(), as_json=args.json)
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
    print("use as --camera NAME[:key=value,key=value], e.g. --camera zenoh:endpoint=tcp/127.0.0.1:7447; "
          "avgs drivers --check NAME runs the driver contract")
    return 0


def check(names: list[str], *, as_json: bool = False) -> int:
    """Run the contract against each driver; 0 if all pass, 1 if a clause failed."""
    from avgs_fsw.camera.contract import (
        ClauseResult,
        ClauseSkipped,
        no_rig_reason,
        rig_for,
        run_contract,
    )
    from hil.camera_rigs import SHIPPED_RIGS

    entries = [registry.get(n) for n in names]  # an unknown name is refused before any rig starts
    report: dict[str, Any] = {}
    failed = False
    for entry in entries:
        name = entry.name
        origin = entry.target + (f" [{entry.distribution}]" if entry.distribution else "")
        if not as_json:
            print(f"camera driver {name} ({origin}):", flush=True)

        def show(r: ClauseResult) -> None:
            if not as_json:
                mark = {"pass": "pass", "fail": "FAIL", "skip": "skip"}[r.outcome]
                print(f"  {mark:4s}  {r.clause}" + (f": {r.detail}" if r.detail else ""), flush=True)

        with tempfile.TemporaryDirectory(prefix=f"avgs-check-{name}-") as tmp:
            try:
                with rig_for(name, Path(tmp), SHIPPED_RIGS) as rig:
                    if rig is None:
                        raise UsageError(no_rig_reason(name))
                    results = run_contract(name, rig, on_result=show)
            except ClauseSkipped as exc:
                raise UsageError(f"camera driver {name}: its rig cannot be set up here: {exc}") from None
        counts = {k: sum(1 for r in results if r.outcome == k) for k in ("pass", "fail", "skip")}
        failed = failed or counts["fail"] > 0
        report[name] = {"target": entry.target, "distribution": entry.distribution, "passed": counts["fail"] == 0,
                        "clauses": [{"clause": r.clause, "outcome": r.outcome, "detail": r.detail}
                                    for r in results]}
        if not as_json:
            verdict = "passes the contract" if counts["fail"] == 0 else "FAILS the contract"
            print(f"{name}: {verdict} ({counts['pass']} passed, {counts['fail']} failed, "
                  f"{counts['skip']} skipped)", flush=True)
    if as_json:
        print(json.dumps(report, indent=2))
    elif failed:
        print("avgs drivers: a driver fails the contract (the FAIL lines say which clause and why)",
              file=sys.stderr)
    return 1 if failed else 0
