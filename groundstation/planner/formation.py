"""Formation phase: every vehicle from its hover point to its place around the leader's formation point."""

from __future__ import annotations

import numpy as np

from ffcommon.mission import Mission
from groundstation.planner.checks import (check_points_clear, check_points_in_workspace, check_separated,
                                          check_thrust_time, grow_obstacles, unwrap_yaw)
from groundstation.planner.driver import solve_problem
from groundstation.planner.model import PlanningProblem, VehicleTask
from groundstation.planner.plan import Plan


def formation_problem(mission: Mission) -> PlanningProblem:
    """The formation-phase problem of ``mission`` (paper §IV: J = Σ w_i J_i, leader weight from the mission).

    Each vehicle starts at rest at its hover point (initial position at the
    take-off altitude) and ends at rest at ``leader_position_m +
    formation_offset_m`` after ``formation_phase.duration_s``; yaw goes from
    the initial heading to the leader's yaw plus the yaw offset.

    Raises
    ------
    PlanInfeasibleError
        (typed subclasses) when a fixed point is inside an obstacle, two fixed
        points are too close, or the time is too short for the thrust.
    """
    if mission.formation is None:
        raise ValueError(f"{mission.path}: the mission has no formation_phase")
    fp = mission.formation
    pl = mission.planner
    m = fp.intervals
    durations = np.full(m, fp.duration_s / m)
    tasks = []
    starts = []
    ends = []
    for member in mission.team.members:
        start = np.array([member.initial_position_m[0], member.initial_position_m[1], -mission.takeoff.altitude_m])
        end = fp.leader_position_m + member.formation_offset_m
        pos = np.full((m + 1, 3), np.nan)
        pos[0], pos[-1] = start, end
        yaw = np.full(m + 1, np.nan)
        yaw[0] = member.initial_yaw_rad
        yaw[-1] = fp.leader_yaw_rad + member.formation_offset_yaw_rad
        weight = pl.leader_weight if member.id == mission.team.leader else 1.0
        tasks.append(VehicleTask(member.id, weight, pos, unwrap_yaw(yaw)))
        starts.append(start)
        ends.append(end)
    box = mission.vehicle.body_box
    problem = PlanningProblem(
        phase="formation", durations_s=durations, order=pl.order, pieces_per_segment=pl.samples_per_interval,
        tasks=tuple(tasks), obstacles=grow_obstacles(mission.obstacles, box, pl.obstacle_margin_m),
        box=box, margin_m=pl.obstacle_margin_m, separation_m=pl.vehicle_separation_m.copy(),
        workspace_min_m=pl.workspace_min_m.copy(), workspace_max_m=pl.workspace_max_m.copy(),
        position_weight=pl.position_weight, yaw_weight=pl.yaw_weight, vehicle=mission.vehicle)
    ids = [t.vehicle_id for t in tasks]
    points = [(f"vehicle {i} hover point (start)", s) for i, s in zip(ids, starts)]
    points += [(f"vehicle {i} formation point (end)", e) for i, e in zip(ids, ends)]
    check_points_in_workspace(problem, points)
    check_points_clear(problem, points)
    check_separated("hover points at the formation-phase start", ids, np.array(starts), problem.separation_m)
    check_separated("formation points (formation offsets)", ids, np.array(ends), problem.separation_m)
    check_thrust_time(problem)
    return problem


class FormationPhasePlanner:
    """Plans the formation phase of a mission.

    Parameters
    ----------
    mission
        A validated mission with a ``formation_phase``.
    """

    def __init__(self, mission: Mission) -> None:
        self.mission = mission

    def plan(self, mode: str | None = None, solver: str | None = None, time_limit_s: float | None = None) -> Plan:
        """Build and solve; the returned plan's certificate has passed.

        Parameters
        ----------
        mode
            ``"fast"`` or ``"exact"``; default from ``[planner] mode``.
        solver
            MIQP solver for exact mode, as cvxpy names it; default ``[planner] solver``.
        time_limit_s
            Default ``[planner] time_limit_s``.

        Raises
        ------
        PlannerError
            A typed reason when no safe plan is returned.
        """
        return solve_problem(lambda: formation_problem(self.mission), mode or self.mission.planner.mode,
                             solver or self.mission.planner.solver,
                             time_limit_s if time_limit_s is not None else self.mission.planner.time_limit_s)
