"""The simulator's MAVLink side: the vehicle endpoint, the router to a ground station, the telemetry log."""

from avgs_fsw.link.mavlink import TlogWriter
from sim_bridge.link.mavlink_vehicle import (
    DEFAULT_GCS_URL,
    FswCommands,
    VehicleLink,
    VehicleLinkParams,
)

__all__ = ["DEFAULT_GCS_URL", "FswCommands", "TlogWriter", "VehicleLink", "VehicleLinkParams"]
