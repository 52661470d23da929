"""Fast mode: choose the binaries by conflict-driven heuristics, then solve convex QPs.

The MIQP's binaries pick, for every piece of time, one face per obstacle
and one separating axis and side per pair. This mode:

1. solves the unconstrained minimum-snap QP (its cost is a proven lower
   bound of the MIQP); if its curve already satisfies every disjunction on
   the control points, it *is* the MIQP optimum;
2. otherwise reads the faces off a guide: a grid path around the obstacles
   for vehicles whose unconstrained curve hits one, and for colliding pairs
   one of a few deconfliction rules (least violated axis, pass on the right
   of the closest approach, altitude layers by id);
3. for each rule, a phase-1 QP with one slack per disjunction finds a
   feasible choice (disjunctions that still need slack are re-chosen from
   the current solution), then the hard QP; then local improvement:
   re-choose every disjunction as the option the current solution satisfies
   best (the current solution stays feasible, so the cost never rises) and
   re-solve until nothing changes;
4. keeps the cheapest plan.

Every QP imposes the chosen half-spaces on Bernstein control points, so the
result is collision-free in continuous time by construction (and then
proven so by :mod:`certificate`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NoReturn

import numpy as np

from groundstation.planner import bernstein, qp
from groundstation.planner.errors import (NoFeasibleChoiceError, NoPassageError, SolverFailedError,
                                          SolverTimeoutError)
from groundstation.planner.guide import GridGuide, find_blockage, timed_guide
from groundstation.planner.model import (FEASIBILITY_EPS_M, Group, GroupRows, PlanningProblem, collision_groups,
                                         group_rows, option_margins)
from ffcommon.wording import checked_box, interval, num, vec

SLACK_TOL_M = 1e-7
"""A disjunction whose phase-1 slack is below this counts as satisfied (the hard QP then re-solves without slack)."""
ACTIVE_MARGIN_M = 1.0
"""A disjunction enters a QP when its chosen half-space is within this distance (m) of the last solution."""
SAMPLES_PER_PIECE = 9
"""Guide samples per piece when reading faces off a guide."""
GUIDE_RATE_HZ = 50.0
"""Rate of the time grid that reference tracks and guides are sampled on (Hz), while the cap below allows."""
GUIDE_MIN_SAMPLES = 200
"""Fewest intervals of that time grid."""
GUIDE_SAMPLES_PER_READ = 16
"""Most intervals of that time grid per instant read off it (:data:`SAMPLES_PER_PIECE` per collision piece)."""


def guide_samples(problem: PlanningProblem) -> int:
    """Intervals of the time grid the reference tracks and guides are sampled on.

    :data:`GUIDE_RATE_HZ` over the phase, at least :data:`GUIDE_MIN_SAMPLES`. The grid is only read at
    :data:`SAMPLES_PER_PIECE` instants per collision piece (by linear interpolation) and at a pair's closest
    approach, so more than :data:`GUIDE_SAMPLES_PER_READ` intervals per instant read add nothing: memory grows
    with the pieces, not with the phase's length (a phase of 2·10⁶ s took 3.2 GB).
    """
    reads = problem.n_segments * problem.pieces_per_segment * SAMPLES_PER_PIECE
    return max(GUIDE_MIN_SAMPLES, int(min(problem.duration_s * GUIDE_RATE_HZ, GUIDE_SAMPLES_PER_READ * reads)))


@dataclass(frozen=True)
class SolveResult:
    """Output of a fast or exact solve (position part; yaw is added by the driver)."""

    x: np.ndarray
    """Decision vector."""
    position_cost: float
    """``xᵀ P x``."""
    lower_bound: float
    """Proven lower bound of the optimal position cost."""
    n_binaries: int
    """Binaries of the MIQP (fixed here by the heuristic)."""
    status: str
    """``"optimal"`` or ``"feasible"``."""
    solver: str
    """Solver(s) used."""
    detail: str
    """Which rule won, how many QPs."""


def positions_at(problem: PlanningProblem, x: np.ndarray, vehicle: int, times: np.ndarray) -> np.ndarray:
    """Positions of one vehicle at phase times ``times`` (s), shape (len, 3)."""
    c = problem.coefficients(x)[vehicle]
    breaks = np.concatenate([[0.0], np.cumsum(problem.durations_s)])
    k = np.clip(np.searchsorted(breaks, times, side="right") - 1, 0, problem.n_segments - 1)
    s = np.clip((times - breaks[k]) / problem.durations_s[k], 0.0, 1.0)
    out = np.empty((len(times), 3))
    for seg in range(problem.n_segments):
        sel = k == seg
        if np.any(sel):
            out[sel] = bernstein.evaluate(c[seg], s[sel]).T
    return out


class _Context:
    """Everything the fast mode reuses between QPs."""

    def __init__(self, problem: PlanningProblem) -> None:
        self.problem = problem
        self.base = qp.qp_base(problem)
        self.groups: list[Group] = collision_groups(problem)
        self.n_options = int(sum(len(g.offsets) for g in self.groups))
        self.breaks = np.concatenate([[0.0], np.cumsum(problem.durations_s)])
        counts = np.array([len(g.offsets) for g in self.groups], dtype=int)
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int) if len(counts) else counts
        width = int(counts.max()) if len(counts) else 1
        self.pad_valid = np.arange(width)[None, :] < counts[:, None]
        self.pad_index = np.where(self.pad_valid, self.starts[:, None] + np.arange(width)[None, :], 0)
        self.qp_count = 0
        self.hint = np.zeros(problem.n_vars)
        self._rows: GroupRows | None = None
        self.group_dual = np.zeros(len(self.groups))
        self.ref_margins = np.zeros(self.n_options)

    @property
    def rows(self) -> GroupRows:
        """All option rows (built on first use: a plan without conflicts never needs them)."""
        if self._rows is None:
            self._rows = group_rows(self.problem, self.groups)
        return self._rows

    def geometric_margins(self, x: np.ndarray) -> np.ndarray:
        """Per global option id, the same margins as :func:`option_margins`, from the piece control points."""
        c = self.problem.coefficients(x)
        out = np.empty(self.n_options)
        for g, grp in enumerate(self.groups):
            q = c[grp.vehicle, grp.segment] if grp.other < 0 else c[grp.vehicle, grp.segment] - c[grp.other, grp.segment]
            pts = bernstein.subdivision_matrix(self.problem.order, grp.piece[0], grp.piece[1]) @ q.T  # (n1, 3)
            out[self.starts[g]:self.starts[g] + len(grp.offsets)] = (
                np.min(pts @ grp.normals.T, axis=0) - grp.offsets - FEASIBILITY_EPS_M)
        return out

    def piece_times(self, g: Group) -> np.ndarray:
        t0 = self.breaks[g.segment]
        dur = self.problem.durations_s[g.segment]
        return t0 + dur * (g.piece[0] + (g.piece[1] - g.piece[0]) * np.linspace(0.0, 1.0, SAMPLES_PER_PIECE))

    def best_options(self, x: np.ndarray, geometric: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Per group: option with the largest margin on the control points of ``x``, and that margin."""
        marg = self.geometric_margins(x) if geometric else option_margins(self.rows, x, self.n_options)
        padded = np.where(self.pad_valid, marg[self.pad_index], -np.inf)
        best = np.argmax(padded, axis=1)
        return best, padded[np.arange(len(best)), best]

    def solve_assignment(self, choice: np.ndarray, slack_weight: float | None, deadline: float) -> qp.QpResult:
        """QP with the chosen option of every group, its rows generated lazily.

        Only groups whose chosen half-space comes within :data:`ACTIVE_MARGIN_M`
        of the last solution enter the QP; any other group the new solution
        violates is added and the QP re-solved, so the result satisfies all.
        """
        chosen = np.zeros(self.n_options, dtype=bool)
        chosen[self.starts + choice] = True
        row_chosen = chosen[self.rows.option_id]
        hint_slack = self.rows.b - self.rows.a @ self.hint
        active = np.zeros(len(self.groups), dtype=bool)
        np.logical_or.at(active, self.rows.group[row_chosen], hint_slack[row_chosen] < ACTIVE_MARGIN_M)
        while True:
            mask = row_chosen & active[self.rows.group]
            a = self.rows.a[mask]
            b = self.rows.b[mask]
            budget = max(deadline - time.perf_counter(), 0.05)
            self.qp_count += 1
            if slack_weight is None:
                res = qp.solve(self.base, a, b, time_limit_s=budget)
            else:
                res = qp.solve(self.base, a, b, slack_of_row=self.rows.group[mask], n_slack=len(self.groups),
                               slack_weight=slack_weight, time_limit_s=budget)
            if res.x is None:
                return res
            viol = row_chosen & ~active[self.rows.group] & (self.rows.b - self.rows.a @ res.x < 0.0)
            if not np.any(viol):
                if slack_weight is None:
                    self.hint = res.x
                    self.group_dual = np.zeros(len(self.groups))
                    np.add.at(self.group_dual, self.rows.group[mask], np.maximum(res.dual_in, 0.0))
                return res
            active[self.rows.group[viol]] = True


