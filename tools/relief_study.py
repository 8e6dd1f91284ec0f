"""Does the shape from shading rank footprints better than the texture and the shadows? Offline, on registered truth.

    python tools/relief_study.py DIR [MAX_ALT_M]      (DIR as for tools/scan_study.py; default 200 m)

Every scan below MAX_ALT_M of the `avgs sil` runs in DIR is registered to the
truth as in `tools/scan_register.py` (the shaded true surface sampled through
the flight software's mapping, lined up by phase correlation). On rough
ground (under half of the scan's 4 m windows with a safe centre) it prints,
by altitude, how often the first-ranked window is safe for the texture score,
the shadow score and the relief score of `avgs_fsw.core.spot` (the highest
ground within 2.85 m of the centre, from `relief_heights` with the sun's
direction in the mosaic from the scan's mapping), beside a window at random.
"""

from __future__ import annotations

import math
import sys

import numpy as np
from scan_register import register, texture_map, toward_sun, windows
from scan_study import load_scans
from scipy import ndimage as ndi

from avgs_fsw.core.spot import relief_heights, shadow_clearance
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.cache import cached_surface, cached_unsafe
from sim_bridge.surface.shading import shade

BANDS = ("120-200 m", "70-120 m", "40-70 m", "below 40 m")


def band(alt: float) -> str:
    return BANDS[3] if alt < 40 else BANDS[2] if alt < 70 else BANDS[1] if alt < 120 else BANDS[0]


def main(root: str, max_alt_m: float) -> None:
    sc = load_scenario("paper-lab")
    surf = cached_surface(sc.surface_preset, sc.surface_params, 1)
    unsafe = cached_unsafe(surf, sc.surface_preset, sc.surface_params, 1, sc.hazard)
    sun = sc.sun.sun()
    rad = shade(surf, sun)
    clear = (ndi.distance_transform_edt(~unsafe) * surf.spacing_m).astype(np.float32)
    o, s = surf.origin_ne_m, surf.spacing_m
    ranked: dict[tuple[str, str], list[float]] = {}
    for ob in load_scans(root):
        if ob["alt"] > max_alt_m:
            continue
        r = register(ob, rad, clear, o, s)
        m, cl, gsd = r["m"], r["clear"], r["gsd"]
        n = m.shape[0]
        w, gy, gx, near = windows(n, gsd)
        safe = cl[gy, gx] > 0.0
        if not near.any() or safe[near].mean() >= 0.5:
            continue
        tex = texture_map(m, w)
        dist = np.minimum(shadow_clearance(m[None, None], gsd), 99.0)
        z = relief_heights(m[None, None], gsd, toward_sun(ob["H"], n, sun.azimuth_deg), sun.elevation_deg)
        scores = {"texture": tex,
                  "shadow": 1.0 - np.minimum(dist, 2.0) / 2.0 + 0.01 * tex / np.median(tex),
                  "relief": ndi.maximum_filter(z, max(2, round(2.85 / gsd)))}
        for name, score in scores.items():
            best = np.argmin(np.where(near, score[gy, gx], np.inf))
            ranked.setdefault((name, band(ob["alt"])), []).append(float(safe.flat[best]))
        ranked.setdefault(("a window at random", band(ob["alt"])), []).append(float(safe[near].mean()))
    print(f"rough ground below {max_alt_m:g} m, registered truth: the first-ranked window is safe")
    for name in ("relief", "shadow", "texture", "a window at random"):
        cells = [ranked.get((name, b), []) for b in BANDS]
        every = [v for c in cells for v in c]
        print(f"  {name:20s} " + "  ".join(f"{b} {np.mean(c) if c else math.nan:5.1%} ({len(c)})"
                                           for b, c in zip(BANDS, cells, strict=True))
              + f"   all {np.mean(every):5.1%} of {len(every)}")


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 200.0)
