"""Error hierarchy of the shared package."""

from __future__ import annotations


class FormflightError(Exception):
    """Base of every error formflight raises on purpose."""


class MissionError(FormflightError, ValueError):
    """A mission file is missing, unreadable or invalid.

    Attributes
    ----------
    path
        The mission file.
    field
        Dotted path of the offending field (``"team.vehicle[2].mass_kg"``),
        or ``""`` when the whole file is at fault.
    problem
        What is wrong, in words.
    """

    def __init__(self, path: str, field: str, problem: str) -> None:
        self.path = str(path)
        self.field = field
        self.problem = problem
        where = f"{self.path}: {field}" if field else self.path
        super().__init__(f"{where}: {problem}")


class TrajectoryFileError(FormflightError, ValueError):
    """A trajectory file is malformed, truncated or fails its CRC.

    Attributes
    ----------
    reason
        Short machine-friendly reason (``"crc"``, ``"version"``, ``"truncated"``, ...).
    """

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"trajectory file rejected ({reason}): {detail}")


class KeyFileError(FormflightError, ValueError):
    """A MAVLink signing key file is missing, unreadable, badly formed or too open.

    Attributes
    ----------
    path
        The key file.
    problem
        What is wrong, in words (with what to do next where there is something to do).
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
