"""The planning problem and its matrices (pure math, no I/O).

Every vehicle's trajectory is a piecewise polynomial of degree ``n`` whose
segments share the same breaks across vehicles. Each segment ``k`` of
duration ``T_k`` is written in its own normalised time ``s ∈ [0, 1]`` in
the Bernstein basis; absolute-time monomials never appear, so a plan that
starts at t = 100 s is the same numerical problem as one at t = 0.

Decision vector ``x``: Bernstein coefficients of x, y, z (NED, m) for every
(vehicle, segment, axis); yaw is decoupled (no inequality touches it) and
solved in closed form by :func:`solve_yaw`.

Collision constraints are *disjunctive groups* (paper eq. 5 and the
inter-vehicle axis binaries), but imposed on the Bernstein control points of
``pieces_per_segment`` sub-intervals of each segment instead of at sample
instants: a group (a piece × an obstacle, or a piece × a pair) is satisfied
when all control points of one of its options lie in that option's
half-space ``normal · q ≥ offset``, and then the continuous curve does too
(convex hull property). ``q`` is the vehicle position (obstacle groups) or
the difference of two vehicle positions (pair groups).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ffcommon.minkowski import Box
from ffcommon.mission import VehicleParams
from groundstation.planner import bernstein

AXES = 3
"""Position axes x, y, z."""
FEASIBILITY_EPS_M = 1e-5
"""Every collision and workspace constraint is tightened by this much (m) so that a
solver's feasibility tolerance (MIQP solvers accept about 1e-7 × |rhs|, rhs tens of
metres) cannot produce a hair-thin violation. Fast and exact mode share it, so the
fast plan is a feasible point (an incumbent) of the exact MIQP."""
POSITION_CONTINUITY = 4
"""Continuity of position up to snap (paper §IV)."""
YAW_CONTINUITY = 2
"""Continuity of yaw up to ψ̈."""
REST_DERIVATIVES = 3
"""At rest means velocity, acceleration and jerk zero (so the body-rate feed-forward starts from zero). Snap
is left free: with one 10th-order segment, pinning snap too would leave one degree of freedom per axis."""


@dataclass(frozen=True)
class VehicleTask:
    """What one vehicle must do in a phase."""

    vehicle_id: int
    """MAVLink system id."""
    weight: float
    """w_i of its cost in Σ w_i J_i (dimensionless)."""
    positions_m: np.ndarray
    """Position at every segment break, NED (m), shape (n_segments + 1, 3); NaN rows are free."""
    yaw_rad: np.ndarray
    """Yaw at every segment break (rad), shape (n_segments + 1,); NaN entries are free."""
    rest_start: bool = True
    """Velocity, acceleration and jerk (and ψ̇, ψ̈) zero at the start."""
    rest_end: bool = True
    """Same at the end."""


@dataclass(frozen=True)
class ObstacleSpec:
    """An obstacle as the planner sees it: the exact set of planned points at which the checked box touches it.

    That set is the Minkowski sum of the obstacle and the reflected box
    (:func:`ffcommon.minkowski.configuration_obstacle`): the
    obstacle's faces pushed out by the box's support, plus the bevel planes
    at its corners and edges. Every facet is one option of the obstacle's
    disjunctions; the margin is kept beyond each facet.
    """

    name: str
    """Obstacle name from the mission."""
    normals: np.ndarray
    """Outward unit facet normals, NED, shape (F, 3): the obstacle's own faces first, then the bevel planes."""
    box_offsets_m: np.ndarray
    """Facet offsets of the box-grown obstacle (m), shape (F,): the box touches the obstacle iff
    ``normals @ p ≤ box_offsets_m``."""
    grown_offsets_m: np.ndarray
    """``box_offsets_m`` + the margin (m), shape (F,); outside a facet means ``n·p > grown``."""
    n_faces: int
    """How many leading facets are the obstacle's own faces (the rest are bevels)."""


