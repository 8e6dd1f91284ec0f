"""Is there more in one scan than the spot scores use? A window classifier fitted on registered truth.

    python tools/scan_register.py DIR 120 --save registered.pkl
    python tools/window_study.py registered.pkl

Every 4 m window of every registered scan (tools/scan_register.py) gets ten
features: its fine texture over the scan's median, its mean level against
the scan's median (signed and absolute), the clearance from large shadows of
`avgs_fsw.core.spot.shadow_clearance`, its fractions of dark and of bright
samples (a quarter below or above the 2 m around them), the tilt of its
level left to right and top to bottom (a slope's shading), its worst local
deviation, and the log of the sample size. A logistic model, linear and
quadratic in the standardised features, is fitted to "the window's centre
is safe" on the scans of the odd-numbered runs and judged on the
even-numbered ones: on rough ground (under half of the windows safe), how
often its first-ranked window is safe, beside the shadow and texture scores'
first choices and a window at random.
"""

from __future__ import annotations

import pickle
import re
import sys

import numpy as np
from scan_register import texture_map
from scipy import ndimage as ndi
from scipy import optimize

from avgs_fsw.core.spot import shadow_clearance


def features(m: np.ndarray, gsd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(features of every window at a 4-sample stride, the grid rows, cols, window width)."""
    n = m.shape[0]
    yy, xx = np.mgrid[0:n:4, 0:n:4]
    w = max(2, round(4.0 / gsd))
    med = float(np.median(m))
    lvl = ndi.uniform_filter(m, w)
    tex = texture_map(m, w)
    local = ndi.uniform_filter(m, max(1, round(2.0 / gsd)))
    dark = (m < 0.75 * local).astype(float)
    bright = (m > 1.25 * local).astype(float)
    clear = np.minimum(shadow_clearance(m[None, None], gsd), 3.0)
    h = max(1, w // 2) / 2
    tilt_x = np.abs(ndi.shift(lvl, (0, -h), order=1, mode="nearest") - ndi.shift(lvl, (0, h), order=1, mode="nearest")) / med
    tilt_y = np.abs(ndi.shift(lvl, (-h, 0), order=1, mode="nearest") - ndi.shift(lvl, (h, 0), order=1, mode="nearest")) / med
    dev = ndi.uniform_filter(np.abs(m - local) / med, max(1, round(0.5 / gsd)))
    f = np.stack([tex / np.median(tex), lvl / med - 1, np.abs(lvl / med - 1), clear, ndi.uniform_filter(dark, w),
                  ndi.uniform_filter(bright, w), tilt_x, tilt_y, ndi.maximum_filter(dev, w),
                  np.full_like(m, np.log(gsd))], -1)
    shadow = 1 - np.minimum(clear, 2.0) / 2 + 0.01 * tex / np.median(tex)
    return np.concatenate([f, tex[..., None], shadow[..., None]], -1)[yy, xx], yy, xx, np.array(w)


def main(path: str) -> None:
    with open(path, "rb") as fh:
        scans = pickle.load(fh)
    rows = []
    for o in scans:
        m = np.asarray(o["m"], dtype=np.float64)
        n = m.shape[0]
        f, yy, xx, w = features(m, float(o["gsd"]))
        w = int(w)
        near = (np.hypot(xx - n / 2, yy - n / 2) <= n / 2) & (yy >= w // 2) & (yy < n - w // 2) \
            & (xx >= w // 2) & (xx < n - w // 2)
        if not near.any():
            continue
        safe = (np.asarray(o["clearance"])[yy, xx] > 0.0)[near].astype(float)
        run = int(re.search(r"(\d+)$", str(o["run"])).group(1))  # type: ignore[union-attr]
        rows.append({"run": run, "alt": float(o["alt"]), "f": f[near], "y": safe, "rough": safe.mean() < 0.5})
    train = [r for r in rows if r["run"] % 2 == 1]
    test = [r for r in rows if r["run"] % 2 == 0]
    x = np.concatenate([r["f"][:, :10] for r in train])
    y = np.concatenate([r["y"] for r in train])
    mu, sd = x.mean(0), x.std(0) + 1e-9

    def design(f: np.ndarray) -> np.ndarray:
        z = (f[:, :10] - mu) / sd
        return np.concatenate([z, z * z, np.ones((len(z), 1))], 1)

    a = design(x)

    def nll(wt: np.ndarray) -> float:
        z = a @ wt
        return float(np.sum(np.logaddexp(0, z) - y * z) + 1e-3 * wt @ wt)

    def grad(wt: np.ndarray) -> np.ndarray:
        z = a @ wt
        return a.T @ (1 / (1 + np.exp(-z)) - y) + 2e-3 * wt

    wt = optimize.minimize(nll, np.zeros(a.shape[1]), jac=grad, method="L-BFGS-B").x
    out: dict[tuple[str, str], list[float]] = {}
    for r in test:
        if not r["rough"]:
            continue
        band = "below 40 m" if r["alt"] < 40 else ("40-70 m" if r["alt"] < 70 else "70-120 m")
        for name, pick in (("fitted model", int(np.argmax(design(r["f"]) @ wt))),
                           ("shadow score", int(np.argmin(r["f"][:, 11]))),
                           ("texture score", int(np.argmin(r["f"][:, 10])))):
            out.setdefault((name, band), []).append(float(r["y"][pick]))
        out.setdefault(("a window at random", band), []).append(float(r["y"].mean()))
    print(f"fitted on {len(train)} scans of odd-numbered runs, judged on {len(test)} of even-numbered ones")
    print("rough ground: the first-ranked window is safe")
    for name in ("fitted model", "shadow score", "texture score", "a window at random"):
        cells = [out.get((name, b), []) for b in ("70-120 m", "40-70 m", "below 40 m")]
        every = [v for c in cells for v in c]
        print(f"  {name:20s} " + "  ".join(f"{b} {np.mean(c):5.1%}" for b, c in zip(("70-120 m", "40-70 m", "<40 m"), cells, strict=True))
              + f"   all {np.mean(every):5.1%} of {len(every)}")


if __name__ == "__main__":
    main(sys.argv[1])
