"""Pictures of one landing, drawn from its run directory (see hil.sil for the layout).

- trajectory.png: the true trajectory in downrange and crossrange against
  altitude, with the predicted impact points of every cycle at the altitude
  they were predicted from (the paper's figures 10 and 12), and a plan view.
- sensor_views.png: the scans in order, each titled with the altitude H and
  the side D of the scanned area, the chosen subframe outlined and an arrow
  toward it (figure 13).
- site_path.png: the chosen sites in order over the shaded surface and its
  hazard map, with the ground track and the touchdown verdict.

`make_run_plots` draws what the directory allows and never raises: a missing
or unreadable file costs the pictures that need it, and the log says why.
Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no screen), with the
drawing's costs cut where the eye sees no difference: a line of text is rendered in one piece
(`_Renderer`), the scans and maps are put on the canvas pixel for pixel (`_Blit`, `_AxesMap`),
and the PNG is encoded by OpenCV at zlib level 1 (`_write_png`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import matplotlib
import numpy as np
import numpy.typing as npt
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg, get_hinting_flag
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Colormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle
from matplotlib.patheffects import Normal, Stroke

log = logging.getLogger(__name__)

TRAJECTORY_PNG = "trajectory.png"
SENSOR_VIEWS_PNG = "sensor_views.png"
SITE_PATH_PNG = "site_path.png"

#: At most this many sensor views in one picture (an even subset, first and last kept).
MAX_VIEWS = 36
#: Longest side, in pixels, of a map image handed to matplotlib.
MAP_MAX_PX = 800
DPI = 100

TIME_CMAP = "viridis"
SAFE_COLOR = "#1a9850"
UNSAFE_COLOR = "#d73027"
SITE_COLOR = "#e7298a"
ACTIVATION_COLOR = "#ff7f00"
LOCK_COLOR = "#1f78b4"
FALLBACK_COLOR = "#e31a1c"
CHOICE_COLOR = "#ffd700"

_SCAN_NAME = re.compile(r"scan_(\d+)\.npz$")

F64 = npt.NDArray[np.float64]


# -- reading a run directory ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Cycle:
    """One flight-software cycle, as the events log has it (positions north, east in metres)."""

    cycle: int
    t_s: float
    mode: str
    scan_frame: int | None
    pip_ne_m: tuple[float, float] | None
    predicted_ne_m: tuple[float, float] | None
    site_ne_m: tuple[float, float] | None
    chosen_index: tuple[int, int] | None
    foms: tuple[tuple[float, ...], ...] | None


@dataclass
class RunRecord:
    """What a run directory holds, each part None or empty when missing or unreadable."""

    run_dir: Path
    scenario: dict[str, Any] | None = None
    """scenario.json as written by hil.sil (the resolved table under "scenario", seed, mode)."""
    sim: dict[str, Any] | None = None
    traj: dict[str, F64] | None = None
    """Trajectory columns of sim.json (t_s, north_m, east_m, alt_m, ...), at least two rows."""
    cycles: list[Cycle] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    """The "event" records of events.jsonl (state changes, decisions, fallbacks, ...)."""
    scans: list[tuple[int, Path]] = field(default_factory=list)
    """(frame counter, path) of every saved scan, in frame order."""

    @property
    def touchdown_ne_m(self) -> tuple[float, float] | None:
        td = (self.sim or {}).get("touchdown")
        try:
            return (float(td["x_m"]), float(td["y_m"])) if td else None
        except (KeyError, TypeError, ValueError):
            return None

    @property
    def verdict(self) -> str | None:
        v = (self.sim or {}).get("verdict")
        return str(v) if v is not None else None

    def alt_at(self, t_s: float) -> float | None:
        """True altitude above the ground at vehicle time `t_s` (None without a trajectory)."""
        if self.traj is None:
            return None
        t = self.traj["t_s"]
        if t_s < t[0] - 1.0 or t_s > t[-1] + 1.0:
            return None
        return float(np.interp(t_s, t, self.traj["alt_m"]))

    def decision_alt(self, t_s: float) -> float | None:
        """The flight software's altitude at a decision taken at `t_s` (when no trajectory)."""
        for ev in self.events:
            if ev.get("event") == "decision" and abs(_num(ev.get("t_us"), -1e18) / 1e6 - t_s) < 1e-3:
                alt = (ev.get("data") or {}).get("alt_m")
                return float(alt) if isinstance(alt, (int, float)) else None
        return None

    def altitude(self, t_s: float) -> float | None:
        alt = self.alt_at(t_s)
        return alt if alt is not None else self.decision_alt(t_s)

    def state_change(self, new_mode: str) -> dict[str, Any] | None:
        """The first state event entering `new_mode`."""
        for ev in self.events:
            if ev.get("event") == "state" and (ev.get("data") or {}).get("new") == new_mode:
                return ev
        return None


def _num(v: Any, default: float) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else default


def _pair(v: Any) -> tuple[float, float] | None:
    if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v):
        a, b = float(v[0]), float(v[1])
        return (a, b) if math.isfinite(a) and math.isfinite(b) else None
    return None


def _index(v: Any) -> tuple[int, int] | None:
    if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, int) for x in v):
        return (int(v[0]), int(v[1]))
    return None


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        log.info("%s: missing", path.name)
        return None
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable (%s)", path.name, exc)
        return None
    return data if isinstance(data, dict) else None


