"""Recording scans to a directory the replay driver plays back: one wire-format file per frame.

Files are `frame_NNNNNN.avgf` numbered in arrival order (continuing after
what the directory already holds), each the exact bytes of one frame (see
docs/icd-zenoh.md). `ZenohFrameRecorder` subscribes to a camera server's
frame publication and writes every frame it hears, checked before it is kept.
"""

from __future__ import annotations

import logging
import os
import re
import threading
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import zenoh

from avgs_fsw.camera.driver import CameraUnavailableError, DriverCounters, FrameError
from avgs_fsw.camera.wire import encode_frame, read_header
from avgs_fsw.camera.zenoh_driver import DEFAULT_ENDPOINT, camera_keys, zenoh_config
from avgs_fsw.core.scan import Scan

log = logging.getLogger(__name__)

_NAME = re.compile(r"frame_(\d+)\.avgf$")


class FrameRecorder:
    """Writes frames to `directory` as numbered `.avgf` files."""

    def __init__(self, directory: Path | str) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        numbers = [int(m.group(1)) for p in self.directory.iterdir() if (m := _NAME.match(p.name))]
        self._seq = max(numbers, default=-1) + 1
        self._lock = threading.Lock()
        self.counters = DriverCounters()

    def write_bytes(self, data: bytes) -> Path | None:
        """Keep one encoded frame if its header checks; None (counted, logged) if it does not."""
        try:
            read_header(data)
        except FrameError as exc:
            self.counters.reject(exc.reason, str(exc))
            log.warning("recorder: refused frame: %s", exc)
            return None
        with self._lock:
            path = self.directory / f"frame_{self._seq:06d}.avgf"
            self._seq += 1
        part = path.with_name(path.name + ".part")
        part.write_bytes(data)
        os.replace(part, path)  # readers never see half a frame
        self.counters.scans += 1
        return path

    def write_scan(self, scan: Scan) -> Path | None:
        """Keep one scan (encoded in the wire format)."""
        return self.write_bytes(encode_frame(scan))


class ZenohFrameRecorder:
    """Subscribes to `avgs/<vehicle>/camera/frames` and records every frame into a directory."""

    def __init__(self, directory: Path | str, *, vehicle: str = "lander1",
                 endpoint: Sequence[str] = (DEFAULT_ENDPOINT,), listen: Sequence[str] = (),
                 mode: str = "peer", shm: bool = False) -> None:
        self.recorder = FrameRecorder(directory)
        self.keys = camera_keys(vehicle)
        self._cfg = dict(mode=mode, connect=tuple(endpoint), listen=tuple(listen), shm=shm)
        self._session: zenoh.Session | None = None
        self._sub: zenoh.Subscriber[None] | None = None

    def start(self) -> None:
        """Open the session and start recording."""
        if self._session is not None:
            return
        try:
            self._session = zenoh.open(zenoh_config(**self._cfg))  # type: ignore[arg-type]
        except zenoh.ZError as exc:
            raise CameraUnavailableError(f"recorder: cannot open a zenoh session: {exc}") from None
        self._sub = self._session.declare_subscriber(
            self.keys.frames, lambda sample: self.recorder.write_bytes(sample.payload.to_bytes()))
        log.info("recording %s into %s", self.keys.frames, self.recorder.directory)

    def stop(self) -> None:
        """Stop recording and close the session; idempotent."""
        sub, self._sub = self._sub, None
        session, self._session = self._session, None
        if sub is not None:
            sub.undeclare()
        if session is not None:
            session.close()

    @property
    def frames_written(self) -> int:
        return self.recorder.counters.scans

    def __enter__(self) -> ZenohFrameRecorder:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
