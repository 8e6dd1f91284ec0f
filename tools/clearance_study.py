"""How much room do the spot scores leave? The clearance of the first-ranked window, where the flight software puts it.

    python tools/clearance_study.py DIR [CELL_M]      (DIR as for tools/scan_study.py; default cell 0.5 m)

For every scan below 200 m of the `avgs sil` runs in DIR, over rough ground (under half of its 4 m
windows with a safe centre), the window each score ranks first is looked up on the true hazard map
at the ground point the flight software maps it to (the navigation error included, as in flight),
and its clearance from unsafe ground is noted (capped at 3 m). Scores: the texture, the relief of
`avgs_fsw.core.spot` (the highest ground within 2.85 m), and the relief fused over the run's earlier
scans (each window's score averaged, weighted by 1 / sample size, with what the earlier scans put
in the same CELL_M ground cell), beside a window at random. Printed: how often the first-ranked
window's centre is safe, its mean clearance, and how often it has 1 m or more (the touchdown lands a
median 0.7 m from the site).
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
from scan_register import sample_size, texture_map, toward_sun, windows
from scan_study import load_scans
from scipy import ndimage as ndi

from avgs_fsw.core.spot import relief_heights
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.cache import cached_surface, cached_unsafe

BANDS = ("120-200 m", "70-120 m", "40-70 m", "below 40 m")


def main(root: str, cell_m: float) -> None:
    sc = load_scenario("paper-lab")
    surf = cached_surface(sc.surface_preset, sc.surface_params, 1)
    unsafe = cached_unsafe(surf, sc.surface_preset, sc.surface_params, 1, sc.hazard)
    clear = ndi.distance_transform_edt(~unsafe) * surf.spacing_m
    o, sp = surf.origin_ne_m, surf.spacing_m
    sun = sc.sun.sun()

    def clearance(ne: np.ndarray) -> np.ndarray:
        i = np.rint((ne[..., 0] - o[0]) / sp).astype(int)
        j = np.rint((ne[..., 1] - o[1]) / sp).astype(int)
        ok = (i >= 0) & (j >= 0) & (i < clear.shape[0]) & (j < clear.shape[1])
        return np.where(ok, clear[np.clip(i, 0, clear.shape[0] - 1), np.clip(j, 0, clear.shape[1] - 1)], 0.0)

    by_run: dict[str, list[dict]] = {}
    for ob in load_scans(root):
        if ob["alt"] <= 200.0:
            by_run.setdefault(ob["run"], []).append(ob)
    out: dict[str, list[tuple[float, float, float]]] = {}
    for obs in by_run.values():
        obs.sort(key=lambda x: -x["alt"])
        memory: dict[tuple[int, int], tuple[float, float]] = {}  # ground cell -> (sum of w * score, sum of w)
        for ob in obs:
            m = ob["m"].astype(np.float64)
            n = m.shape[0]
            gsd = sample_size(ob["H"], n)
            z = relief_heights(m[None, None], gsd, toward_sun(ob["H"], n, sun.azimuth_deg), sun.elevation_deg)
            w, gy, gx, near = windows(n, gsd)
            pts = np.stack([gx + 0.5, gy + 0.5], -1).reshape(1, -1, 2).astype(np.float64)
            ne = cv2.perspectiveTransform(pts, ob["H"])[0].reshape((*gy.shape, 2))
            relief = ndi.maximum_filter(z, max(2, round(2.85 / gsd)))[gy, gx]
            cells = np.floor(ne / cell_m).astype(int)
            weight = 1.0 / gsd
            fused = np.empty_like(relief)
            for idx in np.ndindex(relief.shape):
                key = (int(cells[idx][0]), int(cells[idx][1]))
                s0, w0 = memory.get(key, (0.0, 0.0))
                fused[idx] = (s0 + weight * relief[idx]) / (w0 + weight)
            for idx in np.ndindex(relief.shape):
                key = (int(cells[idx][0]), int(cells[idx][1]))
                s0, w0 = memory.get(key, (0.0, 0.0))
                memory[key] = (s0 + weight * relief[idx], w0 + weight)
            tc = np.minimum(clearance(ne), 3.0)
            if not near.any() or (tc[near] > 0).mean() >= 0.5:
                continue
            for name, score in (("texture", texture_map(m, w)[gy, gx]), ("relief", relief),
                                ("relief fused over the scans", fused)):
                best = int(np.argmin(np.where(near, score, np.inf)))
                c = float(tc.flat[best])
                out.setdefault(name, []).append((float(c > 0), c, float(c >= 1.0)))
            out.setdefault("a window at random", []).append(
                (float((tc[near] > 0).mean()), float(tc[near].mean()), float((tc[near] >= 1.0).mean())))
    print("rough ground below 200 m, the truth where the flight software maps each window: the first-ranked window")
    for name, v in out.items():
        arr = np.array(v)
        print(f"  {name:28s} centre safe {arr[:, 0].mean():5.1%}   mean clearance {arr[:, 1].mean():.2f} m   "
              f"1 m or more {arr[:, 2].mean():5.1%}   ({len(arr)} scans)")


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 0.5)
