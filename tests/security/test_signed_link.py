"""The signed GCS link under attack, against real agent-side server processes on loopback.

Replays across a restart, reflected frames, a forged-frame flood and a ground
station whose clock lags. How fast the control loop stays under a flood is
measured by ``benchmarks/flood.py``; here the behaviour: what is refused, what
is counted, that the real GCS keeps control.

Ports: 15000-15499.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ffcommon.mavsign import sign_frame, signing_timestamp, split_frames
from ffcommon.mission import load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from onboard.phases import Phase
from tests.gcslink_support import ServerProcess, make_mission, wait_until

pytestmark = pytest.mark.slow


def _tlog_frames(path: Path) -> list[bytes]:
    """The frames of a tlog (8-byte time stamp, then one frame), in order."""
    data = path.read_bytes()
    out, i = [], 0
    while i + 8 < len(data):
        frames, _ = split_frames(data[i + 8:i + 8 + 280])
        out.append(frames[0])
        i += 8 + len(frames[0])
    return out


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _received(sock: socket.socket) -> int:
    n = 0
    while True:
        try:
            sock.recvfrom(4096)
        except BlockingIOError:
            return n
        n += 1


def _command_long(key: bytes, timestamp: int, command: int, *args: float) -> bytes:
    """A GCS COMMAND_LONG to vehicle 1 signed with ``key`` at ``timestamp``."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, timestamp
    params = (list(args) + [0.0] * 7)[:7]
    return bytes(mav.command_long_encode(1, 1, command, 0, *params).pack(mav))


