"""Offline study of the scans of `avgs sil` runs on paper-lab against the hazard truth.

    avgs sil --scenario paper-lab --seed N --mode guided --out DIR/sN --gcs none --no-plots   (for many N)
    python tools/scan_study.py DIR

For every decision the run recorded (events.jsonl) with its scan (scans/), the
mosaic is mapped to the ground by the homography through the nine subframe
centres the decision event gives, and two questions are answered against the
hazard truth of the surface (distance of each ground point to unsafe ground):

1. first scan: does the site the guidance chose, or the smoothest window of a
   given fraction of the scan's width, lie in a smooth area (clearance > 5 m)?
2. scans below 200 m on rough ground (under half of the windows within half a
   scan width of the centre safe): is the window a score ranks first safe?
   Scores: the texture of `avgs_fsw.core.spot.spot_map`, the worst local
   deviation, and the clearance from large shadows of
   `avgs_fsw.core.spot.shadow_clearance` with its defaults.
"""

from __future__ import annotations

import glob
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage as ndi

from avgs_fsw.core.spot import mosaic, shadow_clearance
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.cache import cached_surface, cached_unsafe


def load_scans(root: str) -> list[dict]:
    out = []
    for d in sorted(glob.glob(f"{root}/s*")):
        events = Path(d, "events.jsonl")
        if not events.exists():
            continue
        for line in events.read_text().splitlines():
            e = json.loads(line)
            if e.get("event") != "decision":
                continue
            x = e["data"]
            f = Path(d, "scans", f"scan_{x['request_id']:04d}.npz")
            if not f.exists():
                continue
            m = mosaic(np.load(f)["subframes"])
            n = m.shape[0]
            src = np.array([((c + 0.5) * n / 3, (r + 0.5) * n / 3) for r in range(3) for c in range(3)])
            dst = np.array(x["centres_ne_m"], dtype=np.float64).reshape(-1, 2)
            h, _ = cv2.findHomography(src, dst, 0)
            out.append({"run": d, "alt": x["alt_m"], "m": m, "H": h, "site": (x["site_n_m"], x["site_e_m"])})
    return out


def main(root: str) -> None:
    sc = load_scenario("paper-lab")
    surf = cached_surface(sc.surface_preset, sc.surface_params, 1)
    unsafe = cached_unsafe(surf, sc.surface_preset, sc.surface_params, 1, sc.hazard)
    clear = ndi.distance_transform_edt(~unsafe) * surf.spacing_m

    def clearance(ne: np.ndarray) -> np.ndarray:
        i = np.rint((ne[..., 0] - surf.origin_ne_m[0]) / surf.spacing_m).astype(int)
        j = np.rint((ne[..., 1] - surf.origin_ne_m[1]) / surf.spacing_m).astype(int)
        ok = (i >= 0) & (j >= 0) & (i < clear.shape[0]) & (j < clear.shape[1])
        return np.where(ok, clear[np.clip(i, 0, clear.shape[0] - 1), np.clip(j, 0, clear.shape[1] - 1)], 0.0)

    def texture(m: np.ndarray, w: int) -> np.ndarray:
        g = np.zeros_like(m)
        g[:-1] += np.abs(np.diff(m, axis=0))
        g[:, :-1] += np.abs(np.diff(m, axis=1))
        return ndi.uniform_filter(g, w) / np.maximum(ndi.uniform_filter(m, w), 1e-9)

    scans = load_scans(root)
    by_run: dict[str, list[dict]] = {}
    for o in scans:
        by_run.setdefault(o["run"], []).append(o)
    first: dict[str, list[float]] = {}
    low: dict[str, list[int]] = {}
    for obs in by_run.values():
        obs.sort(key=lambda o: -o["alt"])
        for k, o in enumerate(obs):
            m = o["m"].astype(np.float64)
            n = m.shape[0]
            step = 4
            yy, xx = np.mgrid[0:n:step, 0:n:step]
            pts = np.stack([xx + 0.5, yy + 0.5], -1).reshape(1, -1, 2).astype(np.float64)
            ne = cv2.perspectiveTransform(pts, o["H"])[0].reshape((*yy.shape, 2))
            cl = clearance(ne)
            if k == 0:
                if cl.max() <= 5.0:
                    continue  # no smooth area in the first view
                first.setdefault("site chosen (a subframe centre)", []).append(
                    float(clearance(np.array(o["site"]))))
                for frac in (1 / 12, 1 / 8, 1 / 6):
                    w = max(2, round(n * frac))
                    valid = (yy >= w // 2) & (yy < n - w // 2) & (xx >= w // 2) & (xx < n - w // 2)
                    best = np.argmin(np.where(valid, texture(m, w)[yy, xx], np.inf))
                    first.setdefault(f"smoothest window {frac:.3f} of the scan", []).append(float(cl.flat[best]))
            if o["alt"] > 200.0:
                continue
            edge = cv2.perspectiveTransform(np.array([[[0.0, n / 2], [n, n / 2]]]), o["H"])[0]
            gsd = float(np.hypot(*(edge[1] - edge[0]))) / n
            w = max(2, round(4.0 / gsd))
            near = (np.hypot(xx - n / 2, yy - n / 2) <= n / 2) & (yy >= w // 2) & (yy < n - w // 2) \
                & (xx >= w // 2) & (xx < n - w // 2)
            safe = cl > 0.0
            if not near.any() or safe[near].mean() >= 0.5:
                continue
            band = "below 60 m" if o["alt"] < 60 else ("60-120 m" if o["alt"] < 120 else "120-200 m")
            tex = texture(m, w)
            lvl = float(np.median(m)) or 1.0
            dist = np.minimum(shadow_clearance(m[None, None], gsd), 99.0)  # the flight software's, defaults
            k_rock = max(1, round(0.5 / gsd))
            dev = ndi.uniform_filter(np.abs(m - ndi.uniform_filter(m, 2 * k_rock + 1)) / lvl, k_rock)
            for name, score in (("mean texture (spot_score texture)", tex),
                                ("worst local deviation", ndi.maximum_filter(dev, w)),
                                ("clearance from large shadows (shadow)", 1.0 - np.minimum(dist, 2.0) / 2.0 + 0.01 * tex / np.median(tex))):
                best = np.argmin(np.where(near, score[yy, xx], np.inf))
                low.setdefault(f"{band}: {name}", []).append(int(safe.flat[best]))
            low.setdefault(f"{band}: a window at random", []).append(float(safe[near].mean()))
    print(f"{len(scans)} scans of {len(by_run)} runs")
    print("first scan with a smooth area in view: clearance of the site (> 5 m: in the smooth area)")
    for name, v in first.items():
        a = np.array(v)
        print(f"  {name:40s} {np.mean(a > 5):6.1%} of {len(a)}  median {np.median(a):5.1f} m")
    print("rough ground below 200 m: the first-ranked window is safe")
    for name, v in sorted(low.items()):
        print(f"  {name:55s} {np.mean(v):6.1%} of {len(v)}")


if __name__ == "__main__":
    main(sys.argv[1])
