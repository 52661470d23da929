"""The GCS server in-process with a fake clock (real UDP sockets), the parameter table, the link contract.

Ports: 23700–23799.
"""

from __future__ import annotations

import math
import socket
import struct
import time
import zlib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import gcslink, mavftp, trajfile
from ffcommon.mavftp import Opcode
from ffcommon.mavsign import LinkSigning
from ffcommon.mission import load_mission
from onboard.errors import GcsLinkError, ParamError
from onboard.gcs_server import GcsServer, ServerConfig, VehicleState
from onboard.params import ParamSpec, ParamTable, ParamType, decode_value, encode_value, standard_parameters
from onboard.phases import CommandResult, Phase
from tests.gcslink_support import ROOT, trajectory_bytes


class StubAgent:
    """Records every command; accepts them all."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.phase = Phase.IDLE
        self.booting = False

    def vehicle_state(self) -> VehicleState:
        return VehicleState(12.5, np.array([1.0, 2.0, -3.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
                            np.zeros(3), self.phase, booting=self.booting)

    def _ok(self, *call: object) -> CommandResult:
        self.calls.append(call)
        return CommandResult(True, "")

    def arm(self) -> CommandResult:
        return self._ok("arm")

    def disarm(self, force: bool) -> CommandResult:
        return self._ok("disarm", force)

    def takeoff(self, altitude_m: float) -> CommandResult:
        return self._ok("takeoff", altitude_m)

    def land(self) -> CommandResult:
        return self._ok("land")

    def hold(self) -> CommandResult:
        return self._ok("hold")

    def stage(self, traj: trajfile.TrajectoryFile) -> CommandResult:
        return self._ok("stage", traj.phase)

    def start(self, phase: str, start_time_s: float, follower_duration_s: float) -> CommandResult:
        return self._ok("start", phase, start_time_s, follower_duration_s)

    def schedule_takeoff(self, start_time_s: float, altitude_m: float) -> CommandResult:
        return self._ok("schedule_takeoff", start_time_s, altitude_m)


class Rig:
    """A server on a fake clock and a raw pymavlink peer."""

    def __init__(self, tmp: Path, port: int) -> None:
        self.now = [100.0]
        mission = load_mission(ROOT / "missions" / "case_study.toml")
        self.agent = StubAgent()
        self.server = GcsServer(ServerConfig(1, port, staging_dir=tmp / "stg"), self.agent,
                                standard_parameters(mission, 1), LinkSigning(None),
                                clock=lambda: self.now[0], wall_clock=lambda: 1.7e9 + self.now[0])
        self.peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer.bind(("127.0.0.1", 0))
        self.peer.settimeout(0.5)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mavlink.MAVLink(None)
        self.addr = ("127.0.0.1", port)

    def send(self, msg: object) -> None:
        self.peer.sendto(msg.pack(self.mav), self.addr)  # type: ignore[attr-defined]
        self.settle()

    def settle(self) -> None:
        """Poll until the datagram just sent was handled (loopback is fast, but asynchronous)."""
        for _ in range(200):
            if self.server.poll():
                return
            time.sleep(0.001)

    def run(self, seconds: float, step: float = 0.004) -> None:
        for _ in range(int(round(seconds / step))):
            self.now[0] += step
            self.server.poll()

    def received(self) -> list[object]:
        out = []
        self.peer.settimeout(0.05)
        while True:
            try:
                data = self.peer.recv(4096)
            except (socket.timeout, BlockingIOError):
                return out
            msgs = self.dec.parse_buffer(data) or []
            out.extend(msgs)

    def close(self) -> None:
        self.server.close()
        self.peer.close()


@pytest.fixture()
def rig(tmp_path: Path, request: pytest.FixtureRequest) -> Rig:
    r = Rig(tmp_path, 23700 + zlib.crc32(request.node.name.encode()) % 90)
    yield r
    r.close()


def test_telemetry_rates_follow_the_schedule_and_set_message_interval(rig: Rig) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    rig.received()
    rig.run(2.0)
    counts = Counter(m.get_type() for m in rig.received())
    assert counts["LOCAL_POSITION_NED"] in (40, 41) and counts["ATTITUDE_QUATERNION"] in (40, 41)
    assert counts["HEARTBEAT"] in (2, 3) and counts["SYS_STATUS"] in (2, 3) and counts["SYSTEM_TIME"] in (2, 3)
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000, 0, 0, 0, 0, 0))
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1, 0, 0, 0, 0, 0))
    acks = [m for m in rig.received() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED] * 2
    rig.run(2.0)
    counts = Counter(m.get_type() for m in rig.received())
    assert counts["LOCAL_POSITION_NED"] in (20, 21) and counts["ATTITUDE_QUATERNION"] == 0


def test_telemetry_content_and_heartbeat_tracking(rig: Rig) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    assert rig.server.gcs_heartbeat_age_s() == 0.0
    rig.agent.phase = Phase.FORMATION
    rig.run(0.1)
    msgs = rig.received()
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == Phase.FORMATION and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    pos = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert (pos.x, pos.y, pos.z, pos.time_boot_ms) == (1.0, 2.0, -3.0, 12500)
    st = [m for m in msgs if m.get_type() == "SYSTEM_TIME"][-1]
    assert st.time_boot_ms == 12500 and st.time_unix_usec == pytest.approx((1.7e9 + 100.0) * 1e6, abs=2e5)
    assert math.isclose(rig.server.gcs_heartbeat_age_s(), 0.1, abs_tol=0.01)
    rig.send(rig.mav.timesync_encode(0, 42))
    ts = [m for m in rig.received() if m.get_type() == "TIMESYNC"]
    assert ts and ts[0].tc1 == 12_500_000_000 and ts[0].ts1 == 42


def test_a_booting_vehicle_says_so_refuses_flight_commands_and_serves_parameters(rig: Rig, tmp_path: Path) -> None:
    rig.agent.booting = True
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    hb = [m for m in rig.received() if m.get_type() == "HEARTBEAT"]
    assert hb and hb[-1].system_status == mavlink.MAV_STATE_BOOT
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    msgs = rig.received()
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED] and rig.agent.calls == []
    assert any("booting" in m.text for m in msgs if m.get_type() == "STATUSTEXT")
    rig.send(rig.mav.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert [m.param_id for m in rig.received() if m.get_type() == "PARAM_VALUE"] == ["MIS_TAKEOFF_ALT"]
    rig.agent.booting = False
    rig.run(1.0)
    hb = [m for m in rig.received() if m.get_type() == "HEARTBEAT"]
    assert hb and hb[-1].system_status == mavlink.MAV_STATE_STANDBY
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    acks = [m for m in rig.received() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED] and rig.agent.calls == [("arm",)]


def test_a_new_peer_is_greeted_with_a_heartbeat_at_once(rig: Rig) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    rig.run(0.5)  # the first peer had its heartbeat; the next is due in 0.5 s
    assert [m for m in rig.received() if m.get_type() == "HEARTBEAT"]
    late = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    late.bind(("127.0.0.1", 0))
    late.settimeout(0.5)
    try:
        late.sendto(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(rig.mav), rig.addr)
        rig.settle()  # no clock advance: only the greeting can bring a heartbeat now
        got = rig.dec.parse_buffer(late.recv(4096)) or []
        while not any(m.get_type() == "HEARTBEAT" for m in got):
            got += rig.dec.parse_buffer(late.recv(4096)) or []
    finally:
        late.close()


def test_a_silent_peer_stops_receiving_telemetry(rig: Rig) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    rig.run(9.0)
    assert rig.received()
    rig.run(2.0)  # 11 s after its only packet: past peer_timeout_s
    rig.received()
    rig.run(1.0)
    assert rig.received() == [] and rig.server.peers == []


def test_command_repeats_within_the_window_run_once_and_later_run_again(rig: Rig) -> None:
    land = rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    rig.send(land)
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_LAND, 1, 0, 0, 0, 0, 0, 0, 0))  # confirmation 1
    assert rig.agent.calls == [("land",)]
    rig.run(2.5)
    rig.send(land)
    assert rig.agent.calls == [("land",), ("land",)]
    acks = [m for m in rig.received() if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 3 and all(a.result == 0 and a.target_system == 255 for a in acks)


def test_commands_reach_the_agent_with_their_arguments(rig: Rig) -> None:
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, 0, 0, 0))
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 6.0))
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0))
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 129, 4, 3, 0, 0, 0, 0))
    rig.send(rig.mav.command_int_encode(1, 1, 1, gcslink.MAV_CMD_FF_FOLLOW_OBSERVER, 0, 0, 24.0, 0, 0, 0,
                                        31_250, 0, 0))
    rig.send(rig.mav.command_int_encode(1, 1, 1, gcslink.MAV_CMD_FF_SCHEDULE_TAKEOFF, 0, 0, 4.5, 0, 0, 0,
                                        9_000, 0, 0))
    rig.send(rig.mav.command_long_encode(2, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))  # not for us
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 80.0))
    assert rig.agent.calls == [("takeoff", 4.0), ("takeoff", 6.0), ("disarm", True), ("hold",),
                               ("schedule_takeoff", 9.0, 4.5)]
    acks = [m for m in rig.received() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [0, 0, 0, 0, mavlink.MAV_RESULT_DENIED, 0, mavlink.MAV_RESULT_DENIED]
    # vehicle 1 is the case study's leader: it refuses to follow an observer


def test_uploaded_file_is_staged_and_started_with_its_plan_crc(rig: Rig, tmp_path: Path) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    data = trajectory_bytes(1, "mission", seed=2)
    path = tmp_path / "stg" / "traj" / "mission.fftj"
    path.write_bytes(data)
    rig.server._file_written(path)  # noqa: SLF001 — what TerminateSession triggers
    assert rig.agent.calls == [("stage", "mission")]
    assert rig.server.staged_crc["mission"] == gcslink.plan_crc(data) == struct.unpack("<I", data[-4:])[0]
    rig.send(rig.mav.command_int_encode(1, 1, 1, gcslink.MAV_CMD_FF_START_TRAJECTORY, 0, 0, 2, 0, 0, 0, 20_000,
                                        gcslink.crc_to_int32(gcslink.plan_crc(data)), 0))
    assert rig.agent.calls[-1] == ("start", "mission", 20.0, 0.0)
    texts = [m.text for m in rig.received() if m.get_type() == "STATUSTEXT"]
    assert any("mission trajectory staged" in t for t in texts)


def test_long_statustext_is_chunked(rig: Rig) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    rig.received()
    rig.server.statustext("x" * 100)
    chunks = [m for m in rig.received() if m.get_type() == "STATUSTEXT"]
    assert [(c.chunk_seq, len(c.text)) for c in chunks] == [(0, 50), (1, 50), (2, 0)]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0


def test_port_in_use_is_a_clear_error(rig: Rig, tmp_path: Path) -> None:
    with pytest.raises(GcsLinkError, match="cannot bind"):
        GcsServer(ServerConfig(1, rig.addr[1], staging_dir=tmp_path / "x"), StubAgent(), ParamTable(),
                  LinkSigning(None))


# -- parameters and the link contract -------------------------------------------------------------
def test_param_table_types_limits_and_callbacks() -> None:
    seen: list[tuple[str, float]] = []
    t = ParamTable()
    t.register(ParamSpec("A_INT", ParamType.INT32, 3, 0, 10, "", "an int"), lambda n, v: seen.append((n, v)))
    t.register(ParamSpec("B_REAL", ParamType.REAL32, 0.5, 0.0, 1.0, "m", "a real"))
    t.register(ParamSpec("C_RO", ParamType.INT32, 7, 0, 10, "", "read-only", read_only=True))
    assert t.set("A_INT", 4) == 4.0 and seen == [("A_INT", 4.0)]
    for name, value, words in (("A_INT", 4.5, "integer"), ("A_INT", 11, "outside"), ("B_REAL", math.nan, "finite"),
                               ("C_RO", 1, "read-only"), ("NOPE", 1, "no such")):
        with pytest.raises(ParamError, match=words):
            t.set(name, value)
    assert t.get("A_INT") == 4.0 and seen == [("A_INT", 4.0)]
    with pytest.raises(ParamError, match="twice"):
        t.register(ParamSpec("A_INT", ParamType.INT32, 0, 0, 1, "", ""))
    with pytest.raises(ParamError, match="1..16"):
        t.register(ParamSpec("X" * 17, ParamType.INT32, 0, 0, 1, "", ""))
    with pytest.raises(ParamError, match="outside"):
        t.register(ParamSpec("BAD_DEFAULT", ParamType.REAL32, 5.0, 0.0, 1.0, "", ""))
    assert [s.name for s in t] == ["A_INT", "B_REAL", "C_RO"] and t.index_of("C_RO") == 2


def test_int_parameters_travel_bytewise() -> None:
    raw = encode_value(ParamType.INT32, 2)
    assert struct.pack("<f", raw) == struct.pack("<i", 2)  # the bit pattern, not the value 2.0
    assert decode_value(ParamType.INT32, raw) == 2.0
    assert decode_value(ParamType.INT32, encode_value(ParamType.INT32, -123456)) == -123456.0
    assert encode_value(ParamType.REAL32, 2.5) == 2.5


def test_standard_parameters_reflect_the_mission() -> None:
    mission = load_mission(ROOT / "missions" / "case_study.toml")
    t = standard_parameters(mission, 3)
    assert t.get("SYSID_THISMAV") == 3 and t.get("FF_IS_LEADER") == 0 and t.get("FF_LEADER_ID") == 1
    assert t.get("MIS_TAKEOFF_ALT") == mission.takeoff.altitude_m
    assert t.get("IND_KV_Y") == pytest.approx(mission.controller.indi.k_v[1])
    assert all(len(s.name) <= 16 for s in t)


def test_plan_crc_names_a_file_and_int32_roundtrips() -> None:
    a, b = trajectory_bytes(1, seed=1), trajectory_bytes(2, seed=1)
    assert gcslink.plan_crc(a) != gcslink.plan_crc(b)
    assert zlib.crc32(a) == zlib.crc32(b)  # why the whole-file CRC cannot identify a plan
    for crc in (0, 1, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF):
        v = gcslink.crc_to_int32(crc)
        assert -(2**31) <= v < 2**31 and gcslink.int32_to_crc(v) == crc


def test_junk_and_unknown_messages_are_counted_and_make_no_peer(rig: Rig) -> None:
    frame = bytearray(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(rig.mav))
    frame[7:10] = (60000).to_bytes(3, "little")  # a message id no dialect defines
    rig.peer.sendto(bytes(frame), rig.addr)
    rig.peer.sendto(bytes(frame) + b"\x00\x01\x02" + bytes(frame), rig.addr)  # reading stops at the junk
    rig.peer.sendto(b"\x00\x01\x02" + bytes(frame), rig.addr)  # a datagram must begin with a frame
    for _ in range(200):
        rig.server.poll()
        if rig.server.stats.datagrams == 3:
            break
        time.sleep(0.001)
    assert rig.server.stats.malformed == 1 + (1 + 3 + len(frame)) + (3 + len(frame))
    assert rig.server.stats.frames == 0
    assert rig.server.peers == []


def test_start_during_an_upload_is_temporarily_rejected_and_agent_failures_are_failed(rig: Rig) -> None:
    rig.send(rig.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    open_req = mavftp.request(1, Opcode.CREATE_FILE, data=gcslink.trajectory_path("formation").encode())
    rig.send(rig.mav.file_transfer_protocol_encode(0, 1, 1, list(open_req.encode())))
    start = rig.mav.command_int_encode(1, 1, 1, gcslink.MAV_CMD_FF_START_TRAJECTORY, 0, 0, 1, 0, 0, 0, 5000, 7, 0)
    rig.send(start)

    def broken(*_: object) -> CommandResult:
        raise RuntimeError("controller not ready")

    rig.agent.arm = broken  # type: ignore[method-assign]
    rig.send(rig.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    msgs = rig.received()
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED]
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    joined = "".join(texts)  # long texts arrive in 50-character chunks
    assert "being uploaded" in joined and "controller not ready" in joined
