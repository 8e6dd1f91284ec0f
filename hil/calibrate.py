"""Calibrate the lab rating's constants for a scenario's camera and kind of surface, as the paper did.

The paper: "the constants b, c, d, and e were introduced to correct for noise and offset voltages
so that the ratio would be constant for a given scene regardless of light level", and "the
weighting factor a was selected empirically to give the best agreement between the algorithm and
the experimenter's subjective evaluation of various areas". `calibrate_lab` does both:

- c = e = the camera's dark level (the video of no light);
- b, d = the rectified mid- and high-band averages of a featureless scene at the scenes' median
  brightness, through the scenario's camera and its noise: what the bands read with nothing to see;
- a: for each candidate weight, nadir 3 x 3 scans of 100 x 100 samples (20 deg) over random points
  of the central square at several altitudes, and the true safe fraction (hazard map) of the
  subframe the lowest rating picks; the experimenter's evaluation is the hazard map. The weight
  with the best mean over the altitudes is the calibration.

Use a surface seed the campaigns do not fly (2 by default; they fly 1), so that the constants are
not fitted on the ground they are judged on. docs/validation.md has the figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.errors import UsageError

ALTITUDES_M = (800.0, 600.0, 400.0, 250.0)
WEIGHTS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 4.0)


@dataclass(frozen=True, slots=True)
class LabCalibration:
    """What `calibrate_lab` measured and the constants it chose."""

    scenario: str
    surface_seed: int
    points: int
    altitudes_m: tuple[float, ...]
    median_level_fs: float
    """The scenes' median brightness (fraction of full scale)."""
    featureless_channels: tuple[float, float, float]
    """|VL|, |VM|, |VH| of a featureless scene at that brightness, through the camera."""
    a: float
    b: float
    c: float
    d: float
    e: float
    picked_safe: dict[float, tuple[float, ...]]
    """For each weight a (with b..e): the mean true safe fraction of the picked subframe, by altitude."""
    picked_safe_printed: tuple[float, ...]
    """The same for the printed constants (a = 1, no offsets)."""
    best_safe: tuple[float, ...]
    """The mean safe fraction of the best of the nine subframes, by altitude."""
    mean_safe: tuple[float, ...]
    """The mean safe fraction of the nine, by altitude."""

    def score(self, a: float) -> float:
        """The agreement of weight `a`: the mean over the altitudes of the picked subframe's safe fraction."""
        return float(np.mean(self.picked_safe[a]))

    def guidance_table(self) -> dict[str, float]:
        """The `[guidance.lab]` table (only the constants that differ from the defaults' zero offsets)."""
        out = {"a": self.a, "b": round(self.b, 5), "d": round(self.d, 5)}
        if self.c or self.e:
            out.update(c=round(self.c, 5), e=round(self.e, 5))
        return out

    def to_toml(self) -> str:
        alts = "" if self.altitudes_m == ALTITUDES_M else "".join(f" --altitude {h:g}" for h in self.altitudes_m)
        lines = [f"# avgs calibrate --scenario {self.scenario} --surface-seed {self.surface_seed} "
                 f"--points {self.points}{alts}", "[guidance.lab]"]
        lines += [f"{k} = {v!r}" for k, v in self.guidance_table().items()]
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "surface_seed": self.surface_seed, "points": self.points,
                "altitudes_m": list(self.altitudes_m), "median_level_fs": self.median_level_fs,
                "featureless_channels": list(self.featureless_channels),
                "constants": {"a": self.a, "b": self.b, "c": self.c, "d": self.d, "e": self.e},
                "picked_safe": {str(a): list(v) for a, v in self.picked_safe.items()},
                "picked_safe_printed": list(self.picked_safe_printed),
                "best_safe": list(self.best_safe), "mean_safe": list(self.mean_safe)}


