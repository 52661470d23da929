"""MAVLink 2 signing on the GCS link: the verifier's rules, key files, and an attacked agent process.

Ports: 23200–23299.
"""

from __future__ import annotations

import os
import socket
import stat
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ffcommon.errors import KeyFileError
from ffcommon.mavsign import (NEW_STREAM_WINDOW, LinkSigning, SignatureVerifier, Verdict, read_signing_key,
                              sign_frame, signing_key_path, signing_timestamp, split_frames, write_signing_key)
from ffcommon.mission import load_mission
from groundstation.errors import KeystoreError, LinkTimeout
from groundstation.keys import gcs_signing_key, generate_signing_keys
from groundstation.mavclient import VehicleLink
from onboard.phases import Phase
from tests.gcslink_support import ServerProcess, make_mission, wait_until

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _frame(key: bytes | None, timestamp: int, *, link_id: int = 0, sysid: int = 255, compid: int = 190,
           command: int = mavlink.MAV_CMD_COMPONENT_ARM_DISARM) -> bytes:
    """A COMMAND_LONG (arm) from ``sysid``/``compid`` signed with ``key`` at ``timestamp`` (unsigned if key is None)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp
    return bytes(mav.command_long_encode(1, 1, command, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))


# -- the verifier ----------------------------------------------------------------------------
def test_valid_frames_pass_and_timestamps_must_increase() -> None:
    v = SignatureVerifier(KEY)
    t = signing_timestamp(time.time())
    assert v.check(_frame(KEY, t)) is Verdict.ACCEPTED
    assert v.check(_frame(KEY, t + 1)) is Verdict.ACCEPTED
    assert v.check(_frame(KEY, t + 1)) is Verdict.REPLAYED  # the same timestamp again
    assert v.check(_frame(KEY, t - 5)) is Verdict.REPLAYED
    assert (v.counters.accepted, v.counters.replayed) == (2, 2)


def test_unsigned_wrong_key_and_mavlink1_are_rejected_and_counted() -> None:
    v = SignatureVerifier(KEY)
    t = signing_timestamp(time.time())
    assert v.check(_frame(None, 0)) is Verdict.UNSIGNED
    assert v.check(_frame(OTHER_KEY, t)) is Verdict.BAD_SIGNATURE
    mav1 = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    v1 = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav1, force_mavlink1=True))
    assert v1[0] == 0xFE
    assert v.check(v1) is Verdict.UNSIGNED
    c = v.counters
    assert (c.unsigned, c.bad_signature, c.accepted, c.rejected) == (2, 1, 0, 3)


def test_a_flipped_signature_byte_or_payload_byte_is_a_bad_signature() -> None:
    v = SignatureVerifier(KEY)
    t = signing_timestamp(time.time())
    good = bytearray(_frame(KEY, t))
    bad_sig = bytearray(good)
    bad_sig[-1] ^= 0x01
    bad_payload = bytearray(good)
    bad_payload[12] ^= 0x01
    assert v.check(bytes(bad_sig)) is Verdict.BAD_SIGNATURE
    assert v.check(bytes(bad_payload)) is Verdict.BAD_SIGNATURE
    assert v.check(bytes(good)) is Verdict.ACCEPTED


def test_forged_far_future_timestamp_does_not_lock_out_the_real_sender() -> None:
    """pymavlink's own check stores the timestamp before checking the signature; ours must not."""
    v = SignatureVerifier(KEY)
    t = signing_timestamp(time.time())
    assert v.check(_frame(KEY, t)) is Verdict.ACCEPTED
    forged = _frame(OTHER_KEY, t + 10**12)  # right ids, garbage signature, timestamp years ahead
    assert v.check(forged) is Verdict.BAD_SIGNATURE
    assert v.check(_frame(KEY, t + 1)) is Verdict.ACCEPTED
    # and pymavlink's built-in verifier does get locked out by the same forgery (why we have our own)
    mav = mavlink.MAVLink(None)
    mav.signing.secret_key = KEY
    assert mav.decode(bytearray(_frame(KEY, t))) is not None
    with pytest.raises(mavlink.MAVError):
        mav.decode(bytearray(forged))
    with pytest.raises(mavlink.MAVError):
        mav.decode(bytearray(_frame(KEY, t + 1)))


def test_new_stream_more_than_a_minute_behind_is_a_replay() -> None:
    v = SignatureVerifier(KEY)
    now = signing_timestamp(time.time())
    v.observe_local_time(now)
    assert v.check(_frame(KEY, now - NEW_STREAM_WINDOW - 100, link_id=7)) is Verdict.REPLAYED
    assert v.check(_frame(KEY, now - NEW_STREAM_WINDOW + 100, link_id=8)) is Verdict.ACCEPTED
    assert set(v.counters.streams) == {(8, 255, 190)}