def _sample_choice(ctx: _Context, tracks: dict[int, np.ndarray], times: np.ndarray,
                   groups: list[int]) -> dict[int, tuple[int, float]]:
    """For the listed groups, option with the best margin on sampled tracks (vehicle → positions at ``times``)."""
    out: dict[int, tuple[int, float]] = {}
    for g in groups:
        grp = ctx.groups[g]
        tt = ctx.piece_times(grp)
        q = np.stack([np.interp(tt, times, tracks[grp.vehicle][:, a]) for a in range(3)], axis=1)
        if grp.other >= 0:
            q = q - np.stack([np.interp(tt, times, tracks[grp.other][:, a]) for a in range(3)], axis=1)
        m = np.min(q @ grp.normals.T - grp.offsets, axis=0)
        out[g] = (int(np.argmax(m)), float(np.max(m)))
    return out


def _pair_rule_choices(ctx: _Context, rule: str, times: np.ndarray, tracks: dict[int, np.ndarray],
                       conflict: np.ndarray) -> dict[int, int]:
    """Options for the conflicting pair groups under a deconfliction rule."""
    out: dict[int, int] = {}
    by_pair: dict[tuple[int, int], list[int]] = {}
    for g in np.nonzero(conflict)[0]:
        grp = ctx.groups[g]
        if grp.kind == "pair":
            by_pair.setdefault((grp.vehicle, grp.other), []).append(int(g))
    dt = times[1] - times[0]
    for (v, w), gs in by_pair.items():
        delta = tracks[v] - tracks[w]
        normals = ctx.groups[gs[0]].normals
        if rule == "layers":
            # v < w: v flies above w (NED: smaller z), option −e_z on p_v − p_w.
            option = int(np.argmin(normals @ np.array([0.0, 0.0, 1.0])))
        else:
            k = int(np.argmin(np.max(np.abs(delta), axis=1)))
            vel = np.gradient(delta, dt, axis=0)[k]
            d = delta[k]
            speed = np.linalg.norm(vel)
            u = d - (d @ vel) / speed ** 2 * vel if speed > 1e-9 else d.copy()
            if np.linalg.norm(u[:2]) < 0.25 * float(np.min(ctx.problem.separation_m)):
                u = np.cross(np.array([0.0, 0.0, 1.0]), vel) if speed > 1e-9 else np.array([0.0, 1.0, 0.0])
            u[2] = 0.0
            if np.linalg.norm(u) < 1e-12:
                u = np.array([0.0, 1.0, 0.0])
            option = int(np.argmax(normals @ u))
        for g in gs:
            out[g] = option
    return out