@pytest.mark.parametrize("stop", ["terminated", "killed"])
def test_a_capture_replayed_after_a_restart_arms_nothing(tmp_path: Path, stop: str) -> None:
    """Defect 1: ARM + NAV_TAKEOFF captured from the real GCS, replayed to the restarted agent."""
    base = 15000 if stop == "terminated" else 15010
    mission_path = make_mission(tmp_path, base)
    key = gcs_signing_key(load_mission(mission_path), 1)
    assert key is not None
    target = ("127.0.0.1", base + 1)
    with ServerProcess(mission_path, 1, tmp_path / "stg") as server, \
            VehicleLink(1, *target, key=key, tlog=tmp_path / "gcs.tlog") as gcs:
        gcs.wait_heartbeat(10.0)
        assert gcs.arm().result == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.takeoff(4.0).result == mavlink.MAV_RESULT_ACCEPTED
        assert wait_until(lambda: gcs.telemetry.phase == Phase.TAKEOFF, 3.0, gcs.pump)
        if stop == "killed":
            server.proc.kill()  # no orderly close: what the agent saved along the way must do
            server.proc.wait(10)
    captured = [f for f in _tlog_frames(tmp_path / "gcs.tlog")
                if f[5] == 255 and f[7] == mavlink.MAVLINK_MSG_ID_COMMAND_LONG]
    assert len(captured) >= 2  # the ARM and the NAV_TAKEOFF as they went over the wire
    hours_old = _command_long(key, signing_timestamp(time.time() - 3 * 3600), mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    attacker = _socket()
    with ServerProcess(mission_path, 1, tmp_path / "stg"):
        for _ in range(3):
            for frame in [*captured, hours_old]:
                attacker.sendto(frame, target)
            time.sleep(0.1)
        with VehicleLink(1, *target, key=key) as gcs:
            gcs.wait_heartbeat(5.0)
            gcs.pump(0.3)
            assert gcs.telemetry.phase == Phase.IDLE and not gcs.telemetry.armed
            assert wait_until(lambda: gcs.telemetry.rejected_replayed >= 3 * (len(captured) + 1), 3.0, gcs.pump)
        assert _received(attacker) == 0  # the replayer is no telemetry peer
    attacker.close()


def test_reflected_frames_are_refused_and_the_real_gcs_keeps_its_telemetry(tmp_path: Path) -> None:
    """Defect 6: the agent's own frames sent back to it from four addresses."""
    mission_path = make_mission(tmp_path, 15100)
    key = gcs_signing_key(load_mission(mission_path), 1)
    target = ("127.0.0.1", 15101)
    reflectors = [_socket() for _ in range(4)]
    with ServerProcess(mission_path, 1, tmp_path / "stg"), \
            VehicleLink(1, *target, key=key, tlog=tmp_path / "gcs.tlog") as gcs:
        gcs.wait_heartbeat(10.0)
        gcs.pump(0.5)
        gcs._tlog.flush()  # noqa: SLF001 — the test reflects what the GCS received
        sent_by_agent = [f for f in _tlog_frames(tmp_path / "gcs.tlog") if f[5] == 1]
        assert len(sent_by_agent) >= 5
        before = gcs.frames_received
        for frame in sent_by_agent:
            for r in reflectors:
                r.sendto(frame, target)
        t0 = time.monotonic()
        gcs.pump(1.0)
        rate = (gcs.frames_received - before) / (time.monotonic() - t0)
        assert rate > 35.0  # the default streams: 2 × 20 Hz + 4 × 1 Hz; evicted, it would get nothing
        assert wait_until(lambda: gcs.telemetry.rejected_all >= 4 * len(sent_by_agent), 3.0, gcs.pump)
        assert gcs.telemetry.rejected_bad_signature == gcs.telemetry.rejected_replayed == 0
        assert [_received(r) for r in reflectors] == [0, 0, 0, 0]
        assert gcs.get_param("SYSID_THISMAV") == 1.0
    for r in reflectors:
        r.close()


def test_a_flood_of_forged_frames_costs_one_check_per_datagram_and_the_gcs_is_answered(tmp_path: Path) -> None:
    """Defect 4: 4 KiB datagrams of 157 forged frames each; the real GCS's requests are answered meanwhile."""
    mission_path = make_mission(tmp_path, 15200)
    key = gcs_signing_key(load_mission(mission_path), 1)
    target = ("127.0.0.1", 15201)
    wrong = bytes(b ^ 0x5A for b in key)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    now = signing_timestamp(time.time())
    unsigned = bytearray(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 0).pack(mav))
    unsigned[2] |= 0x01  # the signed flag; then a signature block made with the wrong key
    frame = sign_frame(wrong, bytes(unsigned), 0, now + 10**9)
    datagram = frame * (4096 // len(frame))
    assert len(datagram) // len(frame) >= 100
    flooder = _socket()
    flooder.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    with ServerProcess(mission_path, 1, tmp_path / "stg"), VehicleLink(1, *target, key=key) as gcs:
        gcs.wait_heartbeat(10.0)
        sent = 0
        for _ in range(20):
            for _ in range(50):
                try:
                    flooder.sendto(datagram, target)
                    sent += 1
                except BlockingIOError:
                    pass
            assert gcs.get_param("SYSID_THISMAV") == 1.0  # answered in the middle of the flood
        assert sent >= 900
        gcs.pump(1.2)
        t = gcs.telemetry
        # each datagram costs at most its first frame; past the allowance a source is dropped unread
        assert t.rejected_all == t.rejected_bad_signature
        assert 40 <= t.rejected_bad_signature < 200, t
    flooder.close()


def test_a_gcs_whose_clock_lags_two_minutes_is_told_so_and_still_gets_the_link(tmp_path: Path) -> None:
    """Defect 14: frames stamped two minutes before the agent's signing clock (which a first GCS has seen)."""
    mission_path = make_mission(tmp_path, 15300)
    key = gcs_signing_key(load_mission(mission_path), 1)
    with ServerProcess(mission_path, 1, tmp_path / "stg"), VehicleLink(1, "127.0.0.1", 15301, key=key) as first:
        first.wait_heartbeat(5.0)
        with VehicleLink(1, "127.0.0.1", 15301, key=key, wall_clock=lambda: time.time() - 120.0) as lagging:
            lagging.wait_heartbeat(5.0)
            assert lagging.arm().result == mavlink.MAV_RESULT_ACCEPTED
            warning = lagging.clock_warning()
            assert "clock is 120 s behind vehicle 1's signing clock" in warning and "replays" in warning
            # its first heartbeat, before it took up the vehicle's clock
            assert wait_until(lambda: lagging.telemetry.rejected_replayed >= 1, 3.0, lagging.pump)
        assert first.clock_warning() == ""
