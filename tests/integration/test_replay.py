"""Replay of recorded landings: what `avgs sil` records under scans/ flies the same landing again.

A landing is flown by `run_sil`; its recording (avgs_fsw.camera.recording)
is checked for the request and exposure times and a format version in every
file; `avgs replay RUN` flies it again with the replay driver in lockstep
and must take every decision and touch down exactly where the recorded one
did. Flown with another seed against the same recording, the replay refuses
the scans instead of steering on them (each refusal counted as `diverged`).
The replay driver's matching is also checked on small hand-made recordings.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from avgs_fsw.camera import registry
from avgs_fsw.camera.driver import CameraInfo, SampleType
from avgs_fsw.camera.recording import (
    MULTI_RASTER_RECORDING_VERSION,
    RECORDING_FORMAT_VERSION,
    list_scans,
    read_camera,
    read_scan,
    recording_render,
)
from avgs_fsw.camera.replay import ReplayCameraDriver
from avgs_fsw.core.scan import Raster, Scan, ScanRequest
from hil.cli import main
from hil.sil import SilOptions, compare_runs, decisions_of, replay_options, run_sil

pytestmark = pytest.mark.timeout(240)

FAST = ("surface.spacing_m=0.25",)
SEED = 3


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, avgs_cache_dir: Path) -> Iterator[Path]:
    """One guided lockstep landing with its scans recorded."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
        out = tmp_path_factory.mktemp("recorded") / "run"
        run_sil(SilOptions(seed=SEED, out=out, gcs_url=None, overrides=FAST, timeout_s=200.0, plots=False))
        yield out


def _events(run: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]


def _stop(run: Path) -> dict[str, Any]:
    return next(e for e in reversed(_events(run)) if e.get("kind") == "stop")


def test_the_recording_holds_request_and_exposure_times_and_a_version(recorded: Path) -> None:
    files = list_scans(recorded / "scans")
    assert len(files) == _stop(recorded)["scans"] > 10  # every scan the flight software used, one file each
    info = read_camera(recorded / "scans")
    assert info is not None and info.driver == "zenoh"
    used = {e["scan_frame"]: e["t_us"] for e in _events(recorded) if e.get("kind") == "cycle" and e["scan_frame"]}
    for path in files:
        with np.load(path) as z:
            assert int(z["format_version"]) == RECORDING_FORMAT_VERSION
            assert {"t_request_us", "t_exposure_us", "request_id"} <= set(z.files)
        rec = read_scan(path)
        assert rec.request_time_known and rec.scan.subframes.dtype == np.float32
        # placed one cycle before it was exposed, exposed at the boundary of the cycle that used it
        assert rec.scan.t_exposure_us - rec.asked.t_request_us == 1_000_000
        assert used[rec.scan.frame_counter] == rec.scan.t_exposure_us


