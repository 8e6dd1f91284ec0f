"""Safe landings by how far the start was from smooth ground, on a `paper-lab` campaign.

    python tools/smooth_bands.py CAMPAIGN_DIR [MODE,MODE,...]

For every run, the distance from the predicted impact point at activation to the edge of the
nearest smooth area of its surface (negative: inside one) puts it in a band: inside, 0-50 m,
50-100 m, 100 m or more. Printed per mode and band: runs, safe landings, and touchdowns inside a
smooth area. Works for one surface and for a surface per run (`--surface-seed run`); the smooth
areas come from the scenario's surface parameters (with the campaign's `--set` overrides).
"""

from __future__ import annotations

import json
import sqlite3
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from avgs_fsw.params import parse_overrides
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.presets import paper_lab_features

BANDS = ((-np.inf, 0.0, "inside"), (0.0, 50.0, "0-50 m"), (50.0, 100.0, "50-100 m"), (100.0, np.inf, ">= 100 m"))


def main(argv: list[str]) -> int:
    if not argv or len(argv) > 2:
        print(__doc__, file=sys.stderr)
        return 2
    db_path = Path(argv[0]) / "campaign.sqlite"
    if not db_path.is_file():
        print(f"{argv[0]}: no campaign.sqlite (not a campaign directory)", file=sys.stderr)
        return 2
    db = sqlite3.connect(db_path)
    ident = {k: json.loads(v) for k, v in db.execute("SELECT key, value FROM campaign")}
    sc = load_scenario(ident["scenario"], parse_overrides(ident.get("overrides", [])))
    if sc.surface_preset != "paper-lab":
        print(f"{argv[0]}: surface preset {sc.surface_preset!r} has no smooth areas (paper-lab only)",
              file=sys.stderr)
        return 2

    @cache
    def areas(seed: int) -> list[Any]:
        return paper_lab_features(sc.surface_params, seed)[0]

    def to_smooth(seed: int, n: float, e: float) -> float:
        return min(float(np.hypot(n - a.north_m, e - a.east_m)) - a.radius_m for a in areas(seed))

    rows = db.execute("SELECT run_index, mode, surface_seed, verdict, act_pip_n_m, act_pip_e_m, td_n_m, td_e_m "
                      "FROM runs WHERE status = 'done'").fetchall()
    modes = argv[1].split(",") if len(argv) == 2 else sorted({r[1] for r in rows})
    start: dict[int, float] = {}
    for i, _m, seed, _v, pn, pe, _tn, _te in rows:
        if pn is not None and i not in start:
            start[i] = to_smooth(int(seed), pn, pe)
    print(f"{'mode':16s} {'all':>10s} " + " ".join(f"{b[2]:>22s}" for b in BANDS))
    counts = [sum(lo <= d < hi for d in start.values()) for lo, hi, _ in BANDS]
    print(f"{'runs':16s} {len(start):>10d} " + " ".join(f"{c:>22d}" for c in counts))
    for m in modes:
        mine = [r for r in rows if r[1] == m and r[0] in start]
        cells = []
        for lo, hi, _ in BANDS:
            band = [r for r in mine if lo <= start[r[0]] < hi]
            safe = sum(r[3] == "safe" for r in band)
            inside = sum(r[6] is not None and to_smooth(int(r[2]), r[6], r[7]) < 0.0 for r in band)
            cells.append(f"{safe:>4d}/{len(band):<4d} safe, {inside:>3d} in")
        total = sum(r[3] == "safe" for r in mine)
        print(f"{m:16s} {total:>4d}/{len(mine):<5d} " + " ".join(f"{c:>22s}" for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
