"""A 4-vehicle diamond formation plans through the throat between two diamond pillars (tests/missions/diamond_gap.toml).

Hand calculation (the drawing in the mission file):

* The pillars are squares turned 45°, tips at (25, ±3): the throat is 6 m wide
  at x = 25 and 6 + 2d m wide at x = 25 ± d, so x = 25 is the narrowest place.
* Formation offsets about the leader: x from −6 to 0, y from −1.5 to 1.5. With
  the vehicle box (0.4 m) and the tracking bound (0.2 m) the formation box is
  x −6.6..0.6, y −2.1..2.1: 4.2 m wide, 4.4 m with the 0.1 m margin on both
  sides. 6 − 4.4 = 1.6 m to spare: the leader can cross x = 25 anywhere in
  |y| ≤ 3 − 2.1 − 0.1 = 0.8 m. Because the pillar faces recede from the tips,
  the formation's 7.2 m length never matters.
* Pushing only the pillar faces (the former growth, with the former box
  symmetric about the leader, h = (6.6, 2.1)) moved each slanted face by
  (6.6 + 2.1)/√2 + 0.1 = 6.25 m, i.e. each tip by 6.6 + 2.1 + 0.1·√2 = 8.84 m
  along y, far past the other tip: the mission was refused ("no corridor ...;
  try exact mode").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner, formation_box
from tests.groundstation.planner_dense_check import assert_dense_safe, box_clearance, dense

MISSION = Path(__file__).resolve().parents[1] / "missions" / "diamond_gap.toml"


@pytest.fixture(scope="module")
def mission():  # noqa: ANN201
    return load_mission(MISSION)


def test_the_drawing_is_passable_by_hand(mission) -> None:  # noqa: ANN001
    box = formation_box(mission)
    np.testing.assert_allclose(box.min_m, [-6.6, -2.1, -0.6])
    np.testing.assert_allclose(box.max_m, [0.6, 2.1, 0.6])
    margin = mission.planner.obstacle_margin_m
    tips = {o.name: o.vertices[np.argmin(np.abs(o.vertices[:, 1]))] for o in mission.obstacles}
    assert tips["pillar_east"][:2].tolist() == [25.0, 3.0] and tips["pillar_west"][:2].tolist() == [25.0, -3.0]
    width = tips["pillar_east"][1] - tips["pillar_west"][1]
    spare = width - (box.max_m[1] - box.min_m[1]) - 2.0 * margin
    assert spare == pytest.approx(1.6)
    # the formation box centred on the throat clears both tips by 0.9 m (0.8 m beyond the margin)
    centre = np.array([[25.0, 0.0, -4.0]])
    for o in mission.obstacles:
        assert box_clearance(o, centre + box.center_m, box.half_extent_m)[0] == pytest.approx(0.9)
    # the former growth (faces pushed by a box symmetric about the leader) closed the throat
    sym = np.maximum(-box.min_m, box.max_m)
    for o in mission.obstacles:
        assert np.all(o.normals @ centre[0] <= o.offsets + np.abs(o.normals) @ sym + margin)


def test_both_phases_plan_and_are_safe_at_1ms(mission) -> None:  # noqa: ANN001
    formation = FormationPhasePlanner(mission).plan(mode="fast")
    assert_dense_safe(mission, formation)
    plan = MissionPhasePlanner(mission).plan(mode="fast")
    assert plan.certificate.passed
    rep = assert_dense_safe(mission, plan)
    assert rep.min_clearance_m >= mission.planner.obstacle_margin_m - 1e-9
    # the leader crosses x = 25 inside the band the hand calculation allows
    t, d = dense(plan.trajectories[mission.team.leader])
    k = int(np.argmin(np.abs(d[:, 0, 0] - 25.0)))
    assert abs(d[k, 0, 1]) <= 0.8 + 1e-3
    # and every follower's own box keeps the margin plus the tracking bound from both pillars
    h = mission.vehicle.body_half_extent_m
    need = mission.planner.obstacle_margin_m + mission.planner.tracking_error_bound_m
    for m in mission.team.members:
        for o in mission.obstacles:
            assert np.min(box_clearance(o, d[:, 0, :3] + m.formation_offset_m, h)) >= need - 1e-9


@pytest.mark.slow
def test_exact_mode_returns_a_certified_plan(mission) -> None:  # noqa: ANN001
    plan = MissionPhasePlanner(mission).plan(mode="exact", time_limit_s=5.0)
    assert plan.certificate.passed and plan.status in ("optimal", "time_limit")
    assert_dense_safe(mission, plan)

