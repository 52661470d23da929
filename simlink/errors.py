"""Error hierarchy of the simulator package.

Every error ``simlink`` raises on purpose derives from :class:`SimError`,
which derives from :class:`ffcommon.errors.FormflightError`, so a CLI can
catch one base class and print one clear line.
"""

from __future__ import annotations

from ffcommon.errors import FormflightError


class SimError(FormflightError):
    """Base of every error the simulator raises on purpose."""


class UnknownVehicleError(SimError, KeyError):
    """A vehicle id that the world does not simulate.

    Attributes
    ----------
    vehicle_id
        The id that was asked for.
    known
        The ids the world simulates.
    """

    def __init__(self, vehicle_id: object, known: tuple[int, ...]) -> None:
        self.vehicle_id = vehicle_id
        self.known = known
        super().__init__(f"vehicle {vehicle_id!r} is not simulated (known: {list(known)})")

    def __str__(self) -> str:
        # KeyError.__str__ would quote the message like a key.
        return str(self.args[0])


class InvalidInputError(SimError, ValueError):
    """An argument to the world (command, state, wrench) has the wrong shape or is not finite.

    Attributes
    ----------
    what
        Which argument (``"commands[3]"``, ``"position_ned"``, ...).
    problem
        What is wrong, in words.
    """

    def __init__(self, what: str, problem: str) -> None:
        self.what = what
        self.problem = problem
        super().__init__(f"{what}: {problem}")


class GroundTruthError(SimError, ValueError):
    """A ground-truth log directory is missing, incomplete or malformed.

    Attributes
    ----------
    path
        The directory or file at fault.
    problem
        What is wrong, in words.
    """

    def __init__(self, path: str, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
