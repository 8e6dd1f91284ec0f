"""The simulated camera: gimbal, total and scanned fields of view, rendering, sensor and raster.

The names are loaded from their modules on first use (PEP 562): a program that only needs the
camera's parameters (a scenario's `[camera]`, read by `avgs sil` before it starts anything) does
not import the renderer and OpenCV with them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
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

_WHERE = {
    "CameraParams": "params",
    "GimbalCommand": "gimbal",
    "GimbalParams": "params",
    "GimbalState": "gimbal",
    "MOUNT_NEUTRAL_Q": "gimbal",
    "RadianceMap": "radiance_map",
    "RenderInfo": "render",
    "ScanPlacement": "fov",
    "ScanRefused": "fov",
    "camera_attitude": "gimbal",
    "camera_in_body_q": "gimbal",
    "ground_points": "render",
    "mosaic_to_subframes": "render",
    "place_scan": "fov",
    "raster_indices": "raster",
    "raster_length": "raster",
    "raster_signal": "raster",
    "raster_times_s": "raster",
    "render_mosaic": "render",
    "render_scan": "render",
    "sample_tan_axes": "fov",
    "step_gimbal": "gimbal",
    "subframes_from_raster": "raster",
    "subframes_to_mosaic": "render",
    "take_scan": "render",
    "tfv_half_tan": "fov",
}
"""The module of each name."""


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])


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
