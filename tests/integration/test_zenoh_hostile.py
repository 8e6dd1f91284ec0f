"""The Zenoh camera link on a hostile mesh: rogue peers, forged and replayed frames, floods, authentication.

Real sessions on loopback throughout. The genuine camera server runs in its
own process where the test is about the wire; the rogue is a session of the
test process that the driver is connected to (a peer on the configured mesh):
it sees every scan query, its nonce included, and answers faster than the
genuine server (which waits a little before each reply). The rogue speaks the
bytes of docs/icd-zenoh.md, not the package's decoder.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import shutil
import socket
import struct
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import zenoh

from avgs_fsw.camera.driver import CameraInfo, CameraUnavailableError
from avgs_fsw.camera.wire import FRAME_HEADER, decode_request, encode_frame
from avgs_fsw.camera.zenoh_driver import (
    ZenohCameraDriver,
    ZenohCameraOptions,
    camera_keys,
    zenoh_config,
)
from avgs_fsw.core.scan import Scan, ScanRequest
from sim_bridge.camera_server import (
    CameraServer,
    CameraServerOptions,
    RampRenderer,
    synthetic_info,
    synthetic_server_process,
)

pytestmark = pytest.mark.timeout(90)

REQUEST_NONCE_OFFSET = 56
"""Where the request carries its nonce (docs/icd-zenoh.md)."""
FRAME_NONCE_OFFSET = 160
"""Where the frame header echoes it."""
SAMPLES = (20, 20)
ROGUE_STREAM = 0x0BAD0BAD


def free_endpoint(proto: str = "tcp") -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{proto}/127.0.0.1:{s.getsockname()[1]}"


def request(rid: int, *, hw: float = 0.2) -> ScanRequest:
    return ScanRequest(request_id=rid, center_tan=(0.05, -0.02), half_width_tan=hw, grid=(3, 3),
                       samples=SAMPLES, t_request_us=rid * 1_000_000)


def genuine_samples(req: ScanRequest) -> npt.NDArray[np.generic]:
    """What the genuine (synthetic ramp) server alone answers to `req`."""
    return np.asarray(RampRenderer(synthetic_info(samples=SAMPLES))(req).subframes)


def driver(*endpoints: str, vehicle: str, open_timeout_s: float = 15.0, config: str = "") -> ZenohCameraDriver:
    return ZenohCameraDriver(ZenohCameraOptions(endpoint=endpoints, vehicle=vehicle,
                                                open_timeout_s=open_timeout_s, config=config))


def wait_until(cond: Callable[[], bool], timeout_s: float, every_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(every_s)
    return True


# -- A: only the configured endpoints ---------------------------------------------------------

@contextlib.contextmanager
def opened(cfg: zenoh.Config) -> Iterator[zenoh.Session]:
    session = zenoh.open(cfg)
    try:
        yield session
    finally:
        session.close()


def test_a_session_uses_only_its_configured_endpoints() -> None:
    """A connects to B only; C listens and connects to B: gossip would hand A to C. It must not."""
    eb, ec = free_endpoint(), free_endpoint()
    with (opened(zenoh_config(listen=[eb])) as b,
          opened(zenoh_config(listen=[ec], connect=[eb])) as c,
          opened(zenoh_config(connect=[eb])) as a):
        a.declare_queryable("hostile/gossip/a", lambda q: q.reply("hostile/gossip/a", b"from A"))
        zid_a, zid_b, zid_c = str(a.info.zid()), str(b.info.zid()), str(c.info.zid())
        assert wait_until(lambda: {zid_a, zid_c} <= {str(z) for z in b.info.peers_zid()}, 10.0)
        # gossip, when on, connects A and C within a few hundred ms: watch for two seconds
        learned: set[str] = set()
        reached: list[bytes] = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not learned and not reached:
            learned = {str(z) for z in a.info.peers_zid()} - {zid_b}
            reached = [r.ok.payload.to_bytes() for r in c.get("hostile/gossip/a", timeout=0.2) if r.ok]
            time.sleep(0.05)
        assert learned == set(), f"A connected to peers it was never given: {learned} (C is {zid_c})"
        assert reached == [], "C reached A's queryable through a peer A was never configured with"
        assert {str(z) for z in a.info.peers_zid()} == {zid_b}


def test_config_keeps_to_the_given_endpoints(tmp_path: Path) -> None:
    cfg = zenoh_config(connect=["tcp/127.0.0.1:1"])
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("listen/endpoints") == "[]"
    # a config file that says nothing about listening gets no implicit listen endpoint either
    (tmp_path / "plain.json5").write_text("{ /* auth or TLS only */ }\n")
    cfg = zenoh_config(connect=["tcp/127.0.0.1:1"], config_file=str(tmp_path / "plain.json5"))
    assert cfg.get_json("listen/endpoints") == "[]"
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    # a file that turns gossip on is overridden unless scouting is asked for; its listen list is kept
    (tmp_path / "gossip.json5").write_text(
        '{ scouting: { gossip: { enabled: true } }, listen: { endpoints: ["tcp/127.0.0.1:7"] } }\n')
    cfg = zenoh_config(config_file=str(tmp_path / "gossip.json5"))
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    assert cfg.get_json("listen/endpoints") == '["tcp/127.0.0.1:7"]'
    cfg = zenoh_config(scouting=True)
    assert cfg.get_json("scouting/multicast/enabled") == "true"
    assert cfg.get_json("scouting/gossip/enabled") == "true"


# -- a rogue on the mesh ---------------------------------------------------------------------

class Rogue:
    """A session answering scan queries on a camera's key, one attack at a time (`case`).

    Its frames hold the inverted ramp, so a frame of its own that got through
    shows in the samples.
    """

    def __init__(self, listen: str, vehicle: str, info: CameraInfo) -> None:
        self.case = "silent"
        self.answered: Counter[str] = Counter()
        self.forged_stream_id = 0
        self.keys = camera_keys(vehicle)
        self.info = info
        self.render = RampRenderer(info)
        self._counter = 1_000_000
        self._oversize: bytes | None = None
        self.session = zenoh.open(zenoh_config(listen=[listen]))
        self.session.declare_queryable(self.keys.scan, self._on_query)

    def close(self) -> None:
        self.session.close()

    def frame(self, req: ScanRequest, nonce: int, *, stream_id: int = ROGUE_STREAM,
              t_exposure_us: int | None = None, nan: bool = False) -> bytes:
        scan = self.render(req)
        sub = np.array(1.0 - np.asarray(scan.subframes), dtype=np.float32)
        if nan:
            sub[1, 1, 3, 4] = math.nan
        self._counter += 1
        scan = dataclasses.replace(scan, subframes=sub, frame_counter=self._counter,
                                   t_exposure_us=req.t_request_us if t_exposure_us is None else t_exposure_us)
        data = bytearray(encode_frame(scan, stream_id=stream_id))
        if FRAME_HEADER.size >= FRAME_NONCE_OFFSET + 8:
            struct.pack_into("<Q", data, FRAME_NONCE_OFFSET, nonce)
        return bytes(data)

    def oversize(self, req: ScanRequest) -> bytes:
        """About 50 MB: a well-formed header announcing a raster far larger than the one asked for."""
        if self._oversize is None:
            big = dataclasses.replace(req, samples=(1000, 1400))
            sub = np.zeros((3, 3, 1000, 1400), dtype=np.float32)
            self._oversize = encode_frame(Scan(request=big, frame_counter=1, t_exposure_us=req.t_request_us,
                                               subframes=sub), stream_id=ROGUE_STREAM)
        return self._oversize

    def _on_query(self, query: zenoh.Query) -> None:
        if query.payload is None or self.case == "silent":
            return
        data = query.payload.to_bytes()
        req = decode_request(data)
        nonce = struct.unpack_from("<Q", data, REQUEST_NONCE_OFFSET)[0] if len(data) >= 64 else 0
        case = self.case
        reply: bytes | None
        if case == "garbage":
            reply = b"\x00garbage" * 40
        elif case == "truncated":
            reply = self.frame(req, nonce)[:-100]
        elif case == "oversize":
            reply = self.oversize(req)
        elif case == "nan":
            reply = self.frame(req, nonce, nan=True)
        elif case == "old":
            reply = self.frame(req, nonce, t_exposure_us=req.t_request_us - 5_000_000)
        elif case == "late":
            reply = self.frame(req, nonce, t_exposure_us=req.t_request_us + 3_600_000_000)
        elif case == "wrong_nonce":
            reply = self.frame(req, nonce ^ 0x5A5A)
        elif case == "own_stream":
            reply = self.frame(req, nonce)
        elif case == "forged_stream":
            reply = self.frame(req, nonce, stream_id=self.forged_stream_id)
        elif case == "error":
            reply = None
        else:
            raise AssertionError(f"unknown rogue case {case}")
        self.answered[case] += 1
        if reply is None:
            query.reply_err("camera fault, use the last frame")
        else:
            query.reply(self.keys.scan, reply)


@dataclass
class Mesh:
    cam: ZenohCameraDriver
    rogue: Rogue
    next_id: int = 1

    def next_request(self) -> ScanRequest:
        self.next_id += 1
        return request(self.next_id)


@pytest.fixture(scope="module")
def mesh() -> Iterator[Mesh]:
    genuine_ep, rogue_ep = free_endpoint(), free_endpoint()
    info = synthetic_info(samples=SAMPLES)
    rogue = Rogue(rogue_ep, "mesh", info)
    try:
        with synthetic_server_process(genuine_ep, vehicle="mesh", args=["--samples", "20x20", "--delay-s", "0.05"]):
            cam = driver(genuine_ep, rogue_ep, vehicle="mesh")
            with cam:
                alone = cam.scan(request(1), 5.0)  # the rogue is silent: what the genuine server gives
                assert alone is not None
                np.testing.assert_array_equal(alone.subframes, genuine_samples(request(1)))
                assert cam.rejected_frames == 0
                assert cam.stream_id is not None
                rogue.forged_stream_id = cam.stream_id
                yield Mesh(cam, rogue)
    finally:
        rogue.close()


ROGUE_CASES = [
    ("garbage", "magic"),
    ("truncated", "size"),
    ("oversize", "oversize"),
    ("nan", "samples"),
    ("old", "stale"),
    ("late", "stale"),
    ("wrong_nonce", "nonce"),
    ("own_stream", "foreign_stream"),
    ("forged_stream", "foreign_stream"),
    ("error", "error_reply"),
]


@pytest.mark.parametrize(("case", "reason"), ROGUE_CASES)
def test_a_rogue_reply_is_refused_and_the_genuine_frame_used(mesh: Mesh, case: str, reason: str) -> None:
    cam, rogue = mesh.cam, mesh.rogue
    rogue.case = case
    before = Counter(cam.counters.rejections)
    refused, answered, scans = cam.rejected_frames, rogue.answered[case], cam.counters.scans
    req = mesh.next_request()
    try:
        scan = cam.scan(req, 10.0)
    finally:
        rogue.case = "silent"
    assert rogue.answered[case] == answered + 1, "the rogue did not answer this query"
    assert scan is not None, f"no frame used ({cam.counters.last_rejection})"
    np.testing.assert_array_equal(scan.subframes, genuine_samples(req))
    assert scan.request.request_id == req.request_id
    assert cam.counters.rejections[reason] == before[reason] + 1, (reason, cam.counters.rejections)
    assert cam.rejected_frames == refused + 1, cam.counters.rejections
    assert cam.counters.scans == scans + 1


def test_every_rogue_answer_in_a_row_never_steers(mesh: Mesh) -> None:
    """The same attacks back to back: the genuine frame every time, one refusal each."""
    cam, rogue = mesh.cam, mesh.rogue
    refused = cam.rejected_frames
    for case, _ in ROGUE_CASES:
        rogue.case = case
        req = mesh.next_request()
        scan = cam.scan(req, 10.0)
        assert scan is not None, (case, cam.counters.last_rejection)
        np.testing.assert_array_equal(scan.subframes, genuine_samples(req))
    rogue.case = "silent"
    assert cam.rejected_frames == refused + len(ROGUE_CASES)


# -- camera sessions: pinned at open, re-pinned after a genuine restart only ------------------

def in_process_server(ep: str, vehicle: str, stream_id: int, *, threaded: bool = True) -> CameraServer:
    info = synthetic_info(samples=SAMPLES)
    server = CameraServer(RampRenderer(info), info, CameraServerOptions(vehicle=vehicle, listen=(ep,)),
                          stream_id=stream_id)
    server.start(threaded=threaded)
    return server


def test_open_fails_when_two_camera_sessions_answer() -> None:
    e1, e2 = free_endpoint(), free_endpoint()
    s1 = in_process_server(e1, "twins", 0x1111AAAA)
    s2 = in_process_server(e2, "twins", 0x2222BBBB)
    cam = driver(e1, e2, vehicle="twins", open_timeout_s=5.0)
    try:
        with pytest.raises(CameraUnavailableError) as exc:
            cam.open()
        text = str(exc.value)
        assert "\n" not in text
        assert "0x1111aaaa" in text.lower() and "0x2222bbbb" in text.lower(), text
    finally:
        cam.close()
        s1.stop()
        s2.stop()


def test_frames_of_another_stream_are_refused_while_the_pinned_one_lives() -> None:
    """The pinned server is alive but slow (poll mode, never polled); a rogue answers with its own stream."""
    ep, rogue_ep = free_endpoint(), free_endpoint()
    server = in_process_server(ep, "stall", 0x5151, threaded=False)
    rogue = Rogue(rogue_ep, "stall", synthetic_info(samples=SAMPLES))
    cam = driver(ep, rogue_ep, vehicle="stall")
    try:
        cam.open()
        assert cam.stream_id == 0x5151
        rogue.case = "own_stream"
        for rid in (1, 2):
            assert cam.scan(request(rid), 0.5) is None
        assert rogue.answered["own_stream"] == 2
        assert cam.counters.rejections["foreign_stream"] == 2
        assert cam.stream_id == 0x5151 and cam.restarts == 0
    finally:
        cam.close()
        rogue.close()
        server.stop()


def test_a_restarted_camera_server_is_pinned_again(caplog: pytest.LogCaptureFixture) -> None:
    ep = free_endpoint()
    first = in_process_server(ep, "restart", 0x1111)
    cam = driver(ep, vehicle="restart")
    try:
        cam.open()
        assert cam.stream_id == 0x1111
        assert cam.scan(request(1), 2.0) is not None
        first.stop()
        assert cam.scan(request(2), 0.5) is None
        with (caplog.at_level(logging.INFO, logger="avgs_fsw.camera.zenoh_driver"),
              in_process_server(ep, "restart", 0x2222)):
            got: Scan | None = None
            rid = 3
            deadline = time.monotonic() + 15.0
            while got is None and time.monotonic() < deadline:
                got = cam.scan(request(rid), 0.5)
                rid += 1
            assert got is not None, f"no scan from the restarted server ({cam.counters.last_rejection})"
            assert got.frame_counter == 1
            np.testing.assert_array_equal(got.subframes, genuine_samples(request(rid - 1)))
        assert cam.stream_id == 0x2222 and cam.restarts == 1
        assert "camera server restarted" in caplog.text
        assert cam.counters.rejections["foreign_stream"] == 0
    finally:
        cam.close()
        first.stop()


# -- the server under a flood ----------------------------------------------------------------

def flood(session: zenoh.Session, key: str, payloads: list[bytes], replies: Counter[str]) -> None:
    """Send one query per payload without waiting; `replies` counts what comes back."""
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:
        with lock:
            if reply.ok is not None:
                replies["ok"] += 1
            else:
                replies[reply.err.payload.to_string().split(":")[0] if reply.err else "?"] += 1

    for p in payloads:
        session.get(key, on_reply, payload=p, timeout=30.0)


def garbage_payloads(n: int) -> list[bytes]:
    """Empty, short, wrong magic, wrong version, one byte too long, random; three of a megabyte."""
    rng = np.random.default_rng(7)
    kinds = [b"", b"AVGQ", b"\xff" * 64, b"AVGQ" + b"\x00" * 60, b"A" * 65]
    out = [kinds[i % len(kinds)] if i % 7 else rng.bytes(int(rng.integers(1, 200))) for i in range(n)]
    for i in (1, n // 2, n - 1):
        out[i] = b"x" * 1_000_000
    return out


def test_a_flood_of_bad_queries_is_bounded_and_counted() -> None:
    """A server left unpolled queues 32 queries and answers the rest 'busy'; the queued are refused after."""
    ep, flood_ep = free_endpoint(), free_endpoint()
    server = in_process_server(ep, "flood", 0x7777, threaded=False)
    n = 2000
    replies: Counter[str] = Counter()
    try:
        with opened(zenoh_config(connect=[ep], listen=[flood_ep])) as attacker:
            flood(attacker, camera_keys("flood").scan, garbage_payloads(n), replies)
            assert wait_until(lambda: server.counts()["queries"] == n, 30.0), server.counts()
            c = server.counts()
            assert c["dropped_queries"] == n - server.options.max_pending_queries == n - 32, c
            assert server.poll(0.0) == 32
            c = server.counts()
            assert c == {"queries": n, "frames_served": 0, "bad_requests": 32, "render_errors": 0,
                         "dropped_queries": n - 32}, c
            assert wait_until(lambda: sum(replies.values()) == n, 30.0), replies
            assert replies["busy"] == n - 32 and replies["bad request"] == 32, replies
    finally:
        server.stop()


def test_a_threaded_server_survives_a_flood_and_still_serves() -> None:
    ep = free_endpoint()
    server = in_process_server(ep, "flood2", 0x8888)
    n = 3000
    replies: Counter[str] = Counter()
    try:
        with opened(zenoh_config(connect=[ep])) as attacker, driver(ep, vehicle="flood2") as cam:
            flood(attacker, camera_keys("flood2").scan, garbage_payloads(n), replies)
            assert wait_until(lambda: server.counts()["queries"] >= n, 30.0), server.counts()
            assert wait_until(lambda: sum(replies.values()) == n, 30.0), replies
            c = server.counts()
            assert c["bad_requests"] + c["dropped_queries"] == n == c["queries"] and c["frames_served"] == 0, c
            assert replies["ok"] == 0 and replies["bad request"] == c["bad_requests"], replies
            assert replies["busy"] == c["dropped_queries"], replies
            scan = cam.scan(request(9), 5.0)
            assert scan is not None and server.counts()["frames_served"] == 1
            np.testing.assert_array_equal(scan.subframes, genuine_samples(request(9)))
    finally:
        server.stop()


# -- Zenoh's own authentication and encryption through a config file ---------------------------

def write_usrpwd(path: Path, user: str, password: str, dictionary: Path) -> str:
    path.write_text(f'{{ transport: {{ auth: {{ usrpwd: {{ user: "{user}", password: "{password}", '
                    f'dictionary_file: "{dictionary}" }} }} }} }}\n')
    return str(path)


def test_usrpwd_authentication_admits_the_right_password_only(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("camera:cam-secret\nfsw:fsw-secret\n")
    server_cfg = write_usrpwd(tmp_path / "camera.json5", "camera", "cam-secret", users)
    good_cfg = write_usrpwd(tmp_path / "fsw.json5", "fsw", "fsw-secret", users)
    bad_cfg = write_usrpwd(tmp_path / "intruder.json5", "fsw", "guessed", users)
    ep = free_endpoint()
    with synthetic_server_process(ep, vehicle="auth", args=["--samples", "20x20", "--config", server_cfg]):
        with driver(ep, vehicle="auth", config=good_cfg) as cam:
            scan = cam.scan(request(1), 5.0)
            assert scan is not None
            np.testing.assert_array_equal(scan.subframes, genuine_samples(request(1)))
        intruder = driver(ep, vehicle="auth", config=bad_cfg, open_timeout_s=1.0)
        with pytest.raises(CameraUnavailableError, match="no camera server answered"):
            intruder.open()
        intruder.close()
        anonymous = driver(ep, vehicle="auth", open_timeout_s=1.0)
        with pytest.raises(CameraUnavailableError):
            anonymous.open()
        anonymous.close()


ACL = """{
  transport: { auth: { usrpwd: { user: "camera", password: "cam-secret", dictionary_file: "%s" } } },
  access_control: {
    enabled: true,
    default_permission: "deny",
    rules: [
      { id: "asked", permission: "allow", flows: ["ingress"], messages: ["query"],
        key_exprs: ["avgs/acl/camera/scan", "avgs/acl/camera/info"] },
      { id: "answers", permission: "allow", flows: ["egress"], messages: ["declare_queryable", "reply"],
        key_exprs: ["avgs/acl/camera/**"] },
    ],
    subjects: [{ id: "flight software", usernames: ["fsw"] }],
    policies: [{ rules: ["asked", "answers"], subjects: ["flight software"] }],
  },
}
"""


def test_access_control_serves_the_flight_software_user_only(tmp_path: Path) -> None:
    """The example of docs/icd-zenoh.md: an authenticated user outside the policy is not answered."""
    users = tmp_path / "users.txt"
    users.write_text("camera:cam-secret\nfsw:fsw-secret\nviewer:view-secret\n")
    (tmp_path / "camera.json5").write_text(ACL % users)
    fsw_cfg = tmp_path / "fsw.json5"
    fsw_cfg.write_text('{ transport: { auth: { usrpwd: { user: "fsw", password: "fsw-secret" } } } }\n')
    viewer_cfg = tmp_path / "viewer.json5"
    viewer_cfg.write_text('{ transport: { auth: { usrpwd: { user: "viewer", password: "view-secret" } } } }\n')
    ep = free_endpoint()
    with synthetic_server_process(ep, vehicle="acl",
                                  args=["--samples", "20x20", "--config", str(tmp_path / "camera.json5")]):
        with driver(ep, vehicle="acl", config=str(fsw_cfg)) as cam:
            assert cam.scan(request(1), 5.0) is not None
        viewer = driver(ep, vehicle="acl", config=str(viewer_cfg), open_timeout_s=1.0)
        with pytest.raises(CameraUnavailableError, match="no camera server answered"):
            viewer.open()
        viewer.close()


def make_certificates(d: Path) -> None:
    """A test CA and a server certificate for 127.0.0.1 signed by it (openssl)."""
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=avgs test ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out", "server.csr",
        "-subj", "/CN=127.0.0.1")
    (d / "san.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    run("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", "server.pem", "-days", "2", "-extfile", "san.cnf")


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed: no test certificates")
def test_a_tls_link_carries_scans_and_refuses_an_unknown_ca(tmp_path: Path) -> None:
    make_certificates(tmp_path)
    server_cfg = tmp_path / "camera.json5"
    server_cfg.write_text(f'{{ transport: {{ link: {{ tls: {{ root_ca_certificate: "{tmp_path}/ca.pem", '
                          f'listen_private_key: "{tmp_path}/server.key", '
                          f'listen_certificate: "{tmp_path}/server.pem" }} }} }} }}\n')
    fsw_cfg = tmp_path / "fsw.json5"
    fsw_cfg.write_text(f'{{ transport: {{ link: {{ tls: {{ root_ca_certificate: "{tmp_path}/ca.pem" }} }} }} }}\n')
    wrong_cfg = tmp_path / "wrong-ca.json5"
    wrong_cfg.write_text(f'{{ transport: {{ link: {{ tls: {{ root_ca_certificate: "{tmp_path}/server.pem" }} }} }} }}\n')
    ep = free_endpoint("tls")
    with synthetic_server_process(ep, vehicle="tls", args=["--samples", "20x20", "--config", str(server_cfg)]):
        with driver(ep, vehicle="tls", config=str(fsw_cfg)) as cam:
            scan = cam.scan(request(1), 5.0)
            assert scan is not None
            np.testing.assert_array_equal(scan.subframes, genuine_samples(request(1)))
        stranger = driver(ep, vehicle="tls", config=str(wrong_cfg), open_timeout_s=1.0)
        with pytest.raises(CameraUnavailableError):
            stranger.open()
        stranger.close()