def test_sign_frame_matches_pymavlink_signing() -> None:
    t = signing_timestamp(time.time())
    signed = _frame(KEY, t, link_id=3)
    assert sign_frame(KEY, signed[:-13], 3, t) == signed


def test_link_signing_stamps_monotonic_timestamps() -> None:
    ls = LinkSigning(KEY, link_id=2, unix_time_s=1.7e9)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ls.configure(mav)
    frames = []
    for _ in range(3):
        ls.stamp(mav, 1.7e9)  # the same wall time: timestamps still increase
        frames.append(bytes(mav.heartbeat_encode(2, 0, 0, 0, 3, 3).pack(mav)))
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps == sorted(set(stamps)) and stamps[0] == signing_timestamp(1.7e9)
    v = SignatureVerifier(KEY, unix_time_s=1.7e9)
    assert [v.check(f) for f in frames] == [Verdict.ACCEPTED] * 3


def test_the_verifier_clock_starts_at_the_wall_clock() -> None:
    """The spec: initialise from the clock. A capture an hour old is a replay to a verifier just made."""
    now = signing_timestamp(time.time())
    v = SignatureVerifier(KEY)
    assert abs(v.local_timestamp - now) < 100_000
    assert v.check(_frame(KEY, now - 360_000_000)) is Verdict.REPLAYED


def test_frames_with_the_receivers_own_system_id_are_reflections() -> None:
    v = SignatureVerifier(KEY, own_system_id=1)
    t = signing_timestamp(time.time())
    assert v.check(_frame(KEY, t, sysid=1, compid=1)) is Verdict.REFLECTED
    assert v.check(_frame(KEY, t)) is Verdict.ACCEPTED
    assert (v.counters.reflected, v.counters.rejected, set(v.counters.streams)) == (1, 1, {(0, 255, 190)})


def test_split_frames_reads_from_the_first_byte_and_stops_at_junk() -> None:
    a, b = _frame(KEY, 5), _frame(None, 0)
    assert split_frames(a + b) == ([a, b], 0)
    assert split_frames(a + b"\x00" + b + a[:7]) == ([a], 1 + len(b) + 7)
    assert split_frames(b"\x01\x02" + a) == ([], 2 + len(a))
    assert split_frames(a + a[:7]) == ([a], 7)


# -- key files ---------------------------------------------------------------------------------
def test_key_files_are_private_and_roundtrip(tmp_path: Path) -> None:
    paths = generate_signing_keys(tmp_path / "ks", [1, 2, 3])
    assert paths == [signing_key_path(tmp_path / "ks", i) for i in (1, 2, 3)]
    keys = [read_signing_key(p) for p in paths]
    assert all(len(k) == 32 for k in keys) and len(set(keys)) == 3
    for p in paths:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert stat.S_IMODE(paths[0].parent.stat().st_mode) == 0o700


def test_keys_are_not_overwritten_without_force(tmp_path: Path) -> None:
    first = generate_signing_keys(tmp_path, [1, 2])
    before = [p.read_text() for p in first]
    with pytest.raises(KeystoreError, match="--force"):
        generate_signing_keys(tmp_path, [2, 3])
    assert [p.read_text() for p in first] == before
    assert not signing_key_path(tmp_path, 3).exists()  # nothing written when one exists
    generate_signing_keys(tmp_path, [1, 2], force=True)
    assert [p.read_text() for p in first] != before


@pytest.mark.parametrize("content, mode, match", [
    ("00" * 32, 0o644, "group/others"),
    ("zz" * 32, 0o600, "hexadecimal"),
    ("00" * 16, 0o600, "16 bytes"),
])
def test_bad_key_files_are_refused_with_the_reason(tmp_path: Path, content: str, mode: int, match: str) -> None:
    p = tmp_path / "k.key"
    p.write_text(content + "\n")
    os.chmod(p, mode)
    with pytest.raises(KeyFileError, match=match):
        read_signing_key(p)


def test_missing_key_says_how_to_make_one(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="gcs keys"):
        read_signing_key(tmp_path / "nope.key")
    with pytest.raises(KeyFileError, match="exists"):
        write_signing_key(tmp_path / "a.key", KEY)
        write_signing_key(tmp_path / "a.key", KEY)


def test_agent_refuses_to_start_without_its_key(tmp_path: Path) -> None:
    mission = make_mission(tmp_path, 23290, keys=False)
    with pytest.raises(RuntimeError, match="gcs keys"):
        ServerProcess(mission, 1, tmp_path / "stg")


# -- an attacked agent process -------------------------------------------------------------------
def _tlog_frames(path: Path) -> list[bytes]:
    data = path.read_bytes()
    out, i = [], 0
    while i + 8 < len(data):
        i += 8
        frames, _ = split_frames(data[i:i + 300])
        out.append(frames[0])
        i += len(frames[0])
    return out


