"""Fast-mode plans of the shipped missions: boundary conditions, and zero violations at 1 ms steps."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ffcommon.minkowski import Box
from ffcommon.mission import load_mission
from ffcommon.polynomial import bernstein_to_monomial_matrix
from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner, Plan, formation_box
from groundstation.planner.checks import grow_obstacles
from tests.groundstation.planner_dense_check import assert_dense_safe, box_clearance, dense

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


@pytest.fixture(scope="module")
def case_study():  # noqa: ANN201
    return load_mission(MISSIONS / "case_study.toml")


@pytest.fixture(scope="module")
def swap5():  # noqa: ANN201
    return load_mission(MISSIONS / "swap5.toml")


@pytest.fixture(scope="module")
def formation_plan(case_study) -> Plan:  # noqa: ANN001
    return FormationPhasePlanner(case_study).plan(mode="fast")


@pytest.fixture(scope="module")
def mission_plan(case_study) -> Plan:  # noqa: ANN001
    return MissionPhasePlanner(case_study).plan(mode="fast")


@pytest.fixture(scope="module")
def swap_plan(swap5) -> Plan:  # noqa: ANN001
    return FormationPhasePlanner(swap5).plan(mode="fast", time_limit_s=30.0)


def _assert_rest(plan: Plan, vid: int, t: float) -> None:
    d = plan.trajectories[vid].evaluate(t, 3)
    np.testing.assert_allclose(d[1:4, :3], 0.0, atol=1e-7)


def test_formation_plan_meets_its_boundary_conditions(case_study, formation_plan: Plan) -> None:  # noqa: ANN001
    fp = case_study.formation
    assert formation_plan.phase == "formation" and formation_plan.mode == "fast"
    assert set(formation_plan.trajectories) == set(case_study.team.ids)
    for m in case_study.team.members:
        tr = formation_plan.trajectories[m.id]
        assert tr.basis == "bernstein" and tr.n_axes == 4 and tr.start_time_s == 0.0 and tr.order == 10
        assert tr.end_time_s == pytest.approx(fp.duration_s)
        start = tr.evaluate(0.0, 0)[0]
        end = tr.evaluate(fp.duration_s - 1e-12, 0)[0]
        np.testing.assert_allclose(start[:3], [m.initial_position_m[0], m.initial_position_m[1],
                                               -case_study.takeoff.altitude_m], atol=1e-7)
        np.testing.assert_allclose(end[:3], fp.leader_position_m + m.formation_offset_m, atol=1e-7)
        assert end[3] == pytest.approx(fp.leader_yaw_rad + m.formation_offset_yaw_rad, abs=1e-7)
        _assert_rest(formation_plan, m.id, 0.0)
        _assert_rest(formation_plan, m.id, fp.duration_s - 1e-9)


def _integral_sq(tr, axis: int, derivative: int) -> float:  # noqa: ANN001
    """∫ (d^k σ_axis / dt^k)² dt, exactly, from the monomial form in normalised time."""
    total = 0.0
    m = bernstein_to_monomial_matrix(tr.order)
    for k in range(tr.n_segments):
        poly = np.polyder((m @ tr.coefficients[k, axis])[::-1], derivative)
        sq = np.polyint(np.polymul(poly, poly))
        total += (np.polyval(sq, 1.0) - np.polyval(sq, 0.0)) / tr.durations_s[k] ** (2 * derivative - 1)
    return float(total)


def test_formation_plan_cost_is_the_weighted_sum(case_study, formation_plan: Plan) -> None:  # noqa: ANN001
    # Σ w_i ∫ w_p‖p⁽⁴⁾‖² + w_ψ ψ̈² dt, recomputed independently from the returned polynomials.
    pl = case_study.planner
    total = 0.0
    for m in case_study.team.members:
        tr = formation_plan.trajectories[m.id]
        w = pl.leader_weight if m.id == case_study.team.leader else 1.0
        total += w * (pl.position_weight * sum(_integral_sq(tr, a, 4) for a in range(3))
                      + pl.yaw_weight * _integral_sq(tr, 3, 2))
    assert formation_plan.cost == pytest.approx(total, rel=1e-9)


def test_formation_plan_is_safe_at_1ms(case_study, formation_plan: Plan) -> None:  # noqa: ANN001
    rep = assert_dense_safe(case_study, formation_plan)
    assert rep.min_pair_margin_m >= 0.0


def test_mission_plan_passes_waypoints_and_is_safe_at_1ms(case_study, mission_plan: Plan) -> None:  # noqa: ANN001
    leader = case_study.team.leader
    assert set(mission_plan.trajectories) == {leader}
    tr = mission_plan.trajectories[leader]
    for w in case_study.mission_phase.waypoints:
        np.testing.assert_allclose(tr.evaluate(min(w.time_s, tr.end_time_s - 1e-12), 0)[0, :3], w.position_m, atol=1e-7)
    _assert_rest(mission_plan, leader, 0.0)
    _assert_rest(mission_plan, leader, tr.end_time_s - 1e-9)
    # the offsets are symmetric (corners of a 7 m square), so is the box: 3.5 + 0.4 + 0.2 on each side in x, y
    np.testing.assert_allclose(mission_plan.problem.box.max_m, [4.1, 4.1, 0.6])
    np.testing.assert_allclose(mission_plan.problem.box.min_m, [-4.1, -4.1, -0.6])
    rep = assert_dense_safe(case_study, mission_plan)
    # The whole formation box (vehicle + 3.5 m offsets + tracking bound) keeps the margin.
    assert rep.min_clearance_m >= case_study.planner.obstacle_margin_m - 1e-9


def test_mission_plan_followers_stay_clear(case_study, mission_plan: Plan) -> None:  # noqa: ANN001
    # Each follower flies leader + offset: check its own vehicle box against the raw obstacles.
    t, d = dense(mission_plan.trajectories[case_study.team.leader])
    h = case_study.vehicle.body_half_extent_m
    for m in case_study.team.members:
        p = d[:, 0, :3] + m.formation_offset_m
        for obs in case_study.obstacles:
            gap = box_clearance(obs, p, h)
            assert np.min(gap) >= case_study.planner.obstacle_margin_m + case_study.planner.tracking_error_bound_m - 1e-9


def test_swap_is_deconflicted_and_safe_at_1ms(swap5, swap_plan: Plan) -> None:  # noqa: ANN001
    assert swap_plan.lower_bound < swap_plan.cost  # straight lines collide: the relaxation is not feasible
    assert swap_plan.gap > 0.0
    rep = assert_dense_safe(swap5, swap_plan)
    for m in swap5.team.members:
        end = swap_plan.trajectories[m.id].evaluate(swap5.formation.duration_s, 0)[0, :3]
        np.testing.assert_allclose(end, swap5.formation.leader_position_m + m.formation_offset_m, atol=1e-7)
    assert rep.min_pair_separation_m >= 1.2 - 1e-9


@pytest.mark.slow
def test_team10_both_phases_are_safe_at_1ms() -> None:
    mission = load_mission(MISSIONS / "team10.toml")
    plan = FormationPhasePlanner(mission).plan(mode="fast", time_limit_s=60.0)
    assert_dense_safe(mission, plan)
    plan = MissionPhasePlanner(mission).plan(mode="fast", time_limit_s=60.0)
    assert_dense_safe(mission, plan)


def test_several_intervals_plan_continuous_to_snap_and_safe(case_study) -> None:  # noqa: ANN001
    mission = dataclasses.replace(case_study, formation=dataclasses.replace(case_study.formation, intervals=3),
                                  planner=dataclasses.replace(case_study.planner, mission_intervals=6))
    for plan in (FormationPhasePlanner(mission).plan(mode="fast"), MissionPhasePlanner(mission).plan(mode="fast")):
        assert_dense_safe(mission, plan)
        for tr in plan.trajectories.values():
            for t in tr.breaks_s[1:-1]:
                left, right = tr.evaluate(t - 1e-9, 4), tr.evaluate(t + 1e-9, 4)
                np.testing.assert_allclose(left[:4, :3], right[:4, :3], atol=1e-5)  # up to jerk: 1e-9 s apart
                np.testing.assert_allclose(left[4, :3], right[4, :3], atol=1e-4 * max(1.0, np.max(np.abs(left[4]))))


def test_formation_around_an_obstacle_in_the_leaders_way(tmp_path: Path) -> None:
    text = (MISSIONS / "case_study.toml").read_text(encoding="utf-8")
    block = '[[obstacles]]\nname = "crate"\nbox_min_m = [2.5, -1.0, -10.0]\nbox_max_m = [3.5, 1.0, 0.0]\n\n'
    text = text.replace('[[obstacles]]\nname = "wall_west"', block + '[[obstacles]]\nname = "wall_west"', 1)
    # a formation-only mission: the crate is inside the formation's box at the first waypoint, so the loader
    # (like the mission-phase planner) would refuse the mission phase
    start, end = text.index("[mission_phase]\n"), text.index("[planner]\n")
    text = text[:start] + text[end:]
    path = tmp_path / "crate.toml"
    path.write_text(text, encoding="utf-8")
    mission = load_mission(path)
    plan = FormationPhasePlanner(mission).plan(mode="fast")
    assert plan.cost > plan.lower_bound  # the straight line is blocked
    rep = assert_dense_safe(mission, plan)
    assert rep.min_clearance_m >= mission.planner.obstacle_margin_m - 1e-9


def test_formation_box_is_the_offsets_real_extent() -> None:
    # team10 flies a V behind its leader: offsets x -8..0, y -10..10 (z 0); + vehicle 0.4 + tracking bound 0.2
    box = formation_box(load_mission(MISSIONS / "team10.toml"))
    np.testing.assert_allclose(box.min_m, [-8.6, -10.6, -0.6])
    np.testing.assert_allclose(box.max_m, [0.6, 10.6, 0.6])


def test_a_line_behind_the_leader_may_stop_just_short_of_a_wall(case_study) -> None:  # noqa: ANN001
    # Five vehicles in a line astern (x offsets 0, -1.4, .., -5.6) hover at the last waypoint (42, -8) with a
    # wall 2.4 m ahead of the leader. The formation's box reaches 0.6 m forward (vehicle + tracking bound), so
    # 1.8 m are left beyond the 0.1 m margin; a box symmetric about the leader would reach 6.2 m forward,
    # into the wall, and the waypoint would be refused.
    members = tuple(dataclasses.replace(m, formation_offset_m=np.array([-1.4 * k, 0.0, 0.0]))
                    for k, m in enumerate(case_study.team.members))
    wall = next(o for o in case_study.obstacles if o.name == "wall_east")
    ahead = dataclasses.replace(wall, name="wall_ahead", vertices=wall.vertices + np.array([16.4, -20.0, 0.0]),
                                offsets=wall.offsets + wall.normals @ np.array([16.4, -20.0, 0.0]))
    mission = dataclasses.replace(case_study, team=dataclasses.replace(case_study.team, members=members),
                                  obstacles=case_study.obstacles + (ahead,))
    assert ahead.bounds[0][0] == pytest.approx(44.4)
    box = formation_box(mission)
    np.testing.assert_allclose(box.max_m[0], 0.6)
    np.testing.assert_allclose(box.min_m[0], -5.6 - 0.6)
    symmetric = Box.centred(np.maximum(-box.min_m, box.max_m))
    (grown,) = grow_obstacles((ahead,), symmetric, mission.planner.obstacle_margin_m)
    assert np.all(grown.normals @ mission.mission_phase.waypoints[-1].position_m <= grown.grown_offsets_m)
    plan = MissionPhasePlanner(mission).plan(mode="fast")
    rep = assert_dense_safe(mission, plan)
    assert rep.min_clearance_m >= mission.planner.obstacle_margin_m - 1e-9
