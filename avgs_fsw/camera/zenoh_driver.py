"""The Zenoh camera driver: scans asked for and answered over Zenoh (the simulated camera).

`scan()` sends the encoded request as the payload of a query on
`avgs/<vehicle>/camera/scan` and waits for the reply up to the timeout. A
request reaching outside the field of view is sent as it is: the device
clips it (and flags the frame as adjusted) or answers with an error. A
reply is used only if it decodes and answers this very request: same request
id and request time, the raster asked for, the placement asked for (or one
flagged as adjusted that lies inside the field of view), the described sample
type, finite samples and a frame counter that moved forward. Anything else is
refused, counted by reason in `counters` and logged; `scan()` then returns None.
The layouts are in docs/icd-zenoh.md.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

import numpy as np
import zenoh

from avgs_fsw.camera.driver import (
    CameraError,
    CameraInfo,
    CameraUnavailableError,
    DriverCounters,
    DriverSpecError,
    FrameError,
    ScanRequestError,
    check_request,
)
from avgs_fsw.camera.wire import decode, decode_info, encode_request
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.params import param

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
_FORBIDDEN_IN_ID = set("/*$#?\\ ")


@dataclass(frozen=True, slots=True)
class CameraKeys:
    """The key expressions of one vehicle's camera."""

    scan: str
    frames: str
    info: str


def camera_keys(vehicle: str) -> CameraKeys:
    """Key expressions `avgs/<vehicle>/camera/{scan,frames,info}`; DriverSpecError on a bad id."""
    if not vehicle or _FORBIDDEN_IN_ID & set(vehicle):
        raise DriverSpecError(f"vehicle id {vehicle!r}: must be non-empty, without / * $ # ? \\ or spaces")
    base = f"avgs/{vehicle}/camera"
    return CameraKeys(scan=f"{base}/scan", frames=f"{base}/frames", info=f"{base}/info")


def zenoh_config(*, mode: str = "peer", connect: Sequence[str] = (), listen: Sequence[str] = (),
                 scouting: bool = False, shm: bool = False, config_file: str = "") -> zenoh.Config:
    """A Zenoh session config: peer mode, explicit endpoints, multicast scouting and shm off by default.

    With `config_file` (JSON5) the file is read first and these settings are
    applied over it; empty endpoint lists then leave the file's lists alone.
    """
    try:
        cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
        cfg.insert_json5("transport/shared_memory/enabled", json.dumps(shm))
        if connect or not config_file:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen or not config_file:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        # a restarted peer is found again within about a second
        cfg.insert_json5("connect/retry", "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}")
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise DriverSpecError(f"zenoh config: {exc}") from None
    return cfg


@dataclass(frozen=True, slots=True)
class ZenohCameraOptions:
    """Options of the Zenoh camera driver."""

    endpoint: tuple[str, ...] = param((DEFAULT_ENDPOINT,),
                                      doc="Zenoh endpoints to connect to (where the camera server listens)")
    listen: tuple[str, ...] = param((), doc="endpoints to listen on too (empty: none)")
    vehicle: str = param("lander1", doc="vehicle id: the keys are avgs/<vehicle>/camera/...")
    mode: str = param("peer", choices=("peer", "client"), doc="Zenoh session mode")
    scouting: bool = param(False, doc="multicast scouting (off: only the given endpoints)")
    shm: bool = param(False, doc="shared-memory transport between processes of one host "
                                 "(faster; leaves /dev/shm/*.zenoh files behind)")
    config: str = param("", doc="Zenoh JSON5 config file read first; these options override it")
    open_timeout_s: float = param(5.0, unit="s", min=0.0, max=3600.0,
                                  doc="how long open() waits for the camera server's description")


