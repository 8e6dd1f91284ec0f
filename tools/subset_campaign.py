"""Fly a study on some runs of a finished campaign: the other runs are kept as they were flown.

    python tools/subset_campaign.py SRC DIR MODE RUNS_FILE

Makes DIR a copy of campaign directory SRC holding only MODE's rows, less those of the run indices
listed in RUNS_FILE (whitespace-separated), and with the campaign's modes and guidance settings
cleared. `avgs campaign` with SRC's scenario, runs and seed, `--modes MODE` and the study's
`--guidance MODE.KEY=VALUE` settings then flies the listed runs into DIR and nothing else, and the
listed rows can be compared with SRC's, run for run (the same starts). The rows kept in DIR are
SRC's, flown with SRC's settings: only the listed rows say what the study's settings do.
"""

from __future__ import annotations

import shutil
import sqlite3
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, mode, runs_file = Path(argv[0]), Path(argv[1]), argv[2], Path(argv[3])
    if not (src / "campaign.sqlite").is_file():
        print(f"{src}: no campaign.sqlite (not a campaign directory)", file=sys.stderr)
        return 2
    if dst.exists():
        print(f"{dst}: exists; give a new directory", file=sys.stderr)
        return 2
    try:
        runs = [int(x) for x in runs_file.read_text().split()]
    except (OSError, ValueError) as exc:
        print(f"{runs_file}: {exc}", file=sys.stderr)
        return 2
    dst.mkdir(parents=True)
    shutil.copy(src / "campaign.sqlite", dst / "campaign.sqlite")
    if (src / "hazard").is_dir():
        shutil.copytree(src / "hazard", dst / "hazard")
    db = sqlite3.connect(dst / "campaign.sqlite")
    with db:
        db.execute("DELETE FROM runs WHERE mode != ?", (mode,))
        db.executemany("DELETE FROM runs WHERE mode = ? AND run_index = ?", [(mode, i) for i in runs])
        db.execute("DELETE FROM campaign WHERE key IN ('modes', 'guidance')")
    kept = db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    db.close()
    print(f"{dst}: {kept} rows of {mode} kept, {len(runs)} runs to fly")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
