"""Convex QPs of the planner through Clarabel's direct interface (no modelling layer, so build time stays tiny)."""

from __future__ import annotations

from dataclasses import dataclass, field

import clarabel
import numpy as np
import scipy.sparse as sp

from groundstation.planner.model import PlanningProblem, cost_matrix, equality_constraints, variable_bounds


@dataclass(frozen=True)
class QpResult:
    """One QP solve."""

    x: np.ndarray | None
    """Decision vector (None when not solved)."""
    slack: np.ndarray
    """Per slack group, the violation the solve needed (m); empty for hard QPs."""
    cost: float
    """Position cost ``xᵀ P x`` (without the slack penalty); inf when not solved."""
    status: str
    """Clarabel status."""
    solve_s: float
    """Solver time (s)."""
    dual_in: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Multipliers (≥ 0) of the ``A_in x ≤ b_in`` rows: how much each row holds the cost up."""


@dataclass(frozen=True)
class QpBase:
    """The parts of the QP that do not depend on which collision options are chosen."""

    p: sp.csc_matrix
    """Cost matrix (``xᵀ P x``)."""
    a_eq: sp.csr_matrix
    """Equality rows."""
    b_eq: np.ndarray
    """Equality right-hand sides."""
    lo: np.ndarray
    """Lower bounds on ``x``."""
    hi: np.ndarray
    """Upper bounds on ``x``."""
    cost_scale: float
    """Factor applied to P inside the solver so that its entries are O(1)."""


def qp_base(problem: PlanningProblem) -> QpBase:
    """Equalities, cost and workspace bounds of ``problem``."""
    p = cost_matrix(problem)
    a_eq, b_eq = equality_constraints(problem)
    lo, hi = variable_bounds(problem)
    scale = 1.0 / max(float(np.max(np.abs(p.diagonal()))), 1e-300)
    return QpBase(p, a_eq, b_eq, lo, hi, scale)


def solve(base: QpBase, a_in: sp.csr_matrix | None = None, b_in: np.ndarray | None = None,
          slack_of_row: np.ndarray | None = None, n_slack: int = 0, slack_weight: float = 1.0,
          time_limit_s: float = 10.0) -> QpResult:
    """Minimise ``xᵀPx`` subject to equalities, bounds and ``A_in x ≤ b_in``.

    With ``slack_of_row`` (row → slack index), each row may be violated by
    its group's slack ``s_g ≥ 0`` at a cost of ``slack_weight`` per metre
    (relative to the scaled objective), which makes the QP always feasible:
    the phase-1 problem of the fast mode.
    """
    nx = base.p.shape[0]
    ns = n_slack if slack_of_row is not None else 0
    if a_in is None:
        a_in = sp.csr_matrix((0, nx))
        b_in = np.zeros(0)
    blocks_a = [sp.hstack([base.a_eq, sp.csr_matrix((base.a_eq.shape[0], ns))])]
    rhs = [base.b_eq]
    if ns:
        s_mat = sp.csr_matrix((-np.ones(len(slack_of_row)), (np.arange(len(slack_of_row)), slack_of_row)),
                              shape=(a_in.shape[0], ns))
        blocks_a.append(sp.hstack([a_in, s_mat]))
    else:
        blocks_a.append(sp.hstack([a_in, sp.csr_matrix((a_in.shape[0], ns))]))
    rhs.append(b_in)
    eye = sp.identity(nx, format="csr")
    blocks_a.append(sp.hstack([eye, sp.csr_matrix((nx, ns))]))
    rhs.append(base.hi)
    blocks_a.append(sp.hstack([-eye, sp.csr_matrix((nx, ns))]))
    rhs.append(-base.lo)
    if ns:
        blocks_a.append(sp.hstack([sp.csr_matrix((ns, nx)), -sp.identity(ns, format="csr")]))
        rhs.append(np.zeros(ns))
    a = sp.vstack(blocks_a, format="csc")
    b = np.concatenate(rhs)
    p = sp.block_diag([2.0 * base.cost_scale * base.p, sp.csc_matrix((ns, ns))], format="csc")
    q = np.concatenate([np.zeros(nx), np.full(ns, slack_weight)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.time_limit = float(time_limit_s)
    settings.tol_gap_abs = 1e-10
    settings.tol_gap_rel = 1e-10
    settings.tol_feas = 1e-10
    settings.max_threads = 1
    cones = [clarabel.ZeroConeT(base.a_eq.shape[0]), clarabel.NonnegativeConeT(a.shape[0] - base.a_eq.shape[0])]
    solver = clarabel.DefaultSolver(sp.triu(p, format="csc"), q, a, b, cones, settings)
    sol = solver.solve()
    status = str(sol.status)
    if status not in ("Solved", "AlmostSolved"):
        return QpResult(None, np.zeros(ns), float("inf"), status, float(sol.solve_time))
    z = np.asarray(sol.x)
    x = z[:nx]
    n_eq = base.a_eq.shape[0]
    dual = np.asarray(sol.z)[n_eq:n_eq + a_in.shape[0]] / (2.0 * base.cost_scale)
    return QpResult(x, np.maximum(z[nx:], 0.0), float(x @ (base.p @ x)), status, float(sol.solve_time), dual)
