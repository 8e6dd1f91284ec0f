"""The flight-software program: configuration, link, camera and executive, wired once.

`run_fsw` is what `avgs fsw` calls. Configuration is one TOML file with the
tables `[guidance]`, `[executive]` and `[link]` (every key optional, checked
on load), plus `--set table.key=value` overrides from the command line.
"""

from __future__ import annotations

import logging
import signal
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgs_fsw.camera.registry import create_from_spec
from avgs_fsw.core.guidance import GuidanceParams
from avgs_fsw.errors import ParamError
from avgs_fsw.executive import Executive, ExecutiveParams, open_events
from avgs_fsw.link.mavlink import FswLink, FswLinkParams
from avgs_fsw.params import from_mapping, param, parse_overrides

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class FswConfig:
    """Everything the flight software is configured with."""

    guidance: GuidanceParams = param(GuidanceParams(), doc="the guidance step")
    executive: ExecutiveParams = param(ExecutiveParams(), doc="the rate group")
    link: FswLinkParams = param(FswLinkParams(), doc="MAVLink identities and rates")


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def load_config(path: Path | None = None, overrides: Iterable[str] = ()) -> FswConfig:
    """The configuration from a TOML file (or defaults) with `key=value` overrides, checked."""
    data: dict[str, Any] = {}
    where = "config"
    if path is not None:
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParamError(f"{path}: no such configuration file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ParamError(f"{path}: cannot read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParamError(f"{path}: not valid TOML: {exc}") from None
        where = str(path)
    data = _merge(data, parse_overrides(overrides))
    return from_mapping(FswConfig, data, where=where)


def run_fsw(mavlink_url: str, camera_spec: str, config: FswConfig,
            events_path: Path | None = None, signing_key: bytes | None = None,
            max_wall_s: float | None = None) -> int:
    """Open the link and the camera, run the executive until landed or stopped, close both."""
    # The camera first: the link's heartbeat tells the vehicle the flight software is ready.
    camera = create_from_spec(camera_spec)
    camera.open()
    try:
        link = FswLink(mavlink_url, params=config.link, signing_key=signing_key)
    except BaseException:
        camera.close()
        raise
    events = open_events(events_path)
    try:
        execu = Executive(link, camera, config.guidance, config.executive, events)

        def _stop(signum: int, frame: object) -> None:
            log.info("signal %d: stopping", signum)
            execu.stop()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        rc = execu.run(max_wall_s=max_wall_s)
        log.info("flight software stopped: %s", execu.summary())
        return rc
    finally:
        camera.close()
        link.close()
        if events is not None:
            events.close()