def _local_search(ctx: _Context, choice: np.ndarray, hard: qp.QpResult,
                  deadline: float) -> tuple[np.ndarray, qp.QpResult]:
    """First-improvement search over single switches of binding disjunctions.

    A disjunction binds when its multiplier in the last QP is positive;
    switching it to another option (and letting the QP move the curve) is the
    move the MIQP's branching would consider next. Disjunctions are tried in
    order of their multipliers (the ones holding the cost up most first), and
    their options in order of how well the unconstrained curve satisfies
    them. Stops at a local optimum or at ``deadline``.
    """
    improved = True
    while improved and time.perf_counter() < deadline:
        improved = False
        duals = ctx.group_dual.copy()
        order = [int(g) for g in np.argsort(-duals) if duals[g] > 1e-9 * max(hard.cost, 1e-12)]
        for g in order:
            grp = ctx.groups[g]
            prefs = ctx.ref_margins[ctx.starts[g]:ctx.starts[g] + len(grp.offsets)]
            for o in np.argsort(-prefs):
                if o == choice[g] or time.perf_counter() > deadline:
                    continue
                trial_choice = choice.copy()
                trial_choice[g] = o
                saved = (ctx.hint, ctx.group_dual)
                trial = ctx.solve_assignment(trial_choice, None, deadline)
                if trial.x is not None and trial.cost < hard.cost * (1.0 - 1e-6):
                    choice, hard = trial_choice, trial
                    improved = True
                    break
                ctx.hint, ctx.group_dual = saved
            if improved:
                break
    return choice, hard


