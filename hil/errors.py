"""The harness's error family."""

from avgs_fsw.errors import AvgsError


class HilError(AvgsError):
    """Base of every error the harness raises on purpose."""


class UsageError(HilError, ValueError):
    """A command-line argument or file given by the user cannot be used."""