def _trajectory(sim: dict[str, Any]) -> dict[str, F64] | None:
    try:
        tr = sim["trajectory"]
        cols = [str(c) for c in tr["columns"]]
        rows = np.asarray(tr["rows"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        log.warning("sim.json: no usable trajectory (%s)", exc)
        return None
    if rows.ndim != 2 or rows.shape[0] < 2 or rows.shape[1] != len(cols):
        log.warning("sim.json: trajectory has %s rows for %d columns", rows.shape, len(cols))
        return None
    out = {c: rows[:, k] for k, c in enumerate(cols)}
    if not {"t_s", "north_m", "east_m", "alt_m"} <= set(out):
        log.warning("sim.json: trajectory lacks t_s, north_m, east_m or alt_m")
        return None
    order = np.argsort(out["t_s"], kind="stable")
    return {c: v[order] for c, v in out.items()}


def _cycle(rec: dict[str, Any]) -> Cycle | None:
    try:
        cmds = rec.get("commands") or {}
        foms = cmds.get("foms")
        frame = rec.get("scan_frame")
        return Cycle(
            cycle=int(rec["cycle"]),
            t_s=float(rec["t_us"]) / 1e6,
            mode=str(rec.get("mode", "")),
            scan_frame=int(frame) if isinstance(frame, int) else None,
            pip_ne_m=_pair(cmds.get("pip_ne_m")),
            predicted_ne_m=_pair(cmds.get("predicted_impact_ne_m")),
            site_ne_m=_pair(cmds.get("landing_target_ne_m")),
            chosen_index=_index(cmds.get("chosen_index")),
            foms=tuple(tuple(float(x) for x in row) for row in foms) if foms else None,
        )
    except (KeyError, TypeError, ValueError):
        return None


def load_run(run_dir: Path) -> RunRecord:
    """Read what is there of a run directory; never raises for missing or damaged files."""
    run = RunRecord(Path(run_dir))
    run.scenario = _read_json(run.run_dir / "scenario.json")
    run.sim = _read_json(run.run_dir / "sim.json")
    if run.sim is not None:
        run.traj = _trajectory(run.sim)
    try:
        lines = (run.run_dir / "events.jsonl").read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        log.info("events.jsonl: missing")
        lines = []
    except (OSError, UnicodeDecodeError) as exc:
        log.warning("events.jsonl: unreadable (%s)", exc)
        lines = []
    for line in lines:
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if not isinstance(rec, dict):
            continue
        if rec.get("kind") == "cycle":
            c = _cycle(rec)
            if c is not None:
                run.cycles.append(c)
        elif rec.get("kind") == "event":
            run.events.append(rec)
    run.cycles.sort(key=lambda c: c.t_s)
    scans_dir = run.run_dir / "scans"
    if scans_dir.is_dir():
        for p in scans_dir.iterdir():
            m = _SCAN_NAME.search(p.name)
            if m:
                run.scans.append((int(m.group(1)), p))
        run.scans.sort()
    return run


# -- shared drawing helpers -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Line:
    """One line of plain text laid out and rendered by FreeType (sizes in pixels)."""

    width: float
    height: float
    descent: float
    bitmap: npt.NDArray[np.uint8]
    offset: tuple[float, float]


class _Renderer(RendererAgg):
    """Agg, with each line of plain text laid out once (for its size and for its drawing) and
    rendered by FreeType in one piece, as Matplotlib before 3.11 drew it (3.11 lays a line out
    twice and renders and places it glyph by glyph in Python: a third of a picture).

    Anything else (mathtext, TeX, font features or languages, a Matplotlib whose FT2Font lacks
    a call used here) goes to Agg's own methods."""

    _fast = True
    """Cleared (for the process) the first time the one-piece way fails."""

    def __init__(self, width: float, height: float, dpi: float) -> None:
        super().__init__(width, height, dpi)  # type: ignore[no-untyped-call]
        self._lines: dict[tuple[str, Any, bool], _Line] = {}

    def _line(self, s: str, prop: Any, antialiased: bool) -> _Line:
        key = (s, prop, antialiased)
        line = self._lines.get(key)
        if line is None:
            font = self._prepare_font(prop)  # type: ignore[no-untyped-call]
            font.set_text(s, 0.0, flags=get_hinting_flag())  # type: ignore[no-untyped-call]
            w, h = font.get_width_height()
            d = font.get_descent()
            font.draw_glyphs_to_bitmap(antialiased=antialiased)
            xo, yo = font.get_bitmap_offset()
            line = _Line(w / 64.0, h / 64.0, d / 64.0, np.asarray(font.get_image(), dtype=np.uint8),
                         (xo / 64.0, yo / 64.0))
            self._lines[(s, prop.copy(), antialiased)] = line
        return line

    def _fail(self, exc: Exception) -> None:
        log.debug("pictures: text in one piece failed (%s), Agg's own way from now on", exc)
        _Renderer._fast = False

    def get_text_width_height_descent(self, s: str, prop: Any, ismath: bool | str) -> tuple[float, float, float]:
        if not ismath and _Renderer._fast:
            try:
                line = self._line(s, prop, bool(matplotlib.rcParams["text.antialiased"]))
                return line.width, line.height, line.descent
            except Exception as exc:  # noqa: BLE001 - not this Matplotlib
                self._fail(exc)
        return super().get_text_width_height_descent(s, prop, ismath)  # type: ignore[no-untyped-call,no-any-return]

    def draw_text(self, gc: Any, x: float, y: float, s: str, prop: Any, angle: float,
                  ismath: bool | str = False, mtext: Any = None) -> None:
        plain = not ismath and (mtext is None or (not getattr(mtext, "get_fontfeatures", lambda: None)()
                                                  and not getattr(mtext, "get_language", lambda: None)()))
        if plain and _Renderer._fast:
            try:
                line = self._line(s, prop, bool(gc.get_antialiased()))
                a = math.radians(angle)
                self._renderer.draw_text_image(
                    line.bitmap, round(x + line.offset[0] + line.descent * math.sin(a)),
                    round(y + line.offset[1] + line.descent * math.cos(a)) + 1, angle, gc)
                return
            except Exception as exc:  # noqa: BLE001 - not this Matplotlib
                self._fail(exc)
        super().draw_text(gc, x, y, s, prop, angle, ismath, mtext)  # type: ignore[no-untyped-call]


class _Canvas(FigureCanvasAgg):
    """The Agg canvas, drawing with `_Renderer`."""

    def get_renderer(self) -> RendererAgg:
        w, h = self.figure.bbox.size
        key = (w, h, self.figure.dpi)
        renderer = getattr(self, "renderer", None)
        if not isinstance(renderer, _Renderer) or getattr(self, "_lastKey", None) != key:
            renderer = _Renderer(w, h, self.figure.dpi)
            self.renderer = renderer
            self._lastKey = key  # type: ignore[assignment]
        return renderer


def _figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    _Canvas(fig)
    return fig


#: PNG encoding: zlib level 1 with the "up" filter on every row, about half the time of level 3
#: with adaptive filters for a few per cent more bytes (the filter option is OpenCV >= 4.10).
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1] + (
    [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP] if hasattr(cv2, "IMWRITE_PNG_FILTER") else [])


def _write_png(bgr: npt.NDArray[np.uint8], path: Path) -> Path:
    """Encode a BGR image as PNG and write it through a temporary name, so a reader never sees
    half a picture."""
    ok, buf = cv2.imencode(".png", bgr, _PNG_PARAMS)
    if not ok:
        raise OSError(f"{path.name}: PNG encoding failed")
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.png")  # each writer its own
    try:
        with open(tmp, "wb") as f:
            f.write(buf.data)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _save(fig: Figure, path: Path) -> Path:
    """Draw the figure on its Agg canvas and write it as an opaque RGB PNG (see `_write_png`)."""
    fig.canvas.draw()
    canvas = fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)
    rgba = np.asarray(canvas.buffer_rgba(), dtype=np.uint8)  # type: ignore[no-untyped-call]
    if int(rgba[:, :, 3].min()) < 255:  # partly transparent: over white
        a = rgba[:, :, 3:4].astype(np.uint16)
        rgba = np.concatenate([((rgba[:, :, :3] * a + 255 * (255 - a) + 127) // 255).astype(np.uint8),
                               rgba[:, :, 3:]], axis=2)
    return _write_png(np.asarray(cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR), dtype=np.uint8), path)


class _Blit(Artist):
    """An RGBA image (row 0 at the bottom) put on the canvas pixel for pixel with its lower left
    corner at pixel (x, y): what `Figure.figimage` does for an image of the canvas's own
    resolution, without resampling it first (a fifth of a sensor views picture)."""

    def __init__(self, rgba: npt.NDArray[np.uint8], x: int, y: int) -> None:
        super().__init__()
        self._rgba = np.ascontiguousarray(rgba)
        self._xy = (int(x), int(y))
        self.set_zorder(-1)

    def draw(self, renderer: Any) -> None:
        if not self.get_visible():
            return
        gc = renderer.new_gc()
        try:
            renderer.draw_image(gc, *self._xy, self._rgba)
        finally:
            gc.restore()
        self.stale = False


def _set_title(ax: Axes, text: str) -> None:
    """A title just above the axes. Its height given, Matplotlib does not look for tick labels
    above the axes to clear (there are none here) by measuring every tick label once more."""
    ax.set_title(text, y=1.0)


def _time_norm(run: RunRecord) -> Normalize:
    """Vehicle time from the first cycle that predicted something to touchdown."""
    ts = [c.t_s for c in run.cycles if c.pip_ne_m or c.site_ne_m or c.predicted_ne_m]
    t_end = float(run.traj["t_s"][-1]) if run.traj is not None else None
    lo = min(ts) if ts else (float(run.traj["t_s"][0]) if run.traj is not None else 0.0)
    hi = t_end if t_end is not None else (max(ts) if ts else lo + 1.0)
    if hi <= lo:
        hi = lo + 1.0
    return Normalize(lo, hi)


def _cmap() -> Colormap:
    return matplotlib.colormaps[TIME_CMAP]


