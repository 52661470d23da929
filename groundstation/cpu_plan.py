"""Which CPU each SITL process runs on, when the whole team shares one host.

In lockstep SITL every control period wakes every process: the simulator
wakes the agents with their sensor frames, the agents wake it with their
commands and wake their neighbours over zenoh. A process the scheduler moves
between cores, or woken from the other core, pays for it in cold caches and
cross-core wake-ups (measured on the 2-core host: the same 5-agent run costs
~25 % less CPU per period with every process kept on one core, see
docs/performance.md). So a SITL run gives each process one CPU: the load is
balanced over the CPUs the run may use, and communication-graph neighbours
share a CPU where that keeps the balance.

Pure: no I/O; :mod:`groundstation.sitl` applies the plan.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

from ffcommon.mission import Mission

SIMULATOR = 0
"""Process key of the simulator in the load model (agents are keyed by their vehicle id, never 0)."""
EXHAUSTIVE_LIMIT = 1 << 16
"""Largest number of assignments searched exhaustively; above it, a deterministic local search."""
CUT_WEIGHT = 0.1
"""Cost of one graph edge between two CPUs, in units of an agent's base load (ties broken by locality)."""


@dataclass(frozen=True)
class CpuPlan:
    """The CPU of every SITL process."""

    simulator: int
    """CPU of ``simlink``."""
    agents: dict[int, int]
    """CPU of each agent, by vehicle id."""
    loads: dict[int, float]
    """Modelled load per CPU (agent base loads)."""
    cut_edges: int
    """Communication-graph edges whose ends run on different CPUs."""

    def describe(self) -> str:
        """One line: which processes share which CPU."""
        parts = []
        for cpu in sorted(self.loads):
            names = (["simlink"] if self.simulator == cpu else []) + [
                str(v) for v, c in sorted(self.agents.items()) if c == cpu]
            parts.append(f"cpu {cpu}: {', '.join(names) or '-'}")
        return "; ".join(parts)


def process_loads(mission: Mission) -> dict[int, float]:
    """Relative CPU load per process (an agent's base load is 1).

    An agent costs more per neighbour it hears or is heard by (one zenoh
    sample each way per period); the simulator grows with the team (a frame
    and a command per vehicle, the pairwise collision sweep). Coefficients
    from the per-period CPU measured in the 5- and 25-agent runs.
    """
    graph = mission.graph
    loads = {SIMULATOR: 0.5 + 0.05 * len(mission.team.ids)}
    for v in mission.team.ids:
        loads[v] = 1.0 + 0.15 * (len(graph.neighbours_heard_by(v)) + len(graph.listeners_of(v)))
    return loads


def _edges(mission: Mission) -> list[tuple[int, int]]:
    return sorted({tuple(sorted(e)) for e in mission.graph.edges})


def _cost(assign: dict[int, int], loads: dict[int, float], edges: list[tuple[int, int]],
          n_cpus: int) -> tuple[float, float, int]:
    per = [0.0] * n_cpus
    for p, c in assign.items():
        per[c] += loads[p]
    cut = sum(1 for a, b in edges if assign[a] != assign[b])
    return max(per) + CUT_WEIGHT * cut, -min(per), cut


def plan_cpus(mission: Mission, cpus: Sequence[int]) -> CpuPlan:
    """A CPU for the simulator and every agent of ``mission`` among ``cpus``.

    Minimises the largest modelled CPU load plus :data:`CUT_WEIGHT` per
    graph edge split between CPUs; exhaustive for small teams, a
    deterministic greedy start and single-move/swap descent for large ones.

    Parameters
    ----------
    mission
        The mission (team and communication graph).
    cpus
        The CPU ids the run may use (e.g. ``os.sched_getaffinity(0)``), at least one.

    Raises
    ------
    ValueError
        ``cpus`` is empty.
    """
    cpu_ids = sorted(set(int(c) for c in cpus))
    if not cpu_ids:
        raise ValueError("no CPU to plan on")
    loads = process_loads(mission)
    edges = _edges(mission)
    procs = [SIMULATOR, *mission.team.ids]
    k = min(len(cpu_ids), len(procs))
    if k ** (len(procs) - 1) <= EXHAUSTIVE_LIMIT:
        best = None
        for rest in itertools.product(range(k), repeat=len(procs) - 1):
            assign = dict(zip(procs, (0, *rest)))  # the simulator on the first CPU: no mirror images
            cost = _cost(assign, loads, edges, k)
            if best is None or cost < best[0]:
                best = (cost, assign)
        assert best is not None
        assign = best[1]
    else:
        assign = _local_search(procs, loads, edges, k, mission)
    cost = _cost(assign, loads, edges, k)
    per = {cpu_ids[c]: 0.0 for c in range(k)}
    for p, c in assign.items():
        per[cpu_ids[c]] += loads[p]
    return CpuPlan(simulator=cpu_ids[assign[SIMULATOR]],
                   agents={v: cpu_ids[assign[v]] for v in mission.team.ids},
                   loads=per, cut_edges=cost[2])


def _local_search(procs: list[int], loads: dict[int, float], edges: list[tuple[int, int]], k: int,
                  mission: Mission) -> dict[int, int]:
    # greedy start: the simulator first, then the agents breadth-first from the leader, each to the CPU
    # with the least load after counting a neighbour bonus
    adjacency: dict[int, set[int]] = {v: set() for v in mission.team.ids}
    for a, b in edges:
        adjacency[a].add(b)
        adjacency[b].add(a)
    order: list[int] = []
    seen = {mission.team.leader}
    frontier = [mission.team.leader]
    while frontier:
        v = frontier.pop(0)
        order.append(v)
        for w in sorted(adjacency[v]):
            if w not in seen:
                seen.add(w)
                frontier.append(w)
    order += [v for v in mission.team.ids if v not in seen]
    per = [0.0] * k
    assign = {SIMULATOR: 0}
    per[0] += loads[SIMULATOR]
    for v in order:
        c = min(range(k), key=lambda c: (per[c] + loads[v] - CUT_WEIGHT * sum(
            1 for w in adjacency[v] if assign.get(w) == c), c))
        assign[v] = c
        per[c] += loads[v]
    best = _cost(assign, loads, edges, k)
    improved = True
    while improved:
        improved = False
        for p in procs:
            for c in range(k):
                if c == assign[p]:
                    continue
                old = assign[p]
                assign[p] = c
                cost = _cost(assign, loads, edges, k)
                if cost < best:
                    best, improved = cost, True
                else:
                    assign[p] = old
        for p, q in itertools.combinations(procs, 2):
            if assign[p] == assign[q]:
                continue
            assign[p], assign[q] = assign[q], assign[p]
            cost = _cost(assign, loads, edges, k)
            if cost < best:
                best, improved = cost, True
            else:
                assign[p], assign[q] = assign[q], assign[p]
    return assign
