"""Replay and OpenCV drivers: playback order, looping, end of recording, clipping at the image edge."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from avgs_fsw.camera import registry
from avgs_fsw.camera.driver import CameraUnavailableError, ScanRequestError
from avgs_fsw.camera.recorder import FrameRecorder
from avgs_fsw.core.scan import Scan, ScanRequest


def req(rid: int, center: tuple[float, float] = (0.0, 0.0), hw: float = 0.1,
        samples: tuple[int, int] = (4, 4)) -> ScanRequest:
    return ScanRequest(rid, center, hw, grid=(3, 3), samples=samples, t_request_us=rid * 10)


def test_replay_images_in_name_order_with_and_without_loop(tmp_path: Path) -> None:
    for name, level in (("b.png", 100), ("a.png", 50), ("c.png", 150)):
        cv2.imwrite(str(tmp_path / name), np.full((60, 80), level, np.uint8))
    looping = registry.create_from_spec(f"replay:path={tmp_path},sample_type=u8")
    looping.open()
    levels = [int(looping.scan(req(i), 1.0).subframes[0, 0, 0, 0]) for i in range(5)]  # type: ignore[union-attr]
    assert levels == [50, 100, 150, 50, 100]
    looping.close()
    once = registry.create_from_spec(f"replay:path={tmp_path}/*.png,loop=false")
    once.open()
    assert [once.scan(req(i), 1.0) is not None for i in range(4)] == [True, True, True, False]
    once.close()


def test_replay_clips_at_the_image_edge(tmp_path: Path) -> None:
    ramp = np.tile(np.linspace(0, 255, 80).astype(np.uint8), (60, 1))
    cv2.imwrite(str(tmp_path / "ramp.png"), ramp)
    d = registry.create_from_spec(f"replay:path={tmp_path},fov_deg=90")
    d.open()
    tu, tv = d.describe().tfv_half_tan
    assert tu == pytest.approx(1.0) and tv == pytest.approx(0.75)
    scan = d.scan(req(1, center=(2.0, 0.0), hw=0.2), 1.0)
    assert scan is not None and scan.request.center_tan == pytest.approx((0.8, 0.0))
    assert scan.subframes[:, 2].mean() > 0.95  # the right edge of the ramp is the bright end
    d.close()


def test_replay_of_recorded_frames_keeps_their_placement(tmp_path: Path) -> None:
    rec = FrameRecorder(tmp_path)
    for i in range(2):
        r = ScanRequest(i, (0.1 * i, 0.0), 0.05, grid=(3, 3), samples=(4, 4), t_request_us=1000 * i)
        rec.write_scan(Scan(r, 40 + i, 1000 * i + 250, np.full((3, 3, 4, 4), i, np.uint16),
                            camera_pos_ned_m=(0.0, 0.0, -50.0 - i)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame_000000.avgf", "frame_000001.avgf"]
    d = registry.create_from_spec(f"replay:path={tmp_path}")
    d.open()
    first = d.scan(req(7), 1.0)
    second = d.scan(req(8), 1.0)
    assert first is not None and second is not None
    assert first.request.request_id == 7 and first.request.t_request_us == 70
    assert second.request.center_tan == (0.1, 0.0)  # where it was taken, not where asked
    assert second.camera_pos_ned_m == (0.0, 0.0, -51.0)
    assert second.t_exposure_us == 80 + 250 and second.frame_counter > first.frame_counter
    with pytest.raises(ScanRequestError, match="scans only"):
        d.scan(req(9, samples=(8, 8)), 1.0)
    d.close()


def test_replay_with_nothing_to_play(tmp_path: Path) -> None:
    (tmp_path / "readme.txt").write_text("x")
    d = registry.create_from_spec(f"replay:path={tmp_path}")
    with pytest.raises(CameraUnavailableError, match="no recorded frames"):
        d.open()
    with pytest.raises(CameraUnavailableError, match="no path"):
        registry.create("replay").open()


def test_opencv_video_loops_or_ends(tmp_path: Path) -> None:
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (64, 48))
    assert w.isOpened()
    for i in range(3):
        w.write(np.full((48, 64, 3), 50 * (i + 1), np.uint8))
    w.release()
    d = registry.create_from_spec(f"opencv:device={path},sample_type=u8")
    d.open()
    got = [d.scan(req(i), 2.0) for i in range(5)]
    assert [int(s.subframes[1, 1, 0, 0]) for s in got if s is not None] == [50, 100, 150, 50, 100]
    d.close()
    d = registry.create_from_spec(f"opencv:device={path},loop=false")
    d.open()
    assert [d.scan(req(i), 2.0) is not None for i in range(4)] == [True, True, True, False]
    d.close()
    with pytest.raises(CameraUnavailableError):
        registry.create_from_spec(f"opencv:device={tmp_path}/missing.avi").open()
