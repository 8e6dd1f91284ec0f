"""Cutting a scan out of an ordinary image, for drivers that see the scene as a picture.

The image is the camera's focal plane seen through a pinhole: the boresight
at the image centre, square pixels, `focal_px` pixels per unit of tangent.
Pixel column x (0 at the left edge of the first pixel) sits at
u = (x - W/2) / focal_px, row y at v = (y - H/2) / focal_px, so image right
is +u and image down is +v (the camera frame's x and y). A request's square
[cu - hw, cu + hw] x [cv - hw, cv + hw] becomes a pixel rectangle, rounded
to whole pixels, that is resampled (area averaging when shrinking, bilinear
when enlarging) to the scan's mosaic of rows*lines by cols*elements samples
and split into its subframes; each subframe covers exactly its share of the square.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from avgs_fsw.camera.driver import CameraUnavailableError, SampleType, ScanRequestError
from avgs_fsw.core.scan import ScanRequest

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".webp", ".npy")

FloatImage = npt.NDArray[np.float32]


def focal_px(width_px: int, fov_x_rad: float) -> float:
    """Pixels per unit tangent for an image `width_px` wide spanning `fov_x_rad` horizontally."""
    return (width_px / 2.0) / math.tan(fov_x_rad / 2.0)


def tfv_half_tan(shape: tuple[int, ...], f_px: float) -> tuple[float, float]:
    """Half-widths (u, v) in tangent of the field an image of `shape` (H, W, ...) covers."""
    h, w = shape[0], shape[1]
    return (w / 2.0) / f_px, (h / 2.0) / f_px


def to_gray_float(image: npt.NDArray[np.generic]) -> FloatImage:
    """A 2-D float32 image in 0..1 of full scale from a gray, BGR or BGRA image of u8, u16 or float."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        img = cv2.cvtColor(img, code)
    if img.ndim != 2:
        raise ValueError(f"image of shape {img.shape} is neither gray nor colour")
    if img.dtype == np.uint8:
        return (img.astype(np.float32) / 255.0).astype(np.float32)
    if img.dtype == np.uint16:
        return (img.astype(np.float32) / 65535.0).astype(np.float32)
    return np.ascontiguousarray(img, dtype=np.float32)


def load_image(path: Path) -> FloatImage:
    """An image file (anything OpenCV reads, or a 2-D .npy array) as gray float32 in 0..1."""
    if path.suffix.lower() == ".npy":
        arr = np.load(path, allow_pickle=False)
    else:
        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise CameraUnavailableError(f"{path}: not an image OpenCV can read")
    try:
        return to_gray_float(arr)
    except ValueError as exc:
        raise CameraUnavailableError(f"{path}: {exc}") from None


def cut_scan(image: FloatImage, request: ScanRequest, f_px: float) -> FloatImage:
    """The request's subframes (rows, cols, lines, elements) cut from `image` (2-D float32)."""
    h, w = image.shape
    rows, cols = request.grid
    lines, elements = request.samples
    cu, cv = request.center_tan
    hw = request.half_width_tan
    x0, x1 = w / 2.0 + (cu - hw) * f_px, w / 2.0 + (cu + hw) * f_px
    y0, y1 = h / 2.0 + (cv - hw) * f_px, h / 2.0 + (cv + hw) * f_px
    ix0, ix1 = max(0, round(x0)), min(w, round(x1))
    iy0, iy1 = max(0, round(y0)), min(h, round(y1))
    if ix1 <= ix0 or iy1 <= iy0:
        raise ScanRequestError(f"scan request {request.request_id}: the square at {request.center_tan} "
                               f"half-width {hw:.6g} covers no pixel of the {w} x {h} image")
    crop = image[iy0:iy1, ix0:ix1]
    out_w, out_h = cols * elements, rows * lines
    shrink = crop.shape[1] >= out_w and crop.shape[0] >= out_h
    mosaic = cv2.resize(crop, (out_w, out_h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    mosaic = mosaic.reshape(rows, lines, cols, elements).transpose(0, 2, 1, 3)
    return np.ascontiguousarray(mosaic, dtype=np.float32)


def quantize(subframes: FloatImage, sample_type: SampleType) -> npt.NDArray[np.generic]:
    """Float samples (0..1 of full scale) in the device's sample type, rounded and clipped."""
    if sample_type is SampleType.F32:
        return np.clip(subframes, 0.0, 1.0).astype(np.float32)
    fs = sample_type.full_scale
    out: npt.NDArray[np.generic] = np.clip(np.rint(subframes * fs), 0.0, fs).astype(sample_type.dtype)
    return out
