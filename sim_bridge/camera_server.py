"""The simulator's Zenoh camera server: answers scan requests with frames rendered on demand.

It declares a queryable on `avgs/<vehicle>/camera/scan`, decodes each request,
calls the `render(request) -> Scan` it was built with, stamps the frame
counter and replies with the encoded frame, the request's nonce echoed (see
docs/icd-zenoh.md); every frame is also published on
`avgs/<vehicle>/camera/frames` for viewers and recorders, and
`avgs/<vehicle>/camera/info` answers with the device description and the
server's stream id as JSON. Requests are queued, at most
`max_pending_queries` of them (more are answered "busy" at once); a worker
thread serves them (`start()`), or the owner serves them from its own loop
with `poll()` so that rendering runs in the simulator's thread (lockstep).
`counts()` tells what was asked and answered.

Run as a program (`python -m sim_bridge.camera_server`) it serves a synthetic
ramp scene, for tests, benchmarks and trying out a driver.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from types import TracebackType

import numpy as np
import numpy.typing as npt
import zenoh

from avgs_fsw.camera.driver import CameraInfo, FrameError, SampleType, clip_request
from avgs_fsw.camera.wire import (
    REQUEST_STRUCT,
    encode_frame,
    encode_info,
    plausible_request_length,
    read_request,
    set_nonce,
)
from avgs_fsw.camera.zenoh_driver import DEFAULT_ENDPOINT, camera_keys, zenoh_config
from avgs_fsw.core.rotation import matrix_to_quat
from avgs_fsw.core.scan import Raster, Scan, ScanRequest
from avgs_fsw.params import param
from sim_bridge.camera.params import CameraParams
from sim_bridge.errors import SimError

log = logging.getLogger(__name__)

RenderFn = Callable[[ScanRequest], Scan]


class CameraServerError(SimError):
    """The camera server cannot start (bad endpoint, port in use, bad key)."""


@dataclass(frozen=True, slots=True)
class CameraServerOptions:
    """Where the camera server listens and what it publishes."""

    vehicle: str = param("lander1", doc="vehicle id: the keys are avgs/<vehicle>/camera/...")
    listen: tuple[str, ...] = param((DEFAULT_ENDPOINT,), doc="Zenoh endpoints to listen on")
    connect: tuple[str, ...] = param((), doc="Zenoh endpoints to connect to as well")
    mode: str = param("peer", choices=("peer", "client"), doc="Zenoh session mode")
    scouting: bool = param(False, doc="multicast scouting")
    shm: bool = param(False, doc="shared-memory transport (one host; leaves /dev/shm/*.zenoh behind)")
    config: str = param("", doc="Zenoh JSON5 config file read first; these options override it")
    publish_frames: bool = param(True, doc="also publish every frame on avgs/<vehicle>/camera/frames")
    max_pending_queries: int = param(32, min=1, max=100_000,
                                     doc="scan queries waiting to be served at most; more are answered 'busy'")


COUNT_NAMES = ("queries", "frames_served", "bad_requests", "render_errors", "dropped_queries")
"""What `CameraServer.counts()` reports: scan queries received (served, refused or dropped), frames
served, queries that are no scan request of this format version, renderer failures, and queries
answered 'busy' because `max_pending_queries` were already waiting."""


class CameraServer:
    """Serves `render(request)` over Zenoh queries for one vehicle's camera."""

    def __init__(self, render: RenderFn, info: CameraInfo, options: CameraServerOptions | None = None,
                 *, stream_id: int | None = None) -> None:
        self.render = render
        self.info = info
        self.options = options or CameraServerOptions()
        self.keys = camera_keys(self.options.vehicle)
        self.stream_id = stream_id if stream_id is not None else int.from_bytes(os.urandom(4), "little")
        self.queries = 0
        self.frames_served = 0
        self.bad_requests = 0
        self.render_errors = 0
        self.dropped_queries = 0
        self.render_ms: deque[float] = deque(maxlen=100_000)
        """Wall time of each render, newest last (a run reads what it added: benchmarks)."""
        self.queue_wait_ms: deque[float] = deque(maxlen=100_000)
        """How long each query waited between its arrival and its service (a stall shows here)."""
        self._counter = 0
        self._count_lock = threading.Lock()
        # (query, when it was queued); bounded in _enqueue
        self._queue: queue.SimpleQueue[tuple[zenoh.Query, float]] = queue.SimpleQueue()
        self._session: zenoh.Session | None = None
        self._entities: list[zenoh.Queryable[None] | zenoh.Publisher] = []
        self._publisher: zenoh.Publisher | None = None
        self._info_bytes = encode_info(info, stream_id=self.stream_id)
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        # a byte written for each queued query: a caller's select wakes as a query arrives (lockstep)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)

    def wake_fileno(self) -> int:
        """A descriptor that becomes readable when a scan query is queued (for a select; `poll` drains it)."""
        return self._wake_r

    def start(self, *, threaded: bool = True) -> None:
        """Open the session and declare the queryables; with `threaded`, serve on a worker thread."""
        if self._session is not None:
            return
        o = self.options
        try:
            cfg = zenoh_config(mode=o.mode, connect=o.connect, listen=o.listen, scouting=o.scouting,
                               shm=o.shm, config_file=o.config)
            session = zenoh.open(cfg)
        except (zenoh.ZError, ValueError) as exc:
            raise CameraServerError(f"camera server: cannot open a zenoh session listening on "
                                    f"{list(o.listen)}: {exc}") from None
        self._session = session
        self._entities = [
            session.declare_queryable(self.keys.scan, self._enqueue),
            session.declare_queryable(self.keys.info, self._answer_info),
        ]
        if o.publish_frames:
            self._publisher = session.declare_publisher(self.keys.frames)
            self._entities.append(self._publisher)
        self._stop.clear()
        if threaded:
            self._worker = threading.Thread(target=self._serve_forever, name="camera-server", daemon=True)
            self._worker.start()
        log.info("camera server on %s listening at %s (stream %d)", self.keys.scan, list(o.listen), self.stream_id)

    def stop(self) -> None:
        """Stop serving, undeclare everything and close the session; idempotent."""
        self._stop.set()
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.join(timeout=5.0)
        session, self._session = self._session, None
        entities, self._entities = self._entities, []
        self._publisher = None
        for e in entities:
            try:
                e.undeclare()
            except zenoh.ZError:
                pass
        while True:  # queries left unanswered end at the requester's timeout
            try:
                self._queue.get_nowait()[0].drop()
            except queue.Empty:
                break
        if session is not None:
            session.close()

    def close(self) -> None:
        """Stop, and release the wake descriptors (the server cannot be started again)."""
        self.stop()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> CameraServer:
        self.start()
        return self

    def counts(self) -> dict[str, int]:
        """What was asked and answered since the server was made, by name (`COUNT_NAMES`), for a run summary."""
        with self._count_lock:
            return {name: int(getattr(self, name)) for name in COUNT_NAMES}

    def _count(self, name: str) -> None:
        with self._count_lock:
            setattr(self, name, getattr(self, name) + 1)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        for fd in (getattr(self, "_wake_r", -1), getattr(self, "_wake_w", -1)):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)

    def poll(self, timeout_s: float = 0.0) -> int:
        """Serve the queued requests in the caller's thread, waiting up to `timeout_s` for the first."""
        served = 0
        with contextlib.suppress(OSError):
            while os.read(self._wake_r, 4096):
                pass
        try:
            item = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            return 0
        while True:
            self._serve_queued(item)
            served += 1
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return served

    def _serve_forever(self) -> None:
        while not self._stop.is_set():
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self._serve_queued(item)

    def _serve_queued(self, item: tuple[zenoh.Query, float]) -> None:
        query, queued_s = item
        self.queue_wait_ms.append((time.perf_counter() - queued_s) * 1e3)
        self._serve(query)

    def _enqueue(self, query: zenoh.Query) -> None:
        """The scan queryable's callback (Zenoh's thread): queue the query, or answer 'busy' when full."""
        with self._count_lock:  # a SimpleQueue wakes the worker faster than a bounded queue.Queue
            self.queries += 1
            if self._queue.qsize() < self.options.max_pending_queries:
                self._queue.put((query, time.perf_counter()))
                with contextlib.suppress(OSError):  # full pipe: a wake is pending anyway
                    os.write(self._wake_w, b"\0")
                return
            self.dropped_queries += 1
        try:
            query.reply_err(f"busy: {self.options.max_pending_queries} scan queries already waiting")
        except zenoh.ZError as exc:
            log.warning("camera server: busy reply failed: %s", exc)
        finally:
            query.drop()

    def _answer_info(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.keys.info, self._info_bytes)
        except zenoh.ZError as exc:
            log.warning("camera server: info reply failed: %s", exc)

    def _serve(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            size = 0 if payload is None else len(payload)
            if payload is None or not plausible_request_length(size):  # refused from its length, never copied
                self._count("bad_requests")
                log.warning("camera server: bad request: %d bytes, a request has %d (version 2) or 40 + 40 "
                            "per raster (version 3)", size, REQUEST_STRUCT.size)
                query.reply_err(f"bad request: {size} bytes, a scan request has {REQUEST_STRUCT.size} "
                                "(version 2) or 40 + 40 per raster, 1 to 64 rasters (version 3)")
                return
            try:
                wire = read_request(payload.to_bytes())
            except FrameError as exc:
                self._count("bad_requests")
                log.warning("camera server: bad request: %s", exc)
                query.reply_err(f"bad request: {exc}")
                return
            request = wire.request
            n = 1 + len(request.extra_rasters)
            if n > self.info.max_rasters or any(not 1.0 <= r.zoom <= self.info.zoom_max for r in request.rasters):
                self._count("bad_requests")
                why = (f"bad request: request {request.request_id} has {n} rasters at zooms "
                       f"{[r.zoom for r in request.rasters]}; this camera reads at most {self.info.max_rasters} "
                       f"at zoom 1..{self.info.zoom_max:g}")
                log.warning("camera server: %s", why)
                query.reply_err(why)
                return
            try:
                data = set_nonce(self.render_frame(request), wire.nonce)
            except Exception as exc:  # the renderer is the owner's code: report, keep serving
                self._count("render_errors")
                log.warning("camera server: request %d not rendered: %s", request.request_id, exc)
                query.reply_err(f"request {request.request_id} not rendered: {exc}")
                return
            self._count("frames_served")
            query.reply(self.keys.scan, data)
            query.drop()  # the query ends here: the driver reads replies until it does
            if self._publisher is not None:
                self._publisher.put(data)
        except zenoh.ZError as exc:
            log.warning("camera server: reply failed: %s", exc)
        finally:
            query.drop()

    def render_frame(self, request: ScanRequest) -> bytes:
        """Render `request`, check the result answers it, stamp the frame counter and encode it.

        The frame leaves with nonce 0; the server sets the query's nonce when it replies.
        """
        t0 = time.perf_counter()
        scan = self.render(request)
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        if scan.request.request_id != request.request_id or scan.request.t_request_us != request.t_request_us:
            raise SimError(f"renderer answered request {scan.request.request_id}, not {request.request_id}")
        if scan.request.grid != request.grid or scan.request.samples != request.samples:
            raise SimError(f"renderer returned grid {scan.request.grid} of {scan.request.samples}, "
                           f"asked for {request.grid} of {request.samples}")
        got, asked = scan.request.rasters, request.rasters
        if len(got) != len(asked) or any((g.grid, g.samples, g.zoom) != (a.grid, a.samples, a.zoom)
                                         for g, a in zip(got, asked, strict=False)):
            raise SimError(f"renderer returned rasters {[(g.grid, g.samples, g.zoom) for g in got]}, asked for "
                           f"{[(a.grid, a.samples, a.zoom) for a in asked]}")
        adjusted = tuple(g.center_tan != a.center_tan or g.half_width_tan != a.half_width_tan
                         for g, a in zip(got, asked, strict=True))
        want = self.info.sample_type
        samples = self._as_described(np.asarray(scan.subframes), want)
        more = tuple(self._as_described(np.asarray(a), want) for a in scan.extra_subframes)
        self._counter += 1
        scan = dataclasses.replace(scan, frame_counter=self._counter, subframes=samples, extra_subframes=more,
                                   format_version=request.format_version)
        return encode_frame(scan, stream_id=self.stream_id, placement_adjusted=adjusted[0],
                            raster_adjusted=adjusted)

    @staticmethod
    def _as_described(samples: npt.NDArray[np.generic], want: SampleType) -> npt.NDArray[np.generic]:
        if samples.dtype != want.dtype:
            if want is not SampleType.F32 or samples.dtype.kind != "f":
                raise SimError(f"renderer returned {samples.dtype} samples, the camera is described as {want.value}")
            return samples.astype(np.float32)
        return samples


# -- a synthetic scene ----------------------------------------------------------------------

NADIR_Q_WXYZ = matrix_to_quat(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
"""Camera to NED for a nadir camera with image up = north (camera x east, y south, z down)."""


def ramp_value(u: npt.ArrayLike, v: npt.ArrayLike, tfv_half_tan: tuple[float, float]
               ) -> npt.NDArray[np.float64]:
    """The ramp scene, 0..1 of full scale: brighter to the right (+u) and, half as fast, downwards (+v)."""
    tu, tv = tfv_half_tan
    return 0.5 + 0.3 * np.asarray(u, dtype=np.float64) / tu + 0.15 * np.asarray(v, dtype=np.float64) / tv


class RampRenderer:
    """A synthetic camera over the ramp scene: each sample is the ramp at the sample's centre.

    The ramp is linear, so a subframe's mean is the ramp at the subframe's
    centre: tests can check placement and raster order from the samples.
    A square reaching outside the field of view is clipped into it, as the
    simulated dissector does. The last rendered raster is cached (a benchmark
    then measures transport).
    """

    def __init__(self, info: CameraInfo, *, delay_s: float = 0.0, alt_m: float = 100.0) -> None:
        self.info = info
        self.delay_s = delay_s
        self.alt_m = alt_m
        self._cache: tuple[tuple[object, ...], npt.NDArray[np.generic]] | None = None

    def __call__(self, request: ScanRequest) -> Scan:
        if self.delay_s > 0:
            time.sleep(self.delay_s)
        extra = request.extra_rasters
        request = clip_request(_zoomed_info(self.info, request.zoom), dataclasses.replace(request, extra_rasters=()))
        key = (request.grid, request.samples, request.center_tan, request.half_width_tan)
        if self._cache is not None and self._cache[0] == key:
            subframes = self._cache[1]
        else:
            subframes = self._render(request)
            self._cache = (key, subframes)
        placed: list[Raster] = []
        more: list[npt.NDArray[np.generic]] = []
        for r in extra:  # each raster clipped into the field of view at its zoom, like raster 0
            one = clip_request(_zoomed_info(self.info, r.zoom),
                               ScanRequest(request.request_id, r.center_tan, r.half_width_tan, r.grid, r.samples))
            placed.append(Raster(one.center_tan, one.half_width_tan, r.grid, r.samples, r.zoom))
            more.append(self._render(one))
        request = dataclasses.replace(request, extra_rasters=tuple(placed))
        return Scan(request=request, frame_counter=0, t_exposure_us=request.t_request_us,
                    subframes=subframes, camera_pos_ned_m=(0.0, 0.0, -self.alt_m),
                    camera_q_wxyz=NADIR_Q_WXYZ, pixel_clock_hz=self.info.pixel_clock_hz,
                    format_version=request.format_version, extra_subframes=tuple(more))

    def _render(self, request: ScanRequest) -> npt.NDArray[np.generic]:
        rows, cols = request.grid
        lines, elements = request.samples
        cu, cv = request.center_tan
        hw = request.half_width_tan
        u = cu - hw + (np.arange(cols * elements) + 0.5) * (2.0 * hw / (cols * elements))
        v = cv - hw + (np.arange(rows * lines) + 0.5) * (2.0 * hw / (rows * lines))
        mosaic = ramp_value(u[None, :], v[:, None], self.info.tfv_half_tan)
        sub = mosaic.reshape(rows, lines, cols, elements).transpose(0, 2, 1, 3)
        st = self.info.sample_type
        if st is SampleType.F32:
            return np.ascontiguousarray(sub, dtype=np.float32)
        return np.ascontiguousarray(np.rint(np.clip(sub, 0.0, 1.0) * st.full_scale), dtype=st.dtype)


def _zoomed_info(info: CameraInfo, zoom: float) -> CameraInfo:
    """The description's fields of view at `zoom` (narrowed by it)."""
    if zoom == 1.0:
        return info
    tu, tv = info.tfv_half_tan
    return dataclasses.replace(info, tfv_half_tan=(tu / zoom, tv / zoom), max_sfv_half_tan=info.max_sfv_half_tan / zoom)


def synthetic_info(*, grid: tuple[int, int] = (3, 3), samples: tuple[int, int] = (100, 100),
                   sample_type: SampleType = SampleType.F32, tfv_deg: float = 60.0,
                   pixel_clock_hz: float = 100e3, max_rasters: int = 8, zoom_max: float = 10.0) -> CameraInfo:
    """The description of the synthetic camera (`max_rasters=1`: a version 2 camera, one raster per request)."""
    t = math.tan(math.radians(tfv_deg) / 2.0)
    return CameraInfo(driver="zenoh", model=f"synthetic ramp camera ({tfv_deg:g} deg square TFV)",
                      grid=grid, samples=samples, sample_type=sample_type, tfv_half_tan=(t, t),
                      max_sfv_half_tan=t, pixel_clock_hz=pixel_clock_hz, max_rasters=max_rasters,
                      zoom_max=zoom_max if max_rasters > 1 else 1.0)


@contextlib.contextmanager
def synthetic_server_process(listen: str, *, vehicle: str = "lander1", args: Sequence[str] = (),
                             stop_timeout_s: float = 3.0) -> Iterator[subprocess.Popen[bytes]]:
    """Run the synthetic camera server as a separate process for the duration of the block.

    The child runs in its own process group, exits by itself if this process
    goes, and is stopped (SIGTERM, then SIGKILL after `stop_timeout_s`) on exit.
    """
    argv = [sys.executable, "-m", "sim_bridge.camera_server", "--listen", listen, "--vehicle", vehicle,
            "--parent-pid", str(os.getpid()), *args]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        yield proc
    finally:
        stop_process_group(proc, stop_timeout_s)


def stop_process_group(proc: subprocess.Popen[bytes], timeout_s: float = 3.0) -> None:
    """Stop a child started in its own session: SIGCONT+SIGTERM, SIGKILL if it lingers; always reaped."""
    if proc.poll() is None:
        for sig in (signal.SIGCONT, signal.SIGTERM):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("camera server pid %d did not stop in %.1f s, killing it", proc.pid, timeout_s)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=timeout_s)


def info_from_camera_params(params: CameraParams, *, grid: tuple[int, int] = (3, 3),
                            samples: tuple[int, int] = (100, 100)) -> CameraInfo:
    """The description of the simulated camera with `params` (float32 samples, 0..1 of full scale)."""
    t = math.tan(math.radians(params.tfv_full_deg) / 2.0)
    circle = params.tfv_shape == "circle"
    return CameraInfo(driver="zenoh", model=f"simulated image dissector ({params.tfv_full_deg:g} deg "
                                            f"{params.tfv_shape} TFV, {params.pixel_clock_hz:g} Hz)",
                      grid=grid, samples=samples, sample_type=SampleType.F32, tfv_half_tan=(t, t),
                      max_sfv_half_tan=t / math.sqrt(2.0) if circle else t,
                      pixel_clock_hz=params.pixel_clock_hz, tfv_shape="circle" if circle else "rectangle",
                      max_rasters=params.max_rasters, zoom_max=params.zoom_max)


def _pair(text: str) -> tuple[int, int]:
    a, _, b = text.lower().partition("x")
    return int(a), int(b or a)


def main(argv: Sequence[str] | None = None) -> int:
    """Serve the synthetic ramp camera until SIGTERM/SIGINT (or the parent process is gone)."""
    p = argparse.ArgumentParser(prog="python -m sim_bridge.camera_server", description=main.__doc__)
    p.add_argument("--vehicle", default="lander1")
    p.add_argument("--listen", action="append", default=None, help=f"endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--shm", action="store_true", help="enable the shared-memory transport")
    p.add_argument("--config", default="", help="Zenoh JSON5 config file (authentication, TLS, access control)")
    p.add_argument("--grid", type=_pair, default=(3, 3), help="ROWSxCOLS")
    p.add_argument("--samples", type=_pair, default=(100, 100), help="LINESxELEMENTS")
    p.add_argument("--sample-type", default="f32", choices=[s.value for s in SampleType])
    p.add_argument("--tfv-deg", type=float, default=60.0)
    p.add_argument("--delay-s", type=float, default=0.0, help="wait this long before each reply")
    p.add_argument("--max-rasters", type=int, default=8, help="rasters per exposure (1: a version 2 camera)")
    p.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    info = synthetic_info(grid=args.grid, samples=args.samples, sample_type=SampleType(args.sample_type),
                          tfv_deg=args.tfv_deg, max_rasters=args.max_rasters)
    options = CameraServerOptions(vehicle=args.vehicle, listen=tuple(args.listen or [DEFAULT_ENDPOINT]),
                                  connect=tuple(args.connect), shm=args.shm, config=args.config)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        server = CameraServer(RampRenderer(info, delay_s=args.delay_s), info, options)
        server.start()
    except SimError as exc:
        log.error("%s", exc)
        return 2
    try:
        while not stop.wait(0.2):
            if args.parent_pid is not None and not _alive(args.parent_pid):
                log.warning("camera server: parent %d is gone, stopping", args.parent_pid)
                break
    finally:
        server.stop()
    return 0


def _alive(pid: int) -> bool:
    """Whether process `pid` is still there (our parent: whether we still have it)."""
    if os.getppid() == pid:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


if __name__ == "__main__":
    sys.exit(main())