def _title(run: RunRecord) -> str:
    sc = run.scenario or {}
    name = (run.sim or {}).get("scenario") or (sc.get("scenario") or {}).get("name") or run.run_dir.name
    parts = [f"{name}", f"seed {sc.get('seed', (run.sim or {}).get('seed', '?'))}"]
    if sc.get("mode"):
        parts.append(str(sc["mode"]))
    head = ", ".join(parts)
    td = (run.sim or {}).get("touchdown")
    if run.verdict is None:
        return f"{head}: no touchdown record"
    if not td:
        reasons = "; ".join(str(r) for r in (run.sim or {}).get("reasons", []))
        return f"{head}: {run.verdict.upper()} ({reasons})"
    text = (f"{head}: touchdown {run.verdict.upper()} at N {_num(td.get('x_m'), math.nan):.1f} "
            f"E {_num(td.get('y_m'), math.nan):.1f} m, "
            f"{_num(td.get('vertical_speed_mps'), math.nan):.2f} m/s down, "
            f"{_num(td.get('horizontal_speed_mps'), math.nan):.2f} m/s across, "
            f"slope {_num(td.get('slope_deg'), math.nan):.1f} deg, "
            f"obstacle {_num(td.get('max_obstacle_m'), math.nan):.2f} m")
    fuel = (run.sim or {}).get("propellant_used_kg")
    if isinstance(fuel, (int, float)):
        text += f", propellant {fuel:.1f} kg"
    why = (run.sim or {}).get("reasons") or []
    if why:
        text += "\n" + "; ".join(str(r) for r in why)
    return text


def _series(run: RunRecord, attr: str) -> tuple[F64, F64, F64]:
    """(t_s, north, east) of the cycles that have `attr`."""
    pts = [(c.t_s, *getattr(c, attr)) for c in run.cycles if getattr(c, attr) is not None]
    if not pts:
        empty = np.zeros(0)
        return empty, empty, empty
    a = np.asarray(pts, dtype=np.float64)
    return a[:, 0], a[:, 1], a[:, 2]


def _verdict_color(verdict: str | None) -> str:
    return SAFE_COLOR if verdict == "safe" else UNSAFE_COLOR


# -- trajectory.png -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RangeFrame:
    """Downrange along the initial horizontal velocity from the start point; crossrange to its right."""

    origin_ne_m: tuple[float, float]
    heading_rad: float

    def project(self, north: F64 | float, east: F64 | float) -> tuple[F64, F64]:
        dn = np.asarray(north, dtype=np.float64) - self.origin_ne_m[0]
        de = np.asarray(east, dtype=np.float64) - self.origin_ne_m[1]
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return dn * c + de * s, -dn * s + de * c


def range_frame(run: RunRecord) -> RangeFrame | None:
    """The downrange frame of a run: from its start point, along the first horizontal velocity."""
    if run.traj is None:
        return None
    tr = run.traj
    origin = (float(tr["north_m"][0]), float(tr["east_m"][0]))
    vn = tr.get("vn_mps", tr.get("vn"))
    ve = tr.get("ve_mps", tr.get("ve"))
    if vn is not None and ve is not None and math.hypot(vn[0], ve[0]) > 1e-3:
        return RangeFrame(origin, math.atan2(float(ve[0]), float(vn[0])))
    heading = ((run.sim or {}).get("start") or {}).get("heading_deg")
    if isinstance(heading, (int, float)):
        return RangeFrame(origin, math.radians(float(heading)))
    dn = float(tr["north_m"][-1] - tr["north_m"][0])
    de = float(tr["east_m"][-1] - tr["east_m"][0])
    return RangeFrame(origin, math.atan2(de, dn) if math.hypot(dn, de) > 1e-6 else 0.0)


def _mark_time_ticks(ax: Axes, t: F64, x: F64, y: F64, every_s: float = 10.0) -> None:
    """Small dots on the trajectory every `every_s` of vehicle time, labelled."""
    if t.size < 2:
        return
    ticks = np.arange(math.ceil(t[0] / every_s) * every_s, t[-1], every_s)
    if ticks.size == 0:
        return
    xi, yi = np.interp(ticks, t, x), np.interp(ticks, t, y)
    ax.plot(xi, yi, ".", color="0.35", ms=4, zorder=3)
    for tk, a, b in zip(ticks, xi, yi, strict=True):
        ax.annotate(f"{tk:.0f} s", (a, b), xytext=(-4, 0), textcoords="offset points", fontsize=7,
                    color="0.4", ha="right", va="center")


def _profile_panel(ax: Axes, run: RunRecord, frame: RangeFrame, which: int, norm: Normalize,
                   label: str) -> None:
    """One side view: range coordinate `which` (0 downrange, 1 crossrange) against altitude."""
    tr = run.traj
    assert tr is not None
    cmap = _cmap()
    x_traj = frame.project(tr["north_m"], tr["east_m"])[which]
    alt = tr["alt_m"]
    ax.axhline(0.0, color="#8c6d31", lw=2, zorder=1)
    ax.plot(x_traj, alt, "-", color="k", lw=1.6, zorder=4, label="true trajectory")
    ax.plot(x_traj[0], alt[0], marker="^", color="k", ms=8, zorder=5, ls="none", label="start")
    _mark_time_ticks(ax, tr["t_s"], x_traj, alt)
    for attr, marker, filled, name in (("pip_ne_m", "o", True, "PIP (nominal, bias removed)"),
                                       ("predicted_ne_m", "D", False, "predicted impact (with bias)")):
        t, n, e = _series(run, attr)
        if t.size == 0:
            continue
        x = frame.project(n, e)[which]
        h = np.array([run.altitude(float(tk)) or math.nan for tk in t])
        ax.plot(x, h, "-", color="0.6", lw=0.6, zorder=2)
        colors = cmap(norm(t))
        if filled:
            ax.scatter(x, h, c=colors, marker=marker, s=24, edgecolors="k", linewidths=0.3, zorder=6,
                       label=name)
        else:
            ax.scatter(x, h, facecolors="none", edgecolors=colors, marker=marker, s=34, linewidths=1.2,
                       zorder=6, label=name)
    td = run.touchdown_ne_m
    if td is not None:
        x = frame.project(*td)[which]
        ax.plot(float(x), 0.0, marker="*", ms=18, color=_verdict_color(run.verdict), mec="k", zorder=8,
                ls="none", label=f"touchdown ({run.verdict})")
    sites = [c for c in run.cycles if c.site_ne_m is not None]
    if sites:
        x = frame.project(*sites[-1].site_ne_m)[which]  # type: ignore[misc]
        ax.plot(float(x), 0.0, marker="s", ms=12, mfc="none", mec=SITE_COLOR, mew=2.2, zorder=7,
                ls="none", label="final chosen site")
    notes: list[tuple[str, float, float, str]] = []
    for mode, color, marker, name in (("acquire", ACTIVATION_COLOR, "v", "activation"),
                                      ("locked", LOCK_COLOR, "d", "lock")):
        ev = run.state_change(mode)
        if ev is None:
            continue
        t_s = _num(ev.get("t_us"), math.nan) / 1e6
        if not math.isfinite(t_s):
            continue
        xn = float(np.interp(t_s, tr["t_s"], x_traj))
        h_ev = float(np.interp(t_s, tr["t_s"], alt))
        ax.plot(xn, h_ev, marker=marker, ms=10, color=color, mec="k", zorder=9, ls="none",
                label=name)
        notes.append((f"{name} {h_ev:.0f} m (t {t_s:.0f} s)", xn, h_ev, color))
    for ev in run.events:
        if ev.get("event") != "fallback":
            continue
        t_s = _num(ev.get("t_us"), math.nan) / 1e6
        if math.isfinite(t_s):
            ax.plot(float(np.interp(t_s, tr["t_s"], x_traj)), float(np.interp(t_s, tr["t_s"], alt)),
                    marker="x", ms=9, mew=2, color=FALLBACK_COLOR, zorder=9, ls="none")
    ax.set_xlabel(f"{label} (m)")
    top = 1.05 * float(np.nanmax(alt))
    _sqrt_altitude_axis(ax, top)
    ax.grid(True, alpha=0.3)
    x_lo, x_hi = ax.get_xlim()
    for text, xn, h_ev, color in notes:
        left = xn > x_lo + 0.6 * (x_hi - x_lo)  # near the right edge: write the label to the left
        ax.annotate(text, (xn, h_ev), xytext=(-10 if left else 10, 8), textcoords="offset points",
                    ha="right" if left else "left", fontsize=8, color=color, fontweight="bold", zorder=9)


