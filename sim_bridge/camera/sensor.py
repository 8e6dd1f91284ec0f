"""What the optics and the photodetector do to the image: Gaussian blur, gain, photon and electronic noise.

The signal is in units of full scale (FS). A sample at signal s carries
s * full_scale_photoelectrons photoelectrons, so its photon (shot) noise has
standard deviation sqrt(s / full_scale_photoelectrons) FS; the electronic noise
adds an independent `electronic_noise_fs`. In the Gaussian model both are
drawn as one normal deviate of the combined variance.

Normal deviates come from the seeded Generator as 16-bit uniform integers
mapped through a table of the normal quantiles at (k + 0.5) / 65536: bit-for-bit
the same on every platform, about five times faster than `standard_normal`,
with tails cut at 4.3 standard deviations (probability 1.5e-5), which a
sensor-noise model can afford.
"""

from __future__ import annotations

import functools
import math
import sys

import cv2
import numpy as np
import numpy.typing as npt

from sim_bridge.camera.params import CameraParams
from sim_bridge.camera.workspace import Workspace

F32 = npt.NDArray[np.float32]

# Acklam's rational approximation of the inverse normal CDF (relative error 1.15e-9): centre and lower tail
_ACKLAM_A = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02, 1.383577518672690e+02,
             -3.066479806614716e+01, 2.506628277459239e+00)
_ACKLAM_B = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, 6.680131188771972e+01,
             -1.328068155288572e+01)
_ACKLAM_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00, -2.549732539343734e+00,
             4.374664141464968e+00, 2.938163982698783e+00)
_ACKLAM_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00)
_ACKLAM_TAIL = 0.02425


