"""MAVLink signing without a network: keys from files and the environment, signatures, state across restarts."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.link import LinkError
from avgs_fsw.link.signing import (
    SigningError,
    SigningState,
    key_fingerprint,
    load_signing_key,
    sign_packet,
    signing_time_10us,
    state_dir,
    state_path,
)

KEY = bytes(range(32))
WALL_S = 1_700_000_000.0


def _key_file(tmp_path: Path, data: bytes | str, mode: int = 0o600, name: str = "mavlink.key") -> Path:
    p = tmp_path / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    p.chmod(mode)
    return p


class _Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _packet(key: bytes | None = None, timestamp: int = 0, system: int = 1, component: int = 1) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp
    return bytes(mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav))


def _accepts(key: bytes, packet: bytes) -> bool:
    """What pymavlink's own signature check says of a packet (an independent verifier)."""
    parser = mavlink2.MAVLink(None)
    parser.signing.secret_key = key
    parser.robust_parsing = True
    msgs = parser.parse_buffer(packet) or []
    return [m.get_type() for m in msgs] == ["HEARTBEAT"]


# ---------------------------------------------------------------------------
# keys


def test_keys_load_from_hex_raw_or_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert load_signing_key(_key_file(tmp_path, f"  {KEY.hex()}\n", name="hex")) == KEY
    assert load_signing_key(_key_file(tmp_path, KEY.hex().upper(), name="upper")) == KEY
    assert load_signing_key(_key_file(tmp_path, KEY, name="raw")) == KEY
    monkeypatch.delenv("AVGS_TEST_KEY", raising=False)
    assert load_signing_key(env="AVGS_TEST_KEY") is None
    monkeypatch.setenv("AVGS_TEST_KEY", KEY.hex())
    assert load_signing_key(env="AVGS_TEST_KEY") == KEY
    assert load_signing_key(_key_file(tmp_path, bytes(32), name="file-first"), env="AVGS_TEST_KEY") == bytes(32)


@pytest.mark.parametrize(
    ("data", "mode", "why"),
    [
        (KEY.hex()[:-1], 0o600, "holds 63 hex digits; a key is 32 bytes = 64 hex digits"),
        (KEY.hex() + "00", 0o600, "holds 66 hex digits"),
        ("0123456789abcdef" * 2, 0o600, "holds 32 hex digits"),  # 32 bytes, but a hex text of a 16-byte key
        ("not a key\n", 0o600, "holds 10 bytes that are neither hex digits nor a raw key"),
        ("g" * 64, 0o600, "holds 64 bytes that are neither hex digits nor a raw key"),
        (bytes(31), 0o600, "holds 31 bytes that are neither hex digits nor a raw key"),
        (KEY.hex(), 0o644, "mode 644 lets group or others at it; chmod 600 "),
        (KEY.hex(), 0o620, "chmod 600"),
    ],
)
def test_bad_key_files_are_refused_in_one_line(tmp_path: Path, data: str | bytes, mode: int, why: str) -> None:
    path = _key_file(tmp_path, data, mode)
    with pytest.raises(SigningError) as info:
        load_signing_key(path)
    message = str(info.value)
    assert why in message and str(path) in message and "\n" not in message
    assert isinstance(info.value, LinkError)
    assert KEY.hex() not in message


