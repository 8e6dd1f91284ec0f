"""The campaign database: one SQLite file, a row per finished run, committed as each one finishes.

Tables:

    campaign  key/value: the campaign's identity (scenario, seed, modes, overrides,
              surface seed) as JSON, checked on every resume
    runs      one row per (run_index, mode): initial conditions, verdict, touchdown,
              propellant, the PIP at 100 m, counters and timings (see COLUMNS)
    sessions  one row per invocation: when, how many runs, wall and simulated time

Rows are written with INSERT OR REPLACE inside a transaction of their own, so
a campaign killed at any instant leaves every finished run and no half row;
the journal is SQLite's write-ahead log.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.errors import UsageError

DB_NAME = "campaign.sqlite"

#: (name, SQL type, what it is). Order is the table's column order.
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("run_index", "INTEGER NOT NULL", "run number i in the campaign (0-based)"),
    ("mode", "TEXT NOT NULL", "guidance mode"),
    ("scenario", "TEXT", "scenario name"),
    ("seed", "INTEGER", "run seed (start, wind, navigation and camera noise)"),
    ("surface_seed", "INTEGER", "seed the surface was built from"),
    ("status", "TEXT", "done, or error (not counted; retried on resume)"),
    ("error", "TEXT", "what went wrong, for status error"),
    ("end", "TEXT", "how the simulator ended: touchdown, time limit, stopped"),
    ("verdict", "TEXT", "safe or unsafe"),
    ("reasons", "TEXT", "JSON list of why unsafe"),
    ("start_alt_m", "REAL", "start altitude above the ground"),
    ("start_speed_mps", "REAL", "start speed"),
    ("start_fpa_deg", "REAL", "start flight-path angle from the vertical"),
    ("start_heading_deg", "REAL", "start heading"),
    ("start_n_m", "REAL", "start position north"),
    ("start_e_m", "REAL", "start position east"),
    ("aim_n_m", "REAL", "unguided touchdown point north (the aim drawn)"),
    ("aim_e_m", "REAL", "unguided touchdown point east"),
    ("td_n_m", "REAL", "touchdown north"),
    ("td_e_m", "REAL", "touchdown east"),
    ("td_vertical_mps", "REAL", "touchdown vertical speed"),
    ("td_horizontal_mps", "REAL", "touchdown horizontal speed"),
    ("td_slope_deg", "REAL", "ground slope under the footprint"),
    ("td_obstacle_m", "REAL", "largest obstacle under the footprint"),
    ("divert_m", "REAL", "touchdown to the aim point (the unguided touchdown)"),
    ("propellant_kg", "REAL", "propellant used"),
    ("act_alt_m", "REAL", "altitude of the first active guidance cycle"),
    ("act_pip_n_m", "REAL", "PIP at activation, north"),
    ("act_pip_e_m", "REAL", "PIP at activation, east"),
    ("first_fov_half_m", "REAL", "half-width on the ground of the first scan (first decision)"),
    ("in_first_fov", "INTEGER", "1 if the touchdown lies inside the first scanned field of view"),
    ("pip100_alt_m", "REAL", "altitude of the cycle where the PIP was recorded (first at or below 100 m)"),
    ("pip100_n_m", "REAL", "predicted impact point at 100 m (with the bias plan in force), north"),
    ("pip100_e_m", "REAL", "predicted impact point at 100 m, east"),
    ("pip100_safe", "INTEGER", "1 if the PIP at 100 m is safe on the hazard map (the paper's record)"),
    ("final_site_n_m", "REAL", "last site chosen, north"),
    ("final_site_e_m", "REAL", "last site chosen, east"),
    ("site_changes", "INTEGER", "times the chosen site moved after the first decision"),
    ("cycles", "INTEGER", "simulator cycles"),
    ("missed_cycles", "INTEGER", "cycles the flight software did not answer in time"),
    ("fsw_cycles", "INTEGER", "flight-software cycles"),
    ("decisions", "INTEGER", "guidance decisions"),
    ("scans", "INTEGER", "scans received"),
    ("scans_missing", "INTEGER", "scans asked for and not received"),
    ("fallbacks", "INTEGER", "entries into FALLBACK"),
    ("overruns", "INTEGER", "cycles that started late"),
    ("link_lost_up", "INTEGER", "flight-software packets lost on the way to the vehicle (the vehicle's sequence gaps)"),
    ("link_lost_down", "INTEGER", "vehicle packets lost on the way to the flight software (its sequence gaps)"),
    ("faults", "TEXT", "the run's injected faults, key=value,... (hil.faults); null: none"),
    ("restarts", "INTEGER", "times the flight software was started again in the run (a fault)"),
    ("resume_cycles", "INTEGER", "most cycles a restarted flight software took to its first guided decision"),
    ("resume_failed", "INTEGER", "restarts that never reached a guided decision"),
    ("stale_steering", "INTEGER", "cycles that commanded steering on a state older than the state timeout"),
    ("sim_time_s", "REAL", "vehicle time to touchdown"),
    ("wall_time_s", "REAL", "wall time of the simulator's run (timing)"),
    ("run_wall_s", "REAL", "wall time of the whole run as the harness saw it (timing)"),
    ("setup_s", "REAL", "world set-up wall time (timing)"),
    ("worker", "TEXT", "which worker pair flew it (timing)"),
    ("finished_at", "REAL", "unix time the row was written (timing)"),
    ("fault_record", "TEXT", "JSON: what the fault relay and proxy did, kills and restarts, with wall times (timing)"),
)
COLUMN_NAMES = tuple(c[0] for c in COLUMNS)
TIMING_COLUMNS = ("wall_time_s", "run_wall_s", "setup_s", "worker", "finished_at", "fault_record")
"""Columns that may differ between two campaigns of the same runs (wall-clock facts)."""


def connect(campaign_dir: Path) -> sqlite3.Connection:
    """Open (creating) the campaign database in `campaign_dir`."""
    campaign_dir.mkdir(parents=True, exist_ok=True)
    db = sqlite3.connect(campaign_dir / DB_NAME, timeout=30.0, isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=NORMAL")
    db.execute("CREATE TABLE IF NOT EXISTS campaign (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    cols = ",\n  ".join(f"{name} {kind}" for name, kind, _ in COLUMNS)
    db.execute(f"CREATE TABLE IF NOT EXISTS runs (\n  {cols},\n  PRIMARY KEY (run_index, mode))")
    have = {str(r[1]) for r in db.execute("PRAGMA table_info(runs)")}
    for name, kind, _ in COLUMNS:  # a database made before a column was added gets it (empty)
        if name not in have:
            db.execute(f"ALTER TABLE runs ADD COLUMN {name} {kind}")
    db.execute("CREATE TABLE IF NOT EXISTS sessions (started REAL, ended REAL, workers INTEGER, "
               "runs INTEGER, wall_s REAL, sim_s REAL, where_ TEXT)")
    return db


def check_identity(db: sqlite3.Connection, identity: Mapping[str, Any]) -> None:
    """Record the campaign's identity, or refuse if the database holds a different campaign."""
    rows = dict(db.execute("SELECT key, value FROM campaign").fetchall())
    if not rows:
        with db:
            db.execute("BEGIN")
            for k, v in identity.items():
                db.execute("INSERT INTO campaign (key, value) VALUES (?, ?)", (k, json.dumps(v, sort_keys=True)))
        return
    for k, v in identity.items():
        have = rows.get(k)
        if have is not None and json.loads(have) != json.loads(json.dumps(v, sort_keys=True)):
            raise UsageError(f"the campaign directory holds a different campaign: {k} is {have}, "
                             f"asked {json.dumps(v, sort_keys=True)} (use another --out)")
        if have is None:
            db.execute("INSERT INTO campaign (key, value) VALUES (?, ?)", (k, json.dumps(v, sort_keys=True)))


