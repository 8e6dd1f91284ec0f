"""The campaign report: one self-contained HTML page (figures embedded) and the PNG figures beside it.

`write_report(campaign_dir)` reads campaign.sqlite and writes:

    report.html     the result on its first screen (headline, table, success rates), then
                    the landing sites, propellant and throughput; PNGs embedded as base64
    rates.png       success rate of each mode with its Wilson 95 % interval, and the paper's
    sites.png       touchdown points of each mode over the shaded surface and its hazard map
                    (the paper's figure 5)
    propellant.png  propellant above the unguided run of the same initial conditions
    divert.png      that extra propellant against the divert distance
"""

from __future__ import annotations

import base64
import html
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil import campaign_db
from hil.campaign import LB_PER_KG, PAPER, CampaignSpec, summarize, wilson_interval, write_summary
from hil.errors import UsageError

log = logging.getLogger(__name__)

MODE_COLOURS = {"unguided": "#7f7f7f", "guided-lab": "#1f77b4", "guided-digital": "#2ca02c",
                "oracle": "#9467bd", "guided": "#d62728"}


def _colour(mode: str) -> str:
    return MODE_COLOURS.get(mode, "#17becf")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rates_figure(summary: Mapping[str, Any], path: Path) -> Path:
    """Success rate per mode with Wilson 95 % intervals; the paper's lab figures beside them."""
    plt = _plt()
    modes = [m for m, v in summary["modes"].items() if v["runs"]]
    fig, ax = plt.subplots(figsize=(7.5, 0.55 * (len(modes) + 2) + 1.0), dpi=110)
    ys = list(range(len(modes)))
    for y, m in zip(ys, modes, strict=True):
        v = summary["modes"][m]
        r = 100 * v["rate"]
        ax.barh(y, r, color=_colour(m), alpha=0.85, height=0.6)
        ax.errorbar(r, y, xerr=[[max(r - 100 * v["ci_low"], 0.0)], [max(100 * v["ci_high"] - r, 0.0)]], fmt="none",
                    ecolor="black", capsize=4, lw=1.2)
        ax.text(100 * v["ci_high"] + 1.5, y, f"{v['safe']}/{v['runs']} = {r:.1f} %  [{100 * v['ci_low']:.1f}, "
                f"{100 * v['ci_high']:.1f}]", va="center", fontsize=8)
    labels = list(modes)
    extra_y = len(modes)
    for name, key in (("paper: unguided", "unguided"), ("paper: guided", "guided")):
        k, n = PAPER[key]["safe"], PAPER[key]["runs"]
        lo, hi = wilson_interval(k, n)
        r = 100 * k / n
        ax.errorbar(r, extra_y, xerr=[[max(r - 100 * lo, 0.0)], [max(100 * hi - r, 0.0)]], fmt="D", color="black", capsize=4,
                    ms=5)
        ax.text(min(100 * hi, 100) + 1.5, extra_y, f"{k}/{n} = {r:.1f} % (1975 lab)", va="center", fontsize=8)
        labels.append(name)
        ys.append(extra_y)
        extra_y += 1
    ax.set_yticks(ys, labels)
    ax.invert_yaxis()
    ax.set_xlim(0, 150)
    ax.set_xticks([0, 20, 40, 60, 80, 100])
    ax.set_xlabel("safe landings (%), bars: 95 % Wilson interval")
    ax.axvline(94, color="black", lw=0.6, ls=":")
    ax.set_title("Success rate per mode", fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _background(ident: Mapping[str, Any], bounds: tuple[float, float, float, float], max_px: int = 900
                ) -> tuple[Any, Any, tuple[float, float, float, float], tuple[float, float, float, float] | None] | None:
    """Shaded surface, unsafe mask and extent over `bounds` (n0, n1, e0, e1), downsampled; None if unavailable.

    Where the scenario's camera shows the terrain mirrored past the grid (the
    world the lander flies over and is judged on there), the background is
    mirrored too, and the grid's own box (e0, e1, n0, n1) comes fourth to be
    drawn; otherwise it stops at the grid and the fourth is None.
    """
    surface_seed = ident.get("surface_seed")
    if not isinstance(surface_seed, int):
        return None
    from avgs_fsw.params import parse_overrides
    from sim_bridge.scenario import load_scenario
    from sim_bridge.surface.cache import cached_radiance, cached_surface, cached_unsafe

    sc = load_scenario(ident["scenario"], parse_overrides(ident.get("overrides", [])))
    surface = cached_surface(sc.surface_preset, sc.surface_params, surface_seed)
    rad = cached_radiance(surface, sc.surface_preset, sc.surface_params, surface_seed, sc.sun.sun())
    unsafe = cached_unsafe(surface, sc.surface_preset, sc.surface_params, surface_seed, sc.hazard)
    from sim_bridge.surface.model import reflect_indices

    s = surface.spacing_m
    o = surface.origin_ne_m
    ni, nj = surface.shape
    mirror = sc.camera.outside == "mirror"
    i0, i1 = int(math.floor((bounds[0] - o[0]) / s)), int(math.ceil((bounds[1] - o[0]) / s))
    j0, j1 = int(math.floor((bounds[2] - o[1]) / s)), int(math.ceil((bounds[3] - o[1]) / s))
    if not mirror:
        i0, i1, j0, j1 = max(i0, 0), min(i1, ni - 1), max(j0, 0), min(j1, nj - 1)
    if i1 <= i0 or j1 <= j0:
        return None
    step = max(1, int(math.ceil(max(i1 - i0, j1 - j0) / max_px)))
    ii = reflect_indices(np.arange(i0, i1 + 1, step), ni)
    jj = reflect_indices(np.arange(j0, j1 + 1, step), nj)
    r = np.asarray(rad[np.ix_(ii, jj)], dtype=np.float32)
    u = np.asarray(unsafe[np.ix_(ii, jj)], dtype=bool)
    i1, j1 = i0 + (ii.size - 1) * step, j0 + (jj.size - 1) * step
    extent = (o[1] + j0 * s, o[1] + j1 * s, o[0] + i0 * s, o[0] + i1 * s)
    grid = (o[1], o[1] + (nj - 1) * s, o[0], o[0] + (ni - 1) * s) if mirror else None
    return r, u, extent, grid


def sites_figure(rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], path: Path,
                 max_points: int = 2000) -> Path:
    """Touchdown points of each mode over the shaded surface with unsafe ground tinted (figure 5)."""
    plt = _plt()
    modes = [m for m, v in summary["modes"].items() if v["runs"]]
    pts = [(r["td_n_m"], r["td_e_m"]) for r in rows if r.get("td_n_m") is not None]
    if not pts or not modes:
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.text(0.5, 0.5, "no touchdowns yet", ha="center")
        fig.savefig(path)
        plt.close(fig)
        return path
    a = np.asarray(pts, dtype=float)
    pad = 25.0
    n0, n1 = float(a[:, 0].min()) - pad, float(a[:, 0].max()) + pad
    e0, e1 = float(a[:, 1].min()) - pad, float(a[:, 1].max()) + pad
    side = max(n1 - n0, e1 - e0)
    nc, ec = (n0 + n1) / 2, (e0 + e1) / 2
    bounds = (nc - side / 2, nc + side / 2, ec - side / 2, ec + side / 2)
    try:
        bg = _background(summary["campaign"], bounds)
    except Exception as exc:  # noqa: BLE001 - a report without a background is still a report
        log.warning("sites figure: no background (%s)", exc)
        bg = None
    # past the map's edge the background is its mirror image: the edge is drawn when the view crosses it
    edge = bg is not None and bg[3] is not None and (bg[2][0] < bg[3][0] or bg[2][1] > bg[3][1]
                                                     or bg[2][2] < bg[3][2] or bg[2][3] > bg[3][3])
    cols = min(len(modes), 3)
    nrows = int(math.ceil(len(modes) / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 4.4 * nrows), dpi=110, squeeze=False)
    for k, m in enumerate(modes):
        ax = axes[k // cols][k % cols]
        if bg is not None:
            r, u, extent, grid = bg
            ax.imshow(r, origin="lower", cmap="gray", extent=extent, vmin=0.0, vmax=float(np.percentile(r, 99.5)) or 1.0,
                      interpolation="nearest")
            overlay = np.zeros((*u.shape, 4), dtype=np.float32)
            overlay[u] = (1.0, 0.15, 0.1, 0.28)
            ax.imshow(overlay, origin="lower", extent=extent, interpolation="nearest")
            if edge and grid is not None:
                ax.plot([grid[0], grid[1], grid[1], grid[0], grid[0]], [grid[2], grid[2], grid[3], grid[3], grid[2]],
                        color="#ffd000", lw=0.8, ls="--")
        mr = [r for r in rows if r["mode"] == m and r.get("td_n_m") is not None][:max_points]
        safe = np.asarray([(r["td_e_m"], r["td_n_m"]) for r in mr if r["verdict"] == "safe"]).reshape(-1, 2)
        bad = np.asarray([(r["td_e_m"], r["td_n_m"]) for r in mr if r["verdict"] != "safe"]).reshape(-1, 2)
        ax.scatter(safe[:, 0], safe[:, 1], s=22, facecolors="none", edgecolors="#00e000", linewidths=1.1,
                   label=f"safe {len(safe)}")
        ax.scatter(bad[:, 0], bad[:, 1], s=22, marker="x", color="#ff2020", linewidths=1.1,
                   label=f"unsafe {len(bad)}")
        v = summary["modes"][m]
        ax.set_title(f"{m}: {v['safe']}/{v['runs']} safe ({100 * v['rate']:.0f} %)", fontsize=9)
        ax.set_xlim(bounds[2], bounds[3])
        ax.set_ylim(bounds[0], bounds[1])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.set_xlabel("east (m)", fontsize=8)
        ax.set_ylabel("north (m)", fontsize=8)
        ax.legend(loc="upper right", fontsize=7, framealpha=0.7)
    for k in range(len(modes), nrows * cols):
        axes[k // cols][k % cols].axis("off")
    if bg is None and not isinstance(summary["campaign"].get("surface_seed"), int):
        title = "Touchdown points (a surface per run: no one surface to draw them over)"
    elif bg is None:
        title = "Touchdown points (the surface could not be drawn)"
    else:
        title = ("Touchdown points over the shaded surface (red tint: unsafe ground for the footprint"
                 + ("; yellow dashes: the map's edge, past which the world is its mirror image)" if edge else ")"))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _extra(rows: Sequence[Mapping[str, Any]]) -> dict[str, list[tuple[float, float, bool]]]:
    """Per mode: (extra propellant kg over the paired unguided run, divert m, inside the first FOV)."""
    ung = {r["run_index"]: r for r in rows if r["mode"] == "unguided" and r.get("propellant_kg") is not None}
    out: dict[str, list[tuple[float, float, bool]]] = {}
    for r in rows:
        if r["mode"] == "unguided" or r.get("propellant_kg") is None or r["run_index"] not in ung:
            continue
        out.setdefault(r["mode"], []).append((r["propellant_kg"] - ung[r["run_index"]]["propellant_kg"],
                                              r.get("divert_m") or 0.0, r.get("in_first_fov") == 1))
    return out


def propellant_figure(rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], path: Path) -> Path:
    """Distributions of propellant above the paired unguided run, with the paper's 3.4 lb maximum."""
    plt = _plt()
    ex = _extra(rows)
    modes = [m for m in summary["modes"] if m in ex]
    fig, ax = plt.subplots(figsize=(7.5, 3.6), dpi=110)
    if modes:
        data = [[e for e, _, _ in ex[m]] for m in modes]
        parts = ax.violinplot(data, positions=range(len(modes)), showextrema=False, widths=0.8)
        for body, m in zip(parts["bodies"], modes, strict=True):
            body.set_facecolor(_colour(m))
            body.set_alpha(0.35)
        ax.boxplot(data, positions=range(len(modes)), widths=0.25, showfliers=True,
                   flierprops={"markersize": 3}, medianprops={"color": "black"})
        ax.set_xticks(range(len(modes)), modes)
    lim = PAPER["extra_propellant_kg_max"]
    ax.axhline(lim, color="black", ls="--", lw=1)
    ax.text(ax.get_xlim()[1], lim, " paper's max\n 3.4 lb (1.54 kg)", va="center", fontsize=7)
    ax.set_ylabel("propellant above unguided (kg)")
    sec = ax.secondary_yaxis("right", functions=(lambda x: x * LB_PER_KG, lambda x: x / LB_PER_KG))
    sec.set_ylabel("lb")
    ax.set_title("Extra propellant over the unguided landing of the same initial conditions", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def divert_figure(rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], path: Path) -> Path:
    """Extra propellant against divert distance; filled: touchdown inside the first scanned field."""
    plt = _plt()
    ex = _extra(rows)
    fig, ax = plt.subplots(figsize=(7.5, 3.6), dpi=110)
    for m in summary["modes"]:
        if m not in ex:
            continue
        a = np.asarray([(d, e, f) for e, d, f in ex[m]], dtype=float).reshape(-1, 3)
        inside = a[:, 2] > 0.5
        ax.scatter(a[inside, 0], a[inside, 1], s=12, color=_colour(m), label=f"{m}")
        ax.scatter(a[~inside, 0], a[~inside, 1], s=12, facecolors="none", edgecolors=_colour(m))
    ax.axhline(PAPER["extra_propellant_kg_max"], color="black", ls="--", lw=1)
    if not ex:
        ax.text(0.5, 0.5, "no paired unguided runs: extra propellant needs the unguided mode",
                transform=ax.transAxes, ha="center", va="center", fontsize=9)
    ax.set_xlabel("divert: touchdown to the unguided touchdown point (m)")
    ax.set_ylabel("extra propellant (kg)")
    ax.set_title("Propellant against divert (filled: inside the first field of view; dashed: paper's 1.54 kg)",
                 fontsize=9)
    if ex:
        ax.legend(fontsize=7, ncol=4)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _fmt(v: Any, pct: bool = False, digits: int = 2) -> str:
    if v is None:
        return "-"
    if pct:
        return f"{100 * v:.1f} %"
    return f"{v:.{digits}f}"


def table_html(summary: Mapping[str, Any]) -> str:
    """The per-mode table, the paper's lab result beside it."""
    head = ("<tr><th>mode</th><th>runs</th><th>safe</th><th>rate</th><th>95 % CI (Wilson)</th>"
            "<th>extra propellant median</th><th>max</th><th>max, divert in first FOV</th>"
            "<th>PIP at 100 m safe</th><th>median divert</th></tr>")
    body = []
    for m, v in summary["modes"].items():
        if not v["runs"]:
            continue
        def kg(x: float | None) -> str:
            return "-" if x is None else f"{x:.2f} kg ({x * LB_PER_KG:.1f} lb)"
        ung = m == "unguided"
        p100 = f"{v['pip100_safe']}/{v['pip100_runs']}" if v.get("pip100_runs") else "-"
        body.append(
            f"<tr><td><span class=dot style='background:{_colour(m)}'></span>{html.escape(m)}</td>"
            f"<td>{v['runs']}</td><td>{v['safe']}</td><td><b>{_fmt(v['rate'], True)}</b></td>"
            f"<td>{_fmt(v['ci_low'], True)} - {_fmt(v['ci_high'], True)}</td>"
            f"<td>{'reference' if ung else kg(v['extra_propellant_kg_median'])}</td>"
            f"<td>{'' if ung else kg(v['extra_propellant_kg_max'])}</td>"
            f"<td>{'' if ung else kg(v.get('extra_propellant_kg_max_in_first_fov'))}</td>"
            f"<td>{p100}</td><td>{_fmt(v.get('divert_m_median'), digits=1)} m</td></tr>")
    for name, key in (("paper, unguided (1975 lab)", "unguided"), ("paper, guided (1975 lab)", "guided")):
        k, n = PAPER[key]["safe"], PAPER[key]["runs"]
        lo, hi = wilson_interval(k, n)
        prop = "" if key == "unguided" else "max 1.54 kg (3.4 lb), digital sim."
        body.append(f"<tr class=paper><td>{name}</td><td>{n}</td><td>{k}</td><td>{100 * k / n:.1f} %</td>"
                    f"<td>{100 * lo:.1f} % - {100 * hi:.1f} %</td><td colspan=3>{prop}</td><td></td><td></td></tr>")
    return f"<table>{head}{''.join(body)}</table>"


def headline(summary: Mapping[str, Any]) -> str:
    modes = summary["modes"]
    parts = []
    for m, v in modes.items():
        if v["runs"]:
            parts.append(f"<b>{html.escape(m)}</b> {100 * v['rate']:.1f} % safe "
                         f"({v['safe']}/{v['runs']}, 95 % CI {100 * v['ci_low']:.1f}-{100 * v['ci_high']:.1f} %)")
    return "; ".join(parts)


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:18px 28px;color:#222;max-width:1400px}
h1{font-size:20px;margin:0 0 4px} h2{font-size:16px;margin:22px 0 6px;border-bottom:1px solid #ddd}
.sub{color:#555;font-size:13px;margin-bottom:10px} .head{font-size:14px;margin:8px 0 12px;line-height:1.5}
table{border-collapse:collapse;font-size:13px;margin:6px 0} td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
td:first-child,th:first-child{text-align:left} th{background:#f3f3f3} tr.paper td{background:#fafaf0;color:#555}
.dot{display:inline-block;width:10px;height:10px;border-radius:5px;margin-right:6px}
.row{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start} img{max-width:100%;border:1px solid #eee}
code,pre{background:#f6f6f6;padding:1px 4px;font-size:12px} pre{padding:8px;overflow-x:auto}
.small{font-size:12px;color:#555}
"""


def mode_settings(spec: CampaignSpec | None, modes: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The [guidance] table each mode's flight software gets (scenario, mode, command line), flattened.

    Read from the scenario as it is now; {} for every mode when the campaign's scenario cannot be read.
    """
    from hil.campaign import fsw_config, load_spec_scenario
    from hil.sil import scenario_guidance

    if spec is None:
        return {}
    try:
        guidance = scenario_guidance(load_spec_scenario(spec))
    except Exception as exc:  # a report of old rows must not fail on a scenario since changed or gone
        log.warning("report: settings per mode left out (%s)", exc)
        return {}

    def flat(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in table.items():
            if isinstance(v, Mapping):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    out = {}
    for m in modes:
        try:
            out[m] = flat(fsw_config(spec, m, guidance, 1.0, Path("hazard"))["guidance"])
        except Exception as exc:  # a mode since renamed: say so rather than fail
            log.warning("report: settings of mode %s left out (%s)", m, exc)
    return out


def settings_html(settings: Mapping[str, Mapping[str, Any]]) -> str:
    """One line per mode: its guidance settings, key = value."""
    if not settings:
        return ""
    rows = "".join(f"<tr><td>{html.escape(m)}</td><td class=small>"
                   + html.escape(", ".join(f"{k} = {v}" for k, v in sorted(t.items()))) + "</td></tr>"
                   for m, t in settings.items())
    return ("<h2>Settings per mode</h2><p class=small>The [guidance] table each mode's flight software "
            "gets: the scenario's (with the lab rating's calibrated constants, <code>lab.*</code>, and the "
            "sun from the ephemeris), the mode's, the command line's; as the scenario reads now.</p>"
            f"<table><tr><th>mode</th><th>settings</th></tr>{rows}</table>")


def faults_html(summary: Mapping[str, Any]) -> str:
    """The faults the runs were flown with and what they did, per mode (empty without faults)."""
    faults = (summary.get("campaign") or {}).get("faults")
    rows = [(m, v["faults"]) for m, v in summary["modes"].items() if v.get("faults")]
    if not faults and not rows:
        return ""
    head = ("<tr><th>mode</th><th>runs</th><th>restarts</th><th>guided again within 2 cycles</th>"
            "<th>most cycles to guided</th><th>never guided again</th><th>cycles steered on stale data</th>"
            "<th>missed cycles</th><th>packets lost up / down</th></tr>")
    body = "".join(
        f"<tr><td>{html.escape(m)}</td><td>{f['runs']}</td><td>{f['restarts']}</td>"
        f"<td>{f['restarts_guided_within_2_cycles']}</td><td>{_fmt(f['resume_cycles_max'], digits=0)}</td>"
        f"<td>{f['resume_failed']}</td><td>{f['stale_steering_cycles']}</td><td>{f['missed_cycles']}</td>"
        f"<td>{f['link_lost_up']} / {f['link_lost_down']}</td></tr>" for m, f in rows)
    return (f"<h2>Faults</h2><p>Every run flown with <code>{html.escape(str(faults))}</code> (a range low:high is "
            "drawn per run, the same for every mode of a run; docs/reliability.md). Packets lost: the MAVLink "
            "sequence gaps each end counted.</p>"
            f"<table>{head}{body}</table>")


def write_report(campaign_dir: Path) -> Path:
    """Figures and report.html for the campaign in `campaign_dir` (also refreshes summary.json)."""
    campaign_dir = Path(campaign_dir)
    if not (campaign_dir / campaign_db.DB_NAME).is_file():
        raise UsageError(f"{campaign_dir}: no {campaign_db.DB_NAME} (not a campaign directory)")
    db = campaign_db.connect(campaign_dir)
    try:
        spec = None
        spec_path = campaign_dir / "campaign.json"
        if spec_path.is_file():
            spec = CampaignSpec.from_json(json.loads(spec_path.read_text()))
        summary = summarize(db, spec)
        rows = campaign_db.rows(db)
    finally:
        db.close()
    write_summary(campaign_dir, summary)
    figs = {
        "rates": rates_figure(summary, campaign_dir / "rates.png"),
        "sites": sites_figure(rows, summary, campaign_dir / "sites.png"),
        "propellant": propellant_figure(rows, summary, campaign_dir / "propellant.png"),
        "divert": divert_figure(rows, summary, campaign_dir / "divert.png"),
    }
    ident = summary["campaign"]
    t = summary["throughput"]
    n_runs = max((v["runs"] for v in summary["modes"].values()), default=0)
    command = ""
    cmd_path = campaign_dir / "command.txt"
    if cmd_path.is_file():
        command = cmd_path.read_text().strip().splitlines()[-1]
    thr = "-"
    if t.get("landings_per_s"):
        thr = (f"{t['landings_per_s']:.3f} landings/s, real-time factor {t['real_time_factor']:.1f} "
               f"({t['landings']} landings, {t['wall_s']:.0f} s wall, {t['sim_s']:.0f} s of flight, "
               f"{t['workers']} worker pairs)")
    ov = ", ".join(ident.get("overrides", [])) or "none"
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>AVGS campaign: {html.escape(str(ident.get('scenario')))}</title>
<style>{CSS}</style></head><body>
<h1>AVGS Monte Carlo campaign: {html.escape(str(ident.get('scenario')))}, {n_runs} runs per mode</h1>
<div class=sub>seeds {ident.get('seed')}..{int(ident.get('seed', 0)) + max(n_runs - 1, 0)} (run i: seed S+i, all modes
paired on its initial conditions); surface seed {html.escape(str(ident.get('surface_seed')))}; overrides: {html.escape(ov)};
written {time.strftime('%Y-%m-%d %H:%M')}</div>
<div class=head>{headline(summary)}</div>
{table_html(summary)}
<div class=row>{_img(figs['rates'], 'success rates')}</div>
<h2>Landing sites (as the paper's figure 5)</h2>
{_img(figs['sites'], 'landing sites')}
<h2>Propellant</h2>
<div class=row>{_img(figs['propellant'], 'extra propellant')}{_img(figs['divert'], 'propellant against divert')}</div>
<p class=small>Extra propellant is each run's propellant minus that of the unguided run of the same seed (same
start, same noise). "In first FOV": the touchdown lies inside the ground square the first decision's scan covered.
The paper's figure: diverting anywhere in the first field of view cost at most 3.4 lb (1.54 kg) above 126.5 lb.</p>
{faults_html(summary)}
<h2>Throughput</h2><p>{thr}</p>
{settings_html(mode_settings(spec, list(summary["modes"])))}
<h2>How this was made</h2>
<pre>{html.escape(command or 'avgs campaign ... (see campaign.json)')}
avgs report {html.escape(str(campaign_dir))}</pre>
<p class=small>Every run is a lockstep software-in-the-loop landing: the simulator and the flight software as two
processes (MAVLink over UDP, scans over Zenoh). Verdict: the touchdown judge (slope, obstacle under the Viking
footprint, speeds). Modes: unguided (observe only); guided-lab (lab rating with the scenario's constants, minimum rule); guided-digital (digital
figure of merit, row-and-column rule); oracle (knows the true hazard map, takes the nearest well-clear safe site
reachable from the PIP at activation: the upper bound); guided (this project's guidance); guided-truth-low, when
flown (guided with the true clearance of each footprint window below 200 m: a study's bound). Data: campaign.sqlite
(table runs), summary.json.</p>
</body></html>
"""
    out = campaign_dir / "report.html"
    out.write_text(page, encoding="utf-8")
    return out
