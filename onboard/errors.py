"""Error hierarchy of the on-board package.

Every error the on-board code raises on purpose derives from
:class:`OnboardError` (itself a :class:`ffcommon.errors.FormflightError`), so
an agent's command-line entry point can catch one class and print a clean
message.
"""

from __future__ import annotations

from ffcommon.errors import FormflightError


class OnboardError(FormflightError):
    """Base of every error the on-board package raises on purpose."""


class ControllerInputError(OnboardError, ValueError):
    """A controller got input it cannot use (wrong shape, not finite, ...).

    Attributes
    ----------
    field
        Name of the offending input (``"measurement.quaternion"``, ...).
    problem
        What is wrong, in words.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


class ControllerNotResetError(OnboardError, RuntimeError):
    """``update`` was called before ``reset`` initialised the filters."""

    def __init__(self, controller: str) -> None:
        self.controller = controller
        super().__init__(f"{controller}.update() called before reset(measurement)")


class TrajectoryInputError(OnboardError, ValueError):
    """A reference source was built from unusable data.

    Attributes
    ----------
    problem
        What is wrong, in words.
    """

    def __init__(self, problem: str) -> None:
        self.problem = problem
        super().__init__(problem)


class ParamError(OnboardError, ValueError):
    """A parameter read or write was refused.

    Attributes
    ----------
    name
        Parameter name (up to 16 characters).
    problem
        What is wrong, in words.
    """

    def __init__(self, name: str, problem: str) -> None:
        self.name = name
        self.problem = problem
        super().__init__(f"parameter {name}: {problem}")


class GcsLinkError(OnboardError, RuntimeError):
    """The agent's MAVLink server toward the GCS cannot start (port, key, staging folder).

    Attributes
    ----------
    what
        The resource at fault (``"udp 127.0.0.1:14701"``, a path, ...).
    problem
        What is wrong, in words.
    """

    def __init__(self, what: str, problem: str) -> None:
        self.what = what
        self.problem = problem
        super().__init__(f"{what}: {problem}")


class WireError(OnboardError, ValueError):
    """A consensus message (zenoh ``ref``/``est``/``health``) was rejected on receipt.

    Attributes
    ----------
    reason
        Short machine-friendly reason: ``"size"``, ``"version"``, ``"kind"``,
        ``"sender"``, ``"nan"``, ``"stale"``, ``"future"``.
    detail
        What was wrong, in words.
    """

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"consensus message dropped ({reason}): {detail}")


class ZenohSetupError(OnboardError, RuntimeError):
    """A zenoh session could not be configured or opened for an agent.

    Attributes
    ----------
    vehicle_id
        The agent.
    problem
        What went wrong, in words.
    """

    def __init__(self, vehicle_id: int, problem: str) -> None:
        self.vehicle_id = vehicle_id
        self.problem = problem
        super().__init__(f"agent {vehicle_id}: zenoh: {problem}")


class AgentError(OnboardError, RuntimeError):
    """The agent process cannot run (no simulator, bad wiring).

    Attributes
    ----------
    vehicle_id
        The agent's vehicle.
    detail
        What went wrong.
    """

    def __init__(self, vehicle_id: int, detail: str) -> None:
        self.vehicle_id = vehicle_id
        self.detail = detail
        super().__init__(f"agent {vehicle_id}: {detail}")
