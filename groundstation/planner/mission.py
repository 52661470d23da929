"""Mission phase: the leader through the waypoints to the target, avoiding obstacles with the whole formation's box."""

from __future__ import annotations

import numpy as np

from ffcommon.minkowski import Box
from ffcommon.mission import Mission, formation_envelope
from groundstation.planner.checks import (check_points_clear, check_points_in_workspace, check_thrust_time,
                                          grow_obstacles, unwrap_yaw)
from groundstation.planner.driver import solve_problem
from groundstation.planner.errors import PlanInfeasibleError
from groundstation.planner.model import PlanningProblem, VehicleTask
from groundstation.planner.plan import Plan
from ffcommon.wording import box_extent, num, vec


def formation_box(mission: Mission) -> Box:
    """The box, relative to the leader's reference, that holds every vehicle of the formation (m).

    :func:`ffcommon.mission.formation_envelope` of the mission (the loader checks the waypoints with the
    same box): from the smallest to the largest formation offset on each axis (the leader's zero offset
    included), widened on every side by the vehicle box and the tracking-error bound; the obstacle margin is
    added separately. A wedge or a line behind the leader gives a box that reaches back, not forward: it is
    not symmetric about the leader.
    """
    return formation_envelope(mission.team, mission.vehicle, mission.planner)


def mission_problem(mission: Mission) -> PlanningProblem:
    """The mission-phase problem: J = J_1 (leader only), through the waypoints at their times, rest at both ends.

    Segments: one per waypoint gap, or ``[planner] mission_intervals`` in
    total spread over the gaps (at least one each). The leader's workspace is
    the mission workspace shrunk by the formation offsets, so every follower
    stays inside it too.
    """
    if mission.mission_phase is None:
        raise ValueError(f"{mission.path}: the mission has no mission_phase")
    mp = mission.mission_phase
    pl = mission.planner
    times = np.array([w.time_s for w in mp.waypoints])
    gaps = np.diff(times)
    per_gap = np.ones(len(gaps), dtype=int)
    if pl.mission_intervals > len(gaps):
        per_gap = np.maximum(1, np.round(gaps / gaps.sum() * pl.mission_intervals)).astype(int)
    durations = np.concatenate([np.full(n, g / n) for g, n in zip(gaps, per_gap)])
    nb = len(durations) + 1
    pos = np.full((nb, 3), np.nan)
    yaw = np.full(nb, np.nan)
    brk = np.concatenate([[0], np.cumsum(per_gap)])
    for w, b in zip(mp.waypoints, brk):
        pos[b] = w.position_m
        yaw[b] = w.yaw_rad
    leader = mission.team.leader
    offs = np.array([m.formation_offset_m for m in mission.team.members])
    box = formation_box(mission)
    problem = PlanningProblem(
        phase="mission", durations_s=durations, order=pl.order, pieces_per_segment=pl.samples_per_interval,
        tasks=(VehicleTask(leader, 1.0, pos, unwrap_yaw(yaw)),),
        obstacles=grow_obstacles(mission.obstacles, box, pl.obstacle_margin_m),
        box=box, margin_m=pl.obstacle_margin_m, separation_m=pl.vehicle_separation_m.copy(),
        workspace_min_m=pl.workspace_min_m - np.min(offs, axis=0),
        workspace_max_m=pl.workspace_max_m - np.max(offs, axis=0),
        position_weight=pl.position_weight, yaw_weight=pl.yaw_weight, vehicle=mission.vehicle, offsets_m=offs)
    points = [(f"mission_phase.waypoint[{k}]", w.position_m) for k, w in enumerate(mp.waypoints)]
    check_points_in_workspace(problem, points)
    check_points_clear(problem, points)
    lo_t = mp.target.center_m - mp.target.half_extent_m
    hi_t = mp.target.center_m + mp.target.half_extent_m
    for member in mission.team.members:
        p = mp.waypoints[-1].position_m + member.formation_offset_m
        if not mp.target.contains(p):
            over = np.concatenate([lo_t - p, p - hi_t])
            k = int(np.argmax(over))
            raise PlanInfeasibleError(
                f"vehicle {member.id} would hover at {vec(p)} (last waypoint + its formation offset), "
                f"{num(over[k])} m beyond the target area's {'xyz'[k % 3]} {'min' if k < 3 else 'max'} "
                f"(target {box_extent(lo_t, hi_t)})",
                "move the last waypoint or enlarge mission_phase.target so that every vehicle's hover point is inside")
    check_thrust_time(problem)
    return problem


class MissionPhasePlanner:
    """Plans the leader's mission phase.

    Parameters
    ----------
    mission
        A validated mission with a ``mission_phase``.
    """

    def __init__(self, mission: Mission) -> None:
        self.mission = mission

    def plan(self, mode: str | None = None, solver: str | None = None, time_limit_s: float | None = None) -> Plan:
        """Build and solve; see :meth:`FormationPhasePlanner.plan`."""
        return solve_problem(lambda: mission_problem(self.mission), mode or self.mission.planner.mode,
                             solver or self.mission.planner.solver,
                             time_limit_s if time_limit_s is not None else self.mission.planner.time_limit_s)
