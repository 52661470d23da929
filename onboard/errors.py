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
