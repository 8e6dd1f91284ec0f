"""The Zenoh camera driver: scans asked for and answered over Zenoh (the simulated camera).

`open()` asks `avgs/<vehicle>/camera/info` for the device description and pins
the camera session that gave it (its stream id and Zenoh session id); two
sessions answering is an error. It does not poll: the session opens at once
(with one endpoint; with several, once Zenoh has tried them all), the
endpoints are tried every `CONNECT_RETRY_MS` (no back-off: the server is
most often a program starting beside this one), and the description is
asked for as soon as Zenoh says a queryable matches the info key.

`scan()` sends the encoded request, with a fresh random nonce, as the
payload of a query on `avgs/<vehicle>/camera/scan` and reads every reply
until the query ends (at the latest at the timeout). A reply is used only
if it comes from the pinned session and answers this very query: the nonce,
request id and request time echoed, exposed at or after the request's time
and not absurdly later, the raster asked for, the placement asked for (or
one flagged as adjusted inside the field of view), the described sample
type, finite samples and pose, a frame counter that moved forward.
Everything else is refused, counted by reason in `counters` and logged, and
never stops a good reply from being used. A camera server that restarted
(the pinned session silent, one new session answering) is pinned again. The
layouts and checks are in docs/icd-zenoh.md.
"""

from __future__ import annotations

import json
import logging
import math
import secrets
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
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
from avgs_fsw.camera.wire import FrameHeader, decode, encode_request, max_frame_len, read_info
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.params import param

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
CONNECT_RETRY_MS = 50
"""How often a session tries again an endpoint it cannot reach: fixed, no back-off."""
INFO_RETRY_S = 0.05
"""How soon `open()` asks again when a queryable matched the info key but no description came."""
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
    """A Zenoh session config that keeps to the given endpoints: peer mode, no scouting, shm off by default.

    Multicast and gossip scouting are off unless `scouting` (gossip would
    connect the session to any peer a configured one knows of), and the
    session listens only on `listen`. With `config_file` (JSON5) the file is
    read first and these settings are applied over it; empty endpoint lists
    then leave the file's lists alone, but a file that sets no listen
    endpoints gets none (not Zenoh's implicit one on every interface).
    """
    try:
        cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(scouting))
        cfg.insert_json5("transport/shared_memory/enabled", json.dumps(shm))
        if connect or not config_file:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen or not config_file or (not scouting and _implicit_listen(cfg)):
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        # a peer starting (or restarted) is found within CONNECT_RETRY_MS of listening
        cfg.insert_json5("connect/retry", json.dumps({"period_init_ms": CONNECT_RETRY_MS,
                                                      "period_max_ms": CONNECT_RETRY_MS,
                                                      "period_increase_factor": 1}))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise DriverSpecError(f"zenoh config: {exc}") from None
    return cfg


def _implicit_listen(cfg: zenoh.Config) -> bool:
    """Whether the listen endpoints are still Zenoh's defaults (the file named none)."""
    return bool(cfg.get_json("listen/endpoints") == zenoh.Config().get_json("listen/endpoints"))


@dataclass(frozen=True, slots=True)
class CameraSession:
    """One run of a camera server: the stream id its frames carry and its Zenoh session id (when known)."""

    stream_id: int
    zid: str | None

    def __str__(self) -> str:
        return f"stream 0x{self.stream_id:08x}" + (f" (zenoh {self.zid})" if self.zid else "")

    def sent(self, stream_id: int, zid: str | None) -> bool:
        """Whether a frame of `stream_id` from Zenoh session `zid` comes from this camera session."""
        return stream_id == self.stream_id and (zid is None or self.zid is None or zid == self.zid)


@dataclass(frozen=True, slots=True)
class ZenohCameraOptions:
    """Options of the Zenoh camera driver."""

    endpoint: tuple[str, ...] = param((DEFAULT_ENDPOINT,),
                                      doc="Zenoh endpoints to connect to (where the camera server listens)")
    listen: tuple[str, ...] = param((), doc="endpoints to listen on too (empty: none)")
    vehicle: str = param("lander1", doc="vehicle id: the keys are avgs/<vehicle>/camera/...")
    mode: str = param("peer", choices=("peer", "client"), doc="Zenoh session mode")
    scouting: bool = param(False, doc="multicast and gossip scouting (off: only the given endpoints)")
    shm: bool = param(False, doc="shared-memory transport between processes of one host "
                                 "(faster; leaves /dev/shm/*.zenoh files behind)")
    config: str = param("", doc="Zenoh JSON5 config file read first (authentication, TLS, access "
                                "control); these options override it")
    open_timeout_s: float = param(5.0, unit="s", min=0.0, max=3600.0,
                                  doc="how long open() waits for the camera server's description")
    max_exposure_lag_s: float = param(10.0, unit="s", min=0.0, max=3600.0,
                                      doc="a frame exposed longer than this after its request's time is "
                                          "stale (lockstep exposes one cycle after the request, a few "
                                          "cycles when a request is asked again)")