@dataclass(frozen=True)
class Group:
    """One disjunction: at least one option's half-space must contain every control point of the piece."""

    kind: str
    """``"obstacle"`` or ``"pair"``."""
    vehicle: int
    """Index (into the problem's tasks) of the vehicle; the first of the pair for pair groups."""
    other: int
    """Index of the second vehicle of a pair; −1 for obstacle groups."""
    obstacle: int
    """Index of the obstacle; −1 for pair groups."""
    segment: int
    """Segment index k."""
    piece: tuple[float, float]
    """Sub-interval ``[a, b]`` of the segment's normalised time."""
    normals: np.ndarray
    """Option half-space normals, shape (n_options, 3); applied to p_v (obstacle) or p_v − p_w (pair)."""
    offsets: np.ndarray
    """Option offsets (m), shape (n_options,)."""


@dataclass(frozen=True)
class PlanningProblem:
    """A minimum-snap problem with collision disjunctions, ready for the fast or exact solver."""

    phase: str
    """``"formation"`` or ``"mission"``."""
    durations_s: np.ndarray
    """Segment durations T_k (s), shape (n_segments,)."""
    order: int
    """Polynomial degree n."""
    pieces_per_segment: int
    """Sub-intervals per segment on whose control points collisions are constrained."""
    tasks: tuple[VehicleTask, ...]
    """One per planned vehicle."""
    obstacles: tuple[ObstacleSpec, ...]
    """Obstacles, grown exactly for ``box`` and then by ``margin_m`` beyond every facet."""
    box: Box
    """World-aligned box, relative to the planned point, that must avoid obstacles (vehicle box in the
    formation phase; the whole formation around the leader, plus the tracking bound, in the mission phase)."""
    margin_m: float
    """Obstacle safety distance (m) beyond the box."""
    separation_m: np.ndarray
    """Per-axis centre-to-centre separation between planned vehicles (m), shape (3,)."""
    workspace_min_m: np.ndarray
    """Lower corner of the box the planned point must stay in, NED (m)."""
    workspace_max_m: np.ndarray
    """Upper corner, NED (m)."""
    position_weight: float
    """w_p."""
    yaw_weight: float
    """w_ψ."""
    vehicle: VehicleParams
    """Vehicle model for the dynamic-feasibility certificate."""
    offsets_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """Mission phase: formation offsets of the team (m), shape (N, 3), for reporting pair separation."""

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return int(self.durations_s.shape[0])

    @property
    def n_vehicles(self) -> int:
        """Number of planned vehicles."""
        return len(self.tasks)

    @property
    def n_coeffs(self) -> int:
        """Coefficients per polynomial (n + 1)."""
        return self.order + 1

    @property
    def n_vars(self) -> int:
        """Length of the decision vector."""
        return self.n_vehicles * self.n_segments * AXES * self.n_coeffs

    @property
    def duration_s(self) -> float:
        """Phase duration (s)."""
        return float(np.sum(self.durations_s))

    def index(self, vehicle: int, segment: int, axis: int) -> int:
        """Offset in ``x`` of the first coefficient of (vehicle, segment, axis)."""
        return ((vehicle * self.n_segments + segment) * AXES + axis) * self.n_coeffs

    def coefficients(self, x: np.ndarray) -> np.ndarray:
        """``x`` reshaped to (vehicle, segment, axis, coefficient)."""
        return np.asarray(x).reshape(self.n_vehicles, self.n_segments, AXES, self.n_coeffs)


