"""Exact mode: the whole MIQP through cvxpy (SCIP by default), with time limit and reported gap.

Big-M per row is the tightest the workspace allows: every control point is
bounded by the workspace box, so ``max (A_r x − b_r)`` over that box is a
valid M. Disjunctions of which one option holds for every point of the box
are dropped (they cannot bind).
"""

from __future__ import annotations

import time
import warnings

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from groundstation.planner import qp
from groundstation.planner.errors import SolverFailedError, SolverTimeoutError, SolverUnavailableError
from groundstation.planner.fast import SolveResult
from groundstation.planner.model import PlanningProblem, collision_groups, cost_factor, group_rows

EXACT_EPS_M = 1e-5
"""Tightening (m) of the collision rows in exact mode: MIQP solvers accept violations of about
feastol × |rhs| (1e-7 × tens of metres), which must not eat into the margin."""
MIQP_SOLVERS = ("SCIP", "GUROBI", "CPLEX", "COPT", "MOSEK", "XPRESS")
"""Solvers cvxpy can hand a mixed-integer QP/SOCP to."""


def _solver_options(solver: str, time_limit_s: float, rel_gap: float) -> dict:
    if solver == "SCIP":
        return {"scip_params": {"limits/time": float(time_limit_s), "limits/gap": rel_gap,
                                "numerics/feastol": 1e-7, "parallel/maxnthreads": 1}}
    if solver == "GUROBI":
        return {"TimeLimit": float(time_limit_s), "MIPGap": rel_gap}
    if solver == "CPLEX":
        return {"cplex_params": {"timelimit": float(time_limit_s), "mip.tolerances.mipgap": rel_gap}}
    if solver == "COPT":
        return {"TimeLimit": float(time_limit_s), "RelGap": rel_gap}
    if solver == "MOSEK":
        return {"mosek_params": {"MSK_DPAR_OPTIMIZER_MAX_TIME": float(time_limit_s),
                                 "MSK_DPAR_MIO_TOL_REL_GAP": rel_gap}}
    return {}


def _gap_and_bound(problem_cp: cp.Problem, solver: str, cost: float, scale: float) -> tuple[float, float]:
    """Relative gap and lower bound (unscaled position cost) reported by the solver, when it exposes them."""
    stats = problem_cp.solver_stats
    model = (stats.extra_stats or {}).get("model") if isinstance(stats.extra_stats, dict) else None
    if solver == "SCIP" and model is not None:
        try:
            dual = float(model.getDualbound()) / scale
            lower = min(max(dual, 0.0), cost)
            return (cost - lower) / cost if cost > 0 else 0.0, lower
        except Exception:  # noqa: BLE001 — a solver that cannot report its bound gives an unknown gap
            pass
    return float("nan"), float("nan")


def solve_exact(problem: PlanningProblem, solver: str = "SCIP", time_limit_s: float = 60.0,
                rel_gap: float = 1e-9) -> SolveResult:
    """Solve the MIQP of ``problem`` (same disjunctions as the fast mode, one binary per option).

    Raises
    ------
    SolverUnavailableError
        When ``solver`` is not installed or cannot solve MIQPs.
    SolverTimeoutError
        When the time limit passes without a feasible point.
    SolverFailedError
        Infeasible or numerical failure.
    """
    solver = solver.upper()
    installed = tuple(cp.installed_solvers())
    if solver not in MIQP_SOLVERS or solver not in installed:
        raise SolverUnavailableError(solver, tuple(s for s in installed if s in MIQP_SOLVERS))
    base = qp.qp_base(problem)
    groups = collision_groups(problem)
    rows = group_rows(problem, groups, EXACT_EPS_M)
    n_opt = int(sum(len(g.offsets) for g in groups))
    a = rows.a.tocsr()
    pos = a.maximum(0).multiply(base.hi[None, :]) + a.minimum(0).multiply(base.lo[None, :])
    big_m = np.asarray(pos.sum(axis=1)).ravel() - rows.b
    # An option is always satisfied when no row can be violated anywhere in the box.
    opt_max = np.full(n_opt, -np.inf)
    np.maximum.at(opt_max, rows.option_id, big_m)
    always = opt_max <= 0.0
    live_group = np.ones(len(groups), dtype=bool)
    for g, grp in enumerate(groups):
        if np.any(always[rows.option_start[g]:rows.option_start[g] + len(grp.offsets)]):
            live_group[g] = False
    live_opt = np.zeros(n_opt, dtype=bool)
    for g, grp in enumerate(groups):
        if live_group[g]:
            live_opt[rows.option_start[g]:rows.option_start[g] + len(grp.offsets)] = True
    opt_index = -np.ones(n_opt, dtype=int)
    opt_index[live_opt] = np.arange(int(live_opt.sum()))
    row_live = live_opt[rows.option_id]
    n_bin = int(live_opt.sum())

    x = cp.Variable(problem.n_vars)
    scale = base.cost_scale
    lfac = cost_factor(problem) * np.sqrt(scale)
    cons = [base.a_eq @ x == base.b_eq, x >= base.lo, x <= base.hi]
    if n_bin:
        z = cp.Variable(n_bin, boolean=True)
        ar = a[row_live]
        sel = sp.csr_matrix((big_m[row_live], (np.arange(int(row_live.sum())), opt_index[rows.option_id[row_live]])),
                            shape=(int(row_live.sum()), n_bin))
        cons.append(ar @ x + sel @ z <= rows.b[row_live] + big_m[row_live])
        memb_rows, memb_cols = [], []
        gi = 0
        for g, grp in enumerate(groups):
            if not live_group[g]:
                continue
            ids = opt_index[rows.option_start[g]:rows.option_start[g] + len(grp.offsets)]
            memb_rows.extend([gi] * len(ids))
            memb_cols.extend(ids.tolist())
            gi += 1
        memb = sp.csr_matrix((np.ones(len(memb_rows)), (memb_rows, memb_cols)), shape=(gi, n_bin))
        cons.append(memb @ z >= 1)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(lfac @ x)), cons)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate" at the time limit: we report the gap
            prob.solve(solver=solver, **_solver_options(solver, time_limit_s, rel_gap))
    except cp.error.SolverError as exc:
        elapsed = time.perf_counter() - t0
        if elapsed >= 0.95 * time_limit_s:
            raise SolverTimeoutError(solver, time_limit_s, float("inf"), str(exc)) from None
        raise SolverFailedError(solver, str(exc)) from None
    status = prob.status
    if x.value is None:
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise SolverFailedError(solver, "infeasible: no choice of faces/axes admits a plan")
        raise SolverTimeoutError(solver, time_limit_s, float("inf"), f"status {status}")
    xv = np.asarray(x.value, dtype=float)
    cost = float(xv @ (base.p @ xv))
    gap, lower = _gap_and_bound(prob, solver, cost, scale)
    stats_status = ""
    if isinstance(prob.solver_stats.extra_stats, dict):
        stats_status = str(prob.solver_stats.extra_stats.get("scip_status", ""))
    timed_out = stats_status == "timelimit" or status == cp.OPTIMAL_INACCURATE
    out_status = "time_limit" if timed_out else "optimal"
    if not np.isfinite(gap):
        gap = 0.0 if out_status == "optimal" else float("nan")
        lower = cost if out_status == "optimal" else float("nan")
    return SolveResult(xv, cost, lower, n_bin, out_status, solver,
                       f"{solver} status {stats_status or status}, {n_bin} binaries of {n_opt}")
