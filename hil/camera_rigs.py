"""Contract rigs of the drivers that ship with avgs (entry-point group `avgs.camera_driver_rigs`).

Each sets up a device the contract clauses (avgs_fsw.camera.contract) can
test, with a scene whose subframe means are known: the synthetic ramp camera
server in a separate process for zenoh (stalled with SIGSTOP), ramp images
for replay, a ramp video for opencv.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from avgs_fsw.camera.contract import ClauseSkipped, ContractRig, RigFactory
from avgs_fsw.core.scan import ScanRequest
from hil.procs import free_port

RAMP_TFV_DEG = 60.0
RAMP_T = math.tan(math.radians(RAMP_TFV_DEG) / 2.0)
IMAGE_W, IMAGE_H = 640, 480



def ramp_means(request: ScanRequest) -> npt.NDArray[np.float64]:
    """The ramp scene at each subframe's centre: its mean, the scene being linear."""
    from sim_bridge.camera_server import ramp_value

    rows, cols = request.grid
    cu, cv = request.center_tan
    hw = request.half_width_tan
    uc = cu - hw + (np.arange(cols) + 0.5) * (2.0 * hw / cols)
    vc = cv - hw + (np.arange(rows) + 0.5) * (2.0 * hw / rows)
    return ramp_value(uc[None, :], vc[:, None], (RAMP_T, RAMP_T))


def ramp_image() -> npt.NDArray[np.float64]:
    """The ramp as a 640 x 480 picture, mapped as `avgs_fsw.camera.image_sampling` documents."""
    from sim_bridge.camera_server import ramp_value

    f = (IMAGE_W / 2.0) / RAMP_T  # 60 deg across the width
    u = (np.arange(IMAGE_W) + 0.5 - IMAGE_W / 2.0) / f
    v = (np.arange(IMAGE_H) + 0.5 - IMAGE_H / 2.0) / f
    return ramp_value(u[None, :], v[:, None], (RAMP_T, RAMP_T))


@contextlib.contextmanager
def zenoh_rig(workdir: Path) -> Iterator[ContractRig]:
    """The synthetic ramp camera server as a separate process on a free loopback port."""
    from sim_bridge.camera_server import synthetic_server_process

    endpoint = f"tcp/127.0.0.1:{free_port(kind=socket.SOCK_STREAM)}"
    with synthetic_server_process(endpoint, vehicle="contract",
                                  args=["--tfv-deg", str(RAMP_TFV_DEG)]) as proc:

        @contextlib.contextmanager
        def stall() -> Iterator[None]:
            os.kill(proc.pid, signal.SIGSTOP)
            try:
                yield
            finally:
                os.kill(proc.pid, signal.SIGCONT)

        yield ContractRig(options={"endpoint": endpoint, "vehicle": "contract", "open_timeout_s": 15.0},
                          stall=stall, expected_means=ramp_means, mean_tolerance=1e-5)


@contextlib.contextmanager
def replay_rig(workdir: Path) -> Iterator[ContractRig]:
    """The ramp as a 16-bit PNG, a float .npy and a colour BMP (and a text file to ignore)."""
    import cv2

    img = ramp_image()
    d = workdir / "images"
    d.mkdir()
    cv2.imwrite(str(d / "a_view.png"), np.rint(img * 65535).astype(np.uint16))
    np.save(d / "b_view.npy", img.astype(np.float32))
    gray8 = np.rint(img * 255).astype(np.uint8)
    cv2.imwrite(str(d / "c_view.bmp"), cv2.merge([gray8, gray8, gray8]))
    (d / "notes.txt").write_text("not an image: ignored\n")
    yield ContractRig(options={"path": str(d), "fov_deg": RAMP_TFV_DEG},
                      expected_means=ramp_means, mean_tolerance=0.004)


def write_ramp_video(workdir: Path) -> tuple[Path, float] | None:
    """A few ramp frames as a video file, and the tolerance its codec allows (None: no codec)."""
    import cv2

    gray8 = np.rint(ramp_image() * 255).astype(np.uint8)
    frame = cv2.merge([gray8, gray8, gray8])
    # FFV1 is lossless and written by opencv-python-headless; MJPG is the lossy fallback
    for fourcc, name, tolerance in (("FFV1", "ramp.avi", 0.004), ("MJPG", "ramp_mjpg.avi", 0.03)):
        path = workdir / name
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc),  # type: ignore[attr-defined]
                                 10.0, (IMAGE_W, IMAGE_H))
        ok = writer.isOpened()
        if ok:
            for _ in range(4):
                writer.write(frame)
        writer.release()
        if ok:
            return path, tolerance
    return None


@contextlib.contextmanager
def opencv_rig(workdir: Path) -> Iterator[ContractRig]:
    """A looping ramp video (lossless FFV1, else MJPG)."""
    video = write_ramp_video(workdir)
    if video is None:
        raise ClauseSkipped("no video codec writable here for the opencv rig")
    yield ContractRig(options={"device": str(video[0]), "fov_deg": RAMP_TFV_DEG, "loop": True},
                      expected_means=ramp_means, mean_tolerance=video[1])


SHIPPED_RIGS: dict[str, RigFactory] = {"zenoh": zenoh_rig, "replay": replay_rig, "opencv": opencv_rig}
"""The rigs above by driver name (also registered as entry points)."""
