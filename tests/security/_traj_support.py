"""One real agent process (the roulette mission's single vehicle) against simlink, for the staging and failsafe
attacks: the GCS side talks signed MAVLink to it with :class:`groundstation.mavclient.VehicleLink`.

The agent starts first and is ready (STANDBY) with its vehicle time stopped at 0 until :meth:`SingleAgent.fly`
starts the lockstep simulator, so what is uploaded and commanded before that happens in a known order.
Ports: ``base`` + {0, 100, 200} + 1 (``tests.onboard._agent_sitl.mission_copy``).
"""

from __future__ import annotations

import struct
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import trajfile
from ffcommon.mission import Mission, load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.sitl import SitlLayout, ensure_keys, start_agents, start_simulator
from groundstation.supervisor import ProcessSupervisor
from onboard.phases import rest_to_rest
from tests.onboard._agent_sitl import mission_copy

VEHICLE = 1


def move_file(mission: Mission, p0: tuple[float, float, float], p1: tuple[float, float, float], duration_s: float,
              phase: str = "formation") -> bytes:
    """A valid trajectory file of the vehicle: a rest-to-rest move from ``p0`` to ``p1`` (NED, m)."""
    poly = rest_to_rest(0.0, duration_s, np.array(p0, dtype=float), np.array(p1, dtype=float), 0.0, 0.0)
    return trajfile.encode(trajfile.TrajectoryFile(vehicle_id=VEHICLE, phase=phase, mission_name=mission.name,
                                                   polynomial=poly, formation_offset=np.zeros(4)))


def with_crc(body: bytes) -> bytes:
    """``body`` (a file without its CRC) followed by its CRC-32: a file whose CRC is valid whatever it holds."""
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def patched(data: bytes, offset: int, fmt: str, *values: float) -> bytes:
    """``data`` with ``struct.pack(fmt, *values)`` written at ``offset`` and the CRC made valid again."""
    body = bytearray(data[:-4])
    struct.pack_into(fmt, body, offset, *values)
    return with_crc(bytes(body))


class SingleAgent:
    """The agent process of the roulette mission's vehicle, its signed link and (once flying) the simulator."""

    def __init__(self, tmp: Path, base_port: int, extra: dict[str, str] | None = None) -> None:
        self.path = mission_copy(tmp, "roulette.toml", base_port, extra)
        self.mission = load_mission(self.path)
        ensure_keys(self.mission)
        self.layout = SitlLayout(tmp / "run")
        self.sup = ProcessSupervisor(self.layout.process_logs_dir)
        self.link: VehicleLink | None = None
        try:
            start_agents(self.sup, self.path, self.mission, self.layout,
                         agent_extra={VEHICLE: ("--startup-timeout", "300")})
            self.link = VehicleLink(VEHICLE, "127.0.0.1", self.mission.team.member(VEHICLE).gcs_port,
                                    key=gcs_signing_key(self.mission, VEHICLE), tlog=tmp / "gcs.tlog")
            self.link.wait_heartbeat(60.0)
            self.pump_until(lambda: self.link.telemetry.system_status == mavlink.MAV_STATE_STANDBY, 240.0)
        except BaseException:
            self.close()
            raise

    def fly(self, duration_s: float) -> None:
        """Start the lockstep simulator for ``duration_s`` of vehicle time; returns once the vehicle time runs."""
        start_simulator(self.sup, self.path, self.mission, self.layout, duration_s=duration_s)
        self.pump_until(lambda: self.link.telemetry.time_boot_s > 0.1, 60.0)

    def pump_until(self, cond: Callable[[], bool], timeout_s: float) -> None:
        """Read the link until ``cond()`` holds; fails on time-out or when a process died."""
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"condition not reached within {timeout_s:g} s: {self.link.last_report()}")
            self.link.pump(0.02)
            self.sup.check()

    def texts_since(self, t0: float) -> list[str]:
        """STATUSTEXTs received since local time ``t0``."""
        return [text for (ts, _, text) in self.link.statustexts if ts >= t0]

    def upload_refused(self, data: bytes, remote_path: str) -> str:
        """Upload ``data`` (the FTP transfer succeeds) and return the agent's "rejected" STATUSTEXT."""
        t0 = self.link._clock()  # noqa: SLF001
        self.link.upload(data, remote_path)
        self.pump_until(lambda: any("rejected" in t for t in self.texts_since(t0)), 5.0)
        return next(t for t in self.texts_since(t0) if "rejected" in t)

    def close(self) -> None:
        """Close the link and stop the processes (the agent writes its log on the way out)."""
        if self.link is not None:
            self.link.close()
        self.sup.stop_all(grace_s=10.0)