def _sqrt_altitude_axis(ax: Axes, top_m: float) -> None:
    """Altitude on a square-root scale, so the last hundred metres are not squeezed flat."""

    def fwd(h: F64) -> F64:
        h = np.asarray(h, dtype=np.float64)
        return np.sign(h) * np.sqrt(np.abs(h))

    def inv(y: F64) -> F64:
        y = np.asarray(y, dtype=np.float64)
        return np.sign(y) * y * y

    ax.set_yscale("function", functions=(fwd, inv))
    ax.set_ylim(-0.0004 * top_m, top_m)
    ticks = [t for t in (0, 15, 50, 100, 200, 400, 700, 1000, 1500, 2000, 3000, 4000, 5000)
             if t <= top_m]
    ax.set_yticks(ticks)
    ax.set_yticklabels([f"{t:g}" for t in ticks])
    ax.set_ylabel("altitude above ground (m, square-root scale)")


def _plan_panel(ax: Axes, run: RunRecord, frame: RangeFrame | None, norm: Normalize) -> None:
    """Ground track, PIPs and chosen sites seen from above: east right, north up."""
    cmap = _cmap()
    surf = (run.sim or {}).get("surface") or {}
    try:
        (ni, nj), s = surf["shape"], float(surf["spacing_m"])
        o_n, o_e = (float(v) for v in surf["origin_ne_m"])
        ax.add_patch(Rectangle((o_e, o_n), (nj - 1) * s, (ni - 1) * s, fill=False, ls="--",
                               ec="0.5", lw=1, label="surface edge"))
    except (KeyError, TypeError, ValueError):
        pass
    if run.traj is not None:
        tr = run.traj
        ax.plot(tr["east_m"], tr["north_m"], "-", color="k", lw=1.6, label="true trajectory", zorder=4)
        ax.plot(tr["east_m"][0], tr["north_m"][0], "^", color="k", ms=8, zorder=5)
    if frame is not None:
        span = 0.08 * max(1.0, _plan_span(run))
        c, s_ = math.cos(frame.heading_rad), math.sin(frame.heading_rad)
        ax.annotate("", xy=(frame.origin_ne_m[1] + span * s_, frame.origin_ne_m[0] + span * c),
                    xytext=(frame.origin_ne_m[1], frame.origin_ne_m[0]),
                    arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5})
        ax.annotate("downrange", (frame.origin_ne_m[1] + span * s_, frame.origin_ne_m[0] + span * c),
                    fontsize=8, xytext=(4, 8), textcoords="offset points", fontweight="bold")
    t, n, e = _series(run, "pip_ne_m")
    if t.size:
        ax.plot(e, n, "-", color="0.6", lw=0.6, zorder=2)
        ax.scatter(e, n, c=cmap(norm(t)), marker="o", s=24, edgecolors="k", linewidths=0.3, zorder=6,
                   label="PIP (nominal, bias removed)")
    t, n, e = _series(run, "predicted_ne_m")
    if t.size:
        ax.scatter(e, n, facecolors="none", edgecolors=cmap(norm(t)), marker="D", s=34, linewidths=1.2,
                   zorder=6, label="predicted impact (with bias)")
    t, n, e = _series(run, "site_ne_m")
    if t.size:
        ax.plot(e, n, "-", color=SITE_COLOR, lw=0.8, alpha=0.7, zorder=5)
        ax.scatter(e, n, c=cmap(norm(t)), marker="s", s=30, edgecolors=SITE_COLOR, linewidths=1.0, zorder=7,
                   label="chosen site")
        ax.plot(e[-1], n[-1], marker="s", ms=12, mfc="none", mec=SITE_COLOR, mew=2.2, zorder=8, ls="none",
                label="final chosen site")
    td = run.touchdown_ne_m
    if td is not None:
        ax.plot(td[1], td[0], marker="*", ms=18, color=_verdict_color(run.verdict), mec="k", zorder=9,
                ls="none", label=f"touchdown ({run.verdict})")
    for mode, color, marker, name in (("acquire", ACTIVATION_COLOR, "v", "activation"),
                                      ("locked", LOCK_COLOR, "d", "lock")):
        ev = run.state_change(mode)
        if ev is None or run.traj is None:
            continue
        t_s = _num(ev.get("t_us"), math.nan) / 1e6
        if math.isfinite(t_s):
            ax.plot(float(np.interp(t_s, run.traj["t_s"], run.traj["east_m"])),
                    float(np.interp(t_s, run.traj["t_s"], run.traj["north_m"])), marker=marker, ms=10,
                    color=color, mec="k", zorder=9, ls="none", label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    _set_title(ax, "plan view (north up)")
    ax.grid(True, alpha=0.3)


def _plan_span(run: RunRecord) -> float:
    pts: list[tuple[float, float]] = []
    if run.traj is not None:
        pts += list(zip(run.traj["north_m"], run.traj["east_m"], strict=True))
    for c in run.cycles:
        pts += [p for p in (c.pip_ne_m, c.site_ne_m) if p is not None]
    if not pts:
        return 1.0
    a = np.asarray(pts)
    return float(np.max(a.max(axis=0) - a.min(axis=0)))


def plot_trajectory(run: RunRecord, path: Path) -> Path | None:
    """trajectory.png: downrange and crossrange against altitude with the PIPs, and a plan view."""
    frame = range_frame(run)
    if frame is None or run.traj is None:
        log.info("%s: no trajectory in sim.json, not drawn", path.name)
        return None
    norm = _time_norm(run)
    fig = _figure(16.0, 10.0)
    gs = fig.add_gridspec(2, 2, width_ratios=(1.45, 1.0), left=0.05, right=0.93, top=0.90, bottom=0.06,
                          wspace=0.14, hspace=0.22)
    ax_dr = fig.add_subplot(gs[0, 0])
    ax_cr = fig.add_subplot(gs[1, 0])
    ax_plan = fig.add_subplot(gs[:, 1])
    heading = math.degrees(frame.heading_rad) % 360.0
    _profile_panel(ax_dr, run, frame, 0, norm, f"downrange, along {heading:.0f} deg from north")
    _profile_panel(ax_cr, run, frame, 1, norm, "crossrange, positive to the right of downrange")
    _set_title(ax_dr, "downrange view")
    _set_title(ax_cr, "crossrange view")
    _plan_panel(ax_plan, run, frame, norm)
    handles, labels = ax_dr.get_legend_handles_labels()
    h2, l2 = ax_plan.get_legend_handles_labels()
    for h, lab in zip(h2, l2, strict=True):
        if lab not in labels:
            handles.append(h)
            labels.append(lab)
    if any(ev.get("event") == "fallback" for ev in run.events):
        handles.append(Line2D([], [], marker="x", color=FALLBACK_COLOR, ls="none", mew=2))
        labels.append("fallback")
    ax_plan.legend(handles, labels, loc="best", fontsize=8, framealpha=0.85)
    cax = fig.add_axes((0.945, 0.25, 0.012, 0.5))
    sm = ScalarMappable(norm=norm, cmap=_cmap())
    fig.colorbar(sm, cax=cax, label="vehicle time of the prediction (s)")
    fig.suptitle(_title(run), fontsize=11)
    return _save(fig, path)


# -- sensor_views.png -----------------------------------------------------------------------------


def mosaic(subframes: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """The (rows, cols, lines, elements) subframes as one image, row 0 at the top."""
    r, c, lines, elements = subframes.shape
    return np.ascontiguousarray(subframes.transpose(0, 2, 1, 3).reshape(r * lines, c * elements),
                                dtype=np.float32)


def _pick(n: int, k: int) -> list[int]:
    """k indices spread evenly over range(n), first and last included."""
    if n <= k:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, k)})


