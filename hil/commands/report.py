"""`avgs report DIR`: the campaign report (report.html with the figures embedded, and the PNGs) from campaign.sqlite."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("report", help="write the HTML report and figures of a campaign directory",
                       description=__doc__)
    p.add_argument("campaign_dir", type=Path, metavar="DIR", help="a directory `avgs campaign` wrote")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.campaign import format_table
    from hil.report import write_report

    if not args.campaign_dir.is_dir():
        raise UsageError(f"{args.campaign_dir}: no such directory")
    out = write_report(args.campaign_dir)
    import json

    summary = json.loads((args.campaign_dir / "summary.json").read_text())
    modes = {k: v for k, v in summary.items() if not k.startswith("_")}
    print(format_table({"modes": modes, "throughput": summary.get("_throughput", {})}))
    print(f"report: {out}")
    return 0