# --------------------------------------------------------------------------
# Equalities, cost, bounds
# --------------------------------------------------------------------------
def _boundary_rows(n: int, durations: np.ndarray, fixed: np.ndarray, rest_start: bool, rest_end: bool,
                   continuity: int, rest: int) -> tuple[list[tuple[int, np.ndarray]], list[tuple[int, np.ndarray]], list[float]]:
    """Equality rows of one scalar piecewise polynomial.

    Returns rows as (segment, coefficient row) pairs for the "left" and
    "right" segment of each row, plus the right-hand sides; rows touch at
    most two adjacent segments. Scaled so that entries are O(1).
    """
    m = durations.shape[0]
    rows_a: list[tuple[int, np.ndarray]] = []
    rows_b: list[tuple[int, np.ndarray]] = []
    rhs: list[float] = []
    zero = np.zeros(n + 1)
    for brk in range(m + 1):
        value = fixed[brk]
        for d in range(continuity + 1):
            at_end = brk == m
            at_start = brk == 0
            if d == 0 and not np.isnan(value):
                if not at_start:
                    r0, r1 = bernstein.endpoint_rows(n, 0)
                    rows_a.append((brk - 1, r1)); rows_b.append((-1, zero)); rhs.append(float(value))
                if not at_end:
                    r0, _ = bernstein.endpoint_rows(n, 0)
                    rows_a.append((brk, r0)); rows_b.append((-1, zero)); rhs.append(float(value))
                continue
            if at_start or at_end:
                if d == 0 or d > rest or not (rest_start if at_start else rest_end):
                    continue
                seg = 0 if at_start else m - 1
                r0, r1 = bernstein.endpoint_rows(n, d)
                row = r0 if at_start else r1
                rows_a.append((seg, row / np.max(np.abs(row)))); rows_b.append((-1, zero)); rhs.append(0.0)
                continue
            _, r1 = bernstein.endpoint_rows(n, d)
            r0, _ = bernstein.endpoint_rows(n, d)
            left = r1 / durations[brk - 1] ** d
            right = -r0 / durations[brk] ** d
            scale = max(np.max(np.abs(left)), np.max(np.abs(right)))
            rows_a.append((brk - 1, left / scale)); rows_b.append((brk, right / scale)); rhs.append(0.0)
    return rows_a, rows_b, rhs


def equality_constraints(problem: PlanningProblem) -> tuple[sp.csr_matrix, np.ndarray]:
    """``A_eq x = b_eq``: waypoints, boundary rest conditions and continuity up to snap."""
    n = problem.order
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    rhs: list[float] = []
    r = 0
    for v, task in enumerate(problem.tasks):
        for a in range(AXES):
            ra, rb, b = _boundary_rows(n, problem.durations_s, task.positions_m[:, a], task.rest_start,
                                       task.rest_end, POSITION_CONTINUITY, REST_DERIVATIVES)
            for (sa, rowa), (sb, rowb), bb in zip(ra, rb, b):
                for seg, row in ((sa, rowa), (sb, rowb)):
                    if seg < 0:
                        continue
                    nz = np.nonzero(row)[0]
                    rows.extend([r] * len(nz))
                    cols.extend((problem.index(v, seg, a) + nz).tolist())
                    vals.extend(row[nz].tolist())
                rhs.append(bb)
                r += 1
    a_eq = sp.csr_matrix((vals, (rows, cols)), shape=(r, problem.n_vars))
    return a_eq, np.array(rhs)


def segment_cost_matrix(order: int, duration_s: float, derivative: int) -> np.ndarray:
    """``H`` with ``cᵀ H c = ∫_0^T (d^k p/dt^k)² dt`` for one segment of duration ``T`` (Bernstein ``c``)."""
    d = bernstein.derivative_matrix(order, derivative)
    g = bernstein.gram_matrix(order - derivative)
    return (d.T @ g @ d) / duration_s ** (2 * derivative - 1)


def segment_cost_factor(order: int, duration_s: float, derivative: int) -> np.ndarray:
    """``L`` with ``‖L c‖² = ∫_0^T (d^k p/dt^k)² dt`` (Cholesky factor of the Gram matrix times the derivative)."""
    d = bernstein.derivative_matrix(order, derivative)
    chol = np.linalg.cholesky(bernstein.gram_matrix(order - derivative))
    return (chol.T @ d) / duration_s ** (derivative - 0.5)


def cost_matrix(problem: PlanningProblem) -> sp.csc_matrix:
    """Block-diagonal ``P`` with ``xᵀ P x = Σ_i w_i w_p ∫‖p⁽⁴⁾‖² dt`` (position part of the cost)."""
    blocks = []
    for task in problem.tasks:
        for k in range(problem.n_segments):
            h = task.weight * problem.position_weight * segment_cost_matrix(problem.order, problem.durations_s[k], 4)
            blocks.extend([h] * AXES)
    return sp.block_diag(blocks, format="csc")