def _worst_disjunction(ctx: _Context, x: np.ndarray) -> tuple[int, float]:
    """The disjunction ``x`` is farthest from satisfying with any option, and by how much (m)."""
    marg = option_margins(ctx.rows, x, ctx.n_options) + FEASIBILITY_EPS_M
    padded = np.where(ctx.pad_valid, marg[ctx.pad_index], -np.inf)
    best = np.max(padded, axis=1)
    g = int(np.argmin(best))
    return g, float(max(-best[g], 0.0))


def _describe_group(ctx: _Context, g: int, shortfall_m: float) -> tuple[str, str]:
    """A disjunction as words (who, what, how far, when) and the name of what to make room around."""
    prob = ctx.problem
    grp = ctx.groups[g]
    t0 = ctx.breaks[grp.segment] + grp.piece[0] * prob.durations_s[grp.segment]
    t1 = ctx.breaks[grp.segment] + grp.piece[1] * prob.durations_s[grp.segment]
    when = f"at {interval(t0, t1)} (segment {grp.segment + 1} of {prob.n_segments})"
    vid = prob.tasks[grp.vehicle].vehicle_id
    if grp.kind == "obstacle":
        name = prob.obstacles[grp.obstacle].name
        box = checked_box(prob.phase, prob.box.min_m, prob.box.max_m)
        return (f"left vehicle {vid} with {box} {num(shortfall_m)} m short of the {num(prob.margin_m)} m margin "
                f"from obstacle {name!r} {when}", f"obstacle {name!r}")
    other = prob.tasks[grp.other].vehicle_id
    return (f"left vehicles {vid} and {other} {num(shortfall_m)} m short of planner.vehicle_separation_m "
            f"{vec(prob.separation_m)} on every axis {when}", f"vehicles {vid} and {other} to pass each other")


