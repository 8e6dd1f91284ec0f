"""`avgs terrain`: build a surface from a preset and a seed; write its heights, shading, hazard map and pictures.

Files written to --out:
  heights.npy    float32 heights (m, up) in grid order [i north, j east] (row 0 = south edge)
  hazard.npy     bool, True where a Viking footprint would be unsafe, same grid order
  shaded.png     the shaded surface, north up (8-bit gray, or the paper's 8 levels shown 0 white .. 7 black)
  hazard.png     unsafe white, safe black, north up
  preview.png    shaded with unsafe ground tinted red, north up, at most --preview-px a side
  manifest.json  preset, seed, size, spacing, feature counts, safe fraction, sun, parameters, timings

--set key=value overrides a preset parameter (see --params); hazard.key=value a hazard criterion.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from avgs_fsw.errors import ParamError
from avgs_fsw.params import describe, parse_overrides, to_mapping, with_overrides
from hil.commands.checks import output_dir
from hil.errors import UsageError
from sim_bridge.surface.hazard import HazardMap, HazardParams, hazard_map
from sim_bridge.surface.model import Surface
from sim_bridge.surface.presets import PRESETS, build_from_params, preset_params
from sim_bridge.surface.shading import Sun, paper_levels_to_gray8, quantize_paper, shade, to_gray8


def register(sub: Any) -> None:
    p = sub.add_parser("terrain", help="build a surface, its shading and hazard map, and pictures of them",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default=None, help=f"one of: {', '.join(PRESETS)}")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", type=Path, default=None, help="output directory (created)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); hazard.KEY=VALUE for the hazard criteria")
    p.add_argument("--params", action="store_true", help="list the preset's parameters and exit")
    p.add_argument("--preview-px", type=int, default=2000, help="largest side of preview.png (default 2000)")
    p.set_defaults(func=run)


def _progress(msg: str) -> None:
    print(f"avgs terrain: {msg}", file=sys.stderr, flush=True)


def _print_params(preset: str) -> None:
    rows = describe(PRESETS[preset]) + [(f"hazard.{k}", v, i) for k, v, i in describe(HazardParams)]
    for key, default, info in rows:
        unit = f" {info.unit}" if info and info.unit else ""
        rng = ""
        if info and (info.min is not None or info.max is not None):
            rng = f" [{info.min if info.min is not None else ''}..{info.max if info.max is not None else ''}]"
        if info and info.choices:
            rng = f" {{{', '.join(str(c) for c in info.choices)}}}"
        doc = f"  {info.doc}" if info and info.doc else ""
        print(f"{key:32s} {default!s:>10}{unit}{rng}{doc}")


def _north_up(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    return np.ascontiguousarray(a[::-1])


def _write_png(path: Path, img: npt.NDArray[Any]) -> None:
    if not cv2.imwrite(str(path), img):
        raise UsageError(f"{path}: cannot write")


def _preview(gray: npt.NDArray[np.uint8], unsafe: npt.NDArray[np.bool_], max_px: int,
             label: str) -> npt.NDArray[np.uint8]:
    """Shaded gray with unsafe ground tinted red, north up, downsampled by area to max_px."""
    h, w = gray.shape
    f = min(1.0, max_px / max(h, w))
    size = (max(1, int(round(w * f))), max(1, int(round(h * f))))
    g = cv2.resize(_north_up(gray), size, interpolation=cv2.INTER_AREA).astype(np.float32)
    u = cv2.resize(_north_up(unsafe).view(np.uint8).astype(np.float32), size, interpolation=cv2.INTER_AREA)
    alpha = 0.45 * u
    bgr = np.repeat(g[:, :, None], 3, axis=2)
    red = np.array([40.0, 40.0, 255.0], dtype=np.float32)
    bgr = bgr * (1 - alpha[:, :, None]) + red[None, None, :] * alpha[:, :, None]
    out = np.clip(np.rint(bgr), 0, 255).astype(np.uint8)
    scale = max(0.4, size[0] / 1600)
    cv2.putText(out, label, (8, int(24 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 255, 255),
                max(1, int(round(scale * 1.5))), cv2.LINE_AA)
    return out


def _safe_fractions(surface: Surface, hmap: HazardMap) -> dict[str, float]:
    out = {"safe_fraction": hmap.safe_fraction}
    half_c = surface.meta.get("central_half_width_m")
    if half_c is not None:
        out["safe_fraction_central"] = hmap.safe_fraction_within(surface, float(half_c))
    return out


def run(args: argparse.Namespace) -> int:
    if args.preset is None:
        raise UsageError(f"--preset is required (one of: {', '.join(PRESETS)})")
    if args.preset not in PRESETS:
        raise UsageError(f"unknown preset {args.preset!r} (known: {', '.join(PRESETS)})")
    if args.params:
        _print_params(args.preset)
        return 0
    if args.out is None:
        raise UsageError("--out DIR is required")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be a non-negative integer")
    if args.preview_px < 16:
        raise UsageError(f"--preview-px {args.preview_px}: must be at least 16")
    try:
        overrides = parse_overrides(args.overrides)
    except ParamError as exc:
        raise UsageError(f"--set: {exc}") from None
    hazard_over = overrides.pop("hazard", {})
    if not isinstance(hazard_over, dict):
        raise UsageError("--set hazard=...: give hazard.KEY=VALUE")
    params = preset_params(args.preset, overrides)
    hparams = with_overrides(HazardParams(), hazard_over, where="hazard")
    out: Path = args.out
    output_dir("--out", out)  # before the surface is built: a bad --out costs nothing

    timings: dict[str, float] = {}
    t = time.perf_counter()
    _progress(f"building {args.preset} (seed {args.seed})...")
    surface = build_from_params(args.preset, params, args.seed)
    timings["generate_s"] = time.perf_counter() - t
    ni, nj = surface.shape
    _progress(f"  {ni} x {nj} samples at {surface.spacing_m:g} m in {timings['generate_s']:.1f} s")

    sun_meta = surface.meta["sun"]
    sun = Sun(float(sun_meta["elevation_deg"]), float(sun_meta["azimuth_deg"]))
    t = time.perf_counter()
    _progress(f"shading (sun elevation {sun.elevation_deg:g} deg, azimuth {sun.azimuth_deg:g} deg)...")
    radiance = shade(surface, sun)
    levels = int(surface.meta.get("gray_levels", 256))
    if levels == 8:
        gray = paper_levels_to_gray8(quantize_paper(radiance))
    else:
        gray = to_gray8(radiance)
    del radiance
    timings["shade_s"] = time.perf_counter() - t

    t = time.perf_counter()
    _progress(f"hazard map (footprint radius {hparams.footprint_radius_m:g} m)...")
    hmap = hazard_map(surface, hparams)
    timings["hazard_s"] = time.perf_counter() - t
    fractions = _safe_fractions(surface, hmap)
    _progress("  safe fraction " + ", ".join(f"{k.removeprefix('safe_fraction').strip('_') or 'all'} "
                                            f"{v:.3f}" for k, v in fractions.items()))

    t = time.perf_counter()
    _progress(f"writing {out}/ ...")
    np.save(out / "heights.npy", surface.heights_m)
    np.save(out / "hazard.npy", hmap.unsafe)
    _write_png(out / "shaded.png", _north_up(gray))
    _write_png(out / "hazard.png", _north_up(hmap.unsafe.view(np.uint8) * np.uint8(255)))
    label = f"{args.preset} seed {args.seed}: safe {fractions['safe_fraction']:.1%}"
    _write_png(out / "preview.png", _preview(gray, hmap.unsafe, args.preview_px, label))
    timings["write_s"] = time.perf_counter() - t

    manifest = {
        "preset": args.preset,
        "seed": args.seed,
        "size_m": list(surface.size_m),
        "grid": [ni, nj],
        "spacing_m": surface.spacing_m,
        "origin_ne_m": list(surface.origin_ne_m),
        "feature_counts": dict(surface.feature_counts),
        "feature_classes": surface.meta.get("feature_classes"),
        **fractions,
        "sun": {"elevation_deg": sun.elevation_deg, "azimuth_deg": sun.azimuth_deg},
        "gray_levels": levels,
        "hazard": {**to_mapping(hparams), "footprint_radius_m": hparams.footprint_radius_m},
        "params": surface.meta.get("params"),
        "extra": {k: v for k, v in surface.meta.items()
                  if k not in ("params", "sun", "gray_levels", "feature_classes", "preset", "seed")},
        "files": {
            "heights.npy": "float32 heights (m, up), [i north, j east], row 0 = south edge",
            "hazard.npy": "bool unsafe, same grid order as heights.npy",
            "shaded.png": "shaded surface, north up",
            "hazard.png": "unsafe white, safe black, north up",
            "preview.png": "shaded with unsafe tinted red, north up, downsampled",
        },
        "timings_s": timings,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=_json_default) + "\n")
    _progress(f"done: {out}/manifest.json")
    return 0


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"cannot write {type(o).__name__} to JSON")
