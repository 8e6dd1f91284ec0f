"""Parameters of the simulated camera (optics, dissector scan, sensor) and of its gimbal.

Every field has a unit and limits (see `avgs_fsw.params`); `describe(CameraParams)`
lists them. Values are checked on construction as well as when read from a table.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from avgs_fsw.errors import ParamError
from avgs_fsw.params import info_of, param


def _check_fields(obj: Any) -> None:
    """Refuse out-of-range or disallowed values on direct construction, naming the key."""
    for f in dataclasses.fields(obj):
        info = info_of(f)
        value = getattr(obj, f.name)
        if info is None or value is None:
            continue
        if info.choices is not None and value not in info.choices:
            allowed = ", ".join(str(c) for c in info.choices)
            raise ParamError(f"{f.name}: {value!r} is not one of {allowed}")
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            unit = f" {info.unit}" if info.unit else ""
            if info.min is not None and v < info.min:
                raise ParamError(f"{f.name}: {v}{unit} is below the minimum {info.min}{unit}")
            if info.max is not None and v > info.max:
                raise ParamError(f"{f.name}: {v}{unit} is above the maximum {info.max}{unit}")


@dataclass(frozen=True, slots=True)
class CameraParams:
    """The camera: total field of view, scan electronics, optics and sensor noise."""

    tfv_full_deg: float = param(60.0, unit="deg", min=1.0, max=120.0,
                                doc="total field of view, full angle across (square) or diameter (circle)")
    tfv_shape: str = param("square", choices=("square", "circle"),
                           doc="shape of the total field of view on the photocathode")
    tfv_policy: str = param("clip", choices=("clip", "refuse"),
                            doc="a scan reaching outside the TFV is shrunk/moved inside it, or refused")
    max_scan_samples: int = param(1_000_000, min=1,
                                  doc="largest rows*cols*lines*elements a scan may ask for")
    pixel_clock_hz: float = param(100e3, unit="Hz", min=1.0,
                                  doc="dissector sample rate; 100 kHz puts a 3x3x100x100 scan near 0.9 s")
    line_retrace_s: float = param(20e-6, unit="s", min=0.0,
                                  doc="blanking between lines of a subframe in the raster signal")
    subframe_retrace_s: float = param(200e-6, unit="s", min=0.0,
                                      doc="blanking between subframes in the raster signal")
    psf_sigma_samples: float = param(0.7, unit="samples", min=0.0, max=10.0,
                                     doc="Gaussian blur of the video chain, standard deviation in sample "
                                         "pitches (0.7: MTF 0.42 at 30 kHz of a 100 kHz raster, 0.09 at "
                                         "Nyquist); the aperture's blur takes over where it is larger")
    aperture_sigma_mrad: float = param(0.3, unit="mrad", min=0.0, max=100.0,
                                       doc="the dissecting aperture's blur at zoom 1, standard deviation as "
                                           "an angle (a 25 um aperture on a 25 mm photocathode under a 60 deg "
                                           "field); divided by the zoom. A raster's blur is the larger of this "
                                           "and psf_sigma_samples of its pitch")
    zoom_max: float = param(10.0, unit="1", min=1.0, max=100.0,
                            doc="largest zoom setting (the paper's lab lens: 10 to 1); zoom z narrows the "
                                "total field of view and the aperture's angular blur by z")
    zoom_change_s: float = param(0.1, unit="s", min=0.0, max=10.0,
                                 doc="time the zoom servo takes for a change of setting, charged for every "
                                     "change between consecutive rasters and from the last raster back "
                                     "to the first (the next exposure starts where this one did)")
    raster_settle_s: float = param(1e-3, unit="s", min=0.0, max=1.0,
                                   doc="deflection to a new raster and settling, charged before every "
                                       "raster after the first")
    max_exposure_s: float = param(0.95, unit="s", min=1e-3, max=100.0,
                                  doc="longest exposure (all its rasters, retraces, settles and zoom "
                                      "changes at the pixel clock): the cycle's budget; longer is refused")
    max_rasters: int = param(8, min=1, max=64, doc="most rasters one exposure may hold")
    gain: float = param(1.0, unit="FS/radiance", min=0.0,
                        doc="signal (fraction of full scale) per unit scene radiance")
    dark_level_fs: float = param(0.0, unit="FS", min=0.0, max=1.0,
                                 doc="signal offset with no light")
    full_scale_photoelectrons: float = param(2000.0, unit="e-", min=1.0,
                                             doc="photoelectrons per sample at full scale (sets shot noise)")
    shot_noise: str = param("gaussian", choices=("gaussian", "poisson", "off"),
                            doc="photon noise model: Gaussian approximation, exact Poisson, or none")
    electronic_noise_fs: float = param(0.003, unit="FS", min=0.0, max=1.0,
                                       doc="standard deviation of the electronic (read) noise")
    saturate: bool = param(True, doc="clip the output to 0..1 of full scale")
    prefilter: bool = param(True, doc="average the ground under each sample (mip level by footprint)")
    trilinear: bool = param(True, doc="blend the two nearest pyramid levels (else the nearest one)")
    lod_bias: float = param(0.0, unit="levels", min=-4.0, max=4.0,
                            doc="added to the pyramid level chosen from the footprint")
    refine_iterations: int = param(2, min=0, max=8,
                                   doc="fixed-point iterations of the ray-height intersection")
    outside: str = param("mirror", choices=("mirror", "constant"),
                         doc="beyond the surface grid: the terrain mirrored at the edge (the world goes "
                             "on), or outside_radiance (a black void is the smoothest site there is)")
    outside_radiance: float = param(0.0, unit="radiance", min=0.0,
                                    doc="what a ray sees off the surface grid or above the horizon")

    def __post_init__(self) -> None:
        _check_fields(self)


@dataclass(frozen=True, slots=True)
class GimbalParams:
    """A pitch/yaw gimbal between the body and the camera, rate limited, or locked."""

    locked: bool = param(False, doc="camera fixed to the body at the mount attitude; commands ignored")
    max_rate_dps: float = param(60.0, unit="deg/s", min=0.0, doc="slew rate limit of each axis")
    pitch_min_deg: float = param(-90.0, unit="deg", min=-180.0, max=180.0,
                                 doc="lowest pitch (negative: boresight swings aft of nadir)")
    pitch_max_deg: float = param(90.0, unit="deg", min=-180.0, max=180.0,
                                 doc="highest pitch (90: looking forward, level)")
    yaw_min_deg: float = param(-180.0, unit="deg", min=-180.0, max=180.0, doc="lowest yaw")
    yaw_max_deg: float = param(180.0, unit="deg", min=-180.0, max=180.0,
                               doc="highest yaw (no wrap-around: the gimbal slews the long way back)")
    mount_roll_deg: float = param(0.0, unit="deg", min=-180.0, max=180.0,
                                  doc="fixed mount rotation body -> gimbal base (roll)")
    mount_pitch_deg: float = param(0.0, unit="deg", min=-90.0, max=90.0,
                                   doc="fixed mount rotation body -> gimbal base (pitch)")
    mount_yaw_deg: float = param(0.0, unit="deg", min=-180.0, max=180.0,
                                 doc="fixed mount rotation body -> gimbal base (yaw)")

    def __post_init__(self) -> None:
        _check_fields(self)
        if self.pitch_min_deg > self.pitch_max_deg:
            raise ParamError(f"pitch_min_deg: {self.pitch_min_deg} is above pitch_max_deg {self.pitch_max_deg}")
        if self.yaw_min_deg > self.yaw_max_deg:
            raise ParamError(f"yaw_min_deg: {self.yaw_min_deg} is above yaw_max_deg {self.yaw_max_deg}")
        if not (self.pitch_min_deg <= 0.0 <= self.pitch_max_deg and self.yaw_min_deg <= 0.0 <= self.yaw_max_deg):
            raise ParamError("gimbal limits must include the neutral position (0, 0)")
