"""Exact mode: the MIQP optimum equals brute-force enumeration of the binaries; time-outs report the gap."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from ffcommon.minkowski import Box
from ffcommon.mission import Obstacle, load_mission
from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner, formation_problem
from groundstation.planner import qp
from groundstation.planner.checks import grow_obstacles
from groundstation.planner.errors import SolverTimeoutError, SolverUnavailableError
from groundstation.planner.exact import EXACT_EPS_M, solve_exact
from groundstation.planner.fast import solve_fast
from groundstation.planner.model import PlanningProblem, VehicleTask, collision_groups, group_rows
from tests.groundstation.planner_dense_check import assert_dense_safe

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.fixture(scope="module")
def case_study():  # noqa: ANN201
    return load_mission(MISSIONS / "case_study.toml")


def _box(lo: list[float], hi: list[float]) -> Obstacle:
    verts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return Obstacle("box", verts, np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -np.array(lo)]))


def _task(vid: int, a: list[float], b: list[float]) -> VehicleTask:
    return VehicleTask(vid, 1.0, np.array([a, b], dtype=float), np.array([0.0, 0.0]))


def _small(vehicle, tasks, obstacles, pieces: int) -> PlanningProblem:  # noqa: ANN001
    h = Box.centred(0.2)
    return PlanningProblem("formation", np.array([4.0]), 10, pieces, tuple(tasks), grow_obstacles(obstacles, h, 0.1),
                           h, 0.1, np.array([1.0, 1.0, 1.0]), np.array([-5.0, -6.0, -9.0]), np.array([15.0, 6.0, -1.0]),
                           1.0, 1.0, vehicle)


def _enumerate(problem: PlanningProblem) -> float:
    """Cheapest QP over every choice of one option per disjunction (the MIQP optimum by definition)."""
    base = qp.qp_base(problem)
    groups = collision_groups(problem)
    rows = group_rows(problem, groups, EXACT_EPS_M)
    best = np.inf
    for combo in itertools.product(*[range(len(g.offsets)) for g in groups]):
        chosen = np.zeros(int(rows.option_id.max()) + 1, dtype=bool)
        chosen[rows.option_start + np.array(combo)] = True
        mask = chosen[rows.option_id]
        res = qp.solve(base, rows.a[mask], rows.b[mask])
        if res.x is not None:
            best = min(best, res.cost)
    return best


def test_exact_matches_enumeration_with_an_obstacle(case_study) -> None:  # noqa: ANN001
    # One vehicle, a box across the straight line, 3 pieces: 6^3 = 216 choices.
    prob = _small(case_study.vehicle, [_task(1, [0.0, 0.0, -4.0], [10.0, 0.0, -4.0])],
                  (_box([4.0, -1.0, -10.0], [6.0, 1.5, 0.0]),), pieces=3)
    exact = solve_exact(prob, "SCIP", time_limit_s=60.0)
    enum = _enumerate(prob)
    assert np.isfinite(enum)
    assert exact.status == "optimal"
    assert exact.position_cost == pytest.approx(enum, rel=1e-6)
    assert exact.lower_bound <= exact.position_cost * (1 + 1e-9)


@pytest.mark.slow
def test_exact_matches_enumeration_for_a_crossing_pair(case_study) -> None:  # noqa: ANN001
    # Two vehicles swap places 0.3 m apart laterally, 3 pieces: 6^3 = 216 choices.
    prob = _small(case_study.vehicle, [_task(1, [0.0, 0.0, -4.0], [6.0, 0.0, -4.0]),
                                       _task(2, [6.0, 0.3, -4.0], [0.0, 0.3, -4.0])], (), pieces=3)
    exact = solve_exact(prob, "SCIP", time_limit_s=60.0)
    enum = _enumerate(prob)
    assert exact.position_cost == pytest.approx(enum, rel=1e-6)
    fast = solve_fast(prob)
    # the heuristic can only be worse than the optimum (up to the 1e-6 m vs 1e-5 m tightening of the rows)
    assert fast.position_cost >= enum * (1 - 1e-4)


def test_unknown_solver_is_a_typed_error(case_study) -> None:  # noqa: ANN001
    prob = formation_problem(case_study)
    with pytest.raises(SolverUnavailableError) as err:
        solve_exact(prob, "NOSUCHSOLVER", 1.0)
    assert "SCIP" in err.value.installed


@pytest.mark.slow
def test_case_study_fast_is_within_5_percent_of_exact(case_study) -> None:  # noqa: ANN001
    fast = FormationPhasePlanner(case_study).plan(mode="fast")
    exact = FormationPhasePlanner(case_study).plan(mode="exact", time_limit_s=120.0)
    assert exact.status == "optimal" and exact.certificate.passed
    assert_dense_safe(case_study, exact)
    assert fast.cost <= exact.cost * 1.05
    assert fast.cost >= exact.cost * (1 - 1e-6)
    fast_m = MissionPhasePlanner(case_study).plan(mode="fast")
    exact_m = MissionPhasePlanner(case_study).plan(mode="exact", time_limit_s=120.0)
    assert exact_m.status == "optimal"
    assert_dense_safe(case_study, exact_m)
    assert fast_m.cost >= exact_m.cost * (1 - 1e-6)


@pytest.mark.slow
def test_exact_swap_times_out_with_its_gap() -> None:
    swap = load_mission(MISSIONS / "swap5.toml")
    try:
        plan = FormationPhasePlanner(swap).plan(mode="exact", time_limit_s=2.0)
    except SolverTimeoutError as exc:
        assert exc.reason == "timeout" and exc.time_limit_s == 2.0
        assert exc.best_gap == float("inf")  # no incumbent: the gap is unbounded
        assert "best gap" in str(exc)
    else:
        # SCIP starts from the fast plan, so at its time limit it has an incumbent and a finite gap.
        assert plan.status == "time_limit" and 0.0 < plan.gap <= 1.0
        assert "incumbent from fast mode accepted" in plan.detail
        assert plan.certificate.passed
        assert_dense_safe(swap, plan)