def test_missing_and_odd_key_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(SigningError, match=f"signing key file {tmp_path / 'nope'}: no such file"):
        load_signing_key(tmp_path / "nope")
    with pytest.raises(SigningError, match="not a regular file"):
        load_signing_key(tmp_path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_an_unreadable_key_file_is_named(tmp_path: Path) -> None:
    path = _key_file(tmp_path, KEY.hex(), 0o000)
    with pytest.raises(SigningError, match="cannot read it"):
        load_signing_key(path)


@pytest.mark.parametrize(("value", "why"), [("abcd", "holds 4 hex digits"), ("zz" * 32, "not hex digits")])
def test_a_bad_key_variable_is_named(monkeypatch: pytest.MonkeyPatch, value: str, why: str) -> None:
    monkeypatch.setenv("AVGS_SIGNING_KEY", value)
    with pytest.raises(SigningError) as info:
        load_signing_key()
    assert str(info.value).startswith("environment variable AVGS_SIGNING_KEY: ") and why in str(info.value)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------
# signatures


def test_signatures_check_out_with_pymavlink() -> None:
    unsigned = _packet()
    signed = sign_packet(unsigned, KEY, 12345)
    assert signed is not None and _accepts(KEY, signed) and not _accepts(bytes(32), signed)
    resigned = sign_packet(_packet(bytes(32), 99), KEY, 12346)  # another key's signature replaced
    assert resigned is not None and _accepts(KEY, resigned)
    assert sign_packet(b"\xfd\x01junk", KEY, 1) is None


def test_signing_time_counts_10_us_from_2015() -> None:
    assert signing_time_10us(1420070400.0) == 0
    assert signing_time_10us(1420070401.0) == 100_000
    assert signing_time_10us(0.0) == 0


# ---------------------------------------------------------------------------
# state across restarts


def test_state_lives_where_the_environment_says() -> None:
    assert state_dir({"AVGS_STATE_DIR": "/x", "XDG_STATE_HOME": "/y", "HOME": "/h"}) == Path("/x")
    assert state_dir({"XDG_STATE_HOME": "/y", "HOME": "/h"}) == Path("/y/avgs")
    assert state_dir({"HOME": "/h"}) == Path("/h/.local/state/avgs")
    path = state_path("fsw", KEY, {"AVGS_STATE_DIR": "/x"})
    assert path == Path(f"/x/mavlink-signing-fsw-{key_fingerprint(KEY)}.json")
    assert len(key_fingerprint(KEY)) == 8 and KEY.hex()[:8] not in path.name


def test_a_restarted_receiver_refuses_what_it_refused_before(tmp_path: Path) -> None:
    clock = _Clock()
    path = tmp_path / "state" / "fsw.json"
    now = signing_time_10us(WALL_S)
    first = SigningState(KEY, "fsw", clock=clock, wall_clock=lambda: WALL_S, path=path)
    old, new = _packet(KEY, now - 10), _packet(KEY, now)
    assert first.verify(new, 1, 1) is None
    assert first.verify(new, 1, 1) == "replayed" and first.verify(old, 1, 1) == "replayed"
    assert first.verify(_packet(bytes(32), now + 1), 1, 1) == "bad_signature"
    first.close()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and [p.name for p in path.parent.iterdir()] == ["fsw.json"]
    assert KEY.hex() not in path.read_text()

    again = SigningState(KEY, "fsw", clock=clock, wall_clock=lambda: WALL_S, path=path)
    assert again.verify(new, 1, 1) == "replayed"  # pymavlink's new-stream rule alone would take it
    assert again.verify(_packet(KEY, now + 1), 1, 1) is None
    assert again.verify(_packet(KEY, now - 1, component=154), 1, 154) is None  # a stream never seen: a minute's grace
    assert again.verify(_packet(KEY, now - 7_000_000, component=100), 1, 100) == "replayed"  # over a minute old


def test_the_outgoing_timestamp_never_goes_back_across_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.json"
    first = SigningState(KEY, "vehicle", wall_clock=lambda: WALL_S, path=path)
    sent = [first.next_timestamp() for _ in range(3)]
    assert sent == sorted(set(sent)) and sent[0] >= signing_time_10us(WALL_S)
    first.close()
    behind = SigningState(KEY, "vehicle", wall_clock=lambda: WALL_S - 3600.0, path=path)
    assert behind.next_timestamp() > sent[-1]
    signed = behind.sign(_packet())
    assert signed is not None and _accepts(KEY, signed)


def test_state_is_written_at_most_once_a_second_and_merged(tmp_path: Path) -> None:
    clock = _Clock()
    path = tmp_path / "gcs.json"
    a = SigningState(KEY, "gcs", clock=clock, wall_clock=lambda: WALL_S, path=path)
    now = signing_time_10us(WALL_S)
    assert a.verify(_packet(KEY, now), 1, 1) is None
    a.maybe_save()
    assert not path.exists()
    clock.t += 1.0
    a.maybe_save()
    assert path.exists()
    # Another endpoint with the same role and key: the file keeps the newest of both.
    b = SigningState(KEY, "gcs", clock=clock, wall_clock=lambda: WALL_S, path=path)
    assert b.verify(_packet(KEY, now + 50, component=2), 1, 2) is None
    b.close()
    a.close()
    rows = {tuple(r[:3]): r[3] for r in json.loads(path.read_text())["streams"]}
    assert rows == {(0, 1, 1): now, (0, 1, 2): now + 50}


def test_a_broken_state_file_is_a_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "fsw.json"
    path.write_text("{not json")
    with pytest.raises(SigningError) as info:
        SigningState(KEY, "fsw", path=path)
    assert str(path) in str(info.value) and "remove the file" in str(info.value) and "\n" not in str(info.value)
    path.write_text(json.dumps({"format": "avgs-mavlink-signing-state", "version": 1, "key_fingerprint": "00000000",
                                "tx_timestamp": 0, "streams": []}))
    with pytest.raises(SigningError, match="written for another key"):
        SigningState(KEY, "fsw", path=path)
