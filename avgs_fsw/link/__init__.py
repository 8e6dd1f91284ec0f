"""The flight software's MAVLink link: the wire and `FswLink` (`mavlink`), signing (`signing`), typed messages (`messages`).

Ground stations are served by `services` (parameters, command answers, ping,
FTP) over the tables of `param_table`; `modes` is the HEARTBEAT mode encoding.

`LinkError` is the family of every error the link raises; it lives here so
that each module of the package can raise it without importing another.
"""

from __future__ import annotations

from avgs_fsw.errors import AvgsError


class LinkError(AvgsError):
    """A MAVLink link cannot be opened or used."""


__all__ = ["LinkError"]