def test_attacks_are_rejected_counted_and_never_disturb_the_real_gcs(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23200)
    mission = load_mission(mission_path)
    key = gcs_signing_key(mission, 1)
    assert key is not None
    wrong = bytes(b ^ 0xA5 for b in key)
    target = ("127.0.0.1", 23201)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    attacker.setblocking(False)
    with ServerProcess(mission_path, 1, tmp_path / "stg") as server, \
            VehicleLink(1, *target, key=key, tlog=tmp_path / "gcs.tlog") as gcs:
        gcs.wait_heartbeat(10.0)
        gcs.arm()
        gcs.disarm()
        gcs.pump(0.05)
        gcs._tlog.flush()  # noqa: SLF001 — the test replays what the GCS itself sent
        captured_arm = [f for f in _tlog_frames(tmp_path / "gcs.tlog")
                        if f[5] == 255 and f[7] == mavlink.MAVLINK_MSG_ID_COMMAND_LONG][0]
        now = signing_timestamp(time.time())
        attacks = {
            "unsigned": _frame(None, 0),
            "wrong_key": _frame(wrong, now + 10),
            "forged_future": _frame(wrong, now + 10**12),  # right ids, far-future timestamp
            "replayed": captured_arm,                       # the real GCS's own signed ARM
            "stale_new_stream": _frame(key, now - 2 * NEW_STREAM_WINDOW, link_id=9),
        }
        for _ in range(5):
            for frame in attacks.values():
                attacker.sendto(frame, target)
            gcs.pump(0.02)
            assert gcs.telemetry.phase == Phase.IDLE and not gcs.telemetry.armed
        # the attacker learns nothing: it is not a peer, and none of its frames is a heartbeat, so nothing
        # comes back to it
        time.sleep(1.2)
        with pytest.raises(BlockingIOError):
            attacker.recvfrom(4096)
        # the real GCS keeps full control, and the agent reports the counts in SYS_STATUS
        gcs.arm()
        assert gcs.get_param("SYSID_THISMAV") == 1.0
        gcs.takeoff(4.0)
        assert wait_until(lambda: gcs.telemetry.phase == Phase.TAKEOFF, 2.0, gcs.pump)
        assert wait_until(lambda: gcs.telemetry.rejected_unsigned >= 5, 3.0, gcs.pump)
        t = gcs.telemetry
        assert t.rejected_unsigned == 5
        assert t.rejected_bad_signature == 10
        assert t.rejected_replayed == 10
        gcs.land()
        assert server.alive()
        # and everything the agent sent was signed with the vehicle's key
        seen = gcs.signing.verifier.counters
        assert seen.accepted > 20 and seen.unsigned == seen.bad_signature == seen.replayed == 0
    attacker.close()


def _heartbeat_frame(key: bytes, compid: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=255 if compid != 1 else 2, srcComponent=compid)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp(time.time())
    kind = mavlink.MAV_TYPE_GCS if compid != 1 else mavlink.MAV_TYPE_QUADROTOR
    return bytes(mav.heartbeat_encode(kind, 0, 0, 0, 0, 3).pack(mav))


def test_only_a_ground_station_with_the_wrong_key_is_answered_and_only_with_heartbeats(tmp_path: Path) -> None:
    """Another autopilot's wrong-key HEARTBEAT gets nothing (two agents would answer each other for ever)."""
    mission_path = make_mission(tmp_path, 23220)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.setblocking(False)
    with ServerProcess(mission_path, 1, tmp_path / "stg"):
        time.sleep(1.0)
        for compid, answered in ((mavlink.MAV_COMP_ID_AUTOPILOT1, False), (190, True)):
            other.sendto(_heartbeat_frame(OTHER_KEY, compid), ("127.0.0.1", 23221))
            time.sleep(1.5)
            got = []
            while True:
                try:
                    got.extend(mavlink.MAVLink(None).parse_buffer(other.recvfrom(4096)[0]) or [])
                except BlockingIOError:
                    break
            assert bool(got) == answered, (compid, got)
            assert {m.get_type() for m in got} <= {"HEARTBEAT"}
    other.close()


def test_gcs_with_the_wrong_key_gets_no_heartbeat(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23210)
    with ServerProcess(mission_path, 1, tmp_path / "stg"), \
            VehicleLink(1, "127.0.0.1", 23211, key=OTHER_KEY, request_timeout_s=0.1, retries=1) as gcs:
        # the agent answers a wrong-key sender with its signed HEARTBEAT only, which this GCS cannot verify
        with pytest.raises(LinkTimeout, match=r"no heartbeat within 1.5 s: \d+ frames with a bad signature from"):
            gcs.wait_heartbeat(1.5)
        assert gcs.frames_received == 0 and gcs.frames_rejected >= 1