@dataclass(frozen=True, slots=True)
class View:
    frame: int
    image: npt.NDArray[np.float32]
    grid: tuple[int, int]
    t_s: float | None
    half_width_tan: float | None
    alt_m: float | None
    cycle: Cycle | None
    refused: tuple[tuple[int, int], ...] = ()
    """Subframes the guidance refused as sites in that cycle (e.g. outside the total field of view)."""
    trouble: str | None = None
    """What else went wrong in that cycle (scan rejected, fallback, site refused), for the caption."""

    @property
    def side_m(self) -> float | None:
        if self.alt_m is None or self.half_width_tan is None:
            return None
        return 2.0 * self.alt_m * self.half_width_tan


def _load_view(run: RunRecord, frame: int, path: Path, by_frame: dict[int, Cycle]) -> View | None:
    try:
        with np.load(path) as z:
            sub = np.asarray(z["subframes"])
            t_us = float(z["t_exposure_us"]) if "t_exposure_us" in z.files else None
            hw = float(z["half_width_tan"]) if "half_width_tan" in z.files else None
    except Exception as exc:  # noqa: BLE001 - a damaged file (bad zip, truncated, pickled) costs one view
        log.warning("%s: unreadable (%s)", path.name, exc)
        return None
    if sub.ndim != 4 or min(sub.shape) < 1:
        log.warning("%s: subframes of shape %s, not (rows, cols, lines, elements)", path.name, sub.shape)
        return None
    img = mosaic(sub)
    if max(img.shape) > 400:
        f = math.ceil(max(img.shape) / 300)
        img = np.asarray(cv2.resize(img, (img.shape[1] // f, img.shape[0] // f),
                                    interpolation=cv2.INTER_AREA), dtype=np.float32)
    t_s = t_us / 1e6 if t_us is not None else None
    cyc = by_frame.get(frame)
    alt = run.alt_at(t_s) if t_s is not None else None
    if alt is None and cyc is not None:
        alt = run.decision_alt(cyc.t_s)
    refused, trouble = _cycle_troubles(run, cyc)
    return View(frame, img, (int(sub.shape[0]), int(sub.shape[1])), t_s, hw, alt, cyc, refused, trouble)


_TROUBLES = ("scan_rejected", "fallback", "site_refused")


def _cycle_troubles(run: RunRecord, cyc: Cycle | None) -> tuple[tuple[tuple[int, int], ...], str | None]:
    """Refused subframes and the worst trouble the events log has for the cycle's time."""
    if cyc is None:
        return (), None
    refused: list[tuple[int, int]] = []
    kinds: set[str] = set()
    for ev in run.events:
        if abs(_num(ev.get("t_us"), -1e18) / 1e6 - cyc.t_s) > 1e-3 or ev.get("event") not in _TROUBLES:
            continue
        kinds.add(str(ev["event"]))
        idx = _index((ev.get("data") or {}).get("index"))
        if ev.get("event") == "site_refused" and idx is not None:
            refused.append(idx)
    trouble = next((k.replace("_", " ") for k in _TROUBLES if k in kinds), None)
    return tuple(refused), trouble


#: Side of one sensor view in the picture (pixels) and the room above it for its title.
VIEW_PX = 240
VIEW_GAP_PX = 14
VIEW_TITLE_PX = 40
VIEW_HEADER_PX = 62


def _view_caption(v: View) -> tuple[str, str]:
    h_txt = f"H {v.alt_m:.0f} m" if v.alt_m is not None else "H ?"
    side = v.side_m
    d_txt = "D ?" if side is None else (f"D {side:.1f} m" if side < 10 else f"D {side:.0f} m")
    t_txt = f"  t {v.t_s:.0f} s" if v.t_s is not None else ""
    idx = v.cycle.chosen_index if v.cycle is not None else None
    note = ""
    if v.cycle is None:
        note = "  (not used)"
    elif idx is None:
        note = f"  ({v.trouble or v.cycle.mode}: no choice)"
    elif v.trouble:
        note = f"  ({v.trouble})"
    return f"{h_txt}   {d_txt}", f"scan {v.frame}{t_txt}{note}"


def _grid_segments(v: View, x0: float, y0: float) -> list[list[tuple[float, float]]]:
    """The subframe grid lines of one view whose tile starts at pixel (x0, y0)."""
    rows, cols = v.grid
    sh, sw = VIEW_PX / rows, VIEW_PX / cols
    return ([[(x0, y0 + k * sh), (x0 + VIEW_PX, y0 + k * sh)] for k in range(1, rows)]
            + [[(x0 + k * sw, y0), (x0 + k * sw, y0 + VIEW_PX)] for k in range(1, cols)])


def _draw_view(ax: Axes, v: View, x0: float, y0: float) -> None:
    """Outline, chosen subframe, arrow and title of one view whose tile starts at pixel (x0, y0)
    (its grid lines are drawn with every view's, `_grid_segments`). Patches are added as plain
    artists: the limits are set, and each `add_patch` would update them (a tenth of the picture)."""
    rows, cols = v.grid
    sh, sw = VIEW_PX / rows, VIEW_PX / cols
    ax.add_artist(Rectangle((x0, y0), VIEW_PX, VIEW_PX, fill=False, ec="k", lw=0.8))
    for r, c in v.refused:
        if 0 <= r < rows and 0 <= c < cols:
            ax.add_artist(Rectangle((x0 + c * sw + 2, y0 + r * sh + 2), sw - 4, sh - 4, fill=False,
                                    ec=UNSAFE_COLOR, lw=1.6, ls="--"))
    idx = v.cycle.chosen_index if v.cycle is not None else None
    if idx is not None and 0 <= idx[0] < rows and 0 <= idx[1] < cols:
        r, c = idx
        halo = [Stroke(linewidth=4.0, foreground="k", alpha=0.6), Normal()]
        ax.add_artist(Rectangle((x0 + c * sw, y0 + r * sh), sw, sh, fill=False, ec=CHOICE_COLOR, lw=2.2,
                                path_effects=halo))
        if 2 * c != cols - 1 or 2 * r != rows - 1:
            xc, yc = x0 + VIEW_PX / 2, y0 + VIEW_PX / 2
            x1, y1 = x0 + (c + 0.5) * sw, y0 + (r + 0.5) * sh
            ax.annotate("", xy=(xc + 0.8 * (x1 - xc), yc + 0.8 * (y1 - yc)), xytext=(xc, yc),
                        arrowprops={"arrowstyle": "-|>,head_width=0.35,head_length=0.6",
                                    "color": CHOICE_COLOR, "lw": 2.2, "shrinkA": 0, "shrinkB": 0,
                                    "path_effects": halo})
    line1, line2 = _view_caption(v)
    ax.text(x0 + VIEW_PX / 2, y0 - 4, f"{line1}\n{line2}", ha="center", va="bottom", fontsize=9,
            linespacing=1.15)


def plot_sensor_views(run: RunRecord, path: Path) -> Path | None:
    """sensor_views.png: the scans in order, H and D above each, the choice outlined and arrowed.

    The views are laid out in one image (one axes: much faster than an axes per view).
    """
    if not run.scans:
        log.info("%s: no scans in the run directory, not drawn", path.name)
        return None
    by_frame = {c.scan_frame: c for c in run.cycles if c.scan_frame is not None}
    picks = _pick(len(run.scans), MAX_VIEWS)
    views = [v for k in picks if (v := _load_view(run, *run.scans[k], by_frame)) is not None]
    if not views:
        log.warning("%s: no readable scan, not drawn", path.name)
        return None
    stack = np.concatenate([v.image.ravel()[::7] for v in views])
    finite = stack[np.isfinite(stack)]
    vmin, vmax = (0.0, float(np.percentile(finite, 99.5))) if finite.size else (0.0, 1.0)
    if not vmax > vmin:
        vmax = vmin + 1.0
    n = len(views)
    cols = min(6, max(1, math.ceil(math.sqrt(n))))
    rows = math.ceil(n / cols)
    width = max(cols * (VIEW_PX + VIEW_GAP_PX) + VIEW_GAP_PX, 900)
    left = (width - (cols * (VIEW_PX + VIEW_GAP_PX) - VIEW_GAP_PX)) // 2
    height = VIEW_HEADER_PX + rows * (VIEW_PX + VIEW_TITLE_PX) + VIEW_GAP_PX
    canvas = np.ones((height, width), dtype=np.float32)
    origins: list[tuple[int, int]] = []
    for k, v in enumerate(views):
        x0 = left + (k % cols) * (VIEW_PX + VIEW_GAP_PX)
        y0 = VIEW_HEADER_PX + (k // cols) * (VIEW_PX + VIEW_TITLE_PX) + VIEW_TITLE_PX
        img: npt.NDArray[Any] = v.image
        if img.shape != (VIEW_PX, VIEW_PX):
            shrink = img.shape[0] > VIEW_PX and img.shape[1] > VIEW_PX
            img = cv2.resize(img, (VIEW_PX, VIEW_PX),
                             interpolation=cv2.INTER_AREA if shrink else cv2.INTER_NEAREST)
        canvas[y0:y0 + VIEW_PX, x0:x0 + VIEW_PX] = np.clip((np.nan_to_num(img, nan=vmin) - vmin)
                                                          / (vmax - vmin), 0.0, 1.0)
        origins.append((x0, y0))
    fig = _figure(width / DPI, height / DPI)
    gray = np.round(canvas * 255.0).astype(np.uint8)
    fig.add_artist(_Blit(np.asarray(cv2.cvtColor(cv2.flip(gray, 0), cv2.COLOR_GRAY2RGBA), dtype=np.uint8), 0, 0))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0), zorder=1)
    ax.patch.set_alpha(0.0)
    # every view's grid lines as one artist (an artist per line cost a third of the picture)
    ax.add_collection(LineCollection([s for v, (x0, y0) in zip(views, origins, strict=True)
                                      for s in _grid_segments(v, x0, y0)], colors="w", linewidths=0.5, alpha=0.45))
    for v, (x0, y0) in zip(views, origins, strict=True):
        _draw_view(ax, v, x0, y0)
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.set_axis_off()
    shown = f"{n} of {len(run.scans)} scans" if n < len(run.scans) else f"{n} scans"
    ax.text(width / 2, 6, f"{_title(run).splitlines()[0]}\n"
            f"sensor views, {shown} in order. H: altitude above ground at exposure, "
            "D: side of the scanned area (2 H tan half-width).\n"
            "Outlined: the subframe chosen; arrow: the maneuver direction (none: centre chosen); "
            "dashed red: a site refused. Image up: body forward (about downrange).", ha="center",
            va="top", fontsize=9)
    return _save(fig, path)