def _poly(coeffs: tuple[float, ...], x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    out = np.full_like(x, coeffs[0])
    for c in coeffs[1:]:
        out = out * x + c
    return out


@functools.cache
def normal_table() -> F32:
    """The inverse normal CDF at the 65536 bin centres (k + 0.5) / 65536, as float32.

    Acklam's approximation refined by one Halley step on `math.erf` (near the centre, where
    erfc would cancel against one half) or `math.erfc` (in the tail): within 1e-15 relative of
    `scipy.special.ndtri` in float64, and the same float32 numbers (a test compares all of
    them); about 15 ms, where importing scipy.special cost the simulator's start 0.3-0.4 s.
    The upper half is the lower half mirrored (the bin centres are symmetric about 1/2).
    """
    p = (np.arange(32768, dtype=np.float64) + 0.5) / 65536.0  # the lower half, exact
    x = np.empty_like(p)
    tail = p < _ACKLAM_TAIL
    q = np.sqrt(-2.0 * np.log(p[tail]))
    x[tail] = _poly(_ACKLAM_C, q) / (_poly(_ACKLAM_D, q) * q + 1.0)
    q = p[~tail] - 0.5
    r = q * q
    x[~tail] = _poly(_ACKLAM_A, r) * q / (_poly(_ACKLAM_B, r) * r + 1.0)
    root2 = math.sqrt(2.0)
    err = np.array([0.5 * math.erf(v / root2) - (h - 0.5) if v > -1.0 else 0.5 * math.erfc(-v / root2) - h
                    for v, h in zip(x.tolist(), p.tolist(), strict=True)])  # Phi(x) - p; h - 0.5 is exact
    u = err * math.sqrt(2.0 * math.pi) * np.exp(0.5 * x * x)
    x = x - u / (1.0 + 0.5 * x * u)
    table: F32 = np.concatenate([x, -x[::-1]]).astype(np.float32)
    table.setflags(write=False)
    return table


_LITTLE_ENDIAN = sys.byteorder == "little"


@functools.lru_cache(maxsize=8)
def zeros(shape: tuple[int, ...]) -> F32:
    """A read-only float32 array of zeros of `shape`, kept for reuse."""
    z = np.zeros(shape, np.float32)
    z.setflags(write=False)
    return z


def uniform_u16(rng: np.random.Generator, shape: tuple[int, ...]) -> npt.NDArray[np.uint16]:
    """`rng.integers(0, 65536, size=shape, dtype=np.uint16)`: the same numbers, the generator left the same.

    Generator.integers takes full-range 16-bit numbers as the 16-bit quarters (low
    first) of the bit generator's 64-bit outputs, one 32-bit half at a time, keeping
    an unused half for the next call. For PCG64 with no half kept and a multiple of
    four numbers they are read from `random_raw` at once instead, about twice as fast.
    """
    n = math.prod(shape)
    bg = rng.bit_generator
    if n > 0 and n % 4 == 0 and _LITTLE_ENDIAN and type(bg) is np.random.PCG64:
        if not bg.state["has_uint32"]:
            raw = bg.random_raw(n // 4)
            state = bg.state
            state["uinteger"] = int(raw[-1]) >> 32  # the half integers() fetched last, then used
            bg.state = state
            return raw.view(np.uint16).reshape(shape)
    return rng.integers(0, 65536, size=shape, dtype=np.uint16)


def normal_deviates(rng: np.random.Generator, shape: tuple[int, ...], out: F32 | None = None) -> F32:
    """Standard normal deviates (float32) of the given shape, drawn from `rng` by table lookup."""
    k = uniform_u16(rng, shape)
    # Every 16-bit index is in the table, so "clip" changes nothing but skips the bounds checks.
    return np.take(normal_table(), k, out=out, mode="clip")


def psf_margin(params: CameraParams, sigma_samples: float | None = None) -> int:
    """Samples to render beyond the scan edge so that the blur there sees real scene.

    `sigma_samples`: the raster's blur (default `psf_sigma_samples`)."""
    sigma = params.psf_sigma_samples if sigma_samples is None else sigma_samples
    return math.ceil(3.0 * sigma) if sigma > 0.0 else 0


def blur_sigma_samples(params: CameraParams, pitch_tan: float, zoom: float = 1.0) -> float:
    """A raster's blur in its own sample pitches: the video chain's `psf_sigma_samples`, or the
    dissecting aperture's angular blur (`aperture_sigma_mrad` / zoom) over the pitch if larger.

    The larger of the two, not their quadrature sum: the 0.7-pitch figure stands for the whole
    camera at the nominal scan (its pitch, 1.2 mrad, is four times the aperture's 0.3 mrad), so
    nominal scans are blurred as before; a finer raster is held at the aperture's angle.
    """
    ap = params.aperture_sigma_mrad * 1e-3 / zoom
    if not pitch_tan > 0.0 or ap <= params.psf_sigma_samples * pitch_tan:
        return params.psf_sigma_samples
    return ap / pitch_tan


def apply_psf(image: F32, sigma_samples: float, out: F32 | None = None,
              sigma_y_samples: float | None = None) -> F32:
    """The image blurred by a Gaussian point-spread function of `sigma_samples` (edges reflected).

    `sigma_y_samples`: a different standard deviation down the lines (default: the same)."""
    sigma_y = sigma_samples if sigma_y_samples is None else sigma_y_samples
    if sigma_samples <= 0.0 and sigma_y <= 0.0:
        return image
    res = cv2.GaussianBlur(image, (0, 0), dst=out, sigmaX=sigma_samples, sigmaY=sigma_y,
                           borderType=cv2.BORDER_REFLECT)
    return np.asarray(res, dtype=np.float32)


def apply_sensor(radiance: F32, params: CameraParams, rng: np.random.Generator, *,
                 out: F32 | None = None, ws: Workspace | None = None) -> F32:
    """Detector output (FS) for an image of scene radiance: gain, offset, noise, saturation.

    The result goes to `out` (or a new array); `ws` supplies scratch memory.
    """
    signal = np.multiply(radiance, np.float32(params.gain), out=out, dtype=np.float32)
    if params.dark_level_fs:
        signal += np.float32(params.dark_level_fs)
    n_fs = params.full_scale_photoelectrons
    e = params.electronic_noise_fs
    shape = signal.shape
    scratch = ws.array("sensor_a", shape) if ws is not None else np.empty(shape, np.float32)
    if params.shot_noise == "poisson":
        electrons = rng.poisson(np.maximum(signal, 0.0).astype(np.float64) * n_fs)
        np.divide(electrons, n_fs, out=signal, casting="same_kind")
        if e > 0.0:
            noise = normal_deviates(rng, shape, out=scratch)
            noise *= np.float32(e)
            signal += noise
    elif params.shot_noise == "gaussian":
        sd = np.maximum(signal, np.float32(0.0), out=scratch)
        sd *= np.float32(1.0 / n_fs)
        if e > 0.0:
            sd += np.float32(e * e)
        np.sqrt(sd, out=sd)
        noise = ws.array("sensor_b", shape) if ws is not None else np.empty(shape, np.float32)
        sd *= normal_deviates(rng, shape, out=noise)
        signal += sd
    elif e > 0.0:
        noise = normal_deviates(rng, shape, out=scratch)
        noise *= np.float32(e)
        signal += noise
    if params.saturate:
        np.clip(signal, 0.0, 1.0, out=signal)
    return signal


def draw_normals(params: CameraParams, rng: np.random.Generator, shape: tuple[int, ...],
                 out: F32 | None = None) -> F32 | None:
    """The standard normal deviates `detect` uses for an image of `shape`, drawn as `apply_sensor`
    draws them (None where it draws none; Poisson noise is not drawn here)."""
    if params.shot_noise == "gaussian" or (params.shot_noise == "off" and params.electronic_noise_fs > 0.0):
        return normal_deviates(rng, shape, out=out)
    return None


def detect(radiance: F32, params: CameraParams, z: F32 | None, signal: F32, scratch: F32, *,
           computed: bool = False) -> None:
    """`apply_sensor` without Poisson noise, into `signal`: gain, offset, Gaussian shot and electronic
    noise (`z`: the standard normal deviates from `draw_normals`) and saturation. `scratch` is an
    array of the image's shape. Each sample's numbers depend on that sample alone.

    `computed`: the float32 radiance comes out of arithmetic (so holds no signalling NaN), and a
    gain of 1 with no offset, which gives it back bit for bit, is not applied.
    """
    if computed and params.gain == 1.0 and not params.dark_level_fs and radiance.dtype == np.float32:
        level = radiance
    else:
        level = np.multiply(radiance, np.float32(params.gain), out=signal, dtype=np.float32)
        if params.dark_level_fs:
            level += np.float32(params.dark_level_fs)
    e = params.electronic_noise_fs
    if params.shot_noise == "gaussian" and z is not None:
        # np.maximum against an array of zeros (not the scalar 0, the same numbers four times slower)
        sd = np.maximum(level, zeros(level.shape), out=scratch)
        sd *= np.float32(1.0 / params.full_scale_photoelectrons)
        if e > 0.0:
            sd += np.float32(e * e)
        if sd.ndim == 2 and sd.flags.c_contiguous:
            cv2.sqrt(sd, dst=sd)  # the IEEE square root, as np.sqrt's, in less time
        else:
            np.sqrt(sd, out=sd)
        sd *= z
        np.add(level, sd, out=signal)
    elif e > 0.0 and z is not None:
        ez = np.multiply(z, np.float32(e), out=scratch)
        np.add(level, ez, out=signal)
    elif level is not signal:
        np.copyto(signal, level)
    if params.saturate:
        np.clip(signal, 0.0, 1.0, out=signal)
