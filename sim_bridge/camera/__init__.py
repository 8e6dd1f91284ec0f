"""The simulated camera: gimbal, total and scanned fields of view, rendering, sensor and raster."""

from sim_bridge.camera.fov import (
    ScanPlacement,
    ScanRefused,
    place_scan,
    sample_tan_axes,
    tfv_half_tan,
)
from sim_bridge.camera.gimbal import (
    MOUNT_NEUTRAL_Q,
    GimbalCommand,
    GimbalState,
    camera_attitude,
    camera_in_body_q,
    step_gimbal,
)
from sim_bridge.camera.params import CameraParams, GimbalParams
from sim_bridge.camera.radiance_map import RadianceMap
from sim_bridge.camera.raster import (
    raster_indices,
    raster_length,
    raster_signal,
    raster_times_s,
    subframes_from_raster,
)
from sim_bridge.camera.render import (
    RenderInfo,
    ground_points,
    mosaic_to_subframes,
    render_mosaic,
    render_scan,
    subframes_to_mosaic,
    take_scan,
)

__all__ = [
    "MOUNT_NEUTRAL_Q",
    "CameraParams",
    "GimbalCommand",
    "GimbalParams",
    "GimbalState",
    "RadianceMap",
    "RenderInfo",
    "ScanPlacement",
    "ScanRefused",
    "camera_attitude",
    "camera_in_body_q",
    "ground_points",
    "mosaic_to_subframes",
    "place_scan",
    "raster_indices",
    "raster_length",
    "raster_signal",
    "raster_times_s",
    "render_mosaic",
    "render_scan",
    "sample_tan_axes",
    "step_gimbal",
    "subframes_from_raster",
    "subframes_to_mosaic",
    "take_scan",
    "tfv_half_tan",
]