def cost_factor(problem: PlanningProblem) -> sp.csr_matrix:
    """Block-diagonal ``L`` with ``‖L x‖² = xᵀ P x`` (for conic solvers)."""
    blocks = []
    for task in problem.tasks:
        for k in range(problem.n_segments):
            f = np.sqrt(task.weight * problem.position_weight) * segment_cost_factor(
                problem.order, problem.durations_s[k], 4)
            blocks.extend([f] * AXES)
    return sp.block_diag(blocks, format="csr")


def variable_bounds(problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray]:
    """Workspace bounds on every control point (so the whole curve stays inside), tightened by the epsilon."""
    lo = np.empty(problem.n_vars)
    hi = np.empty(problem.n_vars)
    for v in range(problem.n_vehicles):
        for k in range(problem.n_segments):
            for a in range(AXES):
                i = problem.index(v, k, a)
                lo[i:i + problem.n_coeffs] = problem.workspace_min_m[a] + FEASIBILITY_EPS_M
                hi[i:i + problem.n_coeffs] = problem.workspace_max_m[a] - FEASIBILITY_EPS_M
    return lo, hi


# --------------------------------------------------------------------------
# Disjunctive collision groups
# --------------------------------------------------------------------------
def piece_bounds(pieces: int) -> list[tuple[float, float]]:
    """Equal sub-intervals of [0, 1]."""
    return [(j / pieces, (j + 1) / pieces) for j in range(pieces)]


def collision_groups(problem: PlanningProblem, pieces: list[list[tuple[float, float]]] | None = None) -> list[Group]:
    """Every obstacle × vehicle × piece and pair × piece disjunction.

    Parameters
    ----------
    problem
        The problem.
    pieces
        Per segment, the sub-intervals to constrain; default ``pieces_per_segment`` equal ones.
    """
    if pieces is None:
        pieces = [piece_bounds(problem.pieces_per_segment) for _ in range(problem.n_segments)]
    groups: list[Group] = []
    axis_normals = np.vstack([np.eye(3), -np.eye(3)])
    axis_offsets = np.concatenate([problem.separation_m, problem.separation_m])
    for k in range(problem.n_segments):
        for piece in pieces[k]:
            for v in range(problem.n_vehicles):
                for o, obs in enumerate(problem.obstacles):
                    groups.append(Group("obstacle", v, -1, o, k, piece, obs.normals, obs.grown_offsets_m))
            for v in range(problem.n_vehicles):
                for w in range(v + 1, problem.n_vehicles):
                    groups.append(Group("pair", v, w, -1, k, piece, axis_normals, axis_offsets))
    return groups


@dataclass(frozen=True)
class GroupRows:
    """All option rows of a list of groups as one sparse system ``A x ≤ b`` (each option: n + 1 rows)."""

    a: sp.csr_matrix
    """Rows over ``x``."""
    b: np.ndarray
    """Right-hand sides."""
    group: np.ndarray
    """Group index of each row."""
    option: np.ndarray
    """Option index (within its group) of each row."""
    option_start: np.ndarray
    """Global option id of (group g, option 0) is ``option_start[g]``; ids are contiguous."""
    option_id: np.ndarray
    """Global option id of each row."""


