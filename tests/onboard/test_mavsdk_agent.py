"""MAVSDK (an independent MAVLink implementation) flies a running agent server through its own API.

MAVSDK's Python API cannot sign, so this test runs on a test mission with
``security.signing = false`` (the signed path is covered by test_signing.py
and test_mavclient.py). Ports: 23500–23599.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.ftp import Ftp, FtpResult
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import Telemetry

from ffcommon import gcslink
from tests.gcslink_support import ServerProcess, make_mission, trajectory_bytes


def _until(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_mavsdk_reads_telemetry_arms_takes_off_lands_reads_params_and_uploads(tmp_path: Path) -> None:
    mission_path = make_mission(tmp_path, 23500, signing=False)
    local = tmp_path / "formation.fftj"
    local.write_bytes(trajectory_bytes(2, seed=9))
    with ServerProcess(mission_path, 2, tmp_path / "stg") as server:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert sdk.add_any_connection("udpout://127.0.0.1:23502").name == "SUCCESS"
            system = sdk.first_autopilot(10.0)
            assert system is not None and system.get_system_id() == 2
            telemetry, action, param, ftp = Telemetry(system), Action(system), Param(system), Ftp(system)

            # telemetry: the case-study vehicle 2 stands at (0, -3, 0), level
            assert _until(lambda: telemetry.position_velocity_ned().position.east_m == pytest.approx(-3.0), 5.0)
            q = telemetry.attitude_quaternion()
            assert (q.w, q.x, q.y, q.z) == pytest.approx((1.0, 0.0, 0.0, 0.0))

            # parameters, both types (INT32 travels bytewise)
            assert param.get_param_int("SYSID_THISMAV") == 2
            assert param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.0)
            every = param.get_all_params()
            names = {p.name for p in every.int_params} | {p.name for p in every.float_params}
            assert {"SYSID_THISMAV", "FS_GCS_TIMEOUT", "IND_KX_X", "FF_IS_LEADER"} <= names
            param.set_param_float("FS_GCS_TIMEOUT", 5.0)
            assert param.get_param_float("FS_GCS_TIMEOUT") == pytest.approx(5.0)

            # arm and take off to 4 m (MAVSDK reads MIS_TAKEOFF_ALT and sends NAV_TAKEOFF)
            action.set_takeoff_altitude(4.0)
            action.arm()
            assert _until(telemetry.armed, 3.0)
            action.takeoff()
            assert _until(lambda: telemetry.position_velocity_ned().position.down_m < -3.95, 15.0)
            assert telemetry.position_velocity_ned().position.down_m == pytest.approx(-4.0, abs=0.05)

            # upload a trajectory file by FTP, compare it by CRC, list the folder
            done = threading.Event()
            results: list[FtpResult] = []

            def on_progress(result: FtpResult, progress: object, _user: object) -> None:
                if result != FtpResult.NEXT:
                    results.append(result)
                    done.set()

            ftp.upload_async(str(local), gcslink.TRAJECTORY_DIR, on_progress)
            assert done.wait(15.0) and results == [FtpResult.SUCCESS]
            assert ftp.are_files_identical(str(local), gcslink.trajectory_path("formation"))
            listing = ftp.list_directory(gcslink.TRAJECTORY_DIR)
            assert "formation.fftj" in [e.name for e in listing.entries]
            assert (tmp_path / "stg" / "traj" / "formation.fftj").read_bytes() == local.read_bytes()

            # hold (MAVSDK sends PX4's AUTO.LOITER mode), then land
            action.hold()
            action.land()
            assert _until(lambda: telemetry.position_velocity_ned().velocity.down_m_s > 0.05, 5.0)
        finally:
            sdk.destroy()
        assert server.alive()
