"""Numerics: normalised time per segment, so a plan at t = 100..130 s is as accurate as one at 0..30 s."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ffcommon.minkowski import Box
from ffcommon.mission import load_mission
from groundstation.planner import bernstein
from groundstation.planner.driver import solve_problem
from groundstation.planner.model import PlanningProblem, VehicleTask, equality_constraints

CASE = Path(__file__).resolve().parents[2] / "missions" / "case_study.toml"


def _problem(times_s: np.ndarray) -> PlanningProblem:
    """Leader through four waypoints at the given (absolute) times, case-study vehicle, no obstacles."""
    mission = load_mission(CASE)
    pos = np.array([[0.0, 0.0, -4.0], [8.0, 3.0, -5.0], [14.0, -2.0, -4.0], [20.0, 0.0, -4.0]])
    task = VehicleTask(1, 1.0, pos, np.array([0.0, 0.3, -0.2, 0.0]))
    return PlanningProblem("mission", np.diff(times_s), 10, 11, (task,), (), Box.centred(0.4), 0.1,
                           np.full(3, 1.2), np.array([-50.0, -50.0, -20.0]), np.array([50.0, 50.0, 0.0]), 1.0, 1.0,
                           mission.vehicle)


def test_plan_at_100_s_is_as_accurate_as_at_0_s() -> None:
    early_t = np.array([0.0, 10.0, 20.0, 30.0])
    late_t = early_t + 100.0
    early = solve_problem(lambda: _problem(early_t), "fast", "SCIP", 30.0)
    late = solve_problem(lambda: _problem(late_t), "fast", "SCIP", 30.0)
    assert early.cost == pytest.approx(late.cost, rel=1e-12)
    for shift, plan, times in ((0.0, early, early_t), (100.0, late, late_t)):
        tr = plan.trajectories[1].shifted(shift)
        for k, t in enumerate(times):
            p = tr.evaluate(min(t, tr.end_time_s - 1e-12), 0)[0]
            np.testing.assert_allclose(p[:3], plan.problem.tasks[0].positions_m[k], atol=1e-9)
            assert p[3] == pytest.approx(plan.problem.tasks[0].yaw_rad[k], abs=1e-9)
    np.testing.assert_allclose(early.trajectories[1].coefficients, late.trajectories[1].coefficients,
                               rtol=0, atol=1e-12)
    # the same curve at the same phase time
    for t in (3.3, 17.9, 29.0):
        np.testing.assert_allclose(early.trajectories[1].evaluate(t), late.trajectories[1].shifted(100.0).evaluate(t + 100.0),
                                   atol=1e-9)


def test_bernstein_rows_are_well_conditioned_where_absolute_monomials_are_not() -> None:
    # Value and derivatives 0..4 at both ends of one 30 s segment: the rows our model writes (normalised
    # time, Bernstein) against the same rows in absolute-time monomials over [100, 130] s.
    n = 10
    ours = np.vstack([np.vstack(bernstein.endpoint_rows(n, d)) / 30.0 ** d for d in range(5)])
    t0, t1 = 100.0, 130.0
    rows = []
    for t in (t0, t1):
        for d in range(5):
            rows.append([np.prod(np.arange(j - d + 1, j + 1)) * t ** (j - d) if j >= d else 0.0 for j in range(n + 1)])
    absolute = np.array(rows)
    scale = lambda m: m / np.max(np.abs(m), axis=1, keepdims=True)  # noqa: E731 — row equilibration for fairness
    assert np.linalg.cond(scale(absolute)) > 1e12 * np.linalg.cond(scale(ours))


def test_equality_rows_scaled_to_order_one() -> None:
    prob = _problem(np.array([100.0, 110.0, 120.0, 130.0]))
    a, _ = equality_constraints(prob)
    row_max = np.max(np.abs(a.toarray()), axis=1)
    np.testing.assert_allclose(row_max, 1.0)


def test_yaw_targets_take_the_short_way_round() -> None:
    from groundstation.planner.checks import unwrap_yaw

    np.testing.assert_allclose(unwrap_yaw(np.array([3.0, np.nan, -3.0])), [3.0, np.nan, 2 * np.pi - 3.0])
    np.testing.assert_allclose(unwrap_yaw(np.array([-3.0, 3.0, -3.0])), [-3.0, 3.0 - 2 * np.pi, -3.0])
    np.testing.assert_allclose(unwrap_yaw(np.array([0.1, 0.5])), [0.1, 0.5])
