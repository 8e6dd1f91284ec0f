"""How far off the flight software's ground is, and the scan study again on registered truth.

    python tools/scan_register.py DIR [MAX_ALT_M] [--save FILE]     (DIR as for tools/scan_study.py)

The guidance maps each scan to the ground with the navigation pose at its
exposure; `tools/scan_study.py` compares the scans with the hazard truth
through that same mapping, so its answers carry the navigation error. Here
every scan below MAX_ALT_M (default 120 m) is registered to the truth: the
shaded true surface (`sim_bridge.surface.shading.shade`, the radiance the
camera renders) is sampled through the flight software's mapping and the
offset that best lines it up with the scan is found by phase correlation.
Printed: the offsets on the ground (the flight software's mapping error),
the correlation of scan and truth before and after, and, on rough ground
(under half of the windows safe), how often the first-ranked 4 m window of
the texture and the shadow spot scores is safe on the registered truth.
With `--save FILE`, every registered scan (its mosaic, the clearance from
unsafe ground under each sample, the sample size, the altitude and the run)
is written to FILE (a pickle) for `tools/window_study.py`.
"""

from __future__ import annotations

import math
import pickle
import sys
from pathlib import Path

import cv2
import numpy as np
from scan_study import load_scans
from scipy import ndimage as ndi

from avgs_fsw.core.spot import shadow_clearance
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.cache import cached_surface, cached_unsafe
from sim_bridge.surface.shading import shade


def texture_map(m: np.ndarray, w: int) -> np.ndarray:
    """Every sample's fine texture over a w-sample window: neighbour differences over the mean level."""
    g = np.zeros_like(m)
    g[:-1] += np.abs(np.diff(m, axis=0))
    g[:, :-1] += np.abs(np.diff(m, axis=1))
    out: np.ndarray = ndi.uniform_filter(g, w) / np.maximum(ndi.uniform_filter(m, w), 1e-9)
    return out


def sample_size(h: np.ndarray, n: int) -> float:
    """Metres on the ground per sample across the middle of an n x n mosaic mapped by homography `h`."""
    edge = cv2.perspectiveTransform(np.array([[[0.0, n / 2], [n, n / 2]]]), h)[0]
    return float(np.hypot(*(edge[1] - edge[0]))) / n


def toward_sun(h: np.ndarray, n: int, azimuth_deg: float) -> tuple[float, float]:
    """The direction toward the sun on the ground in an n x n mosaic mapped by `h` (x along, y down)."""
    az = math.radians(azimuth_deg)
    centre = cv2.perspectiveTransform(np.array([[[n / 2, n / 2]]]), h)[0][0]
    a = cv2.perspectiveTransform(np.array([[centre, centre + 5.0 * np.array([math.cos(az), math.sin(az)])]]),
                                 np.linalg.inv(h))[0]
    return float(a[1][0] - a[0][0]), float(a[1][1] - a[0][1])