# -- site_path.png --------------------------------------------------------------------------------


def surface_seed(run: RunRecord, scenario_seed: int | None = None) -> int:
    """The seed the run's surface was built from: as the simulator recorded it, else the scenario's
    [surface] seed, else the run seed."""
    sim = run.sim or {}
    for v in ((sim.get("surface") or {}).get("seed"), sim.get("surface_seed"), scenario_seed,
              (run.scenario or {}).get("seed"), sim.get("seed")):
        if isinstance(v, int) and not isinstance(v, bool):
            return v
    return 0


def _surface_arrays(run: RunRecord) -> tuple[Any, npt.NDArray[np.float32], npt.NDArray[np.bool_] | None]:
    """The run's surface, its radiance and unsafe mask (the mask None if it cannot be computed)."""
    from sim_bridge.scenario import scenario_from_mapping
    from sim_bridge.surface.cache import cached_radiance, cached_surface, cached_unsafe

    data = (run.scenario or {}).get("scenario")
    if not isinstance(data, dict):
        raise ValueError("scenario.json has no scenario table")
    sc = scenario_from_mapping(data, str(run.run_dir / "scenario.json"))
    seed = surface_seed(run, getattr(sc, "surface_seed", None))
    surface = cached_surface(sc.surface_preset, sc.surface_params, seed)
    shape = ((run.sim or {}).get("surface") or {}).get("shape")
    if isinstance(shape, list) and tuple(shape) != tuple(surface.shape):
        raise ValueError(f"the surface rebuilt for seed {seed} is {surface.shape[0]} x {surface.shape[1]}, "
                         f"the run flew over {shape[0]} x {shape[1]}")
    radiance = cached_radiance(surface, sc.surface_preset, sc.surface_params, seed, sc.sun.sun())
    try:
        unsafe = cached_unsafe(surface, sc.surface_preset, sc.surface_params, seed, sc.hazard)
    except Exception as exc:  # noqa: BLE001 - the map is still worth drawing without the hazards
        log.warning("%s: no hazard map (%s)", SITE_PATH_PNG, exc)
        unsafe = None
    return surface, radiance, unsafe


def _footprint_radius_m(run: RunRecord) -> float | None:
    hz = ((run.scenario or {}).get("scenario") or {}).get("hazard") or {}
    try:
        return float(hz["pad_circumradius_m"]) + float(hz["pad_radius_m"])
    except (KeyError, TypeError, ValueError):
        return None


@dataclass(frozen=True, slots=True)
class MapBox:
    """A north-east box on the surface grid, as index ranges [i0, i1) x [j0, j1)."""

    i0: int
    i1: int
    j0: int
    j1: int

    def extent(self, surface: Any) -> tuple[float, float, float, float]:
        s = surface.spacing_m
        o_n, o_e = surface.origin_ne_m
        return (o_e + (self.j0 - 0.5) * s, o_e + (self.j1 - 0.5) * s,
                o_n + (self.i0 - 0.5) * s, o_n + (self.i1 - 0.5) * s)


def map_box(surface: Any, north: Sequence[float], east: Sequence[float], margin_m: float,
            min_side_m: float, square: bool = False) -> MapBox | None:
    """The grid box holding the points plus a margin (at least `min_side_m` a side), clipped to the grid.

    `square` widens the shorter side to the longer before clipping.
    """
    if len(north) == 0:
        return None
    n_lo, n_hi = min(north) - margin_m, max(north) + margin_m
    e_lo, e_hi = min(east) - margin_m, max(east) + margin_m
    side_n = max(n_hi - n_lo, min_side_m)
    side_e = max(e_hi - e_lo, min_side_m)
    if square:
        side_n = side_e = max(side_n, side_e)
    mid_n, mid_e = (n_hi + n_lo) / 2, (e_hi + e_lo) / 2
    n_lo, n_hi = mid_n - side_n / 2, mid_n + side_n / 2
    e_lo, e_hi = mid_e - side_e / 2, mid_e + side_e / 2
    ni, nj = surface.shape
    i0, j0 = surface.to_index(n_lo, e_lo)
    i1, j1 = surface.to_index(n_hi, e_hi)
    box = MapBox(max(0, int(math.floor(i0))), min(ni, int(math.ceil(i1)) + 1),
                 max(0, int(math.floor(j0))), min(nj, int(math.ceil(j1)) + 1))
    if box.i1 - box.i0 < 2 or box.j1 - box.j0 < 2:
        return None
    return box


