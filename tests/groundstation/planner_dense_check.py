"""Independent dense re-check of a plan at 1 ms steps (test helper, not a test module).

It shares nothing with the planner's certificate: it converts the Bernstein
coefficients with ffcommon's monomial matrix, evaluates with numpy's
polynomial evaluation, measures obstacle clearance from the mission's raw
obstacles with the simulator's separating-axis test
(:func:`simlink.collision.separating_axes`: box against polytope, exact for
any convex obstacle), and gets body rates by differencing rotation matrices
built from the flat outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Mission, Obstacle
from ffcommon.polynomial import PiecewisePolynomial, bernstein_to_monomial_matrix
from simlink.collision import separating_axes

STEP_S = 1e-3


def dense(traj: PiecewisePolynomial, step_s: float = STEP_S) -> tuple[np.ndarray, np.ndarray]:
    """Times and derivatives 0..3 of every axis: shape (len(t), 4, n_axes)."""
    t = np.arange(0.0, traj.end_time_s - traj.start_time_s + 0.5 * step_s, step_s)
    t = np.minimum(t, traj.end_time_s - traj.start_time_s)
    m = bernstein_to_monomial_matrix(traj.order)
    breaks = traj.breaks_s - traj.start_time_s
    k = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, traj.n_segments - 1)
    out = np.zeros((len(t), 4, traj.n_axes))
    for seg in range(traj.n_segments):
        sel = k == seg
        dur = traj.durations_s[seg]
        s = (t[sel] - breaks[seg]) / dur
        mono = m @ traj.coefficients[seg].T  # (order+1, axes), power j of s
        for d in range(4):
            poly = mono
            for _ in range(d):
                poly = np.array([j * poly[j] for j in range(1, len(poly))])
            out[sel, d] = np.stack([np.polyval(poly[::-1, a], s) for a in range(traj.n_axes)], axis=1) / dur ** d
    return t, out


def box_clearance(obstacle: Obstacle, centres: np.ndarray, half_extent: np.ndarray) -> np.ndarray:
    """Separating-axis gap (m) between each box ``centre ± half_extent`` and ``obstacle``: > 0 clear, ≤ 0 overlap.

    A lower bound of the Euclidean distance between box and obstacle, equal to it where a face of their
    Minkowski sum is nearest.
    """
    axes = separating_axes(obstacle)
    proj = obstacle.vertices @ axes.T
    c = np.atleast_2d(centres) @ axes.T
    r = np.abs(axes) @ np.asarray(half_extent, dtype=float)
    return np.max(np.maximum(c - r - proj.max(axis=0), proj.min(axis=0) - c - r), axis=1)


@dataclass(frozen=True)
class DenseReport:
    """Worst values over the 1 ms grid."""

    min_clearance_m: float
    min_pair_margin_m: float
    min_pair_separation_m: float
    max_thrust_n: float
    min_thrust_n: float
    max_tilt_rad: float
    max_body_rate_rad_s: float
    workspace_violation_m: float


def check_plan(mission: Mission, plan) -> DenseReport:  # noqa: ANN001 — a groundstation.planner.Plan
    """Evaluate every vehicle of ``plan`` at 1 ms and return the worst values."""
    prob = plan.problem
    series = {vid: dense(tr) for vid, tr in plan.trajectories.items()}
    clearance = np.inf
    for obs in mission.obstacles:
        for _, (t, d) in series.items():
            gap = box_clearance(obs, d[:, 0, :3] + prob.box.center_m, prob.box.half_extent_m)
            clearance = min(clearance, float(np.min(gap)))
    ids = list(series)
    margin = np.inf
    sep = np.inf
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            delta = np.abs(series[ids[i]][1][:, 0, :3] - series[ids[j]][1][:, 0, :3])
            margin = min(margin, float(np.min(np.max(delta - prob.separation_m, axis=1))))
            sep = min(sep, float(np.min(np.max(delta, axis=1))))
    ws = 0.0
    veh = mission.vehicle
    thrust_hi, thrust_lo, tilt, rate = 0.0, np.inf, 0.0, 0.0
    for _, (t, d) in series.items():
        p = d[:, 0, :3]
        ws = max(ws, float(np.max(prob.workspace_min_m - p)), float(np.max(p - prob.workspace_max_m)))
        f = d[:, 2, :3] - np.array([0.0, 0.0, GRAVITY_M_S2])
        nf = np.linalg.norm(f, axis=1)
        thrust_hi = max(thrust_hi, float(np.max(veh.mass_kg * nf)))
        thrust_lo = min(thrust_lo, float(np.min(veh.mass_kg * nf)))
        tilt = max(tilt, float(np.max(np.arccos(np.clip(-f[:, 2] / nf, -1.0, 1.0)))))
        bz = f / nf[:, None]  # b_z along p̈ − g e_z (NED: thrust is along −b_z)
        psi = d[:, 0, 3]
        r_psi = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
        by = np.cross(bz, r_psi)
        by /= np.linalg.norm(by, axis=1)[:, None]
        bx = np.cross(by, bz)
        rot = np.stack([bx, by, bz], axis=2)
        dr = (rot[1:] - rot[:-1]) / np.diff(t)[:, None, None]
        omega_hat = np.einsum("nji,njk->nik", rot[:-1], dr)
        omega = np.stack([omega_hat[:, 2, 1], omega_hat[:, 0, 2], omega_hat[:, 1, 0]], axis=1)
        rate = max(rate, float(np.max(np.linalg.norm(omega, axis=1))))
    return DenseReport(clearance, margin, sep, thrust_hi, thrust_lo, tilt, rate, ws)


def assert_dense_safe(mission: Mission, plan) -> DenseReport:  # noqa: ANN001
    """Assert zero violations on the 1 ms grid and that the certificate's bounds bracket the dense values."""
    rep = check_plan(mission, plan)
    prob = plan.problem
    veh = mission.vehicle
    cert = plan.certificate
    assert cert.passed
    if mission.obstacles:
        assert rep.min_clearance_m >= prob.margin_m - 1e-9, rep
        # proven lower bound below the dense minimum, and tight
        assert cert.min_obstacle_clearance_m <= rep.min_clearance_m + 1e-9
        assert rep.min_clearance_m - cert.min_obstacle_clearance_m < 5e-3
    if len(plan.trajectories) > 1:
        assert rep.min_pair_margin_m >= -1e-9, rep
        assert cert.min_pair_margin_m <= rep.min_pair_margin_m + 1e-9
        assert cert.min_pair_separation_m <= rep.min_pair_separation_m + 1e-9
    assert rep.workspace_violation_m <= 1e-9, rep
    t_min = 4.0 * veh.thrust_coefficient * veh.rotor_speed_min_rad_s ** 2
    assert t_min <= rep.min_thrust_n and rep.max_thrust_n <= veh.max_total_thrust_n, rep
    assert cert.max_thrust_n >= rep.max_thrust_n - 1e-9 and cert.min_thrust_n <= rep.min_thrust_n + 1e-9
    assert rep.max_tilt_rad <= veh.max_tilt_rad and cert.max_tilt_rad >= rep.max_tilt_rad - 1e-6, rep
    assert rep.max_body_rate_rad_s <= veh.max_body_rate_rad_s, rep
    assert cert.max_body_rate_rad_s >= rep.max_body_rate_rad_s - 1e-2, (cert, rep)
    return rep