def windows(n: int, gsd: float, step: int = 4) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """The 4 m windows of an n x n mosaic: their width in samples, the rows and columns of their
    centres at `step`, and which of those lie inside the scan's circle with the whole window on it."""
    w = max(2, round(4.0 / gsd))
    gy, gx = np.mgrid[0:n:step, 0:n:step]
    near = (np.hypot(gx - n / 2, gy - n / 2) <= n / 2) & (gy >= w // 2) & (gy < n - w // 2) \
        & (gx >= w // 2) & (gx < n - w // 2)
    return w, gy, gx, near


def register(ob: dict, rad: np.ndarray, clear: np.ndarray, origin_ne_m: tuple[float, float],
             spacing_m: float) -> dict:
    """One scan of `scan_study.load_scans` registered to the truth.

    The shaded truth `rad` is sampled through the flight software's mapping of the
    scan (`ob["H"]`) and lined up with the scan by phase correlation. Returned: the
    mosaic `m`, its mapped ground `ne` (n, n, 2), the `truth` as mapped and
    `registered`, the clearance `clear` from unsafe ground under each registered
    sample, the offset (`dx`, `dy`) in samples and the sample size `gsd` (m).
    """
    m = ob["m"].astype(np.float64)
    n = m.shape[0]
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    pts = np.stack([xx + 0.5, yy + 0.5], -1).reshape(1, -1, 2).astype(np.float64)
    ne = cv2.perspectiveTransform(pts, ob["H"])[0].reshape(n, n, 2)
    mi = ((ne[..., 0] - origin_ne_m[0]) / spacing_m).astype(np.float32)
    mj = ((ne[..., 1] - origin_ne_m[1]) / spacing_m).astype(np.float32)
    truth = cv2.remap(rad, mj, mi, cv2.INTER_LINEAR).astype(np.float64)
    (dx, dy), _ = cv2.phaseCorrelate(truth / max(truth.mean(), 1e-9), m / m.mean(),
                                     cv2.createHanningWindow((n, n), cv2.CV_64F))
    mi2 = cv2.remap(mi, xx - np.float32(dx), yy - np.float32(dy), cv2.INTER_LINEAR)
    mj2 = cv2.remap(mj, xx - np.float32(dx), yy - np.float32(dy), cv2.INTER_LINEAR)
    registered = cv2.remap(rad, mj2, mi2, cv2.INTER_LINEAR).astype(np.float64)
    gsd = sample_size(ob["H"], n)
    return {"m": m, "ne": ne, "truth": truth, "registered": registered, "dx": float(dx), "dy": float(dy),
            "clear": cv2.remap(clear, mj2, mi2, cv2.INTER_NEAREST), "gsd": gsd}


def main(root: str, max_alt_m: float, save: str | None = None) -> None:
    sc = load_scenario("paper-lab")
    surf = cached_surface(sc.surface_preset, sc.surface_params, 1)
    unsafe = cached_unsafe(surf, sc.surface_preset, sc.surface_params, 1, sc.hazard)
    rad = shade(surf, sc.sun.sun())
    clear = (ndi.distance_transform_edt(~unsafe) * surf.spacing_m).astype(np.float32)
    o, s = surf.origin_ne_m, surf.spacing_m
    offsets, before, after = [], [], []
    ranked: dict[tuple[str, str], list[float]] = {}
    registered_scans: list[dict[str, object]] = []
    for ob in load_scans(root):
        if ob["alt"] > max_alt_m:
            continue
        r = register(ob, rad, clear, o, s)
        m, truth, registered, gsd, cl = r["m"], r["truth"], r["registered"], r["gsd"], r["clear"]
        n = m.shape[0]
        offsets.append(float(np.hypot(r["dx"], r["dy"])) * gsd)
        if truth.std() > 0:
            before.append(float(np.corrcoef(m.ravel(), truth.ravel())[0, 1]))
        if registered.std() > 0:
            after.append(float(np.corrcoef(m.ravel(), registered.ravel())[0, 1]))
        if save is not None:
            registered_scans.append({"run": Path(ob["run"]).name, "alt": ob["alt"], "m": ob["m"].astype(np.float32),
                                     "clearance": cl.astype(np.float32), "gsd": gsd})
        w, gy, gx, near = windows(n, gsd)
        safe = cl[gy, gx] > 0.0
        if not near.any() or safe[near].mean() >= 0.5:
            continue
        band = "below 40 m" if ob["alt"] < 40 else ("40-70 m" if ob["alt"] < 70 else f"70-{max_alt_m:g} m")
        tex = texture_map(m, w)
        dist = np.minimum(shadow_clearance(m[None, None], gsd), 99.0)
        for name, score in (("texture (spot_score texture)", tex),
                            ("shadow (spot_score shadow)", 1.0 - np.minimum(dist, 2.0) / 2.0
                             + 0.01 * tex / np.median(tex))):
            best = np.argmin(np.where(near, score[gy, gx], np.inf))
            ranked.setdefault((band, name), []).append(float(safe.flat[best]))
        ranked.setdefault((band, "a window at random"), []).append(float(safe[near].mean()))
    off = np.array(offsets)
    print(f"{off.size} scans below {max_alt_m:g} m")
    print(f"the flight software's ground, off the truth by: median {np.median(off):.2f} m, "
          f"90th percentile {np.percentile(off, 90):.2f} m")
    print(f"correlation of scan and truth: median {np.median(before):.2f} as mapped, "
          f"{np.median(after):.2f} registered")
    print("rough ground, registered truth: the first-ranked window is safe")
    for (band, name), v in sorted(ranked.items()):
        print(f"  {band:12s} {name:32s} {np.mean(v):6.1%} of {len(v)}")
    if save is not None:
        with open(save, "wb") as f:
            pickle.dump(registered_scans, f)
        print(f"{len(registered_scans)} registered scans written to {save}")


if __name__ == "__main__":
    args = sys.argv[1:]
    out = None
    if "--save" in args:
        k = args.index("--save")
        out = args[k + 1]
        del args[k:k + 2]
    main(args[0], float(args[1]) if len(args) > 1 else 120.0, out)
