"""Success rates of campaigns side by side, with their Wilson 95 % intervals, as one PNG.

    python tools/layout_figure.py OUT.png LABEL=CAMPAIGN_DIR [LABEL=CAMPAIGN_DIR ...]

Each campaign directory's summary.json gives the rate and interval of every mode it flew; the
modes every campaign flew are drawn in the order unguided, guided-lab, guided-digital, oracle,
guided, grouped by campaign, with the paper's 9 of 48 and 47 of 50 as lines.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ORDER = ("unguided", "guided-lab", "guided-digital", "oracle", "guided")
COLOURS = {"unguided": "#888888", "guided-lab": "#4c72b0", "guided-digital": "#55a868",
           "oracle": "#c8a400", "guided": "#c44e52"}


def main(argv: list[str]) -> int:
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    out = Path(argv[0])
    groups: list[tuple[str, dict[str, dict[str, float]]]] = []
    for arg in argv[1:]:
        label, d = arg.split("=", 1)
        path = Path(d) / "summary.json"
        try:
            groups.append((label.replace("\\n", "\n"), json.loads(path.read_text())))
        except (OSError, ValueError) as exc:
            print(f"layout_figure: {path}: {exc}", file=sys.stderr)
            return 2
    modes = [m for m in ORDER if all(m in g for _, g in groups)]  # the modes every campaign flew
    width = 0.8 / len(modes)
    fig, ax = plt.subplots(figsize=(2.6 + 1.5 * len(groups), 3.6), dpi=110)
    for k, mode in enumerate(modes):
        xs, ys, lo, hi = [], [], [], []
        for i, (_, g) in enumerate(groups):
            s = g[mode]
            xs.append(i - 0.4 + (k + 0.5) * width)
            ys.append(100 * s["rate"])
            lo.append(100 * (s["rate"] - s["ci_low"]))
            hi.append(100 * (s["ci_high"] - s["rate"]))
        ax.bar(xs, ys, width * 0.9, color=COLOURS[mode], label=mode)
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
    ax.axhline(100 * 47 / 50, color="#c44e52", ls="--", lw=0.9)
    ax.axhline(100 * 9 / 48, color="#888888", ls="--", lw=0.9)
    for y, text in ((100 * 47 / 50, "paper, guided 47/50"), (100 * 9 / 48, "paper, unguided 9/48")):
        ax.text(1.005, y / 105, text, transform=ax.transAxes, ha="left", va="center", fontsize=7)
    ax.set_xticks(range(len(groups)), [lab for lab, _ in groups], fontsize=8)
    ax.set_ylim(0, 105)
    ax.set_ylabel("safe landings, % (Wilson 95 %)")
    ax.legend(fontsize=7, ncol=len(modes), loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