@dataclass(frozen=True, slots=True)
class _Verdict:
    """What the checks made of one reply: refused (`reason`), or a frame and the session that sent it."""

    reason: str | None
    message: str
    from_pinned: bool
    header: FrameHeader | None = None
    scan: Scan | None = None
    source: CameraSession | None = None


class ZenohCameraDriver:
    """Scans over Zenoh queries from a camera server (the simulator's, or a camera's own)."""

    Options = ZenohCameraOptions

    def __init__(self, options: ZenohCameraOptions | None = None) -> None:
        self.options = options or ZenohCameraOptions()
        self.keys = camera_keys(self.options.vehicle)
        self.counters = DriverCounters()
        self.restarts = 0
        """How many times a restarted camera server was pinned again."""
        self._session: zenoh.Session | None = None
        self._info: CameraInfo | None = None
        self._pinned: CameraSession | None = None
        self._last_counter: int | None = None
        self.info_queries = 0
        """How many description queries were sent (open() sends one once a server matches; more on a retry)."""

    # -- lifecycle -------------------------------------------------------------------------

    def open(self) -> None:
        """Open the Zenoh session, wait for the server's description and pin its camera session."""
        if self._session is not None:
            return
        o = self.options
        cfg = zenoh_config(mode=o.mode, connect=o.endpoint, listen=o.listen, scouting=o.scouting,
                           shm=o.shm, config_file=o.config)
        try:
            if len(o.endpoint) == 1 and not o.scouting:
                # one server to find: open at once, connected or not, and wait below for its description.
                # (Several endpoints: Zenoh's open waits for them all, so that two servers answering the
                # first query are both heard.)
                cfg.insert_json5("open/return_conditions/connect_scouted", "false")
            session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise CameraUnavailableError(f"zenoh camera: cannot open a session on {list(o.endpoint)}: {exc}") from None
        try:
            info, pinned = self._fetch_info(session, o.open_timeout_s)
        except BaseException:
            session.close()
            raise
        self._session, self._info, self._pinned = session, info, pinned
        self._last_counter = None
        log.info("zenoh camera %s open: %s, %s", self.keys.scan, info.model, pinned)

    def _query_info(self, session: zenoh.Session, timeout_s: float
                    ) -> tuple[dict[CameraSession, CameraInfo], list[str]]:
        """Every description answered on the info key within `timeout_s`, by session; and the unusable ones."""
        answers: dict[CameraSession, CameraInfo] = {}
        problems: list[str] = []
        self.info_queries += 1
        for reply in session.get(self.keys.info, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE):
            zid = _replier_zid(reply)
            if reply.ok is None:
                if _err_text(reply) != "Timeout":
                    problems.append(f"zenoh {zid} answered with an error: {_err_text(reply)}")
                continue
            try:
                got = read_info(reply.ok.payload.to_bytes())
            except FrameError as exc:
                problems.append(f"zenoh {zid} sent an unusable description: {exc}")
                continue
            answers[CameraSession(got.stream_id, zid)] = got.info
        return answers, problems

    def _fetch_info(self, session: zenoh.Session, wait_s: float) -> tuple[CameraInfo, CameraSession]:
        """The one description answered on the info key within `wait_s`, asked for when a queryable matches it."""
        deadline = time.monotonic() + wait_s
        matched = threading.Event()

        def on_matching(status: zenoh.MatchingStatus) -> None:
            if status.matching:
                matched.set()

        try:
            querier = session.declare_querier(self.keys.info)
            listener = querier.declare_matching_listener(on_matching)
        except zenoh.ZError as exc:
            raise CameraUnavailableError(f"zenoh camera: cannot watch {self.keys.info}: {exc}") from None
        try:
            while True:
                if _matching(querier):
                    matched.set()
                heard = matched.wait(max(deadline - time.monotonic(), 0.0))
                matched.clear()
                remaining = deadline - time.monotonic()
                answers, problems = self._query_info(session, max(min(remaining, 0.5), 0.05))
                if problems:
                    raise CameraUnavailableError(f"zenoh camera: on {self.keys.info} {problems[0]}")
                if len(answers) > 1:
                    raise CameraUnavailableError(
                        f"zenoh camera: {len(answers)} camera sessions answered on {self.keys.info}: "
                        f"{', '.join(sorted(str(a) for a in answers))}; one camera server per vehicle")
                if answers:
                    ((pinned, info),) = answers.items()
                    return info, pinned
                if time.monotonic() >= deadline:
                    raise CameraUnavailableError(
                        f"zenoh camera: no camera server answered on {self.keys.info} via "
                        f"{', '.join(self.options.endpoint) or 'scouting'} within {wait_s:g} s")
                if heard:  # a queryable matched and gave no description: ask again shortly, or on a change
                    matched.wait(min(INFO_RETRY_S, max(deadline - time.monotonic(), 0.0)))
        finally:
            for entity in (listener, querier):
                try:
                    entity.undeclare()
                except zenoh.ZError as exc:
                    log.debug("zenoh camera: undeclaring the info watch: %s", exc)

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
    def stream_id(self) -> int | None:
        """The stream id of the pinned camera session (None before open())."""
        return None if self._pinned is None else self._pinned.stream_id

    @property
    def camera_session(self) -> CameraSession | None:
        """The camera session frames are taken from (None before open())."""
        return self._pinned

    @property
    def rejected_frames(self) -> int:
        """How many frames were refused since the driver was made."""
        return self.counters.rejected_frames

    # -- scanning --------------------------------------------------------------------------

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        """Ask for one scan; None on timeout, no server, error replies or refused frames only.

        Every reply of the query is read; the frame used is the first that
        passes every check and comes from the pinned camera session.
        """
        session = self._session
        if session is None or self._info is None or self._pinned is None:
            raise CameraError("zenoh camera: scan() before open() or after close()")
        check_request(self._info, request, within_fov=False)  # the field of view is the device's call
        rid = request.request_id
        nonce = secrets.randbits(64)
        payload = encode_request(request, nonce=nonce)
        limit = max_frame_len(request, self._info.sample_type)
        deadline = time.monotonic() + timeout_s
        chosen: Scan | None = None
        heard_pinned = got_reply = False
        strangers: list[_Verdict] = []
        try:
            replies = session.get(self.keys.scan, payload=payload, timeout=max(timeout_s, 0.001),
                                  consolidation=zenoh.ConsolidationMode.NONE)
            for reply in replies:
                try:
                    v = self._judge(reply, request, nonce, limit)
                except Exception as exc:  # noqa: BLE001 - a hostile reply never ends the scan
                    v = _Verdict("malformed", f"reply to request {rid} could not be checked: {exc!r}", False)
                if v.reason == "end":
                    continue
                got_reply = True
                heard_pinned = heard_pinned or v.from_pinned
                if v.reason is not None:
                    self._refuse(v.reason, v.message)
                elif not v.from_pinned:
                    strangers.append(v)
                elif chosen is not None:
                    self._refuse("duplicate", f"a second frame from {self._pinned} for request {rid}")
                elif v.scan is not None and v.header is not None:
                    if self._last_counter is not None and v.header.frame_counter <= self._last_counter:
                        self._refuse("frame_counter", f"frame counter {v.header.frame_counter} of request {rid} "
                                                      f"did not move past {self._last_counter}")
                    else:
                        chosen, self._last_counter = v.scan, v.header.frame_counter
        except zenoh.ZError as exc:
            log.warning("zenoh camera: query %d failed: %s", rid, exc)
        if chosen is None and strangers and not heard_pinned:
            chosen = self._pin_again(session, strangers, deadline)
        for v in strangers:
            self._refuse("foreign_stream", f"frame for request {rid} comes from {v.source}, "
                                           f"not the pinned camera {self._pinned}")
        if chosen is not None:
            self.counters.scans += 1
            return chosen
        self.counters.timeouts += 1
        if not got_reply:
            log.warning("zenoh camera: no answer to scan request %d on %s", rid, self.keys.scan)
        else:
            log.warning("zenoh camera: no usable frame for scan request %d within %.3g s", rid, timeout_s)
        return None

    def _pin_again(self, session: zenoh.Session, strangers: list[_Verdict], deadline: float) -> Scan | None:
        """The pinned session was silent and others sent good frames: if exactly one camera session now
        answers on the info key, with the same description, and sent one of them, it is the camera server
        restarted: pin it and return its frame (removed from `strangers`)."""
        try:
            answers, problems = self._query_info(session, max(deadline - time.monotonic(), 0.05))
        except zenoh.ZError as exc:
            log.warning("zenoh camera: info query failed: %s", exc)
            return None
        if problems or len(answers) != 1:
            log.warning("zenoh camera: frames from %s while %s is silent; %d session(s) describe the camera "
                        "now%s: not pinned again", ", ".join(str(v.source) for v in strangers), self._pinned,
                        len(answers), f" ({problems[0]})" if problems else "")
            return None
        ((new, info),) = answers.items()
        if new == self._pinned:
            return None
        if info != self._info:
            log.error("zenoh camera: %s describes a different camera (%s, was %s): not pinned again",
                      new, info.model, self._info.model if self._info else None)
            return None
        for v in strangers:
            if v.source is not None and v.header is not None and new.sent(v.source.stream_id, v.source.zid):
                log.warning("zenoh camera: camera server restarted: %s (was %s)", new, self._pinned)
                self._pinned, self._last_counter = new, v.header.frame_counter
                self.restarts += 1
                strangers.remove(v)
                return v.scan
        return None

    def _refuse(self, reason: str, message: str) -> None:
        self.counters.reject(reason, message)
        log.warning("zenoh camera: refused frame (%s): %s", reason, message)

    def _judge(self, reply: zenoh.Reply, request: ScanRequest, nonce: int, limit: int) -> _Verdict:
        """Every check of one reply but the frame counter's (see the module's docstring)."""
        assert self._info is not None and self._pinned is not None
        pinned = self._pinned
        zid = _replier_zid(reply)
        by_pinned_zid = zid is not None and zid == pinned.zid
        rid = request.request_id
        if reply.ok is None:
            text = _err_text(reply)
            if text == "Timeout":  # the query's end, as Zenoh says it
                return _Verdict("end", text, False)
            return _Verdict("error_reply", f"zenoh {zid} answered request {rid} with an error: {text}",
                            by_pinned_zid)
        payload = reply.ok.payload
        size = len(payload)
        if size > limit:  # refused from its length: not copied, not decoded
            return _Verdict("oversize", f"reply of {size} bytes to request {rid} from zenoh {zid} is over the "
                                        f"{limit} bytes a frame of its raster may hold", by_pinned_zid)
        try:
            header, scan = decode(payload.to_bytes())
        except FrameError as exc:
            return _Verdict(exc.reason, f"reply to request {rid} from zenoh {zid}: {exc}", by_pinned_zid)
        from_pinned = pinned.sent(header.stream_id, zid)
        problem = self._problem(header, scan, request, nonce)
        if problem is not None:
            return _Verdict(problem[0], problem[1], from_pinned)
        return _Verdict(None, "", from_pinned, header, scan, CameraSession(header.stream_id, zid))

    def _problem(self, header: FrameHeader, scan: Scan, request: ScanRequest, nonce: int) -> tuple[str, str] | None:
        """The reason and message why a decoded frame does not answer `request`, or None."""
        assert self._info is not None
        rid = request.request_id
        if header.nonce != nonce:
            return "nonce", (f"frame for request {header.request_id} carries nonce {header.nonce:#018x}, "
                             f"not the one request {rid} was sent with")
        if header.request_id != rid or header.t_request_us != request.t_request_us:
            return "request_id", (f"frame answers request {header.request_id} (t {header.t_request_us} us), "
                                  f"not {rid} (t {request.t_request_us} us)")
        lag_s = (header.t_exposure_us - request.t_request_us) / 1e6
        if not 0.0 <= lag_s <= self.options.max_exposure_lag_s:
            return "stale", (f"frame for request {rid} is stale: exposed at {header.t_exposure_us} us, {lag_s:.6g} s "
                             f"after the request's time (allowed 0 to {self.options.max_exposure_lag_s:g} s)")
        if header.grid != request.grid or header.samples != request.samples:
            return "geometry", (f"frame for request {rid} has grid {header.grid} of {header.samples} "
                                f"samples, asked for {request.grid} of {request.samples}")
        same_place = (_close(header.center_tan[0], request.center_tan[0])
                      and _close(header.center_tan[1], request.center_tan[1])
                      and _close(header.half_width_tan, request.half_width_tan))
        if not same_place:
            if not header.placement_adjusted:
                return "geometry", (f"frame for request {rid} was taken at centre {header.center_tan} "
                                    f"half-width {header.half_width_tan}, asked for {request.center_tan} "
                                    f"{request.half_width_tan}, and is not flagged as adjusted")
            try:
                check_request(self._info, scan.request)
            except ScanRequestError as exc:
                return "geometry", f"adjusted placement of request {rid} is unusable: {exc}"
            log.info("zenoh camera: request %d scanned at centre %s half-width %.6g (adjusted by the device)",
                     rid, header.center_tan, header.half_width_tan)
        problem = self._extra_raster_problem(header, scan, request)
        if problem is not None:
            return "geometry", problem
        if header.sample_type != self._info.sample_type:
            return "sample_type", (f"frame for request {rid} carries {header.sample_type.value} samples, "
                                   f"the camera described {self._info.sample_type.value}")
        if header.sample_type.dtype.kind == "f" and not (
                bool(np.isfinite(scan.subframes).all()) and all(bool(np.isfinite(a).all()) for a in scan.extra_subframes)):
            return "samples", f"frame for request {rid} holds non-finite samples"
        pos, q = header.camera_pos_ned_m, header.camera_q_wxyz
        if (pos is not None and not all(math.isfinite(x) for x in pos)) or (
                q is not None and not (all(math.isfinite(x) for x in q)
                                       and abs(math.fsum(x * x for x in q) - 1.0) < 1e-6)):
            return "pose", f"frame for request {rid} carries camera position {pos} and attitude {q}: " \
                           "finite values and a unit quaternion needed"
        clock = header.pixel_clock_hz
        if clock is not None and not (math.isfinite(clock) and clock > 0.0):
            return "pose", f"frame for request {rid} carries pixel clock {clock} Hz: finite and positive needed"
        return None


    def _extra_raster_problem(self, header: FrameHeader, scan: Scan, request: ScanRequest) -> str | None:
        """Why the frame's rasters beyond the first (and raster 0's zoom) are not the ones asked, or None."""
        assert self._info is not None
        rid = request.request_id
        if len(header.extra_rasters) != len(request.extra_rasters) or header.zoom != request.zoom:
            return (f"frame for request {rid} has {1 + len(header.extra_rasters)} rasters at zoom {header.zoom:g}, "
                    f"asked for {1 + len(request.extra_rasters)} at zoom {request.zoom:g}")
        for k, (got, want) in enumerate(zip(header.extra_rasters, request.extra_rasters, strict=True), start=1):
            if got.grid != want.grid or got.samples != want.samples or got.zoom != want.zoom:
                return (f"frame for request {rid} has raster {k} of grid {got.grid} of {got.samples} at zoom "
                        f"{got.zoom:g}, asked for {want.grid} of {want.samples} at zoom {want.zoom:g}")
            same = (_close(got.center_tan[0], want.center_tan[0]) and _close(got.center_tan[1], want.center_tan[1])
                    and _close(got.half_width_tan, want.half_width_tan))
            if same:
                continue
            if not header.raster_adjusted(k):
                return (f"frame for request {rid} took raster {k} at centre {got.center_tan} half-width "
                        f"{got.half_width_tan}, asked for {want.center_tan} {want.half_width_tan}, not flagged")
            one = ScanRequest(rid, got.center_tan, got.half_width_tan, got.grid, got.samples)
            try:
                check_request(_zoomed(self._info, got.zoom), one)
            except ScanRequestError as exc:
                return f"adjusted raster {k} of request {rid} is unusable: {exc}"
        return None


def _zoomed(info: CameraInfo, zoom: float) -> CameraInfo:
    """The device's field of view at `zoom` (narrowed by it), for checking a raster placed there."""
    if zoom == 1.0:
        return info
    tu, tv = info.tfv_half_tan
    return replace(info, tfv_half_tan=(tu / zoom, tv / zoom), max_sfv_half_tan=info.max_sfv_half_tan / zoom)


def _matching(querier: zenoh.Querier) -> bool:
    """Whether a queryable matches `querier` now (typed bool, but zenoh-python 1.10 gives a MatchingStatus)."""
    status: object = querier.matching_status
    return bool(getattr(status, "matching", status))


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _replier_zid(reply: zenoh.Reply) -> str | None:
    """The Zenoh id of the session that sent `reply`, when Zenoh tells it."""
    rid = reply.replier_id
    return None if rid is None else str(rid.zid)


def _err_text(reply: zenoh.Reply) -> str:
    err = reply.err
    if err is None:
        return "unknown error"
    try:
        text = err.payload.to_string()
    except ValueError:
        return repr(err.payload.to_bytes()[:80])
    return text if len(text) <= 200 else text[:200] + "..."
