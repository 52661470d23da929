"""The GCS's VehicleLink against a real agent server process: lossy links, corruption, resume, tlogs.

Ports: 23400–23499.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import gcslink, mavftp
from ffcommon.mavftp import Opcode
from ffcommon.mavsign import split_frames
from ffcommon.mission import load_mission
from groundstation.errors import LinkTimeout
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from onboard.phases import Phase
from tests.gcslink_support import ServerProcess, UdpRelay, make_mission, trajectory_bytes, wait_until


def _ftp_opcode(frame: bytes) -> int | None:
    """FTP opcode inside a FILE_TRANSFER_PROTOCOL frame (v2), else None."""
    if frame[0] != 0xFD or (frame[7] | frame[8] << 8 | frame[9] << 16) != mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
        return None
    payload = frame[10:10 + frame[1]]
    return payload[3 + 3] if len(payload) > 6 else 0  # 3 target bytes, then seq (2), session (1), opcode


@pytest.mark.slow
def test_upload_survives_20_percent_loss_both_ways(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23400)
    key = gcs_signing_key(load_mission(mission_path), 1)
    data = trajectory_bytes(1, segments=20, order=10, seed=3)  # ≈ 7.6 kB: 32 WriteFile requests
    with ServerProcess(mission_path, 1, tmp_path / "stg") as server, \
            UdpRelay(23401, loss=0.2, seed=11) as relay, \
            VehicleLink(1, "127.0.0.1", relay.port, key=key, tlog=tmp_path / "v1.tlog",
                        request_timeout_s=0.1, retries=40) as link:
        link.wait_heartbeat(10.0)
        link.arm()
        link.takeoff(4.0)
        report = link.upload_trajectory(data, "formation")
        assert report.size_bytes == len(data) and report.attempts == 1
        assert report.crc32 == mavftp.ftp_crc32(data)
        assert report.retransmissions > 0  # the loss was real and was repaired
        assert link.remote_crc32(gcslink.trajectory_path("formation")) == mavftp.ftp_crc32(data)
        ack = link.start_trajectory("formation", link.vehicle_time_s() + 20.0, gcslink.plan_crc(data))
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert (tmp_path / "stg" / "traj" / "formation.fftj").read_bytes() == data
        assert relay.dropped[0] > 5 and relay.dropped[1] > 5
        assert server.alive()
    # the tlog holds the upload and the telemetry, and pymavlink's mavlogdump reads it
    mavlogdump = shutil.which("mavlogdump.py")
    assert mavlogdump is not None
    out = subprocess.run([sys.executable, mavlogdump, "--types",
                          "FILE_TRANSFER_PROTOCOL,LOCAL_POSITION_NED,HEARTBEAT,COMMAND_ACK,COMMAND_INT",
                          str(tmp_path / "v1.tlog")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    count = {t: sum(f" {t} " in line for line in lines) for t in
             ("FILE_TRANSFER_PROTOCOL", "LOCAL_POSITION_NED", "HEARTBEAT", "COMMAND_ACK", "COMMAND_INT")}
    assert count["FILE_TRANSFER_PROTOCOL"] >= 2 * (len(data) // mavftp.MAX_DATA)  # requests and replies
    assert count["LOCAL_POSITION_NED"] > 0 and count["HEARTBEAT"] > 0
    assert count["COMMAND_ACK"] >= 3 and count["COMMAND_INT"] >= 1


def test_a_corrupted_byte_is_caught_by_the_crc_and_the_file_is_sent_again(tmp_path: Path) -> None:
    """Unsigned link, so a meddling relay can re-pack a WriteFile with one byte changed and a valid MAVLink CRC."""
    mission_path = make_mission(tmp_path, 23410, signing=False)
    data = trajectory_bytes(1, segments=6, seed=5)
    corrupted = [0]
    repack = mavlink.MAVLink(None, srcSystem=gcslink.GCS_SYSTEM_ID, srcComponent=gcslink.GCS_COMPONENT_ID)

    def meddle(datagram: bytes) -> bytes:
        frames, _ = split_frames(datagram)
        if corrupted[0] or len(frames) != 1 or _ftp_opcode(frames[0]) != Opcode.WRITE_FILE:
            return datagram
        msg = mavlink.MAVLink(None).decode(bytearray(frames[0]))
        payload = bytearray(msg.payload)
        payload[3 + 12 + 17] ^= 0x40  # one byte of the file data
        repack.seq = frames[0][4]
        corrupted[0] += 1
        return repack.file_transfer_protocol_encode(msg.target_network, msg.target_system, msg.target_component,
                                                     list(payload)).pack(repack)

    with ServerProcess(mission_path, 1, tmp_path / "stg"), UdpRelay(23411, to_agent=meddle) as relay, \
            VehicleLink(1, "127.0.0.1", relay.port) as link:
        link.wait_heartbeat(10.0)
        t0 = link._clock()  # noqa: SLF001
        report = link.upload_trajectory(data, "formation")
        assert corrupted[0] == 1
        assert report.attempts == 2 and report.crc_mismatches == 1
        assert link.remote_crc32(gcslink.trajectory_path("formation")) == mavftp.ftp_crc32(data)
        assert wait_until(lambda: any("staged" in t for (ts, _, t) in link.statustexts if ts >= t0), 3.0, link.pump)
        texts = [t for (ts, _, t) in link.statustexts if ts >= t0]
        assert any("rejected (crc)" in t for t in texts)  # the agent refused the damaged copy itself too
        assert any("CRC mismatch" in t and "re-sending" in t for t in texts)  # the GCS noticed and re-sent


def test_a_lost_session_is_resumed_at_the_offset_reached(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23420, signing=False)
    data = trajectory_bytes(1, segments=10, seed=6)
    writes = [0]
    relay_box: list[UdpRelay] = []
    reset = mavlink.MAVLink(None, srcSystem=gcslink.GCS_SYSTEM_ID, srcComponent=gcslink.GCS_COMPONENT_ID)

    def count_and_reset(datagram: bytes) -> bytes:
        frames, _ = split_frames(datagram)
        if frames and _ftp_opcode(frames[0]) == Opcode.WRITE_FILE:
            writes[0] += 1
            if writes[0] == 4:  # the agent loses its sessions in the middle of the upload
                req = mavftp.request(7, Opcode.RESET_SESSIONS)
                relay_box[0].inject(reset.file_transfer_protocol_encode(0, 1, 1, list(req.encode())).pack(reset))
                time.sleep(0.05)
        return datagram

    with ServerProcess(mission_path, 1, tmp_path / "stg"), UdpRelay(23421, to_agent=count_and_reset) as relay, \
            VehicleLink(1, "127.0.0.1", relay.port) as link:
        relay_box.append(relay)
        link.wait_heartbeat(10.0)
        report = link.upload_trajectory(data, "formation")
        assert report.resumes == 1 and report.attempts == 1 and report.crc_mismatches == 0
        assert (tmp_path / "stg" / "traj" / "formation.fftj").read_bytes() == data


def test_nobody_there_is_a_clear_timeout(tmp_path: Path) -> None:
    with VehicleLink(4, "127.0.0.1", 23499, request_timeout_s=0.05, retries=2) as link:
        with pytest.raises(LinkTimeout, match="no heartbeat within 0.3 s: no packet at all from udp 127.0.0.1:23499"):
            link.wait_heartbeat(0.3)
        with pytest.raises(LinkTimeout, match="after 3 sends"):
            link.arm()


def test_statustext_chunks_are_reassembled(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23430, signing=False)
    with ServerProcess(mission_path, 1, tmp_path / "stg"), VehicleLink(1, "127.0.0.1", 23431) as link:
        link.wait_heartbeat(10.0)
        bad = bytearray(trajectory_bytes(2, seed=1))  # another vehicle's file: a long rejection text
        t0 = link._clock()  # noqa: SLF001
        link.upload_trajectory(bytes(bad), "formation")
        assert wait_until(lambda: any("rejected" in t for (ts, _, t) in link.statustexts if ts >= t0), 3.0, link.pump)
        text = [t for (ts, _, t) in link.statustexts if ts >= t0 and "rejected" in t][0]
        assert len(text) > 50
        assert text == ("/traj/formation.fftj rejected (vehicle): file is for vehicle 2, this is vehicle 1; "
                        "previous plan kept")
        assert link.wait_heartbeat(3.0).phase == Phase.IDLE


def test_background_heartbeat_keeps_beating_while_the_caller_is_busy(tmp_path: Path) -> None:
    tlog = tmp_path / "beat.tlog"
    with VehicleLink(5, "127.0.0.1", 23498, tlog=tlog, background_heartbeat=True):
        time.sleep(2.6)  # the caller does something else: no pump
    data = tlog.read_bytes()
    stamps, i = [], 0
    while i + 8 < len(data):
        t = int.from_bytes(data[i:i + 8], "big")
        frames, _ = split_frames(data[i + 8:i + 8 + 300])
        assert frames[0][7] == mavlink.MAVLINK_MSG_ID_HEARTBEAT and frames[0][5] == gcslink.GCS_SYSTEM_ID
        stamps.append(t)
        i += 8 + len(frames[0])
    assert len(stamps) == 3  # t = 0, 1, 2 s
    gaps = [(b - a) / 1e6 for a, b in zip(stamps, stamps[1:])]
    assert all(0.9 < g < 1.6 for g in gaps), gaps


@pytest.mark.slow
def test_vehicle_clock_running_three_times_faster_is_tracked(tmp_path: Path) -> None:
    """Lockstep SITL may run faster than real time: start times must be computed in vehicle time."""
    mission_path = make_mission(tmp_path, 23440, signing=False)
    with ServerProcess(mission_path, 1, tmp_path / "stg", "--time-scale", "3"), \
            VehicleLink(1, "127.0.0.1", 23441) as link:
        link.wait_heartbeat(10.0)
        link.pump(1.5)
        assert link.vehicle_rate() == pytest.approx(3.0, rel=0.05)
        assert link.vehicle_time_s() == pytest.approx(link.telemetry.time_boot_s, abs=0.3)
        link.arm()
        link.takeoff(4.0)
        data = trajectory_bytes(1, seed=8)
        link.upload_trajectory(data, "formation")
        t_start = link.vehicle_time_s() + 15.0  # 15 vehicle seconds = 5 wall seconds
        link.start_trajectory("formation", t_start, gcslink.plan_crc(data))
        t0 = time.monotonic()
        assert wait_until(lambda: link.telemetry.phase == Phase.FORMATION, 10.0, link.pump)
        assert time.monotonic() - t0 == pytest.approx(5.0, abs=1.0)
