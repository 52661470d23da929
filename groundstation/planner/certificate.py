"""Continuous-time certificate of a plan (pure math, no I/O).

Every check bounds a polynomial (or the max of a few) over whole time
intervals, never at samples: on a sub-interval, the minimum of a Bernstein
polynomial is at least the minimum of its control points, and at most its
value at an end point. Branch and bound bisects the sub-intervals that could
still hold the minimum until the two bounds meet to ``tol`` (or a depth
limit), so every reported figure is a *proven* bound and a failure is
located in time.

Checks (per vehicle, per segment):

* obstacles: ``max_f (n_f·p − c_f) ≥ margin`` over the facets ``(n_f, c_f)``
  of the obstacle grown exactly by the checked box (the Minkowski sum with
  its bevel planes, :mod:`ffcommon.minkowski`; the vehicle box in the formation
  phase, the whole formation's box + tracking-error bound around the leader
  in the mission phase);
* pairs: ``max_a (|p_ia − p_ja| − d_a) ≥ 0``;
* workspace: every coordinate within the bounds;
* thrust: ``T_min ≤ m‖p̈ − g e_z‖ ≤ T_max`` (four rotors at ω_min, ω_max);
* tilt: ``−f_z ≥ cos θ_max ‖f‖`` with ``f = p̈ − g e_z`` (thrust points up);
* body rate, from flatness: with ``b_z ∥ f``, ``‖Ω_xy‖ = ‖ḃ_z‖ ≤ ‖p⃛‖/‖f‖``
  and, for the heading convention ``b_y ∥ b_z × [cos ψ, sin ψ, 0]``,
  ``|Ω_z| ≤ (‖ḃ_z‖ + |ψ̇|)/cos(tilt)``; the bound on ``‖Ω‖`` combines both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.polynomial import PiecewisePolynomial
from groundstation.planner import bernstein
from groundstation.planner.model import PlanningProblem

BoundFn = Callable[[list[np.ndarray]], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Violation:
    """Where a plan failed (or could not be proven safe)."""

    kind: str
    """``"obstacle"``, ``"separation"``, ``"workspace"``, ``"thrust_max"``, ``"thrust_min"``, ``"tilt"``, ``"body_rate"``."""
    vehicles: tuple[int, ...]
    """System ids involved."""
    subject: str
    """Obstacle name or axis, ``""`` otherwise."""
    t_start_s: float
    """Start of the phase-time interval (s) that holds the worst point."""
    t_end_s: float
    """End of that interval (s)."""
    value: float
    """Proven worst value (m, N, rad or rad/s)."""
    limit: float
    """The limit it broke (same unit)."""
    proven_violation: bool
    """True when a point of the curve actually breaks the limit; False when the bound could not be tightened enough."""


@dataclass(frozen=True)
class Certificate:
    """Proven bounds over the whole phase and the verdict."""

    passed: bool
    """True when every check is proven over the whole time interval."""
    min_obstacle_clearance_m: float
    """Lower bound of the gap (m) between the checked box and any obstacle, measured beyond the facets of their exact
    Minkowski sum (the Euclidean gap wherever a facet is nearest, a lower bound of it elsewhere); must be ≥ the margin."""
    min_pair_separation_m: float
    """Lower bound of ``min ‖p_i − p_j‖_∞`` over time and pairs (m); inf for a lone vehicle."""
    min_pair_margin_m: float
    """Lower bound of ``min max_a (|p_ia − p_ja| − d_a)`` (m); must be ≥ 0."""
    max_thrust_n: float
    """Upper bound of the total thrust (N)."""
    min_thrust_n: float
    """Lower bound of the total thrust (N)."""
    max_tilt_rad: float
    """Upper bound of the tilt (rad)."""
    max_body_rate_rad_s: float
    """Upper bound of the body-rate norm (rad/s), flatness bound."""
    violations: tuple[Violation, ...]
    """Every failed check; empty when passed."""
    check_s: float = 0.0
    """Wall time of the certificate (s)."""

    def summary(self) -> str:
        """One line: verdict, figures, first violations."""
        head = (f"{'PASS' if self.passed else 'FAIL'} clearance {self.min_obstacle_clearance_m:.3f} m, "
                f"pair sep {self.min_pair_separation_m:.3f} m, thrust {self.min_thrust_n:.2f}..{self.max_thrust_n:.2f} N, "
                f"tilt {np.degrees(self.max_tilt_rad):.1f} deg, rate {self.max_body_rate_rad_s:.2f} rad/s")
        for v in self.violations[:3]:
            head += (f"; {v.kind} {v.subject} vehicles {list(v.vehicles)} in [{v.t_start_s:.3f}, {v.t_end_s:.3f}] s: "
                     f"{v.value:.4g} vs limit {v.limit:.4g}{'' if v.proven_violation else ' (unproven)'}")
        return head


@dataclass(frozen=True)
class MinBound:
    """Result of :func:`minimise`."""

    lower: float
    """Proven lower bound of the minimum."""
    upper: float
    """A value actually attained (so the minimum is ≤ this)."""
    worst: tuple[float, float]
    """Sub-interval of [0, 1] with the lowest lower bound."""


def _split_matrices(order: int) -> tuple[np.ndarray, np.ndarray]:
    return bernstein.subdivision_matrix(order, 0.0, 0.5), bernstein.subdivision_matrix(order, 0.5, 1.0)


def minimise(arrays: Sequence[np.ndarray], bound: BoundFn, tol: float, initial_pieces: int = 16,
             threshold: float = -np.inf, max_rounds: int = 16, max_pieces: int = 4096) -> MinBound:
    """Branch and bound on ``min_s F(s)`` over ``s ∈ [0, 1]``.

    Parameters
    ----------
    arrays
        Bernstein coefficient arrays on [0, 1], each shaped ``(J, m + 1)`` (any J, m).
    bound
        Given the arrays restricted to P sub-intervals (each ``(P, J, m + 1)``), returns
        ``(lower bounds of F per piece, F at each piece's left end, F at its right end)``.
    tol
        Stop refining a piece once its lower bound is within ``tol`` of the best attained value
        and at or above ``threshold``.
    initial_pieces
        Uniform pieces to start from.
    threshold
        The pass limit: pieces whose lower bound is below it are refined until proven or out of depth.
    """
    pieces = [np.einsum("pij,kj->pki", bernstein.uniform_pieces(a.shape[-1] - 1, initial_pieces), a) for a in arrays]
    intervals = np.stack([np.arange(initial_pieces), np.arange(1, initial_pieces + 1)], axis=1) / initial_pieces
    splits = [_split_matrices(a.shape[-1] - 1) for a in arrays]
    best_upper = np.inf
    settled_lower = np.inf
    settled_worst = (0.0, 1.0)
    lower = np.zeros(0)
    for round_ in range(max_rounds + 1):
        lower, left, right = bound(pieces)
        best_upper = min(best_upper, float(np.min(left)), float(np.min(right)))
        refine = (lower < best_upper - tol) | ((lower < threshold) & (best_upper >= threshold))
        if round_ == max_rounds or not np.any(refine) or 2 * int(np.sum(refine)) > max_pieces:
            break
        keep = ~refine
        if np.any(keep):
            k = int(np.argmin(np.where(keep, lower, np.inf)))
            if lower[k] < settled_lower:
                settled_lower = float(lower[k])
                settled_worst = (float(intervals[k, 0]), float(intervals[k, 1]))
        new_pieces = []
        for arr, (sl, sr) in zip(pieces, splits):
            sub = arr[refine]
            new_pieces.append(np.concatenate([np.einsum("ij,pkj->pki", sl, sub), np.einsum("ij,pkj->pki", sr, sub)]))
        pieces = new_pieces
        iv = intervals[refine]
        mid = 0.5 * (iv[:, 0] + iv[:, 1])
        intervals = np.concatenate([np.stack([iv[:, 0], mid], 1), np.stack([mid, iv[:, 1]], 1)])
    k = int(np.argmin(lower))
    if lower[k] < settled_lower:
        return MinBound(float(lower[k]), best_upper, (float(intervals[k, 0]), float(intervals[k, 1])))
    return MinBound(settled_lower, best_upper, settled_worst)


def _max_of_polys(pieces: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = pieces[0]  # (P, J, m + 1): F = max_j q_j
    return np.max(np.min(c, axis=2), axis=1), np.max(c[:, :, 0], axis=1), np.max(c[:, :, -1], axis=1)


def _flat_parts(coeffs: np.ndarray, yaw: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Specific-force ``f = p̈ − g e_z``, jerk and yaw-rate coefficients of one segment (time units)."""
    n = coeffs.shape[-1] - 1
    acc = coeffs @ bernstein.derivative_matrix(n, 2).T / duration ** 2
    acc[2] -= GRAVITY_M_S2
    jerk = coeffs @ bernstein.derivative_matrix(n, 3).T / duration ** 3
    yaw_rate = yaw @ bernstein.derivative_matrix(n, 1).T / duration
    return acc, jerk, yaw_rate


def _norm2(v: np.ndarray) -> np.ndarray:
    return np.sum(bernstein.product(v, v), axis=0)


def certify(problem: PlanningProblem, trajectories: Sequence[PiecewisePolynomial], tol: float = 1e-4) -> Certificate:
    """Prove (or refute) that the plan is safe and flyable over the whole phase.

    Parameters
    ----------
    problem
        The problem the plan solves (obstacles, box, separation, workspace, vehicle limits).
    trajectories
        One per task, same order: 4 axes (x, y, z, ψ), Bernstein basis, the problem's segments.
    tol
        Target tightness of the reported bounds (m; scaled for other units).
    """
    t_start = time.perf_counter()
    veh = problem.vehicle
    ids = [t.vehicle_id for t in problem.tasks]
    violations: list[Violation] = []
    breaks = np.concatenate([[0.0], np.cumsum(problem.durations_s)])

    def interval(k: int, worst: tuple[float, float]) -> tuple[float, float]:
        return (float(breaks[k] + worst[0] * problem.durations_s[k]), float(breaks[k] + worst[1] * problem.durations_s[k]))

    # Start from pieces aligned with the ones the optimiser constrained, so its hull constraints certify directly.
    pieces0 = 2 * problem.pieces_per_segment
    coeffs = []
    for traj in trajectories:
        if (traj.basis != "bernstein" or traj.n_segments != problem.n_segments or traj.n_axes != 4
                or not np.allclose(traj.durations_s, problem.durations_s, rtol=1e-12, atol=0.0)):
            raise ValueError("certify needs 4-axis Bernstein trajectories on the problem's segments")
        coeffs.append(traj.coefficients)

    clearance = np.inf
    for o, obs in enumerate(problem.obstacles):
        for v, c in enumerate(coeffs):
            for k in range(problem.n_segments):
                q = obs.normals @ c[k, :3] - obs.box_offsets_m[:, None]
                res = minimise([q], _max_of_polys, tol, pieces0, threshold=problem.margin_m)
                clearance = min(clearance, res.lower)
                if res.lower < problem.margin_m:
                    violations.append(Violation("obstacle", (ids[v],), obs.name, *interval(k, res.worst), res.lower,
                                                problem.margin_m, res.upper < problem.margin_m))

    sep = np.inf
    pair_margin = np.inf
    signs = np.vstack([np.eye(3), -np.eye(3)])
    dd = np.concatenate([problem.separation_m, problem.separation_m])
    for v in range(len(coeffs)):
        for w in range(v + 1, len(coeffs)):
            for k in range(problem.n_segments):
                delta = signs @ (coeffs[v][k, :3] - coeffs[w][k, :3])
                res_sep = minimise([delta], _max_of_polys, tol, pieces0)
                res = minimise([delta - dd[:, None]], _max_of_polys, tol, pieces0, threshold=0.0)
                sep = min(sep, res_sep.lower)
                pair_margin = min(pair_margin, res.lower)
                if res.lower < 0.0:
                    violations.append(Violation("separation", (ids[v], ids[w]), "", *interval(k, res.worst), res.lower,
                                                0.0, res.upper < 0.0))
    if len(coeffs) == 1 and len(problem.offsets_m) > 1:
        # Mission phase: the followers keep their offsets from the leader, so pair distances are constant.
        offs = problem.offsets_m
        for a in range(len(offs)):
            for b in range(a + 1, len(offs)):
                d = np.abs(offs[a] - offs[b])
                sep = min(sep, float(np.max(d)))
                pair_margin = min(pair_margin, float(np.max(d - problem.separation_m)))

    for v, c in enumerate(coeffs):
        for k in range(problem.n_segments):
            for a in range(3):
                for sign, bound_, name in ((1.0, problem.workspace_min_m[a], "min"), (-1.0, problem.workspace_max_m[a], "max")):
                    q = (sign * (c[k, a] - bound_))[None, :]
                    res = minimise([q], _max_of_polys, tol, initial_pieces=4, threshold=0.0)
                    if res.lower < 0.0:
                        violations.append(Violation("workspace", (ids[v],), f"{'xyz'[a]} {name}", *interval(k, res.worst),
                                                    res.lower, 0.0, res.upper < 0.0))

    t_max = veh.max_total_thrust_n
    t_min = 4.0 * veh.thrust_coefficient * veh.rotor_speed_min_rad_s ** 2
    m = veh.mass_kg
    cos_lim = float(np.cos(veh.max_tilt_rad))
    max_thrust = 0.0
    min_thrust = np.inf
    max_tilt = 0.0
    max_rate = 0.0
    for v, c in enumerate(coeffs):
        for k in range(problem.n_segments):
            f, jerk, yaw_rate = _flat_parts(c[k, :3], c[k, 3], float(problem.durations_s[k]))
            f2 = _norm2(f)
            j2 = _norm2(jerk)
            tol_f2 = 2.0 * (t_max / m) * tol
            hi = minimise([-f2[None, :]], _max_of_polys, tol_f2, threshold=-(t_max / m) ** 2)
            lo = minimise([f2[None, :]], _max_of_polys, tol_f2, threshold=(t_min / m) ** 2)
            thrust_hi = m * np.sqrt(max(-hi.lower, 0.0))
            thrust_lo = m * np.sqrt(max(lo.lower, 0.0))
            max_thrust = max(max_thrust, thrust_hi)
            min_thrust = min(min_thrust, thrust_lo)
            if thrust_hi > t_max:
                violations.append(Violation("thrust_max", (ids[v],), "", *interval(k, hi.worst), thrust_hi, t_max,
                                            m * np.sqrt(max(-hi.upper, 0.0)) > t_max))
            if thrust_lo < t_min:
                violations.append(Violation("thrust_min", (ids[v],), "", *interval(k, lo.worst), thrust_lo, t_min,
                                            m * np.sqrt(max(lo.upper, 0.0)) < t_min))

            def tilt_bound(pcs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
                fz, ff = pcs[0][:, 0], pcs[1][:, 0]
                up = np.maximum(np.min(-fz, axis=1), 0.0)
                cos_lb = np.where(up > 0.0, up / np.sqrt(np.max(ff, axis=1)), 0.0)
                return (np.clip(cos_lb, 0.0, 1.0), np.clip(-fz[:, 0] / np.sqrt(ff[:, 0]), -1.0, 1.0),
                        np.clip(-fz[:, -1] / np.sqrt(ff[:, -1]), -1.0, 1.0))

            tilt = minimise([f[2][None, :], f2[None, :]], tilt_bound, tol, threshold=cos_lim)
            tilt_ub = float(np.arccos(np.clip(tilt.lower, 0.0, 1.0)))
            max_tilt = max(max_tilt, tilt_ub)
            if tilt_ub > veh.max_tilt_rad:
                violations.append(Violation("tilt", (ids[v],), "", *interval(k, tilt.worst), tilt_ub, veh.max_tilt_rad,
                                            tilt.upper < cos_lim))

            def rate_bound(pcs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
                fz, ff, jj, yr = pcs[0][:, 0], pcs[1][:, 0], pcs[2][:, 0], pcs[3][:, 0]
                up = np.maximum(np.min(-fz, axis=1), 1e-9)
                cos_lb = np.clip(up / np.sqrt(np.max(ff, axis=1)), 1e-9, 1.0)
                w = np.sqrt(np.max(np.maximum(jj, 0.0), axis=1) / np.maximum(np.min(ff, axis=1), 1e-12))
                y = np.max(np.abs(yr), axis=1)
                ub = np.sqrt(w ** 2 + ((w + y) / cos_lb) ** 2)

                def at(i: int) -> np.ndarray:
                    cz = np.clip(-fz[:, i] / np.sqrt(ff[:, i]), 1e-9, 1.0)
                    we = np.sqrt(np.maximum(jj[:, i], 0.0) / np.maximum(ff[:, i], 1e-12))
                    return -np.sqrt(we ** 2 + ((we + np.abs(yr[:, i])) / cz) ** 2)

                return -ub, at(0), at(-1)

            rate = minimise([f[2][None, :], f2[None, :], j2[None, :], yaw_rate[None, :]], rate_bound, tol * 10.0,
                            threshold=-veh.max_body_rate_rad_s)
            rate_ub = -rate.lower
            max_rate = max(max_rate, rate_ub)
            if rate_ub > veh.max_body_rate_rad_s:
                violations.append(Violation("body_rate", (ids[v],), "", *interval(k, rate.worst), rate_ub,
                                            veh.max_body_rate_rad_s, -rate.upper > veh.max_body_rate_rad_s))

    return Certificate(passed=not violations, min_obstacle_clearance_m=float(clearance),
                       min_pair_separation_m=float(sep), min_pair_margin_m=float(pair_margin),
                       max_thrust_n=float(max_thrust), min_thrust_n=float(min_thrust), max_tilt_rad=float(max_tilt),
                       max_body_rate_rad_s=float(max_rate), violations=tuple(violations),
                       check_s=time.perf_counter() - t_start)