def _downsample(arr: npt.NDArray[Any], max_px: int) -> npt.NDArray[np.float32]:
    """Area-averaged to at most `max_px` a side (uint8 stays uint8 until the end: half the memory)."""
    a = arr if arr.dtype == np.uint8 else arr.astype(np.float32, copy=False)
    if a.ndim != 2 or a.strides[1] != a.itemsize or a.strides[0] < 0:  # OpenCV takes a crop of rows as it is
        a = np.ascontiguousarray(a)
    f = max(1, math.ceil(max(a.shape) / max_px))
    if f > 1:
        a = cv2.resize(a, (max(1, a.shape[1] // f), max(1, a.shape[0] // f)), interpolation=cv2.INTER_AREA)
    return a.astype(np.float32, copy=False)


UNSAFE_RGB = (0.95, 0.1, 0.1)
UNSAFE_ALPHA = 0.42


def map_image(radiance: npt.NDArray[Any], unsafe: npt.NDArray[np.bool_] | None, box: MapBox,
              max_px: int = MAP_MAX_PX) -> npt.NDArray[np.uint8]:
    """The shaded surface in the box, stretched, with the unsafe fraction blended in red (RGB, row 0 south)."""
    rad = _downsample(radiance[box.i0:box.i1, box.j0:box.j1], max_px)
    lo, hi = (float(q) for q in np.percentile(rad, [0.5, 99.5])) if rad.size else (0.0, 1.0)
    g = np.clip((rad - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    channels = [g, g, g]
    if unsafe is not None:
        crop = np.ascontiguousarray(unsafe[box.i0:box.i1, box.j0:box.j1]).view(np.uint8) * np.uint8(255)
        frac = _downsample(crop, max_px) / np.float32(255.0)
        if frac.shape == g.shape:
            a = UNSAFE_ALPHA * np.clip(frac, 0.0, 1.0)
            shade = g * (1.0 - a)
            channels = [shade + np.float32(c) * a for c in UNSAFE_RGB]
    # a channel at a time, stacked last: the same numbers as on the (rows, cols, 3) image, in half the time
    return np.stack([np.round(c * 255.0).astype(np.uint8) for c in channels], axis=2)


def _fit(img: npt.NDArray[np.uint8], size: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """`img` resampled to `size` (width, height) as Matplotlib's antialiased images are: area-averaged
    when shrinking, linear when growing, nearest from three times up."""
    h, w = img.shape[:2]
    if (w, h) == size:
        return img
    grow = min(size[0] / w, size[1] / h)
    how = cv2.INTER_AREA if grow < 1.0 else (cv2.INTER_LINEAR if grow < 3.0 else cv2.INTER_NEAREST)
    return np.asarray(cv2.resize(img, size, interpolation=how), dtype=np.uint8)


class _AxesMap(Artist):
    """An RGB image (row 0 at the bottom) filling its axes, resampled at draw time to the axes' own
    size in pixels and put there pixel for pixel (Matplotlib's image resampling and compositing
    were a sixth of the site picture)."""

    def __init__(self, rgb: npt.NDArray[np.uint8]) -> None:
        super().__init__()
        self._rgb = rgb
        self.set_zorder(0)

    def draw(self, renderer: Any) -> None:
        if not self.get_visible() or self.axes is None:
            return
        bb = self.axes.bbox
        x0, y0, x1, y1 = round(bb.x0), round(bb.y0), round(bb.x1), round(bb.y1)
        if x1 - x0 < 1 or y1 - y0 < 1:
            return
        rgba = cv2.cvtColor(_fit(self._rgb, (x1 - x0, y1 - y0)), cv2.COLOR_RGB2RGBA)  # row 0 at the bottom
        gc = renderer.new_gc()
        try:
            gc.set_clip_rectangle(bb)
            renderer.draw_image(gc, x0, y0, rgba)
        finally:
            gc.restore()
        self.stale = False


def _draw_map(ax: Axes, surface: Any, radiance: npt.NDArray[np.float32],
              unsafe: npt.NDArray[np.bool_] | None, box: MapBox) -> None:
    ext = box.extent(surface)
    ax.add_artist(_AxesMap(map_image(radiance, unsafe, box)))
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def _inside(ext: tuple[float, float, float, float], north: float, east: float) -> bool:
    return ext[0] <= east <= ext[1] and ext[2] <= north <= ext[3]


def _runs_of_same_site(n: F64, e: F64, ks: list[int], tol_m: float) -> list[list[int]]:
    """The indices `ks` grouped into runs of consecutive choices of (nearly) the same site."""
    groups: list[list[int]] = []
    for k in ks:
        if groups and groups[-1][-1] == k - 1 and math.hypot(n[k] - n[k - 1], e[k] - e[k - 1]) <= tol_m:
            groups[-1].append(k)
        else:
            groups.append([k])
    return groups


def _draw_path(ax: Axes, run: RunRecord, norm: Normalize, ext: tuple[float, float, float, float],
               close_up: bool, off_surface: int = 0) -> None:
    """Ground track, chosen sites in order (coloured by time) and the touchdown, over a map."""
    cmap = _cmap()
    if run.traj is not None:
        ax.plot(run.traj["east_m"], run.traj["north_m"], "-", color="c", lw=1.4, zorder=3,
                label="ground track")
    t, n, e = _series(run, "site_ne_m")
    if t.size:
        ax.plot(e, n, "-", color="w", lw=0.7 if close_up else 1.0, alpha=0.75, zorder=4,
                label="chosen site to the next, in order")
        ax.scatter(e, n, c=cmap(norm(t)), marker="o", s=40, edgecolors="w", linewidths=0.8, zorder=5,
                   label="chosen site (colour: time)")
        ax.plot(e[-1], n[-1], marker="s", ms=14, mfc="none", mec=SITE_COLOR, mew=2.4, zorder=6, ls="none",
                label="final chosen site")
        inside = [k for k in range(t.size) if _inside(ext, float(n[k]), float(e[k]))]
        tol = 0.01 * max(ext[1] - ext[0], ext[3] - ext[2])
        groups = _runs_of_same_site(n, e, inside, tol)
        for g in groups if close_up else groups[:6]:
            h = [run.altitude(float(t[k])) for k in (g[0], g[-1])]
            if h[0] is None or h[1] is None:
                continue
            text = f"{h[0]:.0f} m" if len(g) == 1 else f"{h[0]:.0f}-{h[1]:.0f} m ({len(g)}x)"
            ax.annotate(text, (e[g[0]], n[g[0]]), xytext=(5, 4), textcoords="offset points",
                        fontsize=7, color="w", zorder=7)
        off = t.size - len(inside)
        if off and not close_up:
            where = " (off the surface)" if off_surface == off else ""
            ax.text(0.01, 0.01, f"{off} of {t.size} chosen sites lie outside this view{where}",
                    transform=ax.transAxes, fontsize=8, color="w", va="bottom",
                    bbox={"facecolor": "k", "alpha": 0.6, "edgecolor": "none"}, zorder=10)
    td = run.touchdown_ne_m
    if td is not None:
        ax.plot(td[1], td[0], marker="*", ms=20, color=_verdict_color(run.verdict), mec="k", zorder=8,
                ls="none", label=f"touchdown: {run.verdict}")
        if close_up:
            tdr = (run.sim or {}).get("touchdown") or {}
            ax.annotate(f"{str(run.verdict).upper()}\nslope {_num(tdr.get('slope_deg'), math.nan):.1f} deg\n"
                        f"obstacle {_num(tdr.get('max_obstacle_m'), math.nan):.2f} m",
                        (td[1], td[0]), xytext=(14, -14), textcoords="offset points", fontsize=9,
                        color="w", va="top", zorder=10,
                        bbox={"facecolor": _verdict_color(run.verdict), "alpha": 0.8, "edgecolor": "k"})


def plot_site_path(run: RunRecord, path: Path,
                   arrays: Callable[[RunRecord], tuple[Any, Any, Any]] = _surface_arrays) -> Path | None:
    """site_path.png: the chosen sites in order over the shaded surface and its unsafe mask."""
    if run.scenario is None:
        log.info("%s: no scenario.json, not drawn", path.name)
        return None
    pts: list[tuple[float, float]] = []
    if run.traj is not None:
        pts += list(zip(run.traj["north_m"].tolist(), run.traj["east_m"].tolist(), strict=True))
    for c in run.cycles:
        pts += [p for p in (c.site_ne_m, c.pip_ne_m, c.predicted_ne_m) if p is not None]
    td = run.touchdown_ne_m
    if td is not None:
        pts.append(td)
    if not pts:
        log.info("%s: no trajectory, site or touchdown to draw", path.name)
        return None
    surface, radiance, unsafe = arrays(run)
    norm = _time_norm(run)
    north = [p[0] for p in pts]
    east = [p[1] for p in pts]
    span = max(max(north) - min(north), max(east) - min(east))
    box = map_box(surface, north, east, margin_m=max(15.0, 0.08 * span), min_side_m=40.0, square=True)
    if box is None:
        log.info("%s: the descent is off the surface", path.name)
        return None
    fig = _figure(16.0, 9.0)
    gs = fig.add_gridspec(1, 2, left=0.05, right=0.93, top=0.90, bottom=0.15, wspace=0.16)
    ax_all, ax_zoom = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
    _draw_map(ax_all, surface, radiance, unsafe, box)
    ext = box.extent(surface)
    off_surface = sum(1 for c in run.cycles if c.site_ne_m is not None and not surface.contains(*c.site_ne_m))
    _draw_path(ax_all, run, norm, ext, close_up=False, off_surface=off_surface)
    ax_all.set_xlim(*ext[:2])
    ax_all.set_ylim(*ext[2:])
    _set_title(ax_all, "the descent: chosen sites over the hazard map (red: unsafe for the lander)")
    # Close-up around the touchdown and the final site.
    sites = [c.site_ne_m for c in run.cycles if c.site_ne_m is not None]
    focus = [p for p in (td, sites[-1] if sites else None) if p is not None] or [pts[-1]]
    zbox = map_box(surface, [p[0] for p in focus], [p[1] for p in focus], margin_m=12.0, min_side_m=36.0,
                   square=True)
    if zbox is not None:
        _draw_map(ax_zoom, surface, radiance, unsafe, zbox)
        zext = zbox.extent(surface)
        _draw_path(ax_zoom, run, norm, zext, close_up=True)
        radius = _footprint_radius_m(run)
        if td is not None and radius is not None:
            ax_zoom.add_patch(Circle((td[1], td[0]), radius, fill=False, ec=_verdict_color(run.verdict),
                                     lw=1.8, ls="--", zorder=8, label="lander footprint at touchdown"))
        ax_zoom.set_xlim(*zext[:2])
        ax_zoom.set_ylim(*zext[2:])
        _set_title(ax_zoom, "close-up of the touchdown (labels: altitude of each choice)")
        ax_all.add_patch(Rectangle((zext[0], zext[2]), zext[1] - zext[0], zext[3] - zext[2], fill=False,
                                   ec="y", lw=1.4, zorder=9, label="close-up"))
    else:
        ax_zoom.set_axis_off()
    handles: list[Any] = []
    labels: list[str] = []
    for ax in (ax_all, ax_zoom):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                if lab.startswith("chosen site to the next"):
                    h = Line2D([], [], color="0.45", lw=1.0)  # drawn white on the map
                handles.append(h)
                labels.append(lab)
    if unsafe is not None:
        handles.append(Rectangle((0, 0), 1, 1, fc=(*UNSAFE_RGB, UNSAFE_ALPHA), ec="none"))
        labels.append("unsafe (obstacle or slope over the limits under the footprint)")
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=9, frameon=False)
    cax = fig.add_axes((0.945, 0.2, 0.012, 0.6))
    fig.colorbar(ScalarMappable(norm=norm, cmap=_cmap()), cax=cax, label="vehicle time of the choice (s)")
    fig.suptitle(_title(run), fontsize=11)
    return _save(fig, path)


# -- all of them ----------------------------------------------------------------------------------


PICTURES: tuple[tuple[str, Callable[[RunRecord, Path], Path | None]], ...] = (
    (TRAJECTORY_PNG, plot_trajectory),
    (SENSOR_VIEWS_PNG, plot_sensor_views),
    (SITE_PATH_PNG, plot_site_path),
)


def _draw_one(run: RunRecord, name: str, draw: Callable[[RunRecord, Path], Path | None]) -> Path | None:
    """One picture, or None (not drawable, or failed: the log says why)."""
    try:
        return draw(run, run.run_dir / name)
    except Exception as exc:  # noqa: BLE001 - one picture failing must not stop the others
        log.warning("%s: not drawn (%s: %s)", name, type(exc).__name__, exc)
        return None


_DRAWN, _NOT_DRAWN = 0, 3
"""A drawing child's exit status: the picture is there, or it is not (the child logged why)."""


def _draw_forked(run: RunRecord, pictures: Sequence[tuple[str, Callable[[RunRecord, Path], Path | None]]]
                 ) -> list[Path]:
    """Each picture but the last in a forked child of this process, the last here, all at once.

    The children start with matplotlib imported and warm (fork copies it), draw their one
    picture and leave with `os._exit` (nothing of this process runs again in them).
    """
    sys.stdout.flush()  # nothing buffered here is written again by a child
    sys.stderr.flush()
    children: list[tuple[int, Path]] = []
    here: list[tuple[str, Callable[[RunRecord, Path], Path | None]]] = []
    for i, (name, draw) in enumerate(pictures):
        pid = -1
        if i < len(pictures) - 1:
            try:
                pid = os.fork()
            except OSError as exc:  # no process to spare: drawn here
                log.debug("pictures: fork failed (%s), drawing %s here", exc, name)
        if pid == 0:  # the child
            status = 1
            try:
                status = _DRAWN if _draw_one(run, name, draw) is not None else _NOT_DRAWN
            finally:
                sys.stderr.flush()
                os._exit(status)
        if pid > 0:
            children.append((pid, run.run_dir / name))
        else:
            here.append((name, draw))
    drawn = {name: p for name, draw in here if (p := _draw_one(run, name, draw)) is not None}
    for pid, path in children:
        _, status = os.waitpid(pid, 0)
        if os.waitstatus_to_exitcode(status) == _DRAWN and path.exists():
            drawn[path.name] = path
    return [drawn[name] for name, _ in pictures if name in drawn]


def warm() -> None:
    """Get matplotlib ready before the pictures are wanted: import what they use, draw a small figure
    with text to memory (fonts loaded, caches filled). A head start only: never raises."""
    try:
        import sim_bridge.scenario
        import sim_bridge.surface.cache  # noqa: F401 - the site map's imports, done here

        fig = _figure(2.0, 1.0)
        ax = fig.add_subplot(1, 1, 1)
        ax.plot([0.0, 1.0], [0.0, 1.0], label="warm")
        ax.set_title("warm")
        ax.legend()
        fig.canvas.draw()
    except Exception as exc:  # noqa: BLE001 - only a head start
        log.debug("pictures: warming matplotlib failed (%s)", exc)


def make_run_plots(run_dir: Path, *, parallel: bool = True) -> list[Path]:
    """Draw the pictures of a run into its directory; the paths drawn (never raises).

    `parallel`: the pictures are drawn at once in forked children of this process (where
    there is fork), else one after the other here. No other thread of the caller may be in
    the middle of an import then (a child would find its lock taken): `warm` on a thread is
    joined first.
    """
    try:
        run = load_run(Path(run_dir))
    except Exception as exc:  # noqa: BLE001 - pictures must never lose a run
        log.warning("pictures: cannot read %s (%s)", run_dir, exc)
        return []
    if parallel and hasattr(os, "fork") and len(PICTURES) > 1:
        return _draw_forked(run, PICTURES)
    return [p for name, draw in PICTURES if (p := _draw_one(run, name, draw)) is not None]
