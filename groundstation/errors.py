"""Error hierarchy of the ground station.

Every error the ground station raises on purpose derives from
:class:`GroundStationError`, itself a :class:`ffcommon.errors.FormflightError`,
so a CLI can catch one base and print a clear message instead of a traceback.
"""

from __future__ import annotations

from ffcommon.errors import FormflightError


class GroundStationError(FormflightError):
    """Base of every error the ground station raises on purpose."""


class LinkError(GroundStationError, RuntimeError):
    """A MAVLink link to a vehicle failed (no answer, refused command, failed upload).

    Attributes
    ----------
    vehicle_id
        The vehicle's system id.
    problem
        What went wrong, in words.
    """

    def __init__(self, vehicle_id: int, problem: str) -> None:
        self.vehicle_id = vehicle_id
        self.problem = problem
        super().__init__(f"vehicle {vehicle_id}: {problem}")


class LinkTimeout(LinkError, TimeoutError):
    """A vehicle did not answer in time (after the retries)."""


class CommandRejected(LinkError):
    """A vehicle answered a command with something other than ACCEPTED.

    Attributes
    ----------
    command
        The MAV_CMD number.
    result
        The MAV_RESULT number.
    reason_code
        ``COMMAND_ACK.result_param2`` (an ``ffcommon.gcslink.UploadReason`` for start commands).
    text
        The vehicle's STATUSTEXT explanation, if one arrived.
    """

    def __init__(self, vehicle_id: int, command: int, result: int, reason_code: int, text: str) -> None:
        self.command = command
        self.result = result
        self.reason_code = reason_code
        self.text = text
        super().__init__(vehicle_id, f"command {command} refused (result {result}, reason {reason_code})"
                                     + (f": {text}" if text else ""))


class UploadError(LinkError):
    """An FTP upload could not be completed and verified."""


class KeystoreError(GroundStationError, ValueError):
    """Signing keys cannot be generated or read where the mission says.

    Attributes
    ----------
    path
        The file or folder at fault.
    problem
        What is wrong, in words.
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