def _raise_no_plan(ctx: _Context, grid: GridGuide | None, obstacle_conflict: set[int],
                   closest: tuple[int, float] | None, attempts: str) -> NoReturn:
    """Raise the most useful error once no rule found a plan: a proven blockage, else the closest attempt."""
    prob = ctx.problem
    extra = ""
    if grid is not None and grid.missing:
        missing = {(tuple(a), tuple(b)) for a, b in grid.missing}
        for v in sorted(obstacle_conflict):
            pos = prob.tasks[v].positions_m
            known = [i for i in range(len(pos)) if not np.any(np.isnan(pos[i]))]
            for i, j in zip(known[:-1], known[1:]):
                if (tuple(map(float, pos[i])), tuple(map(float, pos[j]))) not in missing:
                    continue
                block = find_blockage(prob, pos[i], pos[j])
                if block is not None:
                    raise NoPassageError(prob.tasks[v].vehicle_id, tuple(map(float, pos[i])), tuple(map(float, pos[j])),
                                         float(ctx.breaks[i]), float(ctx.breaks[j]), block.obstacles, prob.phase,
                                         prob.box, prob.margin_m, block.resolution_m)
        a, b = grid.missing[0]
        extra = f"; the {num(grid.resolution_m)} m guide grid found no corridor from {vec(a)} to {vec(b)}"
    if closest is None:
        raise NoFeasibleChoiceError("broke no disjunction it could name", float("nan"), "", attempts, extra)
    text, room = _describe_group(ctx, *closest)
    raise NoFeasibleChoiceError(text, closest[1], room, attempts, extra)