class ZenohCameraDriver:
    """Scans over Zenoh queries from a camera server (the simulator's, or a camera's own)."""

    Options = ZenohCameraOptions

    def __init__(self, options: ZenohCameraOptions | None = None) -> None:
        self.options = options or ZenohCameraOptions()
        self.keys = camera_keys(self.options.vehicle)
        self.counters = DriverCounters()
        self._session: zenoh.Session | None = None
        self._info: CameraInfo | None = None
        self._stream_id: int | None = None
        self._last_counter: int | None = None

    # -- lifecycle -------------------------------------------------------------------------

    def open(self) -> None:
        """Open the Zenoh session and wait for the server's description on `.../camera/info`."""
        if self._session is not None:
            return
        o = self.options
        cfg = zenoh_config(mode=o.mode, connect=o.endpoint, listen=o.listen, scouting=o.scouting,
                           shm=o.shm, config_file=o.config)
        try:
            session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise CameraUnavailableError(f"zenoh camera: cannot open a session on {list(o.endpoint)}: {exc}") from None
        try:
            info = self._fetch_info(session, o.open_timeout_s)
        except BaseException:
            session.close()
            raise
        self._session, self._info = session, info
        self._stream_id = self._last_counter = None
        log.info("zenoh camera %s open: %s", self.keys.scan, info.model)

    def _fetch_info(self, session: zenoh.Session, wait_s: float) -> CameraInfo:
        deadline = time.monotonic() + wait_s
        while True:
            remaining = deadline - time.monotonic()
            for reply in session.get(self.keys.info, timeout=max(min(remaining, 0.5), 0.05)):
                if reply.ok is not None:
                    try:
                        return decode_info(reply.ok.payload.to_bytes())
                    except FrameError as exc:
                        raise CameraUnavailableError(f"zenoh camera: the server on {self.keys.info} "
                                                     f"sent an unusable description: {exc}") from None
            if time.monotonic() >= deadline:
                raise CameraUnavailableError(
                    f"zenoh camera: no camera server answered on {self.keys.info} via "
                    f"{', '.join(self.options.endpoint) or 'scouting'} within {wait_s:g} s")
            time.sleep(0.05)

    def close(self) -> None:
        """Close the session; idempotent."""
        session, self._session = self._session, None
        if session is not None:
            try:
                session.close()
            except zenoh.ZError as exc:
                log.warning("zenoh camera: closing the session: %s", exc)

    def __enter__(self) -> ZenohCameraDriver:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def describe(self) -> CameraInfo:
        """The description the server gave when the driver was opened."""
        if self._session is None or self._info is None:
            raise CameraError("zenoh camera: describe() before open()")
        return self._info

    @property
    def rejected_frames(self) -> int:
        """How many frames were refused since the driver was made."""
        return self.counters.rejected_frames

    # -- scanning --------------------------------------------------------------------------

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        """Ask the server for one scan; None on timeout, no server, an error reply or a refused frame."""
        session = self._session
        if session is None or self._info is None:
            raise CameraError("zenoh camera: scan() before open() or after close()")
        check_request(self._info, request, within_fov=False)  # the field of view is the device's call
        payload = encode_request(request)
        got_reply = False
        try:
            replies = session.get(self.keys.scan, payload=payload, timeout=max(timeout_s, 0.001),
                                  consolidation=zenoh.ConsolidationMode.NONE)
            for reply in replies:
                got_reply = True
                if reply.ok is None:
                    text = _err_text(reply)
                    if text == "Timeout":
                        break
                    self._refuse("error_reply", f"server answered request {request.request_id} "
                                                f"with an error: {text}")
                    continue
                scan = self._accept(reply.ok.payload.to_bytes(), request)
                if scan is not None:
                    self.counters.scans += 1
                    return scan
        except zenoh.ZError as exc:
            log.warning("zenoh camera: query %d failed: %s", request.request_id, exc)
        self.counters.timeouts += 1
        if not got_reply:
            log.warning("zenoh camera: no answer to scan request %d on %s", request.request_id, self.keys.scan)
        else:
            log.warning("zenoh camera: no usable frame for scan request %d within %.3g s",
                        request.request_id, timeout_s)
        return None

    def _refuse(self, reason: str, message: str) -> None:
        self.counters.reject(reason, message)
        log.warning("zenoh camera: refused frame (%s): %s", reason, message)

    def _accept(self, data: bytes, request: ScanRequest) -> Scan | None:
        """The scan in `data` if it answers `request` and checks; None (counted, logged) otherwise."""
        assert self._info is not None
        try:
            header, scan = decode(data)
        except FrameError as exc:
            self._refuse(exc.reason, str(exc))
            return None
        rid = request.request_id
        if header.request_id != rid or header.t_request_us != request.t_request_us:
            self._refuse("request_id", f"frame answers request {header.request_id} "
                                       f"(t {header.t_request_us} us), not {rid} (t {request.t_request_us} us)")
            return None
        if header.grid != request.grid or header.samples != request.samples:
            self._refuse("geometry", f"frame for request {rid} has grid {header.grid} of {header.samples} "
                                     f"samples, asked for {request.grid} of {request.samples}")
            return None
        same_place = (_close(header.center_tan[0], request.center_tan[0])
                      and _close(header.center_tan[1], request.center_tan[1])
                      and _close(header.half_width_tan, request.half_width_tan))
        if not same_place:
            if not header.placement_adjusted:
                self._refuse("geometry", f"frame for request {rid} was taken at centre {header.center_tan} "
                                         f"half-width {header.half_width_tan}, asked for {request.center_tan} "
                                         f"{request.half_width_tan}, and is not flagged as adjusted")
                return None
            try:
                check_request(self._info, scan.request)
            except ScanRequestError as exc:
                self._refuse("geometry", f"adjusted placement of request {rid} is unusable: {exc}")
                return None
            log.info("zenoh camera: request %d scanned at centre %s half-width %.6g (adjusted by the device)",
                     rid, header.center_tan, header.half_width_tan)
        if header.sample_type != self._info.sample_type:
            self._refuse("sample_type", f"frame for request {rid} carries {header.sample_type.value} samples, "
                                        f"the camera described {self._info.sample_type.value}")
            return None
        if header.sample_type.dtype.kind == "f" and not bool(np.isfinite(scan.subframes).all()):
            self._refuse("samples", f"frame for request {rid} holds non-finite samples")
            return None
        if self._stream_id is not None and header.stream_id == self._stream_id:
            assert self._last_counter is not None
            if header.frame_counter <= self._last_counter:
                self._refuse("frame_counter", f"frame counter {header.frame_counter} of request {rid} "
                                              f"did not move past {self._last_counter}")
                return None
        elif self._stream_id is not None:
            log.info("zenoh camera: new frame stream %d (was %d): the server restarted",
                     header.stream_id, self._stream_id)
        self._stream_id, self._last_counter = header.stream_id, header.frame_counter
        return scan


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _err_text(reply: zenoh.Reply) -> str:
    err = reply.err
    if err is None:
        return "unknown error"
    try:
        return err.payload.to_string()
    except ValueError:
        return repr(err.payload.to_bytes()[:80])