def identity(db: sqlite3.Connection) -> dict[str, Any]:
    return {k: json.loads(v) for k, v in db.execute("SELECT key, value FROM campaign").fetchall()}


def done_keys(db: sqlite3.Connection) -> set[tuple[int, str]]:
    """(run_index, mode) of every run finished (errors are not finished: they are flown again)."""
    return {(int(i), str(m)) for i, m in db.execute("SELECT run_index, mode FROM runs WHERE status = 'done'")}


def write_row(db: sqlite3.Connection, row: Mapping[str, Any]) -> None:
    """Insert or replace one run's row in a transaction of its own."""
    unknown = set(row) - set(COLUMN_NAMES)
    if unknown:
        raise KeyError(f"unknown columns {sorted(unknown)}")
    names = [c for c in COLUMN_NAMES if c in row]
    values = [_sql(row[c]) for c in names]
    with db:
        db.execute("BEGIN IMMEDIATE")
        db.execute(f"INSERT OR REPLACE INTO runs ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})",
                   values)


def _sql(v: Any) -> Any:
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def rows(db: sqlite3.Connection, where: str = "status = 'done'", params: Sequence[Any] = ()) -> list[dict[str, Any]]:
    """Every row matching `where`, as dictionaries, ordered by run and mode."""
    cur = db.execute(f"SELECT * FROM runs WHERE {where} ORDER BY run_index, mode", tuple(params))
    names = [d[0] for d in cur.description]
    return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]


def add_session(db: sqlite3.Connection, started: float, workers: int, runs: int, wall_s: float, sim_s: float,
                where: str) -> None:
    with db:
        db.execute("BEGIN IMMEDIATE")
        db.execute("INSERT INTO sessions VALUES (?, ?, ?, ?, ?, ?, ?)",
                   (started, time.time(), workers, runs, wall_s, sim_s, where))


def sessions(db: sqlite3.Connection) -> list[dict[str, Any]]:
    cur = db.execute("SELECT * FROM sessions ORDER BY started")
    names = [d[0] for d in cur.description]
    return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]


def comparable(rows_: Iterable[Mapping[str, Any]]) -> list[tuple[Any, ...]]:
    """Rows without their timing columns, sorted: equal for two campaigns of the same runs."""
    keep = [c for c in COLUMN_NAMES if c not in TIMING_COLUMNS]
    return sorted(tuple(r.get(c) for c in keep) for r in rows_)
