"""The simulator's scan recording off the reply path: `ScanRecorder` returns the scan, a writer thread files it.

A writer that is held shows the order: the scan comes back while its file is
not written yet. A full queue makes the caller wait (counted), never drops a
scan; `close()` writes every scan still queued; a file that cannot be
written is counted and named and the others are still written; the files
are the format-2 recording the replay driver reads.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from avgs_fsw.camera.driver import CameraInfo, CameraUnavailableError, SampleType
from avgs_fsw.camera.recording import (
    RecorderCounts,
    ScanRecorder,
    list_scans,
    read_camera,
    read_scan,
    write_scan,
)
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.errors import ParamError

pytestmark = pytest.mark.timeout(30)

INFO = CameraInfo(driver="zenoh", model="test camera", grid=(3, 3), samples=(4, 4), sample_type=SampleType.F32,
                  tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5, pixel_clock_hz=1e5)


def _request(rid: int) -> ScanRequest:
    return ScanRequest(rid, (0.0, 0.0), 0.1, grid=(3, 3), samples=(4, 4), t_request_us=rid * 1_000_000)


class _Render:
    """A camera whose scan i holds the value i / 10 (float64, as the simulator renders)."""

    def __init__(self) -> None:
        self.counter = 0

    def __call__(self, req: ScanRequest) -> Scan:
        self.counter += 1
        return Scan(req, self.counter, req.t_request_us + 1_000_000,
                    np.full((3, 3, 4, 4), req.request_id / 10.0, np.float64), extra={"lod_min": 1.0})


class _HeldWriter:
    """`write_scan` that waits until released (the disk being slow), counting the writes begun."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.begun = 0

    def __call__(self, directory: Path, scan: Scan, asked: ScanRequest) -> Path:
        self.begun += 1
        assert self.release.wait(20.0), "the test never released the writer"
        return write_scan(directory, scan, asked)


def _until(predicate: object, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"never happened: {what}"
        time.sleep(0.005)


def test_the_scan_is_returned_before_its_file_is_written(tmp_path: Path) -> None:
    writer = _HeldWriter()
    rec = ScanRecorder(_Render(), tmp_path, INFO, write=writer)
    try:
        scan = rec(_request(1))  # returns although the writer cannot write
        assert scan.request.request_id == 1 and scan.frame_counter == 1
        assert list_scans(tmp_path) == []
        assert rec.counts() == RecorderCounts(queued=1, written=0, failed=0, blocked=0)
    finally:
        writer.release.set()
        rec.close()
    assert [p.name for p in list_scans(tmp_path)] == ["scan_0001.npz"]
    assert rec.counts().written == 1


def test_a_full_queue_makes_the_caller_wait_and_loses_no_scan(tmp_path: Path) -> None:
    writer = _HeldWriter()
    rec = ScanRecorder(_Render(), tmp_path, INFO, queue_scans=1, write=writer)
    rec(_request(1))
    _until(lambda: writer.begun == 1, "the writer took the first scan")  # the queue is empty again
    rec(_request(2))  # fills the queue
    third = threading.Thread(target=rec, args=(_request(3),), daemon=True)
    third.start()
    _until(lambda: rec.counts().blocked == 1, "the third call found the queue full")
    assert third.is_alive() and rec.counts().queued == 2  # waiting, not dropped
    writer.release.set()
    third.join(10.0)
    assert not third.is_alive()
    rec.close()
    assert [p.name for p in list_scans(tmp_path)] == ["scan_0001.npz", "scan_0002.npz", "scan_0003.npz"]
    assert rec.counts() == RecorderCounts(queued=3, written=3, failed=0, blocked=1)


def test_close_writes_every_scan_queued_in_the_format_the_replay_reads(tmp_path: Path) -> None:
    with ScanRecorder(_Render(), tmp_path, INFO, queue_scans=4) as rec:
        for rid in range(1, 21):
            rec(_request(rid))
    files = list_scans(tmp_path)
    counts = rec.counts()
    assert len(files) == 20 and (counts.queued, counts.written, counts.failed) == (20, 20, 0)
    assert read_camera(tmp_path) == INFO
    got = read_scan(files[6])
    assert got.format_version == 2 and got.request_time_known
    assert got.asked == _request(7) and got.scan.frame_counter == 7
    assert got.scan.subframes.dtype == np.float32  # the described sample type
    assert float(got.scan.subframes[0, 0, 0, 0]) == pytest.approx(0.7) and got.scan.extra == {"lod_min": 1.0}


def test_the_file_holds_the_scan_as_served_whatever_the_caller_does_with_it_after(tmp_path: Path) -> None:
    info = CameraInfo(driver="zenoh", model="u16 camera", grid=(3, 3), samples=(4, 4), sample_type=SampleType.U16,
                      tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5)
    writer = _HeldWriter()

    def render(req: ScanRequest) -> Scan:
        return Scan(req, 5, req.t_request_us, np.full((3, 3, 4, 4), 100, np.uint16))

    rec = ScanRecorder(render, tmp_path, info, write=writer)
    scan = rec(_request(1))
    scan.subframes[...] = 7  # the caller reuses its buffer before the file is written
    writer.release.set()
    rec.close()
    kept = read_scan(list_scans(tmp_path)[0]).scan.subframes
    assert kept.dtype == np.uint16 and int(kept.min()) == int(kept.max()) == 100


def test_a_file_that_cannot_be_written_is_counted_and_named_and_the_others_are_written(tmp_path: Path) -> None:
    def flaky(directory: Path, scan: Scan, asked: ScanRequest) -> Path:
        if scan.frame_counter == 2:
            raise OSError(28, "No space left on device")
        return write_scan(directory, scan, asked)

    with ScanRecorder(_Render(), tmp_path, INFO, write=flaky) as rec:
        for rid in (1, 2, 3):
            rec(_request(rid))
    assert rec.counts() == RecorderCounts(queued=3, written=2, failed=1, blocked=0)
    assert rec.last_error is not None and "scan_0002.npz" in rec.last_error and "No space left" in rec.last_error
    assert [p.name for p in list_scans(tmp_path)] == ["scan_0001.npz", "scan_0003.npz"]


def test_a_closed_recorder_serves_no_more_scans(tmp_path: Path) -> None:
    render = _Render()
    rec = ScanRecorder(render, tmp_path, INFO)
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(CameraUnavailableError, match="closed"):
        rec(_request(1))
    assert render.counter == 0 and list_scans(tmp_path) == []


def test_a_recording_that_cannot_be_made_is_refused_at_once(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("not a directory\n")
    with pytest.raises(CameraUnavailableError, match="cannot record scans here"):
        ScanRecorder(_Render(), tmp_path / "afile" / "scans", INFO)
    with pytest.raises(ParamError, match="queue_scans 0"):
        ScanRecorder(_Render(), tmp_path / "scans", INFO, queue_scans=0)
