"""Make `mars_patch.png`, the example scan shipped with `avgs score`.

A 300 x 300 gray image (3 x 3 subframes of 100 x 100 samples, the paper's raster)
of a synthetic surface: gentle dunes, a crater and hemispherical rocks whose
density varies by subframe, lit by a sun 60 deg from the vertical in the west
with cast shadows (brightness = cos of the sun angle, as in the paper's surface
model). The layout makes the two choice rules disagree: the smoothest subframe
(upper right) sits among rough ones, so the minimum rule takes it, while the
row-and-column rule takes the lower left, which lies in a smooth neighbourhood.

Run: python hil/examples/make_example.py [OUT.png]  (seeded: same bits every time)
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

SIZE = 300
CELL = 100
SPACING_M = 0.1
# Rocks per 100 x 100 subframe, rows top (north) to bottom, columns left (west) to right.
ROCKS_PER_CELL = np.array([[70, 90, 0],
                           [25, 70, 90],
                           [12, 25, 70]])
SUN_FROM_VERTICAL_DEG = 60.0
SEED = 1975


def heights(rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """Surface heights (m, up) on the image grid: dunes, one crater and rocks."""
    i, j = np.mgrid[0:SIZE, 0:SIZE].astype(np.float64) * SPACING_M
    z = 0.08 * np.sin(2 * math.pi * (0.7 * i + 0.3 * j) / 9.0) + 0.05 * np.sin(2 * math.pi * j / 13.0)
    # A crater in the top middle subframe (rim height 0.3 m, radius 2.5 m).
    ci, cj, rad = 5.0, 15.0, 2.5
    rr = np.hypot(i - ci, j - cj) / rad
    z += np.where(rr < 1.0, -0.6 * (1.0 - rr**2) + 0.3, 0.3 * np.exp(-8.0 * (rr - 1.0) ** 2))
    for row in range(3):
        for col in range(3):
            for _ in range(int(ROCKS_PER_CELL[row, col])):
                r_m = rng.uniform(0.15, 0.6)
                pi = (row * CELL + rng.uniform(0, CELL)) * SPACING_M
                pj = (col * CELL + rng.uniform(0, CELL)) * SPACING_M
                d2 = (i - pi) ** 2 + (j - pj) ** 2
                cap = np.sqrt(np.clip(r_m**2 - d2, 0.0, None))
                z = np.maximum(z, np.where(d2 < r_m**2, z + cap, z))
    return z


def shade(z: npt.NDArray[np.float64]) -> npt.NDArray[np.uint8]:
    """Gray levels 0..255 from cos(angle between normal and sun) with cast shadows."""
    elev = math.radians(90.0 - SUN_FROM_VERTICAL_DEG)
    # Image rows run north to south, columns west to east; the sun is in the west.
    dz_dn = -np.gradient(z, SPACING_M, axis=0)  # rows increase southwards
    dz_de = np.gradient(z, SPACING_M, axis=1)
    normal = np.stack([-dz_dn, -dz_de, np.ones_like(z)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    sun = np.array([0.0, -math.cos(elev), math.sin(elev)])  # (north, east, up) towards the sun
    f = np.clip(normal @ sun, 0.0, 1.0)
    # Cast shadows: sweep eastwards, carrying the shadow line of everything west of a point.
    drop = SPACING_M * math.tan(elev)
    horizon = z[:, 0].copy()
    lit = np.ones_like(z, dtype=bool)
    for col in range(1, SIZE):
        horizon = horizon - drop
        lit[:, col] = z[:, col] >= horizon
        horizon = np.maximum(horizon, z[:, col])
    f = np.where(lit, f, 0.15 * f)
    gray = 20.0 + 225.0 * f / max(float(f.max()), 1e-9)
    return np.clip(np.rint(gray), 0, 255).astype(np.uint8)


def main(argv: list[str]) -> int:
    out = Path(argv[1]) if len(argv) > 1 else Path(__file__).with_name("mars_patch.png")
    img = shade(heights(np.random.default_rng(SEED)))
    if not cv2.imwrite(str(out), img):
        print(f"could not write {out}", file=sys.stderr)
        return 1
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