def test_avgs_replay_reproduces_every_decision_and_the_touchdown(recorded: Path, tmp_path: Path,
                                                                 avgs_cache_dir: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    out = tmp_path / "again"
    assert main(["replay", str(recorded), "--out", str(out)]) == 0
    result = compare_runs(recorded, out)
    assert result["identical"], result["first_difference"]
    assert result["decisions"] == result["replayed_decisions"] >= 10
    assert result["touchdown"] == result["replayed_touchdown"] is not None
    assert decisions_of(out) == decisions_of(recorded)
    sim = json.loads((out / "sim.json").read_text())
    assert sim["frames_served"] == 0  # every scan came from the recording
    stop = _stop(out)
    assert stop["scans"] == _stop(recorded)["scans"] and stop["scans_missing"] == 0
    original_cycles = [(e["cycle"], e["mode"], e["scan_frame"], e["commands"]) for e in _events(recorded)
                       if e.get("kind") == "cycle"]
    replayed_cycles = [(e["cycle"], e["mode"], e["scan_frame"], e["commands"]) for e in _events(out)
                       if e.get("kind") == "cycle"]
    assert replayed_cycles == original_cycles
    assert json.loads((out / "summary.json").read_text())["camera"].startswith("replay:path=")


def test_a_replay_that_leaves_the_recorded_flight_refuses_its_scans(recorded: Path, tmp_path: Path,
                                                                    avgs_cache_dir: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    opts = replay_options(recorded, tmp_path / "other-seed")
    other = SilOptions(seed=SEED + 1, out=opts.out, gcs_url=None, overrides=FAST, timeout_s=200.0, plots=False,
                       camera=opts.camera)
    run_sil(other)
    assert opts.out is not None
    result = compare_runs(recorded, opts.out)
    assert not result["identical"]
    refused = [e for e in _events(opts.out) if e.get("kind") == "event" and e.get("event") == "scan_rejected"]
    assert refused and all("diverged" in e["text"] for e in refused)
    assert _stop(opts.out)["integrity"]["camera_refused"].get("diverged", 0) == len(refused)


# -- the replay driver on small recordings ---------------------------------------------------------

INFO = CameraInfo(driver="zenoh", model="test camera", grid=(3, 3), samples=(4, 4), sample_type=SampleType.F32,
                  tfv_half_tan=(0.5, 0.5), max_sfv_half_tan=0.5)


def _request(rid: int, center: tuple[float, float] = (0.0, 0.0)) -> ScanRequest:
    return ScanRequest(rid, center, 0.1, grid=(3, 3), samples=(4, 4), t_request_us=rid * 1_000_000)


def _record(directory: Path, requests: list[ScanRequest]) -> None:
    counter = iter(range(1, 100))

    def render(req: ScanRequest) -> Scan:
        return Scan(req, next(counter), req.t_request_us + 1_000_000,
                    np.full((3, 3, 4, 4), req.request_id / 10.0, np.float64), extra={"lod_min": 1.0})

    recorder = recording_render(render, directory, INFO)
    for r in requests:
        recorder(r)


def test_each_request_is_answered_by_the_scan_recorded_for_it(tmp_path: Path) -> None:
    _record(tmp_path, [_request(1), _request(2, (0.1, 0.0)), _request(3)])
    d = registry.create_from_spec(f"replay:path={tmp_path}")
    d.open()
    info = d.describe()
    assert info.tfv_half_tan == INFO.tfv_half_tan and "recorded from test camera" in info.model
    second = d.scan(_request(2, (0.1, 0.0)), 1.0)  # out of order: matched by the request, not the file order
    assert second is not None and second.request.request_id == 2 and second.frame_counter == 2
    assert second.t_exposure_us == 3_000_000 and second.subframes.dtype == np.float32
    assert float(second.subframes[0, 0, 0, 0]) == pytest.approx(0.2) and second.extra == {"lod_min": 1.0}
    assert d.scan(_request(7), 1.0) is None  # never recorded: missed, as it was in the run
    assert d.scan(_request(1, (0.2, 0.1)), 1.0) is None  # placed elsewhere: the replay has diverged
    assert isinstance(d, ReplayCameraDriver) and d.counters.rejections["diverged"] == 1
    late = ScanRequest(3, (0.0, 0.0), 0.1, grid=(3, 3), samples=(4, 4), t_request_us=9_000_000)
    assert d.scan(late, 1.0) is None and d.counters.rejections["diverged"] == 2
    d.close()


def test_order_mode_plays_a_recording_open_loop(tmp_path: Path) -> None:
    _record(tmp_path, [_request(1), _request(2)])
    d = registry.create_from_spec(f"replay:path={tmp_path},match=order,loop=false")
    d.open()
    got = [d.scan(_request(40 + i, (0.3, 0.3)), 1.0) for i in range(3)]
    assert [g.request.request_id if g else None for g in got] == [40, 41, None]
    assert got[0] is not None and float(got[0].subframes[0, 0, 0, 0]) == pytest.approx(0.1)
    d.close()


def test_a_recording_written_before_the_format_version_still_replays(tmp_path: Path) -> None:
    """Version 1 files: subframes, t_exposure_us, request_id, center_tan, half_width_tan (no request time)."""
    for rid in (1, 2):
        np.savez_compressed(tmp_path / f"scan_{rid:04d}.npz", subframes=np.full((3, 3, 4, 4), rid, np.float32),
                            t_exposure_us=rid * 1_000_000 + 1_000_000, request_id=rid,
                            center_tan=np.array([0.0, 0.0]), half_width_tan=0.1)
    rec = read_scan(tmp_path / "scan_0002.npz")
    assert rec.format_version == 1 and not rec.request_time_known and rec.scan.frame_counter == 2
    d = registry.create_from_spec(f"replay:path={tmp_path}")
    d.open()
    scan = d.scan(_request(2), 1.0)
    assert scan is not None and scan.t_exposure_us == 3_000_000 and scan.request.t_request_us == 2_000_000
    d.close()


def test_an_unreadable_or_future_recording_is_refused_by_name(tmp_path: Path) -> None:
    np.savez(tmp_path / "scan_0001.npz", format_version=np.int64(9), subframes=np.zeros((3, 3, 4, 4), np.float32))
    (tmp_path / "scan_0002.npz").write_bytes(b"not a zip")
    d = registry.create_from_spec(f"replay:path={tmp_path}")
    with pytest.raises(Exception, match="scan_0001.npz is not a readable recorded scan"):
        d.open()
    assert isinstance(d, ReplayCameraDriver) and d.counters.rejections == {"version": 1}


# -- exposures of several rasters (adaptive scanning) ----------------------------------------------

ADAPTIVE = (*FAST, "guidance.adaptive_scan=true")


def _multi(rid: int, fine_center: tuple[float, float] = (0.02, -0.01), zoom: float = 2.0) -> ScanRequest:
    fine = Raster(fine_center, 0.01, grid=(1, 1), samples=(6, 6), zoom=zoom)
    return ScanRequest(rid, (0.0, 0.0), 0.1, grid=(3, 3), samples=(4, 4), t_request_us=rid * 1_000_000,
                       zoom=zoom, extra_rasters=(fine, Raster((-0.03, 0.0), 0.01, (1, 1), (5, 5), zoom)))


MULTI_INFO = dataclasses.replace(INFO, max_rasters=4, zoom_max=10.0)


def _record_multi(directory: Path, requests: list[ScanRequest]) -> None:
    counter = iter(range(1, 100))

    def render(req: ScanRequest) -> Scan:
        more = tuple(np.full((*r.grid, *r.samples), req.request_id + k, np.float64)
                     for k, r in enumerate(req.extra_rasters, start=1))
        taken = dataclasses.replace(req, extra_rasters=tuple(dataclasses.replace(r, half_width_tan=0.009)
                                                             for r in req.extra_rasters))
        return Scan(taken, next(counter), req.t_request_us + 1_000_000,
                    np.full((3, 3, 4, 4), req.request_id / 10.0, np.float64), pixel_clock_hz=100e3,
                    format_version=req.format_version, extra_subframes=more)

    recorder = recording_render(render, directory, MULTI_INFO)
    for r in requests:
        recorder(r)


def test_an_exposure_of_several_rasters_is_recorded_whole(tmp_path: Path) -> None:
    _record_multi(tmp_path, [_multi(1), _request(2)])
    with np.load(tmp_path / "scan_0001.npz") as z:
        assert int(z["format_version"]) == MULTI_RASTER_RECORDING_VERSION
    with np.load(tmp_path / "scan_0002.npz") as z:  # one raster at zoom 1: the version 2 layout, as before
        assert int(z["format_version"]) == RECORDING_FORMAT_VERSION == 2
    rec = read_scan(tmp_path / "scan_0001.npz")
    assert rec.asked == _multi(1)  # as asked, every raster
    assert rec.scan.request.zoom == 2.0 and [r.half_width_tan for r in rec.scan.request.extra_rasters] == [0.009] * 2
    assert [a.shape for a in rec.scan.extra_subframes] == [(1, 1, 6, 6), (1, 1, 5, 5)]
    assert [float(a[0, 0, 0, 0]) for a in rec.scan.extra_subframes] == [2.0, 3.0]
    assert all(a.dtype == np.float32 for a in rec.scan.extra_subframes)
    assert rec.scan.format_version == 3


def test_a_multi_raster_request_is_answered_whole_and_a_different_one_refused(tmp_path: Path) -> None:
    _record_multi(tmp_path, [_multi(1), _multi(2), _multi(3)])
    d = registry.create_from_spec(f"replay:path={tmp_path}")
    d.open()
    info = d.describe()
    assert info.max_rasters == 4 and info.zoom_max == 10.0  # the recorded camera's, so the same requests pass
    got = d.scan(_multi(1), 1.0)
    assert got is not None and len(got.extra_subframes) == 2 and float(got.extra_subframes[1][0, 0, 0, 0]) == 3.0
    assert d.scan(_multi(2, fine_center=(0.05, 0.0)), 1.0) is None  # a fine raster placed elsewhere
    assert d.scan(_multi(3, zoom=3.0), 1.0) is None  # another zoom
    assert isinstance(d, ReplayCameraDriver) and d.counters.rejections["diverged"] == 2
    single = ScanRequest(3, (0.0, 0.0), 0.1, grid=(3, 3), samples=(4, 4), t_request_us=3_000_000)
    assert d.scan(single, 1.0) is None and d.counters.rejections["diverged"] == 3  # one raster, recorded three
    d.close()


def test_a_broken_extra_raster_is_refused_by_name(tmp_path: Path) -> None:
    _record_multi(tmp_path, [_multi(1)])
    path = tmp_path / "scan_0001.npz"
    with np.load(path) as z:
        fields = {k: z[k] for k in z.files}
    fields["raster2_subframes"] = np.zeros((1, 1, 4, 4), np.float32)  # not the 5 x 5 its division says
    np.savez(path, **fields)
    with pytest.raises(Exception, match=r"scan_0001.npz.*raster 2"):
        read_scan(path)


@pytest.fixture(scope="module")
def recorded_adaptive(tmp_path_factory: pytest.TempPathFactory, avgs_cache_dir: Path) -> Iterator[Path]:
    """One guided lockstep landing with adaptive scanning on (exposures of several rasters), recorded."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
        out = tmp_path_factory.mktemp("recorded-adaptive") / "run"
        run_sil(SilOptions(seed=SEED, out=out, gcs_url=None, overrides=ADAPTIVE, timeout_s=200.0, plots=False))
        yield out


def test_avgs_replay_reproduces_an_adaptive_landing(recorded_adaptive: Path, tmp_path: Path,
                                                    avgs_cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    multi = [read_scan(p) for p in list_scans(recorded_adaptive / "scans")]
    assert sum(1 for r in multi if r.scan.extra_subframes) >= 5  # the landing did read fine rasters
    requests = [e["commands"]["scan_request"] for e in _events(recorded_adaptive)
                if e.get("kind") == "cycle" and "scan_request" in e["commands"]]
    assert any(r.get("extra_rasters") for r in requests)  # and the events say where they went
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    out = tmp_path / "again"
    assert main(["replay", str(recorded_adaptive), "--out", str(out)]) == 0
    result = compare_runs(recorded_adaptive, out)
    assert result["identical"], result["first_difference"]
    assert result["touchdown"] == result["replayed_touchdown"] is not None
    assert json.loads((out / "sim.json").read_text())["frames_served"] == 0
    assert _stop(out)["scans_missing"] == _stop(recorded_adaptive)["scans_missing"]
    assert _stop(out)["integrity"]["camera_refused"] == {}
