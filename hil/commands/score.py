"""`avgs score`: score an image as one scan and print the figures of merit and the chosen subframe.

The image (any file OpenCV reads, taken as grayscale, or a 2-D .npy array) is
split into the grid; a remainder that does not divide evenly is cropped equally
from both sides (the extra row or column from the bottom / right). The output
is one JSON line: {"grid": [rows, cols], "fom": [[...], ...], "choice": [row,
col], "fom_kind": ..., "rule": ...}, rows top to bottom, columns left to right.
Digital figures of merit are per sample (mean |g - mean g|, in the image's gray
units); a lab rating too dark to judge is printed as null.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.core.choice import RULES, choose
from avgs_fsw.core.contrast import digital_foms
from avgs_fsw.core.labrating import LabRatingParams, lab_ratings
from avgs_fsw.errors import ParamError
from avgs_fsw.params import with_overrides
from hil.errors import UsageError

EXAMPLE_NAME = "example"
FOM_KINDS = ("digital", "lab")
_GRID_RE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def example_path() -> Path:
    """Where the shipped example image is installed."""
    return Path(str(resources.files("hil") / "examples" / "mars_patch.png"))


def register(sub: Any) -> None:
    p = sub.add_parser(
        "score", help="score an image as one scan (figures of merit and the chosen subframe)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"IMAGE '{EXAMPLE_NAME}' is the shipped example: {example_path()}",
    )
    p.add_argument("image", metavar="IMAGE",
                   help=f"image file, .npy 2-D array, or '{EXAMPLE_NAME}' for the shipped example")
    p.add_argument("--grid", default="3x3", help="subframe grid ROWSxCOLS (default: 3x3)")
    p.add_argument("--fom", default="digital", choices=FOM_KINDS,
                   help="figure of merit: digital (paper's digital simulation) or lab (filtered "
                        "video signal rating) (default: digital)")
    p.add_argument("--rule", default="row-column", choices=RULES,
                   help="site choice: min (lab) or row-column (digital simulation) "
                        "(default: row-column)")
    p.add_argument("--lab-param", action="append", default=[], metavar="KEY=VALUE",
                   help="override a lab-rating parameter (repeatable), e.g. a=2 or "
                        "pixel_clock_hz=200e3")
    p.set_defaults(func=run)


def parse_grid(text: str) -> tuple[int, int]:
    """'3x3' -> (3, 3); anything else is a UsageError."""
    m = _GRID_RE.match(text)
    if m is None:
        raise UsageError(f"--grid {text!r}: expected ROWSxCOLS, e.g. 3x3")
    rows, cols = int(m.group(1)), int(m.group(2))
    if rows < 1 or cols < 1:
        raise UsageError(f"--grid {text!r}: rows and columns must be at least 1")
    return rows, cols


def load_image(spec: str) -> npt.NDArray[np.float64]:
    """The image named by `spec` as a 2-D float array; UsageError if it cannot be read."""
    path = example_path() if spec == EXAMPLE_NAME else Path(spec)
    if not path.exists():
        raise UsageError(f"{spec}: no such file")
    if not path.is_file():
        raise UsageError(f"{spec}: not a file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UsageError(f"{spec}: cannot read ({exc.strerror or exc})") from None
    if not data:
        raise UsageError(f"{spec}: empty file, not an image")
    if path.suffix.lower() == ".npy":
        arr = _load_npy(path, spec)
    else:
        import cv2  # only here: the core and the rest of the CLI do not need it

        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # the refusal below says it once
        try:
            img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8),
                               cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
        except cv2.error:
            img = None
        if img is None:
            raise UsageError(f"{spec}: not an image OpenCV can read")
        arr = np.asarray(img)
    if arr.ndim != 2:
        raise UsageError(f"{spec}: expected a 2-D gray image, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise UsageError(f"{spec}: expected real numbers, got {arr.dtype}")
    values = arr.astype(np.float64)
    if not np.all(np.isfinite(values)):
        raise UsageError(f"{spec}: holds NaN or infinite values")
    return values


def _load_npy(path: Path, spec: str) -> npt.NDArray[Any]:
    try:
        arr: npt.NDArray[Any] = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise UsageError(f"{spec}: not a readable .npy array ({exc})") from None
    return arr


def split_grid(image: npt.NDArray[np.float64], grid: tuple[int, int]) -> npt.NDArray[np.float64]:
    """(H, W) -> (rows, cols, H // rows, W // cols), cropping the remainder evenly from both sides."""
    rows, cols = grid
    h, w = image.shape
    if h < rows or w < cols:
        raise UsageError(f"image of {h} x {w} samples is smaller than the {rows} x {cols} grid")
    sh, sw = h // rows, w // cols
    top, left = (h - rows * sh) // 2, (w - cols * sw) // 2
    crop = image[top:top + rows * sh, left:left + cols * sw]
    return crop.reshape(rows, sh, cols, sw).transpose(0, 2, 1, 3)


def score(image: npt.NDArray[np.float64], grid: tuple[int, int], fom_kind: str, rule: str,
          lab_params: LabRatingParams | None = None) -> dict[str, Any]:
    """The JSON-ready result of scoring one image."""
    subframes = split_grid(image, grid)
    if fom_kind == "digital":
        fom = digital_foms(subframes, normalized=True)
    elif fom_kind == "lab":
        fom = lab_ratings(subframes, lab_params or LabRatingParams())
    else:
        raise UsageError(f"--fom {fom_kind!r}: expected one of {', '.join(FOM_KINDS)}")
    row, col = choose(fom, rule)
    return {
        "grid": [grid[0], grid[1]],
        "fom": [[float(x) if math.isfinite(x) else None for x in line] for line in fom.tolist()],
        "choice": [row, col],
        "fom_kind": fom_kind,
        "rule": rule,
    }


def run(args: argparse.Namespace) -> int:
    grid = parse_grid(args.grid)
    lab_params = LabRatingParams()
    if args.lab_param:
        try:
            lab_params = with_overrides(lab_params, args.lab_param)
        except ParamError as exc:
            raise UsageError(f"--lab-param {exc}") from None
    image = load_image(args.image)
    result = score(image, grid, args.fom, args.rule, lab_params)
    print(json.dumps(result, allow_nan=False))
    return 0
