"""CPU plans of SITL runs on one host: balanced, graph-local, deterministic, within the CPUs given."""

from __future__ import annotations

from pathlib import Path

import pytest

from ffcommon.mission import load_mission
from groundstation.cpu_plan import SIMULATOR, plan_cpus, process_loads

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _cut(mission, plan) -> int:
    return sum(1 for a, b in {tuple(sorted(e)) for e in mission.graph.edges} if plan.agents[a] != plan.agents[b])


def test_case_study_on_two_cpus_is_balanced_and_keeps_neighbours_together() -> None:
    m = load_mission(MISSIONS / "case_study.toml")
    plan = plan_cpus(m, [0, 1])
    loads = process_loads(m)
    assert set(plan.agents) == set(m.team.ids) and set(plan.agents.values()) | {plan.simulator} == {0, 1}
    per = {c: sum(loads[v] for v, cv in plan.agents.items() if cv == c) + (loads[SIMULATOR] if plan.simulator == c
                                                                          else 0.0) for c in (0, 1)}
    assert per == pytest.approx(plan.loads)
    # no better balance exists than one agent's load, and 5 edges are cut at most twice
    assert abs(per[0] - per[1]) <= max(loads.values())
    assert plan.cut_edges == _cut(m, plan) == 2
    assert "simlink" in plan.describe()


def test_one_cpu_takes_everyone_and_many_cpus_give_each_process_its_own() -> None:
    m = load_mission(MISSIONS / "case_study.toml")
    one = plan_cpus(m, [3])
    assert one.simulator == 3 and set(one.agents.values()) == {3} and one.cut_edges == 0
    many = plan_cpus(m, range(8))
    used = [many.simulator, *many.agents.values()]
    assert len(set(used)) == len(used) == 6 and set(used) <= set(range(8))
    with pytest.raises(ValueError, match="no CPU"):
        plan_cpus(m, [])


def test_25_agents_use_the_local_search_deterministically() -> None:
    m = load_mission(MISSIONS / "scale_25.toml")
    a, b = plan_cpus(m, [0, 1]), plan_cpus(m, [1, 0])
    assert a == b
    loads = process_loads(m)
    assert abs(a.loads[0] - a.loads[1]) <= max(loads.values())
    assert a.cut_edges == _cut(m, a) < len(m.graph.edges) // 2
