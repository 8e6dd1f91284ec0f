"""The flight software's error family: one base, a few named kinds."""


class AvgsError(Exception):
    """Base of every error the flight software raises on purpose."""


class ParamError(AvgsError, ValueError):
    """A parameter is unknown, of the wrong type or outside its allowed range."""


class InputError(AvgsError, ValueError):
    """An input (image, array, frame) cannot be used; the message says why."""
