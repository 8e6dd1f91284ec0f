"""Calibrate the lab rating's constants the way the paper did, on a surface the campaigns do not fly.

    python tools/lab_calibration.py [SCENARIO] [SURFACE_SEED] [POINTS]    (defaults: paper-lab 2 60)

The paper: "the constants b, c, d, and e were introduced to correct for noise and offset voltages
so that the ratio would be constant for a given scene regardless of light level", and "the
weighting factor a was selected empirically to give the best agreement between the algorithm and
the experimenter's subjective evaluation of various areas". Here:

- c = e = the camera's dark level (the video of no light);
- b, d = the rectified mid- and high-band averages of a featureless scene at the scenes' median
  brightness, through the scenario's camera (its noise): what the bands read with nothing to see;
- a: for each candidate, nadir 3 x 3 scans of 100 x 100 samples (20 deg) at POINTS random points
  of the central square and 800, 600, 400 and 250 m, and the true safe fraction (hazard map) of
  the subframe the lowest rating picks: the experimenter's evaluation is the hazard map. The a with
  the best mean is the calibration. Printed: the table, and the settings to use.

Surface seed 2 by default: the campaigns fly surface seed 1, so the calibration is not fitted on
the ground it is judged on.
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

from avgs_fsw.core.choice import choose
from avgs_fsw.core.geometry import CameraPose, centered_request, footprints, half_width_tan_for
from avgs_fsw.core.labrating import LabRatingParams, _combine, lab_channels
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from sim_bridge.app import build_scene
from sim_bridge.camera.render import take_scan
from sim_bridge.camera.sensor import apply_sensor
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.cache import cached_unsafe

ALTITUDES = (800.0, 600.0, 400.0, 250.0)
WEIGHTS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 4.0)


def main(scenario: str, surface_seed: int, points: int) -> None:
    sc = load_scenario(scenario)
    scene = build_scene(sc, surface_seed)
    surf = scene.surface
    unsafe = np.asarray(cached_unsafe(surf, sc.surface_preset, sc.surface_params, surface_seed, sc.hazard))
    rng = np.random.default_rng(11)
    half = half_width_tan_for(20.0)
    half_c = float(surf.meta.get("central_half_width_m", 0.3 * surf.size_m[0]))

    def safe_fraction(corners: np.ndarray) -> float:
        i0, j0 = surf.to_index(float(corners[:, 0].min()), float(corners[:, 1].min()))
        i1, j1 = surf.to_index(float(corners[:, 0].max()), float(corners[:, 1].max()))
        block = unsafe[max(int(i0), 0):int(i1) + 1, max(int(j0), 0):int(j1) + 1]
        return float(1.0 - block.mean()) if block.size else 0.0

    channels: dict[float, list[np.ndarray]] = {a: [] for a in ALTITUDES}
    truth: dict[float, list[np.ndarray]] = {a: [] for a in ALTITUDES}
    levels: list[float] = []
    cen = surf.center_ne_m
    base = LabRatingParams()
    for k in range(points):
        p = (cen[0] + rng.uniform(-half_c, half_c), cen[1] + rng.uniform(-half_c, half_c))
        for alt in ALTITUDES:
            gz = -float(surf.height_at(*p))
            pos = (p[0], p[1], gz - alt)
            pose = CameraPose(pos, NADIR_NORTH_UP_Q)
            req = centered_request(pose, p, gz, half, 1, (3, 3), (100, 100), 0)
            scan = take_scan(req, pos, NADIR_NORTH_UP_Q, scene, sc.camera, rng, frame_counter=1, t_exposure_us=0)
            values = np.asarray(scan.subframes, dtype=np.float64)
            levels.append(float(np.median(values)))
            channels[alt].append(lab_channels(values, base))
            fp = footprints(pose, scan.request, gz)
            truth[alt].append(np.array([[safe_fraction(fp[r, c]) for c in range(3)] for r in range(3)]))
        print(f"\r{k + 1}/{points} points", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)

    # the offsets: the dark level, and the bands' reading of a featureless scene at the median level
    dark = float(sc.camera.dark_level_fs)
    level = float(np.median(levels))
    flat = np.full((3, 3, 100, 100), (level - dark) / max(sc.camera.gain, 1e-12), dtype=np.float32)
    noisy = np.stack([apply_sensor(flat[i], sc.camera, rng) for i in range(3)]).astype(np.float64)
    floor = lab_channels(noisy, base).reshape(-1, 3).mean(axis=0)
    b, d = float(floor[1]), float(floor[2])
    print(f"median scene level {level:.3f} FS; dark level {dark:.3f} FS -> c = e = {dark:.4f}")
    print(f"featureless scene at that level: |VL| {floor[0]:.4f}, |VM| {b:.5f}, |VH| {d:.5f} -> b = {b:.5f}, d = {d:.5f}")

    def table(params: LabRatingParams, label: str) -> dict[float, float]:
        out = {}
        for a in WEIGHTS:
            pa = replace(params, a=a)
            means = []
            for alt in ALTITUDES:
                picks = [t[choose(_combine(ch, pa), "min")] for ch, t in zip(channels[alt], truth[alt], strict=True)]
                means.append(float(np.mean(picks)))
            out[a] = float(np.mean(means))
            print(f"  {label:14s} a = {a:5.2f}: picked subframe safe " +
                  "  ".join(f"{alt:.0f} m {m:.3f}" for alt, m in zip(ALTITUDES, means, strict=True)) +
                  f"   mean {out[a]:.3f}")
        return out

    best_sub = [float(np.mean([t.max() for t in truth[alt]])) for alt in ALTITUDES]
    mean_sub = [float(np.mean([t.mean() for t in truth[alt]])) for alt in ALTITUDES]
    print("  best subframe         " + "  ".join(f"{alt:.0f} m {m:.3f}" for alt, m in zip(ALTITUDES, best_sub, strict=True)))
    print("  mean subframe         " + "  ".join(f"{alt:.0f} m {m:.3f}" for alt, m in zip(ALTITUDES, mean_sub, strict=True)))
    table(base, "no offsets")
    calibrated = replace(base, b=b, c=dark, d=d, e=dark)
    scores = table(calibrated, "with offsets")
    a_best = max(scores, key=lambda a: scores[a])
    print(f"calibration: a = {a_best}, b = {b:.5f}, c = {dark:.4f}, d = {d:.5f}, e = {dark:.4f}")
    print(f"  --guidance guided-lab.lab.a={a_best} --guidance guided-lab.lab.b={b:.5f} "
          f"--guidance guided-lab.lab.d={d:.5f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(args[0] if args else "paper-lab", int(args[1]) if len(args) > 1 else 2,
         int(args[2]) if len(args) > 2 else 60)
