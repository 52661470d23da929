"""Exact mode: the whole MIQP, with time limit and reported gap.

The MIQP is the fast mode's problem with one binary per option of every
disjunction (paper eq. 5 and the inter-vehicle axis binaries, on Bernstein
control points of each piece): ``A_r x ≤ b_r + M_r (1 − z_o)`` for the rows
of option ``o`` and ``Σ_o z_o ≥ 1`` per disjunction. Big-M per row is the
tightest the workspace allows: every control point is bounded by the
workspace box, so ``max (A_r x − b_r)`` over that box is a valid M; rows
that cannot be violated anywhere in the box are dropped, and so are
disjunctions with an option that always holds.

Backends:

* ``SCIP`` (default) through PySCIPOpt directly. The fast-mode plan is given
  to SCIP as its first incumbent, so a time-out still reports a finite gap.
  SCIP's primal heuristics are switched off: with them on, SCIP 10 (PySCIPOpt
  6.3) aborts with heap corruption ("free(): invalid pointer") on the
  case-study formation MIQP, through cvxpy's SCIP bridge and directly alike.
* any other MIQP solver cvxpy can reach (``GUROBI``, ``CPLEX``, ``COPT``,
  ``MOSEK``, ``XPRESS``) through cvxpy.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from groundstation.planner import qp
from groundstation.planner.errors import (PlanInfeasibleError, SolverFailedError, SolverTimeoutError,
                                          SolverUnavailableError)
from groundstation.planner.fast import SolveResult
from groundstation.planner.model import (FEASIBILITY_EPS_M, PlanningProblem, collision_groups, cost_factor,
                                         group_rows, option_margins)

EXACT_EPS_M = FEASIBILITY_EPS_M
"""Row tightening of the MIQP (m): the same as the fast mode's, so a fast plan is an incumbent."""
MIQP_SOLVERS = ("SCIP", "GUROBI", "CPLEX", "COPT", "MOSEK", "XPRESS")
"""Solvers that can take a mixed-integer QP/SOCP."""
INFEASIBLE_HINT = "change the waypoints, their times, the obstacles or the workspace"
"""What helps when the MIQP is proven infeasible (no mode or time limit can)."""


@dataclass(frozen=True)
class Miqp:
    """The MIQP in matrix form (``x`` continuous, ``z`` binary)."""

    base: qp.QpBase
    """Cost, equalities and bounds of ``x``."""
    a: sp.csr_matrix
    """Kept collision rows over ``x``."""
    b: np.ndarray
    """Their right-hand sides."""
    big_m: np.ndarray
    """Their big-M."""
    row_binary: np.ndarray
    """Binary index of each kept row."""
    group_binaries: list[np.ndarray]
    """Per kept disjunction, its binaries."""
    option_binary: np.ndarray
    """Global option id → binary index (−1 when dropped)."""
    n_binaries: int
    """Number of binaries."""
    n_options: int
    """Options before dropping."""


def build_miqp(problem: PlanningProblem) -> Miqp:
    """Assemble the MIQP matrices with tight big-M."""
    base = qp.qp_base(problem)
    groups = collision_groups(problem)
    rows = group_rows(problem, groups, EXACT_EPS_M)
    n_opt = int(sum(len(g.offsets) for g in groups))
    a = rows.a.tocsr()
    pos = a.maximum(0).multiply(base.hi[None, :]) + a.minimum(0).multiply(base.lo[None, :])
    big_m = np.asarray(pos.sum(axis=1)).ravel() - rows.b
    opt_max = np.full(n_opt, -np.inf)
    np.maximum.at(opt_max, rows.option_id, big_m)
    always = opt_max <= 0.0
    live_opt = np.zeros(n_opt, dtype=bool)
    for g, grp in enumerate(groups):
        sl = slice(rows.option_start[g], rows.option_start[g] + len(grp.offsets))
        if not np.any(always[sl]):
            live_opt[sl] = True
    option_binary = -np.ones(n_opt, dtype=int)
    option_binary[live_opt] = np.arange(int(live_opt.sum()))
    keep = live_opt[rows.option_id] & (big_m > 0.0)
    group_binaries = []
    for g, grp in enumerate(groups):
        ids = option_binary[rows.option_start[g]:rows.option_start[g] + len(grp.offsets)]
        if np.all(ids >= 0):
            group_binaries.append(ids)
    return Miqp(base, a[keep], rows.b[keep], big_m[keep], option_binary[rows.option_id[keep]], group_binaries,
                option_binary, int(live_opt.sum()), n_opt)


