"""The agent's GCS server as a real process on real UDP, driven by the GCS client and by pymavlink's tools.

Ports: 23300–23399.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import gcslink
from ffcommon.mission import Mission, load_mission
from groundstation.errors import CommandRejected, LinkError
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from onboard.params import standard_parameters
from onboard.phases import Phase
from tests.gcslink_support import ServerProcess, make_mission, trajectory_bytes, wait_until


@pytest.fixture(scope="module")
def agent(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerProcess, VehicleLink, Mission]]:
    """Vehicle 2 (a follower) of the case study, signed, with a GCS link."""
    tmp = tmp_path_factory.mktemp("gcs_server")
    mission_path = make_mission(tmp, 23300)
    mission = load_mission(mission_path)
    with ServerProcess(mission_path, 2, tmp / "stg") as server, \
            VehicleLink(2, "127.0.0.1", 23302, key=gcs_signing_key(mission, 2), tlog=tmp / "v2.tlog") as link:
        link.wait_heartbeat(10.0)
        yield server, link, mission
        assert server.alive()


def _texts(link: VehicleLink) -> list[str]:
    return [t for (_, _, t) in link.statustexts]


def test_heartbeat_identity_and_telemetry(agent: tuple[ServerProcess, VehicleLink, Mission]) -> None:
    _, link, mission = agent
    link.pump(0.2)
    t = link.telemetry
    assert t.phase == Phase.IDLE and not t.armed and t.system_status == mavlink.MAV_STATE_STANDBY
    assert t.position_m.tolist() == [0.0, -3.0, 0.0]  # case study vehicle 2 stands at (0, -3, 0)
    assert t.quaternion.tolist() == [1.0, 0.0, 0.0, 0.0]
    params = link.list_params()
    assert params["SYSID_THISMAV"] == 2.0 and params["FF_IS_LEADER"] == 0.0 and params["FF_LEADER_ID"] == 1.0
    assert params["MIS_TAKEOFF_ALT"] == 4.0
    gains = mission.controller.indi
    assert params["IND_KX_X"] == pytest.approx(gains.k_x[0]) and params["IND_KOM_Z"] == pytest.approx(gains.k_omega[2])
    offset = link.sync_time()
    assert abs(link.vehicle_time_s() - (link._clock() + offset)) < 0.05  # noqa: SLF001
    assert 0.0 < link.vehicle_time_s() < 600.0  # vehicle time counts from the agent's start
    assert abs(link.vehicle_time_s() - link.telemetry.time_boot_s) < 1.0  # TIMESYNC agrees with the telemetry clock


def test_parameters_are_typed_and_validated(agent: tuple[ServerProcess, VehicleLink, Mission]) -> None:
    _, link, _ = agent
    assert link.set_param("FS_GCS_TIMEOUT", 4.5) == 4.5
    assert link.get_param("FS_GCS_TIMEOUT") == 4.5
    assert link.set_param("FS_GCS_ACTION", 2) == 2.0  # INT32, bytewise on the wire
    with pytest.raises(LinkError, match=r"outside \[0, 3\]"):
        link.set_param("FS_GCS_ACTION", 7)
    with pytest.raises(LinkError, match="read-only"):
        link.set_param("SYSID_THISMAV", 9)
    assert link.get_param("SYSID_THISMAV") == 2.0


def test_command_results_are_real(agent: tuple[ServerProcess, VehicleLink, Mission]) -> None:
    _, link, _ = agent
    with pytest.raises(CommandRejected) as exc:
        link.takeoff(4.0)  # not armed
    assert exc.value.result == mavlink.MAV_RESULT_DENIED and "ARMED" in exc.value.text
    ack = link.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, (1.0,), check=False)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    ack = link.command(gcslink.MAV_CMD_FF_START_TRAJECTORY, (1.0,), check=False)  # as COMMAND_LONG
    assert ack.result == mavlink.MAV_RESULT_DENIED
    with pytest.raises(CommandRejected) as exc:
        link.start_trajectory("formation", 1e3, 0x1234)
    assert exc.value.reason_code == gcslink.UploadReason.NONE_STAGED and "no formation file staged" in exc.value.text


def _upload_and_start(link: VehicleLink, data: bytes, phase: str = "formation", dt: float = 30.0) -> None:
    link.upload_trajectory(data, phase)
    link.start_trajectory(phase, link.vehicle_time_s() + dt, gcslink.plan_crc(data))


@pytest.mark.parametrize("damage, reason, words", [
    ("flip", gcslink.UploadReason.CORRUPT, "crc"),
    ("truncate", gcslink.UploadReason.TRUNCATED, "truncated"),
    ("vehicle", gcslink.UploadReason.VEHICLE, "vehicle"),
    ("version", gcslink.UploadReason.VERSION, "version"),
])
def test_bad_uploads_are_refused_with_the_reason_and_the_plan_stays(
        agent: tuple[ServerProcess, VehicleLink, Mission], damage: str, reason: gcslink.UploadReason, words: str) -> None:
    _, link, _ = agent
    if link.wait_heartbeat(2.0).phase == Phase.IDLE:
        link.arm()
        link.takeoff(4.0)
    good = trajectory_bytes(2, seed=1)
    link.upload_trajectory(good, "formation")
    if damage == "flip":
        bad = bytearray(good)
        bad[200] ^= 0x10
    elif damage == "truncate":
        bad = bytearray(good[:-40])
    elif damage == "vehicle":
        bad = bytearray(trajectory_bytes(3, seed=1))
    else:
        bad = bytearray(good)
        bad[4:6] = struct.pack("<H", 2)
    t0 = link._clock()  # noqa: SLF001
    report = link.upload_trajectory(bytes(bad), "formation")  # the transfer itself verifies: same bytes on both sides
    assert report.crc_mismatches == 0
    assert wait_until(lambda: any("rejected" in t for (ts, _, t) in link.statustexts if ts >= t0), 2.0, link.pump)
    text = [t for (ts, _, t) in link.statustexts if ts >= t0 and "rejected" in t][0]
    assert words in text and "previous plan kept" in text
    with pytest.raises(CommandRejected) as exc:
        link.start_trajectory("formation", link.vehicle_time_s() + 30.0, gcslink.plan_crc(bytes(bad)))
    assert exc.value.reason_code == reason and words in exc.value.text
    # the previously staged plan is intact and can still be started
    ack = link.start_trajectory("formation", link.vehicle_time_s() + 30.0, gcslink.plan_crc(good))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


def test_a_repeated_command_is_acknowledged_once_executed_once(agent: tuple[ServerProcess, VehicleLink, Mission]) -> None:
    server, link, _ = agent
    link.pump(0.1)
    n_before = sum("->" in t for t in _texts(link))
    for _ in range(3):  # a GCS retry after a lost ACK looks exactly like this
        link._send(link._enc.command_long_encode(2, 1, mavlink.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, 0, 0, 0, 0))  # noqa: SLF001
    link.pump(0.3)
    acks = [a for a in link._inbox.acks if a.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM]  # noqa: SLF001
    assert len(acks) == 3 and len({(a.result, a.result_param2) for a in acks}) == 1
    assert sum("->" in t for t in _texts(link)) - n_before <= 1  # at most one phase change
    link._inbox.acks.clear()  # noqa: SLF001


def test_pymavlink_standard_tools_see_heartbeat_and_telemetry(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23310, signing=False)
    with ServerProcess(mission_path, 1, tmp_path / "stg"):
        conn = mavutil.mavlink_connection("udpout:127.0.0.1:23311", source_system=255, source_component=190)
        try:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = conn.wait_heartbeat(timeout=5)
            assert hb is not None and hb.get_srcSystem() == 1 and hb.type == mavlink.MAV_TYPE_QUADROTOR
            seen = set()
            for _ in range(200):
                m = conn.recv_match(blocking=True, timeout=2)
                if m is not None:
                    seen.add(m.get_type())
                if {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SYS_STATUS", "SYSTEM_TIME"} <= seen:
                    break
            assert {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SYS_STATUS", "SYSTEM_TIME"} <= seen
        finally:
            conn.close()


@pytest.mark.slow
def test_pymavlink_mavftp_tool_puts_lists_crcs_and_gets(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23320, signing=False)
    local = tmp_path / "local.fftj"
    local.write_bytes(trajectory_bytes(1, seed=4) * 3)
    with ServerProcess(mission_path, 1, tmp_path / "stg"):
        def tool(*args: str) -> str:
            out = subprocess.run([sys.executable, "-m", "pymavlink.mavftp", "--device", "udpout:127.0.0.1:23321",
                                  "--source-system", "255", *args], cwd=tmp_path, capture_output=True, text=True,
                                 timeout=60)
            assert out.returncode == 0, out.stdout + out.stderr
            return out.stdout + out.stderr

        assert f"Put {local.stat().st_size} bytes" in tool("put", str(local), "/traj/tool.bin")
        assert f"tool.bin\t{local.stat().st_size}" in tool("list", "/traj")
        from ffcommon.mavftp import ftp_crc32
        assert f"0x{ftp_crc32(local.read_bytes()):08x}" in tool("crc", "/traj/tool.bin")
        tool("get", "/traj/tool.bin", "back.bin")
        assert (tmp_path / "back.bin").read_bytes() == local.read_bytes()


def test_agent_cpu_option_is_checked(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "onboard.cli", "--mission", "missions/case_study.toml", "--id", "1",
                          "--cpu", "1-x"], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 2 and "--cpu" in out.stderr and "'1-x'" in out.stderr and "Traceback" not in out.stderr


def test_bad_command_line_input_exits_2_with_a_message(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission]\nname = 'x'\n")
    for args, words in ((["--mission", str(bad), "--id", "1"], "bad.toml"),
                        (["--mission", "missions/case_study.toml", "--id", "9"], "no vehicle 9")):
        out = subprocess.run([sys.executable, "-m", "onboard.gcs_server", *args], capture_output=True, text=True,
                             timeout=60, cwd=Path(__file__).resolve().parents[2])
        assert out.returncode == 2 and words in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
def test_follower_and_leader_commands(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23330, signing=False)
    with ServerProcess(mission_path, 1, tmp_path / "s1"), ServerProcess(mission_path, 3, tmp_path / "s3"), \
            VehicleLink(1, "127.0.0.1", 23331) as leader, VehicleLink(3, "127.0.0.1", 23333) as follower:
        for link in (leader, follower):
            link.wait_heartbeat(10.0)
            link.arm()
            link.takeoff(4.0)
        with pytest.raises(CommandRejected, match="leader flies"):
            leader.follow_observer(leader.vehicle_time_s() + 10.0, 20.0)
        with pytest.raises(CommandRejected, match="positive"):
            follower.follow_observer(follower.vehicle_time_s() + 10.0, -1.0)
        assert follower.follow_observer(follower.vehicle_time_s() + 10.0, 20.0).result == 0
        mission_file = trajectory_bytes(1, "mission", seed=5)
        leader.upload_trajectory(mission_file, "mission")
        assert leader.start_trajectory("mission", leader.vehicle_time_s() + 10.0, gcslink.plan_crc(mission_file)).result == 0
        # a follower does not fly a mission file: it refuses to stage one
        t0 = follower._clock()  # noqa: SLF001
        follower.upload_trajectory(trajectory_bytes(3, "mission", seed=5), "mission")
        assert wait_until(lambda: any("followers fly the observer" in t for (ts, _, t) in follower.statustexts
                                      if ts >= t0), 2.0, follower.pump)
        # formation phase, scheduled 1 s ahead, is entered on time
        form = trajectory_bytes(3, seed=6)
        _upload_and_start(follower, form, dt=1.0)
        assert wait_until(lambda: follower.telemetry.phase == Phase.FORMATION, 3.0, follower.pump)
        assert math.isfinite(follower.telemetry.position_m[2])


@pytest.mark.slow
def test_mavproxy_sees_telemetry_arms_and_fetches_parameters(tmp_path: Path) -> None:
    """MAVProxy (another independent MAVLink implementation) against an unsigned agent."""
    import shutil
    import signal
    import time

    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy is not None, "mavproxy is a test dependency (pip install -e '.[test]')"
    mission_path = make_mission(tmp_path, 23340, signing=False)
    n_params = len(standard_parameters(load_mission(mission_path), 1))
    out_path = tmp_path / "mavproxy.out"
    with ServerProcess(mission_path, 1, tmp_path / "stg"), open(out_path, "w") as out:
        proc = subprocess.Popen([sys.executable, mavproxy, "--master=udpout:127.0.0.1:23341", "--source-system=255",
                                 "--non-interactive", f"--logfile={tmp_path / 'mp.tlog'}",
                                 f"--state-basedir={tmp_path}", "--cmd=arm throttle; param fetch"],
                                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)
        try:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and f"Received {n_params} parameters" not in out_path.read_text():
                time.sleep(0.2)
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    text = out_path.read_text()
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in text and "phase IDLE -> ARMED" in text
    assert f"Received {n_params} parameters" in text
    dump = subprocess.run([sys.executable, shutil.which("mavlogdump.py") or "mavlogdump.py", "--types",
                           "LOCAL_POSITION_NED,ATTITUDE_QUATERNION", str(tmp_path / "mp.tlog")],
                          capture_output=True, text=True, timeout=60)
    assert dump.stdout.count("LOCAL_POSITION_NED") > 5 and dump.stdout.count("ATTITUDE_QUATERNION") > 5
