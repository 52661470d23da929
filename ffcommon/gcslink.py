"""The contract of wire 2 (GCS ⇄ agent) that both ends share: custom commands, codes, paths.

Documented in ``docs/gcs-link.md``. Standard MAVLink covers arm, take-off,
land and hold; two user commands cover what no standard command does. Both
travel in ``COMMAND_INT`` because its ``x``/``y`` fields are 32-bit integers
(a ``COMMAND_LONG`` float cannot hold a CRC-32 or a millisecond time exactly).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from enum import IntEnum

MAV_CMD_FF_START_TRAJECTORY = 31010
"""MAV_CMD_USER_1: fly the staged trajectory of a phase from a vehicle time.

COMMAND_INT: ``param1`` phase code (:data:`PHASE_CODES`), ``x`` start time
(vehicle ms, int32), ``y`` :func:`plan_crc` of the file the GCS means (as the
int32 bit pattern): the agent refuses unless the staged file has exactly it.
"""
MAV_CMD_FF_FOLLOW_OBSERVER = 31011
"""MAV_CMD_USER_2: a follower flies its observer estimate + formation offset (mission phase).

COMMAND_INT: ``param1`` duration of the mission phase (s), ``x`` start time (vehicle ms, int32).
"""
MAV_CMD_FF_SCHEDULE_TAKEOFF = 31012
"""MAV_CMD_USER_3: arm and take off at a vehicle time (a synchronised start of the team).

COMMAND_INT: ``param1`` altitude above ground (m; NaN: ``MIS_TAKEOFF_ALT``), ``x`` take-off time
(vehicle ms, int32). Accepted on the ground, also before the flight hardware streams sensors.
"""
PHASE_CODES = {"formation": 1, "mission": 2}
"""Phase codes of trajectory files and of :data:`MAV_CMD_FF_START_TRAJECTORY`."""
TRAJECTORY_DIR = "/traj"
"""FTP folder the GCS writes trajectory files into (``<phase>.fftj``)."""
TRAJECTORY_SUFFIX = ".fftj"
"""A completed upload whose name ends so is decoded and staged."""
GCS_SYSTEM_ID = 255
"""System id of the ground station."""
GCS_COMPONENT_ID = 190
"""MAV_COMP_ID_MISSIONPLANNER: the GCS component id."""


class UploadReason(IntEnum):
    """Why an uploaded trajectory file was refused (``COMMAND_ACK.result_param2`` of a start command)."""

    OK = 0
    NONE_STAGED = 1
    CRC_MISMATCH = 2
    TRUNCATED = 3
    VERSION = 4
    VEHICLE = 5
    PHASE = 6
    CORRUPT = 7
    """Bad CRC inside the file, or any other content check (magic, sizes, values)."""


REASON_BY_DECODER_CODE = {"truncated": UploadReason.TRUNCATED, "version": UploadReason.VERSION,
                          "vehicle": UploadReason.VEHICLE, "phase": UploadReason.PHASE}
"""Maps ``TrajectoryFileError.reason`` to an :class:`UploadReason` (anything else is CORRUPT)."""


def trajectory_path(phase: str) -> str:
    """FTP path of a phase's trajectory file."""
    return f"{TRAJECTORY_DIR}/{phase}{TRAJECTORY_SUFFIX}"


def plan_crc(data: bytes) -> int:
    """Identity of a trajectory file: zlib CRC-32 of every byte but the trailing CRC field.

    For a valid file this equals the CRC stored in its last four bytes. (The
    CRC-32 of a whole file that ends with its own CRC is the same constant for
    every file, so it cannot identify one.)
    """
    body = data[:-4] if len(data) >= 4 else data
    return zlib.crc32(body) & 0xFFFFFFFF


def crc_to_int32(crc: int) -> int:
    """A CRC-32 as the int32 with the same bits (for ``COMMAND_INT.y``)."""
    crc &= 0xFFFFFFFF
    return crc - (1 << 32) if crc >= 1 << 31 else crc


def int32_to_crc(value: int) -> int:
    """Inverse of :func:`crc_to_int32`."""
    return value & 0xFFFFFFFF


@dataclass(frozen=True)
class StartTrajectory:
    """A decoded :data:`MAV_CMD_FF_START_TRAJECTORY`."""

    phase: str
    """``"formation"`` or ``"mission"``."""
    start_time_s: float
    """Absolute vehicle time of the start (s)."""
    file_crc32: int
    """:func:`plan_crc` of the trajectory file the GCS uploaded."""
