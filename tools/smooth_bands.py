"""Safe landings by how far the start was from smooth ground, on a `paper-lab` campaign.

    python tools/smooth_bands.py CAMPAIGN_DIR [MODE,MODE,...]
    python tools/smooth_bands.py --figure OUT.png LABEL=CAMPAIGN_DIR:MODE ...

For every run, the distance from the predicted impact point at activation to the edge of the
nearest smooth area of its surface (negative: inside one) puts it in a band: inside, 0-50 m,
50-100 m, 100 m or more. Printed per mode and band: runs, safe landings, and touchdowns inside a
smooth area. Works for one surface and for a surface per run (`--surface-seed run`); the smooth
areas come from the scenario's surface parameters (with the campaign's `--set` overrides).
With `--figure`, the safe rate of each LABEL's mode per band (with Wilson intervals) and the share
of its runs in each band are drawn side by side.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from avgs_fsw.params import parse_overrides
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.presets import paper_lab_features

BANDS = ((-np.inf, 0.0, "inside"), (0.0, 50.0, "0-50 m"), (50.0, 100.0, "50-100 m"), (100.0, np.inf, ">= 100 m"))


def _campaign(path: Path) -> tuple[sqlite3.Connection, Callable[[int, float, float], float]]:
    """The campaign's database, and the distance from a point of surface `seed` to the edge of its nearest
    smooth area (negative inside one)."""
    db_path = path / "campaign.sqlite"
    if not db_path.is_file():
        raise SystemExit(f"{path}: no campaign.sqlite (not a campaign directory)")
    db = sqlite3.connect(db_path)
    ident = {k: json.loads(v) for k, v in db.execute("SELECT key, value FROM campaign")}
    sc = load_scenario(ident["scenario"], parse_overrides(ident.get("overrides", [])))
    if sc.surface_preset != "paper-lab":
        raise SystemExit(f"{path}: surface preset {sc.surface_preset!r} has no smooth areas (paper-lab only)")

    @cache
    def areas(seed: int) -> list[Any]:
        return paper_lab_features(sc.surface_params, seed)[0]

    def to_smooth(seed: int, n: float, e: float) -> float:
        return min(float(np.hypot(n - a.north_m, e - a.east_m)) - a.radius_m for a in areas(int(seed)))

    return db, to_smooth


def _banded(path: Path, mode: str) -> list[tuple[int, int]]:
    """(safe, runs) of `mode` per band."""
    db, to_smooth = _campaign(path)
    out = [[0, 0] for _ in BANDS]
    for seed, verdict, pn, pe in db.execute("SELECT surface_seed, verdict, act_pip_n_m, act_pip_e_m FROM runs "
                                            "WHERE status = 'done' AND mode = ?", (mode,)):
        if pn is None:
            continue
        d = to_smooth(seed, pn, pe)
        k = next(i for i, (lo, hi, _) in enumerate(BANDS) if lo <= d < hi)
        out[k][0] += verdict == "safe"
        out[k][1] += 1
    return [(s, n) for s, n in out]


def figure(out: Path, specs: list[str]) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.campaign import wilson_interval

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110)
    width = 0.8 / max(len(specs), 1)
    x = np.arange(len(BANDS))
    top = 0.0
    for k, spec in enumerate(specs):
        label, _, rest = spec.partition("=")
        path, _, mode = rest.rpartition(":")
        if not label or not path or not mode:
            raise SystemExit(f"{spec!r}: give LABEL=CAMPAIGN_DIR:MODE")
        banded = _banded(Path(path), mode)
        total = sum(n for _, n in banded)
        rate = np.array([s / n if n else np.nan for s, n in banded])
        ci = [wilson_interval(s, n) if n else (np.nan, np.nan) for s, n in banded]
        err = np.array([[r - lo for r, (lo, _) in zip(rate, ci, strict=True)], [hi - r for r, (_, hi) in zip(rate, ci, strict=True)]])
        pos = x - 0.4 + width * (k + 0.5)
        ax1.bar(pos, 100 * rate, width, yerr=100 * err, capsize=3, label=f"{label} ({mode})")
        shares = [100 * n / total for _, n in banded]
        top = max(top, *shares)
        ax2.bar(pos, shares, width, label=label)
    for ax, title, ylabel in ((ax1, "safe landings by the start's distance from smooth ground", "safe (%)"),
                              (ax2, "where the runs start", "runs (%)")):
        ax.set_xticks(x, [b[2] for b in BANDS], fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=7, loc="upper center")
    ax1.set_ylim(0, 140)
    ax2.set_ylim(0, 1.5 * top)
    ax1.set_yticks(range(0, 101, 20))
    fig.tight_layout()
    fig.savefig(out)
    print(f"figure: {out}")
    return 0


def main(argv: list[str]) -> int:
    if len(argv) >= 3 and argv[0] == "--figure":
        return figure(Path(argv[1]), argv[2:])
    if not argv or len(argv) > 2:
        print(__doc__, file=sys.stderr)
        return 2
    db, to_smooth = _campaign(Path(argv[0]))
    rows = db.execute("SELECT run_index, mode, surface_seed, verdict, act_pip_n_m, act_pip_e_m, td_n_m, td_e_m "
                      "FROM runs WHERE status = 'done'").fetchall()
    modes = argv[1].split(",") if len(argv) == 2 else sorted({r[1] for r in rows})
    start: dict[int, float] = {}
    for i, _m, seed, _v, pn, pe, _tn, _te in rows:
        if pn is not None and i not in start:
            start[i] = to_smooth(seed, pn, pe)
    print(f"{'mode':16s} {'all':>10s} " + " ".join(f"{b[2]:>22s}" for b in BANDS))
    counts = [sum(lo <= d < hi for d in start.values()) for lo, hi, _ in BANDS]
    print(f"{'runs':16s} {len(start):>10d} " + " ".join(f"{c:>22d}" for c in counts))
    for m in modes:
        mine = [r for r in rows if r[1] == m and r[0] in start]
        cells = []
        for lo, hi, _ in BANDS:
            band = [r for r in mine if lo <= start[r[0]] < hi]
            safe = sum(r[3] == "safe" for r in band)
            inside = sum(r[6] is not None and to_smooth(r[2], r[6], r[7]) < 0.0 for r in band)
            cells.append(f"{safe:>4d}/{len(band):<4d} safe, {inside:>3d} in")
        total = sum(r[3] == "safe" for r in mine)
        print(f"{m:16s} {total:>4d}/{len(mine):<5d} " + " ".join(f"{c:>22s}" for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