def solve_fast(problem: PlanningProblem, time_limit_s: float = 10.0, search_budget_s: float = 1.0,
               soft_total_s: float = 1.6) -> SolveResult:
    """Solve ``problem`` in fast mode.

    Parameters
    ----------
    problem
        The problem.
    time_limit_s
        Hard wall-time limit (s).
    search_budget_s
        Wall time (s) the local search may spend on the best rule's plan.
    soft_total_s
        The local search also stops this long (s) after the start, so the fast
        mode answers in about this time even on a loaded machine.

    Raises
    ------
    SolverFailedError
        When even the unconstrained QP fails (inconsistent boundary conditions).
    NoPassageError
        When no rule found a plan and a grid proves that no path avoids the grown obstacles.
    NoFeasibleChoiceError
        When no rule leads to a feasible choice of the disjunctions (names the one the closest attempt broke most).
    SolverTimeoutError
        When the time limit ends the search before any feasible choice.
    """
    start = time.perf_counter()
    deadline = start + time_limit_s
    ctx = _Context(problem)
    ref = qp.solve(ctx.base, time_limit_s=time_limit_s)
    ctx.qp_count += 1
    if ref.x is None:
        raise SolverFailedError("Clarabel", f"unconstrained minimum-snap QP: {ref.status}")
    ctx.hint = ref.x
    lower = ref.cost
    n_bin = ctx.n_options
    if not ctx.groups:
        return SolveResult(ref.x, ref.cost, lower, 0, "optimal", "Clarabel", "no disjunctions")
    ref_best, ref_val = ctx.best_options(ref.x, geometric=True)
    ctx.ref_margins = ctx.geometric_margins(ref.x)
    conflict = ref_val < 0.0
    if not np.any(conflict):
        return SolveResult(ref.x, ref.cost, lower, n_bin, "optimal", "Clarabel",
                           "unconstrained optimum satisfies every disjunction")

    times = np.linspace(0.0, problem.duration_s, guide_samples(problem) + 1)
    ref_tracks = {v: positions_at(problem, ref.x, v, times) for v in range(problem.n_vehicles)}
    tracks = dict(ref_tracks)
    obstacle_conflict = {ctx.groups[g].vehicle for g in np.nonzero(conflict)[0] if ctx.groups[g].kind == "obstacle"}
    grid: GridGuide | None = None
    if obstacle_conflict:
        grid = GridGuide(problem)
        for v in obstacle_conflict:
            tracks[v] = timed_guide(grid, ctx.breaks, problem.tasks[v].positions_m, ref_tracks[v], times)
    base_choice = ref_best.copy()
    obs_groups = [g for g, grp in enumerate(ctx.groups) if grp.kind == "obstacle" and grp.vehicle in obstacle_conflict]
    for g, (o, _) in _sample_choice(ctx, tracks, times, obs_groups).items():
        base_choice[g] = o

    pair_conflicts = any(ctx.groups[g].kind == "pair" for g in np.nonzero(conflict)[0])
    rules = ["pass_right", "least_violated", "layers"] if pair_conflicts else ["guide"]
    scale = ctx.base.cost_scale
    best: qp.QpResult | None = None
    best_rule = ""
    best_choice = base_choice
    log: list[str] = []
    closest: tuple[int, float] | None = None
    for rule in rules:
        if time.perf_counter() > deadline:
            break
        if best is not None and time.perf_counter() > start + 0.5 * soft_total_s:
            log.append(f"{rule}: skipped (time)")
            continue
        choice = base_choice.copy()
        if rule in ("pass_right", "layers"):
            for g, o in _pair_rule_choices(ctx, rule, times, tracks, conflict).items():
                choice[g] = o
        weight = 1e3 * max(ref.cost * scale, 1e-6)
        feasible = None
        res = None
        tried = np.zeros(ctx.pad_valid.shape, dtype=bool)
        tried[np.arange(len(choice)), choice] = True
        for _ in range(12):
            if time.perf_counter() > deadline:
                break
            res = ctx.solve_assignment(choice, weight, deadline)
            if res.x is None:
                break
            bad = res.slack > SLACK_TOL_M
            if not np.any(bad):
                feasible = res
                break
            marg = option_margins(ctx.rows, res.x, ctx.n_options)
            padded = np.where(ctx.pad_valid, marg[ctx.pad_index], -np.inf)
            new_best = np.argmax(padded, axis=1)
            changed = bad & (new_best != choice)
            if not np.any(changed):
                # Stuck: the slack solution still prefers the options it was given. Move every stuck
                # disjunction to its best option not tried yet (what branching on it would do).
                untried = np.where(tried, -np.inf, padded)
                alt = np.argmax(untried, axis=1)
                changed = bad & np.isfinite(untried[np.arange(len(alt)), alt])
                new_best = alt
            else:
                weight *= 10.0
            if not np.any(changed):
                break
            choice[changed] = new_best[changed]
            tried[np.nonzero(changed)[0], new_best[changed]] = True
        if feasible is None:
            log.append(f"{rule}: no feasible choice")
            if res is not None and res.x is not None:
                g, short = _worst_disjunction(ctx, res.x)
                if closest is None or short < closest[1]:
                    closest = (g, short)
            continue
        hard = ctx.solve_assignment(choice, None, deadline)
        if hard.x is None:
            log.append(f"{rule}: hard QP {hard.status}")
            continue
        for _ in range(6):
            if time.perf_counter() > deadline:
                break
            new_choice, val = ctx.best_options(hard.x)
            if np.all(new_choice == choice) or np.any(val < -1e-7):
                break
            trial = ctx.solve_assignment(new_choice, None, deadline)
            if trial.x is None or trial.cost >= hard.cost * (1.0 - 1e-9):
                break
            choice, hard = new_choice, trial
        log.append(f"{rule}: {hard.cost:.6g}")
        if best is None or hard.cost < best.cost:
            best, best_rule, best_choice = hard, rule, choice
    if best is not None:
        before = best.cost
        now = time.perf_counter()
        stop = min(deadline, now + search_budget_s, max(start + soft_total_s, now + 0.2 * search_budget_s))
        best_choice, best = _local_search(ctx, best_choice, best, stop)
        log.append(f"local search {before:.6g} -> {best.cost:.6g}")
    if best is None:
        if time.perf_counter() > deadline:
            raise SolverTimeoutError("fast mode", time_limit_s, float("inf"), "; ".join(log))
        _raise_no_plan(ctx, grid, obstacle_conflict, closest, "; ".join(log))
    return SolveResult(best.x, best.cost, lower, n_bin, "feasible", "Clarabel",
                       f"rule {best_rule}; {ctx.qp_count} QPs; " + "; ".join(log))
