"""Typed errors of the trajectory planner.

Each carries the context a user needs to fix the mission (which waypoint,
which vehicles, what limit) and a short machine-friendly ``reason``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.errors import GroundStationError

if TYPE_CHECKING:
    from groundstation.planner.certificate import Certificate


class PlannerError(GroundStationError):
    """Base of every planner error.

    Attributes
    ----------
    reason
        Short machine-friendly reason (``"waypoint_in_obstacle"``, ``"timeout"``, ...).
    """

    reason: str = "planner"

    def __init__(self, message: str) -> None:
        self.message = message
        super().__init__(message)


class PlanInfeasibleError(PlannerError, ValueError):
    """The problem as posed has no safe plan (or none was found)."""

    reason = "infeasible"


class WaypointInObstacleError(PlanInfeasibleError):
    """A waypoint or boundary point lies inside an (inflated) obstacle.

    Attributes
    ----------
    where
        Which point (``"mission_phase.waypoint[1]"``, ``"vehicle 3 start"``).
    obstacle
        Obstacle name.
    """

    reason = "waypoint_in_obstacle"

    def __init__(self, where: str, obstacle: str, point: tuple[float, ...], inflation_m: tuple[float, ...]) -> None:
        self.where = where
        self.obstacle = obstacle
        self.point = point
        self.inflation_m = inflation_m
        super().__init__(f"{where} at {list(point)} is inside obstacle {obstacle!r} grown by the box "
                         f"half extents {list(inflation_m)} m")


class FormationSeparationError(PlanInfeasibleError):
    """Two vehicles' fixed points (start or formation) are closer than the safety distance on every axis."""

    reason = "formation_separation"

    def __init__(self, where: str, vehicle_a: int, vehicle_b: int, offset_m: tuple[float, ...],
                 separation_m: tuple[float, ...]) -> None:
        self.where = where
        self.vehicle_a = vehicle_a
        self.vehicle_b = vehicle_b
        self.offset_m = offset_m
        self.separation_m = separation_m
        super().__init__(f"{where}: vehicles {vehicle_a} and {vehicle_b} are {list(offset_m)} m apart, closer than "
                         f"the safety distance {list(separation_m)} m on every axis")


class ThrustLimitError(PlanInfeasibleError):
    """The time allowed is too short for the thrust (or tilt / body-rate) limit.

    Attributes
    ----------
    vehicle_id
        Vehicle concerned.
    quantity
        ``"thrust"``, ``"tilt"`` or ``"body_rate"``.
    needed, limit
        What the plan needs and what the vehicle allows (N, rad or rad/s).
    """

    reason = "time_too_short"

    def __init__(self, vehicle_id: int, quantity: str, needed: float, limit: float, time_s: float, detail: str) -> None:
        self.vehicle_id = vehicle_id
        self.quantity = quantity
        self.needed = needed
        self.limit = limit
        self.time_s = time_s
        super().__init__(f"time too short for the {quantity} limit: vehicle {vehicle_id} needs {needed:.3f} "
                         f"against a limit of {limit:.3f} (at t = {time_s:.2f} s); {detail}")


class SolverTimeoutError(PlannerError, TimeoutError):
    """The solver hit its time limit without a plan good enough to return.

    Attributes
    ----------
    time_limit_s
        The limit (s).
    best_gap
        Relative optimality gap of the best solution found (``inf`` when none).
    """

    reason = "timeout"

    def __init__(self, solver: str, time_limit_s: float, best_gap: float, detail: str = "") -> None:
        self.solver = solver
        self.time_limit_s = time_limit_s
        self.best_gap = best_gap
        tail = f"; {detail}" if detail else ""
        super().__init__(f"{solver} reached its time limit of {time_limit_s:g} s without a feasible plan "
                         f"(best gap {best_gap:g}){tail}")


class SolverUnavailableError(PlannerError):
    """The requested solver is not installed or cannot solve mixed-integer QPs."""

    reason = "solver_unavailable"

    def __init__(self, solver: str, installed: tuple[str, ...]) -> None:
        self.solver = solver
        self.installed = installed
        super().__init__(f"solver {solver!r} is not available for MIQP through cvxpy; installed: {list(installed)}")


class SolverFailedError(PlannerError):
    """The solver stopped with a status that gives no plan (numerical trouble, infeasible)."""

    reason = "solver_failed"

    def __init__(self, solver: str, status: str) -> None:
        self.solver = solver
        self.status = status
        super().__init__(f"{solver} returned status {status!r}")


class CertificateFailedError(PlanInfeasibleError):
    """A plan failed its continuous-time certificate and could not be repaired.

    Attributes
    ----------
    certificate
        The failing certificate, with where it failed.
    """

    reason = "certificate_failed"

    def __init__(self, certificate: "Certificate") -> None:
        self.certificate = certificate
        super().__init__(f"plan refused by its continuous-time certificate: {certificate.summary()}")
