"""The simulator's error family."""

from avgs_fsw.errors import AvgsError


class SimError(AvgsError):
    """Base of every error the simulator raises on purpose."""


class SurfaceError(SimError, ValueError):
    """A surface cannot be built or read (unknown preset, bad DEM, bad parameter)."""
