"""The planner's output: one frozen :class:`Plan` per phase."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffcommon.polynomial import PiecewisePolynomial
from groundstation.planner.certificate import Certificate
from groundstation.planner.model import PlanningProblem


@dataclass(frozen=True)
class Plan:
    """Trajectories of one phase and how they were obtained.

    Trajectories start at ``start_time_s = 0`` (phase start); the GCS shifts
    them to absolute vehicle time with :meth:`PiecewisePolynomial.shifted`.
    """

    phase: str
    """``"formation"`` or ``"mission"``."""
    trajectories: dict[int, PiecewisePolynomial]
    """Per vehicle system id: 4 axes (x, y, z NED in m, ψ in rad), Bernstein basis, phase-relative time."""
    cost: float
    """Σ w_i (w_p ∫‖p⁽⁴⁾‖² + w_ψ ∫ψ̈²) dt of the returned plan (m²/s⁷ and rad²/s³, summed as the paper does)."""
    position_cost: float
    """Position part of ``cost``."""
    lower_bound: float
    """Proven lower bound of the optimal cost of the same problem (relaxation or the MIQP dual bound)."""
    gap: float
    """Relative gap ``(cost − lower_bound) / cost``; 0 when proven optimal."""
    build_s: float
    """Time to build the problem (s, wall)."""
    solve_s: float
    """Time to solve it (s, wall; includes repairs)."""
    certify_s: float
    """Time of the continuous-time certificate (s, wall)."""
    n_binaries: int
    """Binary variables of the MIQP (exact mode) or disjunctions fixed by the heuristic (fast mode)."""
    n_continuous: int
    """Continuous decision variables."""
    mode: str
    """``"fast"`` or ``"exact"``."""
    solver: str
    """Solver(s) used."""
    status: str
    """``"optimal"``, ``"feasible"`` (a certified plan, optimality not proven) or ``"time_limit"``."""
    certificate: Certificate
    """Continuous-time certificate; a returned plan always has ``certificate.passed``."""
    problem: PlanningProblem
    """The problem that was solved."""
    detail: str = ""
    """Free text from the solver path (which rule won, how many QPs, solver status)."""

    @property
    def wall_s(self) -> float:
        """Build + solve time (s)."""
        return self.build_s + self.solve_s

    @property
    def duration_s(self) -> float:
        """Phase duration (s)."""
        return self.problem.duration_s


def trajectories_from_solution(problem: PlanningProblem, x: np.ndarray,
                               yaw: list[np.ndarray]) -> dict[int, PiecewisePolynomial]:
    """Pack the decision vector and the yaw coefficients into one trajectory per vehicle."""
    c = problem.coefficients(x)
    out: dict[int, PiecewisePolynomial] = {}
    for v, task in enumerate(problem.tasks):
        coeffs = np.concatenate([c[v], yaw[v][:, None, :]], axis=1)  # (segments, 4, n + 1)
        out[task.vehicle_id] = PiecewisePolynomial(0.0, problem.durations_s.copy(), coeffs, "bernstein")
    return out
