"""The continuous-time certificate: it catches what samples miss, and its bounds are true and tight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.minkowski import Box
from ffcommon.mission import Obstacle, load_mission
from ffcommon.polynomial import PiecewisePolynomial
from groundstation.planner.certificate import certify
from groundstation.planner.checks import grow_obstacles
from groundstation.planner.model import PlanningProblem, VehicleTask
from tests.groundstation.planner_dense_check import dense

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.fixture(scope="module")
def vehicle():  # noqa: ANN201
    return load_mission(MISSIONS / "case_study.toml").vehicle


def box(name: str, lo: list[float], hi: list[float]) -> Obstacle:
    lo_a, hi_a = np.array(lo), np.array(hi)
    verts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return Obstacle(name, verts, np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi_a, -lo_a]))


def problem(vehicle, n_vehicles: int, obstacles: tuple[Obstacle, ...], duration: float = 4.0,  # noqa: ANN001
            h: float = 0.0, margin: float = 0.0, pieces: int = 11) -> PlanningProblem:
    tasks = tuple(VehicleTask(i + 1, 1.0, np.full((2, 3), np.nan), np.full(2, np.nan)) for i in range(n_vehicles))
    hh = Box.centred(h)
    return PlanningProblem("formation", np.array([duration]), 10, pieces, tasks, grow_obstacles(obstacles, hh, margin),
                           hh, margin, np.array([1.0, 1.0, 1.0]), np.array([-50.0, -50.0, -20.0]),
                           np.array([50.0, 50.0, 0.0]), 1.0, 1.0, vehicle)


def line(a: list[float], b: list[float], duration: float = 4.0) -> PiecewisePolynomial:
    """Degree-10 Bernstein form of the straight line a → b at constant speed, yaw 0."""
    s = np.linspace(0.0, 1.0, 11)
    pts = np.array(a)[None, :] + s[:, None] * (np.array(b) - np.array(a))[None, :]
    coeffs = np.concatenate([pts.T, np.zeros((1, 11))])[None]
    return PiecewisePolynomial(0.0, np.array([duration]), coeffs)


def test_corner_cut_between_samples_is_caught_and_located(vehicle) -> None:  # noqa: ANN001
    # The obstacle sits between two of the paper's 11 sample instants (x = 2.0 and 2.4).
    obs = box("thin", [2.05, -1.0, -10.0], [2.35, 1.0, 0.0])
    traj = line([0.0, 0.0, -4.0], [4.0, 0.0, -4.0])
    prob = problem(vehicle, 1, (obs,))
    samples = np.array([traj.evaluate(t)[0, :3] for t in np.linspace(0.0, 4.0, 11)])
    assert not any(obs.contains(p) for p in samples)  # a sampled check would pass
    cert = certify(prob, [traj])
    assert not cert.passed
    v = cert.violations[0]
    assert v.kind == "obstacle" and v.subject == "thin" and v.proven_violation
    # the line is inside for x in [2.05, 2.35], i.e. t in [2.05, 2.35] s
    assert 2.0 <= v.t_start_s and v.t_end_s <= 2.4
    assert cert.min_obstacle_clearance_m < 0.0


def test_clearance_bound_is_true_and_tight(vehicle) -> None:  # noqa: ANN001
    obs = box("b", [2.0, 1.0, -10.0], [3.0, 2.0, 0.0])
    # A curved path passing under the box (y < 1) with its closest approach between samples.
    s = np.linspace(0.0, 1.0, 11)
    pts = np.stack([4.0 * s, 0.9 * np.sin(np.pi * s) - 0.3, np.full(11, -4.0)], axis=1)
    traj = PiecewisePolynomial(0.0, np.array([4.0]), np.concatenate([pts.T, np.zeros((1, 11))])[None])
    prob = problem(vehicle, 1, (obs,), h=0.1)
    cert = certify(prob, [traj])
    t = np.linspace(0.0, 4.0, 40001)
    p = np.array([traj.evaluate(x)[0, :3] for x in t[::10]])
    dense = np.min(np.max(p @ obs.normals.T - obs.offsets - np.abs(obs.normals) @ prob.box.half_extent_m, axis=1))
    assert cert.min_obstacle_clearance_m <= dense + 1e-12
    assert dense - cert.min_obstacle_clearance_m < 1e-3


def test_hover_has_exact_thrust_and_zero_tilt_and_rate(vehicle) -> None:  # noqa: ANN001
    traj = line([1.0, 2.0, -4.0], [1.0, 2.0, -4.0])
    cert = certify(problem(vehicle, 1, ()), [traj])
    assert cert.passed
    assert cert.max_thrust_n == pytest.approx(vehicle.mass_kg * GRAVITY_M_S2, rel=1e-9)
    assert cert.min_thrust_n == pytest.approx(vehicle.mass_kg * GRAVITY_M_S2, rel=1e-9)
    assert cert.max_tilt_rad == pytest.approx(0.0, abs=1e-6)
    assert cert.max_body_rate_rad_s == pytest.approx(0.0, abs=1e-6)


def test_pair_crossing_is_a_separation_violation(vehicle) -> None:  # noqa: ANN001
    a = line([0.0, 0.0, -4.0], [4.0, 0.0, -4.0])
    b = line([4.0, 0.3, -4.0], [0.0, 0.3, -4.0])
    cert = certify(problem(vehicle, 2, ()), [a, b])
    assert not cert.passed
    v = cert.violations[0]
    assert v.kind == "separation" and v.vehicles == (1, 2) and v.proven_violation
    assert v.t_start_s <= 2.0 + 0.5 and v.t_end_s >= 2.0 - 0.5  # they meet at t = 2 s
    assert cert.min_pair_separation_m == pytest.approx(0.3, abs=1e-3)


def test_too_fast_rest_to_rest_breaks_thrust_and_tilt(vehicle) -> None:  # noqa: ANN001
    # Smoothstep of degree 7 over 10 m in 1 s: peak acceleration ≈ 7.5 × 10 = 75 m/s².
    ramp = np.array([0, 0, 0, 0, 1, 1, 1, 1.0])  # Bernstein coefficients of a rest-to-rest ramp
    pts = np.stack([10.0 * ramp, np.zeros(8), np.full(8, -4.0)], axis=1)
    traj = PiecewisePolynomial(0.0, np.array([1.0]), np.concatenate([pts.T, np.zeros((1, 8))])[None])
    prob = problem(vehicle, 1, (), duration=1.0)
    prob = PlanningProblem(**{**prob.__dict__, "order": 7})
    cert = certify(prob, [traj])
    kinds = {v.kind for v in cert.violations}
    assert "thrust_max" in kinds and "tilt" in kinds
    assert cert.max_thrust_n > vehicle.max_total_thrust_n


def test_bounds_bracket_dense_values_on_random_curves(vehicle) -> None:  # noqa: ANN001
    rng = np.random.default_rng(11)
    obs = box("b", [1.0, 1.0, -10.0], [2.0, 2.0, 0.0])
    prob = problem(vehicle, 2, (obs,), duration=6.0, h=0.2)
    grow = np.abs(obs.normals) @ prob.box.half_extent_m
    for _ in range(12):
        curves = []
        for _v in range(2):
            pts = np.stack([rng.uniform(-2, 5, 11), rng.uniform(-2, 4, 11), np.full(11, -4.0)], axis=1)
            curves.append(PiecewisePolynomial(0.0, np.array([6.0]), np.concatenate([pts.T, np.zeros((1, 11))])[None]))
        cert = certify(prob, curves)
        (_, d0), (_, d1) = dense(curves[0]), dense(curves[1])
        p, q = d0[:, 0, :3], d1[:, 0, :3]
        clear = min(float(np.min(np.max(x @ obs.normals.T - obs.offsets - grow, axis=1))) for x in (p, q))
        sep = float(np.min(np.max(np.abs(p - q), axis=1)))
        assert cert.min_obstacle_clearance_m <= clear + 1e-12 and clear - cert.min_obstacle_clearance_m < 2e-3
        assert cert.min_pair_separation_m <= sep + 1e-12 and sep - cert.min_pair_separation_m < 2e-3
        # soundness: a curve that visibly breaks a limit is never passed
        if clear < prob.margin_m or float(np.min(np.max(np.abs(p - q) - prob.separation_m, axis=1))) < 0.0:
            assert not cert.passed