def _incumbent_binaries(miqp: Miqp, problem: PlanningProblem, x: np.ndarray) -> np.ndarray | None:
    """Binaries that make ``x`` feasible (1 exactly for the options ``x`` satisfies), or None."""
    rows = group_rows(problem, collision_groups(problem), EXACT_EPS_M)
    marg = option_margins(rows, x, miqp.n_options)
    z = np.zeros(miqp.n_binaries)
    live = miqp.option_binary >= 0
    # −1e-7 m: the QP meets its rows to its own tolerance; SCIP re-checks with its feasibility tolerance.
    z[miqp.option_binary[live]] = (marg[live] >= -1e-7).astype(float)
    if any(np.sum(z[ids]) < 1 for ids in miqp.group_binaries):
        return None
    return z


def _polish(problem: PlanningProblem, miqp: Miqp, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Re-solve the continuous part with the solver's binaries fixed, by an interior-point QP.

    MIQP solvers meet the quadratic epigraph only to their feasibility
    tolerance (about 1e-6 relative), so their cost can be off by that much;
    the convex QP with the same half-spaces is solved to 1e-10.
    """
    rows = group_rows(problem, collision_groups(problem), EXACT_EPS_M)
    chosen = np.zeros(miqp.n_options, dtype=bool)
    live = miqp.option_binary >= 0
    chosen[live] = z[miqp.option_binary[live]] > 0.5
    mask = chosen[rows.option_id]
    res = qp.solve(miqp.base, rows.a[mask], rows.b[mask])
    if res.x is None or res.cost > float(x @ (miqp.base.p @ x)) * (1.0 + 1e-6):
        return x
    return res.x


def _solve_scip(problem: PlanningProblem, miqp: Miqp, time_limit_s: float, rel_gap: float,
                incumbent: np.ndarray | None) -> SolveResult:
    from pyscipopt import Model, SCIP_PARAMSETTING, quicksum

    base = miqp.base
    lfac = (cost_factor(problem) * np.sqrt(base.cost_scale)).tocsr()
    model = Model()
    model.hideOutput()
    x = [model.addVar(lb=float(base.lo[j]), ub=float(base.hi[j])) for j in range(problem.n_vars)]
    z = [model.addVar(vtype="B") for _ in range(miqp.n_binaries)]
    y = [model.addVar(lb=None) for _ in range(lfac.shape[0])]
    t = model.addVar(lb=0.0)

    def lin(mat: sp.csr_matrix, i: int):  # noqa: ANN202 — a PySCIPOpt expression
        lo, hi = mat.indptr[i], mat.indptr[i + 1]
        return quicksum(float(mat.data[k]) * x[mat.indices[k]] for k in range(lo, hi))

    aeq = base.a_eq.tocsr()
    for i in range(aeq.shape[0]):
        model.addCons(lin(aeq, i) == float(base.b_eq[i]))
    for i in range(lfac.shape[0]):
        model.addCons(lin(lfac, i) == y[i])
    model.addCons(quicksum(v * v for v in y) <= t)
    for r in range(miqp.a.shape[0]):
        model.addCons(lin(miqp.a, r) + float(miqp.big_m[r]) * z[miqp.row_binary[r]]
                      <= float(miqp.b[r] + miqp.big_m[r]))
    for ids in miqp.group_binaries:
        model.addCons(quicksum(z[i] for i in ids) >= 1)
    model.setObjective(t, "minimize")
    model.setHeuristics(SCIP_PARAMSETTING.OFF)  # see the module docstring: SCIP aborts with them on
    model.setParam("limits/time", float(time_limit_s))
    model.setParam("limits/gap", float(rel_gap))
    model.setParam("parallel/maxnthreads", 1)
    seeded = False
    if incumbent is not None:
        zb = _incumbent_binaries(miqp, problem, incumbent)
        if zb is not None:
            sol = model.createSol()
            yv = lfac @ incumbent
            for j, v in enumerate(x):
                model.setSolVal(sol, v, float(incumbent[j]))
            for j, v in enumerate(z):
                model.setSolVal(sol, v, float(zb[j]))
            for j, v in enumerate(y):
                model.setSolVal(sol, v, float(yv[j]))
            model.setSolVal(sol, t, float(yv @ yv) * (1.0 + 1e-12) + 1e-12)
            seeded = bool(model.addSol(sol, free=True))
    model.optimize()
    status = model.getStatus()
    if model.getNSols() == 0:
        if status == "infeasible":
            raise PlanInfeasibleError("SCIP proved the MIQP infeasible: no choice of obstacle faces and separation "
                                      "axes admits a plan with these waypoints, times and workspace", INFEASIBLE_HINT)
        if status == "timelimit":
            raise SolverTimeoutError("SCIP", time_limit_s, float("inf"), "no incumbent")
        raise SolverFailedError("SCIP", status)
    best = model.getBestSol()
    xv = np.array([best[v] for v in x])
    zv = np.array([best[v] for v in z])
    xv = _polish(problem, miqp, xv, zv)
    if incumbent is not None and seeded and float(incumbent @ (base.p @ incumbent)) < float(xv @ (base.p @ xv)):
        xv = incumbent
    cost = float(xv @ (base.p @ xv))
    lower = min(max(float(model.getDualbound()) / base.cost_scale, 0.0), cost)
    gap = (cost - lower) / cost if cost > 0 else 0.0
    out_status = "optimal" if status in ("optimal", "gaplimit") else "time_limit" if status == "timelimit" else status
    return SolveResult(xv, cost, lower, miqp.n_binaries, out_status, "SCIP",
                       f"SCIP status {status}, {miqp.n_binaries} binaries of {miqp.n_options}, "
                       f"{miqp.a.shape[0]} big-M rows, incumbent from fast mode {'accepted' if seeded else 'not given'}")


def _solver_options(solver: str, time_limit_s: float, rel_gap: float) -> dict:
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


def _solve_cvxpy(problem: PlanningProblem, miqp: Miqp, solver: str, time_limit_s: float,
                 rel_gap: float) -> SolveResult:
    import cvxpy as cp  # imported here: it costs about a second and the default path does not need it

    base = miqp.base
    x = cp.Variable(problem.n_vars)
    lfac = cost_factor(problem) * np.sqrt(base.cost_scale)
    cons = [base.a_eq @ x == base.b_eq, x >= base.lo, x <= base.hi]
    if miqp.n_binaries:
        z = cp.Variable(miqp.n_binaries, boolean=True)
        sel = sp.csr_matrix((miqp.big_m, (np.arange(len(miqp.b)), miqp.row_binary)), shape=(len(miqp.b), miqp.n_binaries))
        cons.append(miqp.a @ x + sel @ z <= miqp.b + miqp.big_m)
        rr = np.concatenate([np.full(len(ids), k) for k, ids in enumerate(miqp.group_binaries)])
        cc = np.concatenate(miqp.group_binaries)
        memb = sp.csr_matrix((np.ones(len(rr)), (rr, cc)), shape=(len(miqp.group_binaries), miqp.n_binaries))
        cons.append(memb @ z >= 1)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(lfac @ x)), cons)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate" at the time limit: we report it
            prob.solve(solver=solver, **_solver_options(solver, time_limit_s, rel_gap))
    except cp.error.SolverError as exc:
        if time.perf_counter() - t0 >= 0.95 * time_limit_s:
            raise SolverTimeoutError(solver, time_limit_s, float("inf"), str(exc)) from None
        raise SolverFailedError(solver, str(exc)) from None
    if x.value is None:
        if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise PlanInfeasibleError(f"{solver} proved the MIQP infeasible: no choice of obstacle faces and "
                                      "separation axes admits a plan with these waypoints, times and workspace",
                                      INFEASIBLE_HINT)
        raise SolverTimeoutError(solver, time_limit_s, float("inf"), f"status {prob.status}")
    xv = np.asarray(x.value, dtype=float)
    cost = float(xv @ (base.p @ xv))
    timed_out = prob.status == cp.OPTIMAL_INACCURATE
    return SolveResult(xv, cost, float("nan") if timed_out else cost, miqp.n_binaries,
                       "time_limit" if timed_out else "optimal", solver,
                       f"{solver} via cvxpy, status {prob.status}, {miqp.n_binaries} binaries of {miqp.n_options}")


def solve_exact(problem: PlanningProblem, solver: str = "SCIP", time_limit_s: float = 60.0,
                rel_gap: float = 1e-9, incumbent: np.ndarray | None = None) -> SolveResult:
    """Solve the MIQP of ``problem``.

    Parameters
    ----------
    problem
        The problem.
    solver
        ``"SCIP"`` (PySCIPOpt) or another MIQP solver name as cvxpy spells it.
    time_limit_s
        Solver wall-time limit (s).
    rel_gap
        Relative gap at which the solver may stop.
    incumbent
        A feasible decision vector (the fast plan) to start from, SCIP only.

    Raises
    ------
    SolverUnavailableError
        When ``solver`` is not installed or cannot solve MIQPs.
    SolverTimeoutError
        When the time limit passes without a feasible point.
    PlanInfeasibleError
        When the solver proves that no choice of the binaries is feasible.
    SolverFailedError
        Numerical failure.
    """
    solver = solver.upper()
    if solver == "SCIP":
        try:
            import pyscipopt  # noqa: F401
        except ImportError:
            raise SolverUnavailableError(solver, ()) from None
    else:
        import cvxpy as cp

        installed = tuple(cp.installed_solvers())
        if solver not in MIQP_SOLVERS or solver not in installed:
            raise SolverUnavailableError(solver, tuple(s for s in installed if s in MIQP_SOLVERS) + ("SCIP",))
    miqp = build_miqp(problem)
    if solver == "SCIP":
        return _solve_scip(problem, miqp, time_limit_s, rel_gap, incumbent)
    return _solve_cvxpy(problem, miqp, solver, time_limit_s, rel_gap)
