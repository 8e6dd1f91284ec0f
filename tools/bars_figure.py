"""One bar per campaign mode, with its Wilson 95 % interval, as one PNG: for comparing single-mode studies.

    python tools/bars_figure.py OUT.png "LABEL=CAMPAIGN_DIR:MODE" [...] [--line LABEL=PERCENT ...]

Each bar is MODE's rate in CAMPAIGN_DIR/summary.json, drawn left to right in the order given, with
its safe / runs written on it; `--line` draws a labelled horizontal reference (e.g. 99=99).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv: list[str]) -> int:
    lines: list[tuple[str, float]] = []
    bars: list[tuple[str, dict[str, float]]] = []
    args = list(argv[1:])
    if not argv or not args:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    while args:
        a = args.pop(0)
        if a == "--line" and args:
            label, value = args.pop(0).rsplit("=", 1)
            lines.append((label, float(value)))
            continue
        if "=" not in a or ":" not in a.split("=", 1)[1]:
            print(f"bars_figure: {a!r}: need LABEL=CAMPAIGN_DIR:MODE", file=sys.stderr)
            return 2
        label, rest = a.split("=", 1)
        d, mode = rest.rsplit(":", 1)
        path = Path(d) / "summary.json"
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            print(f"bars_figure: {path}: {exc}", file=sys.stderr)
            return 2
        if mode not in summary:
            print(f"bars_figure: {path}: no mode {mode!r} (has {', '.join(summary)})", file=sys.stderr)
            return 2
        bars.append((label.replace("\\n", "\n"), summary[mode]))
    fig, ax = plt.subplots(figsize=(1.6 + 1.25 * len(bars), 3.8), dpi=110)
    ys = [100 * s["rate"] for _, s in bars]
    lo = [100 * (s["rate"] - s["ci_low"]) for _, s in bars]
    hi = [100 * (s["ci_high"] - s["rate"]) for _, s in bars]
    xs = list(range(len(bars)))
    ax.bar(xs, ys, 0.7, color="#c44e52")
    ax.errorbar(xs, ys, yerr=[lo, hi], fmt="none", ecolor="black", elinewidth=0.8, capsize=3)
    for x, (_, s) in zip(xs, bars, strict=True):
        ax.text(x, 100 * s["ci_low"] - 0.4, f"{s['safe']}/{s['runs']}", ha="center", va="top", fontsize=7,
                color="white")
    for label, y in lines:
        ax.axhline(y, color="#444444", ls="--", lw=0.9)
        ax.text(1.005, y, label, transform=ax.get_yaxis_transform(), ha="left", va="center", fontsize=7)
    bottom = max(0.0, min(100 * s["ci_low"] for _, s in bars) - 5.0)
    ax.set_ylim(bottom, 100.5)
    ax.set_xticks(xs, [lab for lab, _ in bars], fontsize=7)
    ax.set_ylabel("safe landings, % (Wilson 95 %)")
    fig.tight_layout()
    out = Path(argv[0])
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