def group_rows(problem: PlanningProblem, groups: list[Group], eps_m: float = FEASIBILITY_EPS_M) -> GroupRows:
    """Build the rows of every option of every group, each tightened by ``eps_m``.

    Row ``(o, r)`` of a group says ``normal_o · q_r ≥ offset_o + eps`` for control
    point ``r`` of the piece, written as ``A x ≤ b``.
    """
    n1 = problem.n_coeffs
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    b: list[np.ndarray] = []
    gidx: list[np.ndarray] = []
    oidx: list[np.ndarray] = []
    starts = np.zeros(len(groups), dtype=int)
    r = 0
    n_opt = 0
    coef = np.arange(n1)
    for g, grp in enumerate(groups):
        s = bernstein.subdivision_matrix(problem.order, grp.piece[0], grp.piece[1])  # (n1, n1)
        n_o = len(grp.offsets)
        starts[g] = n_opt
        n_opt += n_o
        members = [(grp.vehicle, 1.0)] + ([(grp.other, -1.0)] if grp.other >= 0 else [])
        signs = np.array([sg for _, sg in members])
        # value[o, r, m, a, c] = −sign_m · N[o, a] · S[r, c]
        value = -(signs[None, None, :, None, None] * grp.normals[:, None, None, :, None] * s[None, :, None, None, :])
        row = r + (np.arange(n_o)[:, None] * n1 + np.arange(n1)[None, :])
        col = np.array([[problem.index(veh, grp.segment, a) + coef for a in range(AXES)] for veh, _ in members])
        shape = value.shape
        rows.append(np.broadcast_to(row[:, :, None, None, None], shape).reshape(-1))
        cols.append(np.broadcast_to(col[None, None, :, :, :], shape).reshape(-1))
        vals.append(value.reshape(-1))
        b.append(np.repeat(-(grp.offsets + eps_m), n1))
        gidx.append(np.full(n_o * n1, g))
        oidx.append(np.repeat(np.arange(n_o), n1))
        r += n_o * n1
    if r == 0:
        empty = np.zeros(0)
        return GroupRows(sp.csr_matrix((0, problem.n_vars)), empty, empty.astype(int), empty.astype(int),
                         starts, empty.astype(int))
    v = np.concatenate(vals)
    nz = v != 0.0
    a = sp.csr_matrix((v[nz], (np.concatenate(rows)[nz], np.concatenate(cols)[nz])), shape=(r, problem.n_vars))
    group = np.concatenate(gidx)
    option = np.concatenate(oidx)
    return GroupRows(a, np.concatenate(b), group, option, starts, starts[group] + option)


def option_margins(rows: GroupRows, x: np.ndarray, n_options: int) -> np.ndarray:
    """Per global option id, ``min over its rows of (b − A x)``: ≥ 0 when the option holds for ``x``."""
    slack = rows.b - rows.a @ x
    out = np.full(n_options, np.inf)
    np.minimum.at(out, rows.option_id, slack)
    return out


# --------------------------------------------------------------------------
# Yaw (decoupled, closed form)
# --------------------------------------------------------------------------
def solve_yaw(problem: PlanningProblem, task: VehicleTask) -> tuple[np.ndarray, float]:
    """Minimum-ψ̈ yaw through the task's yaw breaks; returns coefficients (n_segments, n + 1) and w_ψ ∫ψ̈² dt."""
    n = problem.order
    m = problem.n_segments
    ra, rb, rhs = _boundary_rows(n, problem.durations_s, task.yaw_rad, task.rest_start, task.rest_end, YAW_CONTINUITY,
                                 YAW_CONTINUITY)
    nv = m * (n + 1)
    a = np.zeros((len(rhs), nv))
    for i, ((sa, rowa), (sb, rowb)) in enumerate(zip(ra, rb)):
        a[i, sa * (n + 1):(sa + 1) * (n + 1)] += rowa
        if sb >= 0:
            a[i, sb * (n + 1):(sb + 1) * (n + 1)] += rowb
    h = np.zeros((nv, nv))
    for k in range(m):
        h[k * (n + 1):(k + 1) * (n + 1), k * (n + 1):(k + 1) * (n + 1)] = segment_cost_matrix(n, problem.durations_s[k], 2)
    # Regularise the null directions of ψ̈ (degree ≥ 2 freedom is fixed by the cost; the rest by constraints).
    kkt = np.block([[2.0 * h + 1e-12 * np.eye(nv), a.T], [a, np.zeros((len(rhs), len(rhs)))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([np.zeros(nv), np.array(rhs)]), rcond=None)[0]
    c = sol[:nv]
    return c.reshape(m, n + 1), float(problem.yaw_weight * task.weight * c @ h @ c)