def calibrate_lab(scenario: Any, *, surface_seed: int = 2, points: int = 60,
                  altitudes_m: Sequence[float] = ALTITUDES_M, weights: Sequence[float] = WEIGHTS,
                  rng_seed: int = 11, progress: Callable[[int, int], None] | None = None) -> LabCalibration:
    """Calibrate the lab rating for `scenario` (a loaded `sim_bridge.scenario.Scenario`)."""
    from avgs_fsw.core.choice import choose
    from avgs_fsw.core.geometry import CameraPose, centered_request, footprints, half_width_tan_for
    from avgs_fsw.core.labrating import LabRatingParams, combine_channels, lab_channels
    from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
    from sim_bridge.app import build_scene
    from sim_bridge.camera.render import take_scan
    from sim_bridge.camera.sensor import apply_sensor
    from sim_bridge.surface.cache import cached_unsafe

    if points < 1:
        raise UsageError(f"--points {points}: need at least 1")
    if not altitudes_m or any(not (h > 0.0) for h in altitudes_m):
        raise UsageError(f"altitudes {list(altitudes_m)}: need positive altitudes")
    if not weights or any(not (w >= 0.0) for w in weights):
        raise UsageError(f"weights {list(weights)}: need weights of 0 or more")
    scene = build_scene(scenario, surface_seed)
    surf = scene.surface
    unsafe = np.asarray(cached_unsafe(surf, scenario.surface_preset, scenario.surface_params, surface_seed,
                                      scenario.hazard))
    rng = np.random.default_rng(rng_seed)
    half = half_width_tan_for(20.0)
    half_c = float(surf.meta.get("central_half_width_m", 0.3 * min(surf.size_m)))
    cam = scenario.camera

    def safe_fraction(corners: npt.NDArray[np.float64]) -> float:
        i0, j0 = surf.to_index(float(corners[:, 0].min()), float(corners[:, 1].min()))
        i1, j1 = surf.to_index(float(corners[:, 0].max()), float(corners[:, 1].max()))
        block = unsafe[max(int(i0), 0):int(i1) + 1, max(int(j0), 0):int(j1) + 1]
        return float(1.0 - block.mean()) if block.size else 0.0

    base = LabRatingParams()
    channels: list[list[npt.NDArray[np.float64]]] = [[] for _ in altitudes_m]
    truth: list[list[npt.NDArray[np.float64]]] = [[] for _ in altitudes_m]
    levels: list[float] = []
    cen = surf.center_ne_m
    for k in range(points):
        p = (cen[0] + rng.uniform(-half_c, half_c), cen[1] + rng.uniform(-half_c, half_c))
        gz = -float(surf.height_at(*p))
        for ia, alt in enumerate(altitudes_m):
            pos = (p[0], p[1], gz - alt)
            pose = CameraPose(pos, NADIR_NORTH_UP_Q)
            req = centered_request(pose, p, gz, half, 1, (3, 3), (100, 100), 0)
            scan = take_scan(req, pos, NADIR_NORTH_UP_Q, scene, cam, rng, frame_counter=1, t_exposure_us=0)
            values = np.asarray(scan.subframes, dtype=np.float64)
            levels.append(float(np.median(values)))
            channels[ia].append(lab_channels(values, base))
            fp = footprints(pose, scan.request, gz)
            truth[ia].append(np.array([[safe_fraction(fp[r, c]) for c in range(3)] for r in range(3)]))
        if progress is not None:
            progress(k + 1, points)

    dark = float(cam.dark_level_fs)
    level = float(np.median(levels))
    radiance = max(level - dark, 0.0) / cam.gain if cam.gain > 0.0 else 0.0
    flat = np.full((3, 3, 100, 100), radiance, dtype=np.float32)
    noisy = np.stack([apply_sensor(flat[i], cam, rng) for i in range(3)]).astype(np.float64)
    floor = lab_channels(noisy, base).reshape(-1, 3).mean(axis=0)
    b, d = float(floor[1]), float(floor[2])

    def picked(params: Any) -> tuple[float, ...]:
        return tuple(float(np.mean([t[choose(combine_channels(ch, params), "min")]
                                    for ch, t in zip(channels[ia], truth[ia], strict=True)]))
                     for ia in range(len(altitudes_m)))

    offsets = replace(base, b=b, c=dark, d=d, e=dark)
    table = {float(a): picked(replace(offsets, a=float(a))) for a in weights}
    a_best = max(table, key=lambda a: float(np.mean(table[a])))
    return LabCalibration(
        scenario=scenario.name, surface_seed=surface_seed, points=points, altitudes_m=tuple(altitudes_m),
        median_level_fs=level, featureless_channels=(float(floor[0]), b, d),
        a=a_best, b=b, c=dark, d=d, e=dark, picked_safe=table, picked_safe_printed=picked(base),
        best_safe=tuple(float(np.mean([t.max() for t in truth[ia]])) for ia in range(len(altitudes_m))),
        mean_safe=tuple(float(np.mean([t.mean() for t in truth[ia]])) for ia in range(len(altitudes_m))),
    )


def format_table(cal: LabCalibration) -> str:
    """The calibration as a table a person reads: the picked subframe's safe fraction by weight and altitude."""
    head = "".join(f"{alt:>9.0f} m" for alt in cal.altitudes_m) + "      mean"
    rows = [f"{'true safe fraction of the subframe picked':44s}{head}"]

    def row(label: str, values: Sequence[float], mark: str = "") -> str:
        return f"{label:44s}" + "".join(f"{v:11.3f}" for v in values) + f"{float(np.mean(values)):10.3f}{mark}"

    rows.append(row("a = 1, no offsets (the printed constants)", cal.picked_safe_printed))
    for a, v in cal.picked_safe.items():
        rows.append(row(f"a = {a:g}, b and d", v, "   <- chosen" if a == cal.a else ""))
    rows.append(row("the best of the nine", cal.best_safe))
    rows.append(row("their mean", cal.mean_safe))
    return "\n".join(rows)
