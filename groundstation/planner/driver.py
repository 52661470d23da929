"""Build → solve (fast or exact) → yaw → certify → repair or refuse. Shared by both phase planners."""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from groundstation.planner.certificate import Certificate, certify
from groundstation.planner.errors import (CertificateFailedError, NoFeasibleChoiceError, NoPassageError,
                                          PlanInfeasibleError, PlannerError, ProblemTooLargeError, ThrustLimitError)
from groundstation.planner.exact import solve_exact
from groundstation.planner.fast import SolveResult, solve_fast
from groundstation.planner.model import AXES, PlanningProblem, collision_groups, solve_yaw
from groundstation.planner.plan import Plan, trajectories_from_solution
from ffcommon.wording import num

DYNAMIC_KINDS = ("thrust_max", "thrust_min", "tilt", "body_rate")
"""Certificate failures that no choice of faces can repair: the phase time is too short."""
REPAIR_ROUNDS = 2
"""Times a collision failure is repaired by doubling the constrained pieces before the plan is refused."""
MAX_DISJUNCTION_NONZEROS = 25_000_000
"""Most coefficients the disjunction rows of one phase may have: building them takes about 55 bytes each
(a 10-vehicle formation phase of 7 intervals: 17 million, 0.94 GB), so this keeps a plan under about 1.4 GB.
The shipped missions need at most 15 million (the 25-vehicle formation)."""


def disjunction_nonzeros(problem: PlanningProblem) -> int:
    """Coefficients of every option row of every disjunction of ``problem`` (what the planner builds)."""
    n1 = problem.n_coeffs
    return sum(len(g.offsets) * n1 * n1 * AXES * (2 if g.other >= 0 else 1) for g in collision_groups(problem))


def _check_size(problem: PlanningProblem) -> None:
    nonzeros = disjunction_nonzeros(problem)
    if nonzeros > MAX_DISJUNCTION_NONZEROS:
        raise ProblemTooLargeError(problem.phase, nonzeros, MAX_DISJUNCTION_NONZEROS)


def _solve(problem: PlanningProblem, mode: str, solver: str, time_limit_s: float) -> SolveResult:
    if mode == "fast":
        return solve_fast(problem, time_limit_s)
    if mode == "exact":
        incumbent = None
        fast_error: PlannerError | None = None
        if solver.upper() == "SCIP":
            try:
                incumbent = solve_fast(problem, min(time_limit_s, 10.0)).x
            except NoPassageError:
                raise  # proven: no choice of the binaries can help
            except PlannerError as exc:
                fast_error = exc  # exact mode can still find a plan the heuristics missed
        try:
            return solve_exact(problem, solver, time_limit_s, incumbent=incumbent)
        except PlanInfeasibleError as exc:
            if isinstance(fast_error, NoFeasibleChoiceError):
                raise PlanInfeasibleError(f"{exc.message}; the fast mode's closest attempt {fast_error.constraint}",
                                          f"make more room for {fast_error.room}, or change the waypoints or their "
                                          "times") from None
            raise
    raise PlannerError(f"unknown planner mode {mode!r}", "use 'fast' or 'exact'")


def _dynamic_error(problem: PlanningProblem, cert: Certificate) -> ThrustLimitError:
    v = next(v for v in cert.violations if v.kind in DYNAMIC_KINDS)
    quantity = {"thrust_max": "thrust", "thrust_min": "minimum thrust", "tilt": "tilt", "body_rate": "body_rate"}[v.kind]
    k = int(np.searchsorted(np.cumsum(problem.durations_s), v.t_start_s, side="right"))
    return ThrustLimitError(v.vehicles[0], quantity, v.value, v.limit, v.t_start_s,
                            f"the minimum-snap plan of the {num(problem.duration_s)} s phase, segment "
                            f"{min(k, problem.n_segments - 1) + 1} of {problem.n_segments}",
                            "give the phase more time (the waypoint times are the mission's)")


def solve_problem(build: Callable[[], PlanningProblem], mode: str, solver: str, time_limit_s: float) -> Plan:
    """Plan one phase end to end; only certified plans come back.

    Parameters
    ----------
    build
        Builds (and pre-checks) the problem; timed as the build time.
    mode
        ``"fast"`` or ``"exact"``.
    solver
        MIQP solver name for exact mode.
    time_limit_s
        Wall-time limit of the solve (s).

    Raises
    ------
    PlannerError
        Typed: infeasible (with the reason), time-out (with the best gap), certificate failure.
    """
    t0 = time.perf_counter()
    problem = build()
    build_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    for attempt in range(REPAIR_ROUNDS + 1):
        _check_size(problem)
        result = _solve(problem, mode, solver, time_limit_s)
        yaws, yaw_cost = [], 0.0
        for task in problem.tasks:
            c, j = solve_yaw(problem, task)
            yaws.append(c)
            yaw_cost += j
        trajectories = trajectories_from_solution(problem, result.x, yaws)
        solve_s = time.perf_counter() - t1
        cert = certify(problem, [trajectories[t.vehicle_id] for t in problem.tasks])
        if cert.passed:
            break
        if any(v.kind in DYNAMIC_KINDS for v in cert.violations):
            raise _dynamic_error(problem, cert)
        if attempt == REPAIR_ROUNDS:
            raise CertificateFailedError(cert, problem.margin_m, tuple(float(x) for x in problem.separation_m))
        problem = dataclasses.replace(problem, pieces_per_segment=problem.pieces_per_segment * 2)
    cost = result.position_cost + yaw_cost
    lower = result.lower_bound + yaw_cost
    gap = max(0.0, (cost - lower) / cost) if cost > 0 else 0.0
    if result.status == "time_limit" and lower != lower:  # NaN: the solver gave no bound
        gap = float("nan")
    status = result.status
    return Plan(phase=problem.phase, trajectories=trajectories, cost=cost, position_cost=result.position_cost,
                lower_bound=lower, gap=gap, build_s=build_s, solve_s=solve_s, certify_s=cert.check_s,
                n_binaries=result.n_binaries, n_continuous=problem.n_vars, mode=mode, solver=result.solver,
                status=status, certificate=cert, problem=problem, detail=result.detail)
