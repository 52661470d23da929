"""Typed errors of the trajectory planner.

Each carries the context a user needs to fix the mission (which waypoint,
which vehicles, which obstacle, what limit) and a short machine-friendly
``reason``. The message is one line that names the binding constraint with
numbers as a person writes them (:mod:`wording`); ``hint`` is what to change,
and is empty where no change of the mission or the planner settings is known
to help (``str(error)`` is the message, then ``"; "`` and the hint).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.errors import GroundStationError
from ffcommon.wording import checked_box, direction, interval, num, vec

if TYPE_CHECKING:
    from groundstation.planner.certificate import Certificate, Violation
    from ffcommon.minkowski import Box


class PlannerError(GroundStationError):
    """Base of every planner error.

    Attributes
    ----------
    reason
        Short machine-friendly reason (``"waypoint_in_obstacle"``, ``"timeout"``, ...).
    message
        The one-line statement of what failed, without the hint.
    hint
        What to change to get a plan; ``""`` when nothing is known to help.
    """

    reason: str = "planner"

    def __init__(self, message: str, hint: str = "") -> None:
        self.message = message
        self.hint = hint
        super().__init__(f"{message}; {hint}" if hint else message)


class PlanInfeasibleError(PlannerError, ValueError):
    """The problem as posed has no safe plan (or none was found)."""

    reason = "infeasible"


class WaypointInObstacleError(PlanInfeasibleError):
    """A waypoint or boundary point lies inside an obstacle grown by the checked box and the margin.

    Attributes
    ----------
    where
        Which point (``"mission_phase.waypoint[1]"``, ``"vehicle 3 start"``).
    obstacle
        Obstacle name.
    point
        The point (m, NED).
    move_m
        The shortest move (m) that takes the point out of the grown obstacle.
    move_direction
        Unit direction of that move (the normal of the nearest facet of the grown obstacle).
    """

    reason = "waypoint_in_obstacle"

    def __init__(self, where: str, obstacle: str, point: tuple[float, ...], phase: str, box: "Box", margin_m: float,
                 move_m: float, move_direction: tuple[float, ...]) -> None:
        self.where = where
        self.obstacle = obstacle
        self.point = point
        self.box = box
        self.move_m = move_m
        self.move_direction = move_direction
        super().__init__(f"{where} at {vec(point)} is inside obstacle {obstacle!r} grown by "
                         f"{checked_box(phase, box.min_m, box.max_m)} and the {num(margin_m)} m margin",
                         f"move it at least {num(move_m)} m {direction(move_direction)}")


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
        super().__init__(f"{where}: vehicles {vehicle_a} and {vehicle_b} are {vec(offset_m)} m apart, closer than "
                         f"planner.vehicle_separation_m {vec(separation_m)} m on every axis",
                         "move them apart on one axis by at least the separation")


class ThrustLimitError(PlanInfeasibleError):
    """The time allowed is too short for the thrust (or tilt / body-rate) limit.

    Attributes
    ----------
    vehicle_id
        Vehicle concerned.
    quantity
        ``"thrust"``, ``"minimum thrust"``, ``"tilt"`` or ``"body_rate"``.
    needed, limit
        What the plan needs and what the vehicle allows (N, rad or rad/s).
    time_s
        Phase time (s) at (the start of) the interval where the limit is broken.
    """

    reason = "time_too_short"
    UNITS = {"thrust": "N", "minimum thrust": "N", "tilt": "rad", "body_rate": "rad/s"}
    """Unit of ``needed`` and ``limit`` per quantity."""

    def __init__(self, vehicle_id: int, quantity: str, needed: float, limit: float, time_s: float, detail: str,
                 hint: str = "give the phase more time") -> None:
        self.vehicle_id = vehicle_id
        self.quantity = quantity
        self.needed = needed
        self.limit = limit
        self.time_s = time_s
        unit = self.UNITS.get(quantity, "")
        super().__init__(f"time too short for the {quantity} limit: vehicle {vehicle_id} needs {num(needed)} {unit} "
                         f"against a limit of {num(limit)} {unit} at t = {num(time_s)} s ({detail})", hint)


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
        tail = f" ({detail})" if detail else ""
        super().__init__(f"{solver} reached its time limit of {num(time_limit_s)} s without a feasible plan "
                         f"(best gap {num(best_gap)}){tail}", "raise planner.time_limit_s")


class SolverUnavailableError(PlannerError):
    """The requested solver is not installed or cannot solve mixed-integer QPs."""

    reason = "solver_unavailable"

    def __init__(self, solver: str, installed: tuple[str, ...]) -> None:
        self.solver = solver
        self.installed = installed
        super().__init__(f"solver {solver!r} is not available for MIQP through cvxpy; installed: {list(installed)}",
                         "set planner.solver to one of the installed ones")


class ProblemTooLargeError(PlannerError):
    """The phase's disjunction rows would take more memory than the planner allows itself.

    Attributes
    ----------
    phase
        ``"formation"`` or ``"mission"``.
    nonzeros
        Coefficients of the phase's disjunction rows.
    limit
        The most allowed.
    """

    reason = "too_large"

    def __init__(self, phase: str, nonzeros: int, limit: int) -> None:
        self.phase = phase
        self.nonzeros = nonzeros
        self.limit = limit
        super().__init__(f"the {phase} phase's collision constraints have {nonzeros / 1e6:.1f} million coefficients, "
                         f"more than the planner's {limit / 1e6:.0f} million (about 1.4 GB)",
                         "use fewer formation_phase.intervals or planner.mission_intervals, fewer "
                         "planner.samples_per_interval, or fewer vehicles or obstacles")


class SolverFailedError(PlannerError):
    """The solver stopped with a status that gives no plan (numerical trouble, infeasible)."""

    reason = "solver_failed"

    def __init__(self, solver: str, status: str) -> None:
        self.solver = solver
        self.status = status
        super().__init__(f"{solver} returned status {status!r}")


class NoPassageError(PlanInfeasibleError):
    """No path at all joins two fixed points of a vehicle outside the grown obstacles: proven, so no mode helps.

    Attributes
    ----------
    vehicle_id
        Vehicle whose box cannot pass (the leader, carrying the formation's box, in the mission phase).
    start_m, goal_m
        The two fixed points (m, NED).
    obstacles
        The grown obstacles that wall the start in (mission order).
    resolution_m
        Cell size (m) of the proof: every cell on the wall lies wholly inside one grown obstacle.
    """

    reason = "no_passage"

    def __init__(self, vehicle_id: int, start_m: tuple[float, ...], goal_m: tuple[float, ...], t_start_s: float,
                 t_goal_s: float, obstacles: tuple[str, ...], phase: str, box: "Box", margin_m: float,
                 resolution_m: float) -> None:
        self.vehicle_id = vehicle_id
        self.start_m = start_m
        self.goal_m = goal_m
        self.obstacles = obstacles
        self.box = box
        self.resolution_m = resolution_m
        names = [repr(o) for o in obstacles]
        listed = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        walls = ("obstacle " if len(names) == 1 else "obstacles ") + listed
        super().__init__(f"no way for vehicle {vehicle_id} from {vec(start_m)} (t = {num(t_start_s)} s) to "
                         f"{vec(goal_m)} (t = {num(t_goal_s)} s) with {checked_box(phase, box.min_m, box.max_m)} and "
                         f"the {num(margin_m)} m margin: {walls} close every way within the workspace (proven on a "
                         f"{num(resolution_m)} m grid, so exact mode cannot find one either)",
                         "open a gap wider than the box plus twice the margin (move the obstacles or the points), "
                         "or make the box smaller")


class NoFeasibleChoiceError(PlanInfeasibleError):
    """The fast mode's heuristics found no collision-free choice of faces and axes (none is proven impossible).

    Attributes
    ----------
    constraint
        The disjunction the closest attempt broke most, in words (vehicle(s), obstacle or pair, when, by how much).
    shortfall_m
        How far (m) that attempt stayed from satisfying it with any face or axis.
    room
        What to make more room around (``"obstacle 'pillar'"``, ``"vehicles 2 and 3"``); ``""`` when unknown.
    attempts
        What each deconfliction rule reached, for debugging.
    """

    reason = "infeasible"

    def __init__(self, constraint: str, shortfall_m: float, room: str, attempts: str, extra: str = "") -> None:
        self.constraint = constraint
        self.shortfall_m = shortfall_m
        self.room = room
        self.attempts = attempts
        exact = 'exact mode (planner.mode = "exact") searches every choice of faces and axes'
        super().__init__(f"fast mode found no collision-free plan: its closest attempt {constraint}{extra}",
                         f"{exact}; or make more room for {room}" if room else exact)


def describe_violation(v: "Violation", margin_m: float, separation_m: tuple[float, ...]) -> str:
    """One certificate violation as a sentence: who, what, how far, when."""
    who = f"vehicle {v.vehicles[0]}" if len(v.vehicles) == 1 else "vehicles " + " and ".join(map(str, v.vehicles))
    proof = "" if v.proven_violation else " (not proven either way: the bound could not be tightened)"
    when = interval(v.t_start_s, v.t_end_s)
    if v.kind == "obstacle":
        return (f"{who} comes within {num(v.value, 3)} m of obstacle {v.subject!r} (beyond its checked box; the "
                f"margin is {num(margin_m)} m) at {when}{proof}")
    if v.kind == "separation":
        return (f"{who} come {num(-v.value, 3)} m closer than planner.vehicle_separation_m {vec(separation_m)} "
                f"on every axis at {when}{proof}")
    if v.kind == "workspace":
        return f"{who} leaves the workspace ({v.subject}) by {num(-v.value, 3)} m at {when}{proof}"
    return f"{who}: {v.kind} {num(v.value, 3)} against the limit {num(v.limit, 3)} at {when}{proof}"


class CertificateFailedError(PlanInfeasibleError):
    """A plan failed its continuous-time certificate and could not be repaired.

    Attributes
    ----------
    certificate
        The failing certificate, with where it failed.
    """

    reason = "certificate_failed"

    def __init__(self, certificate: "Certificate", margin_m: float, separation_m: tuple[float, ...]) -> None:
        self.certificate = certificate
        first = certificate.violations[0]
        more = len(certificate.violations) - 1
        tail = f" (and {more} more)" if more else ""
        hint = ("raise planner.samples_per_interval (more pieces per segment tighten the bound)"
                if not first.proven_violation else "")
        super().__init__(f"plan refused by its continuous-time certificate: "
                         f"{describe_violation(first, margin_m, separation_m)}{tail}", hint)
