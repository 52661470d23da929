"""Pre-solve checks that turn hopeless problems into clear, typed reasons (pure math)."""

from __future__ import annotations

import numpy as np

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.minkowski import Box, point_intrusion
from ffcommon.mission import Obstacle
from groundstation.planner.errors import (FormationSeparationError, PlanInfeasibleError, ThrustLimitError,
                                          WaypointInObstacleError)
from groundstation.planner.model import ObstacleSpec, PlanningProblem
from ffcommon.wording import num, vec


def unwrap_yaw(values: np.ndarray) -> np.ndarray:
    """Yaw targets made continuous (each within ±π of the previous), so a turn never takes the long way round."""
    out = np.array(values, dtype=float)
    last = np.nan
    for i, v in enumerate(out):
        if np.isnan(v):
            continue
        if not np.isnan(last):
            out[i] = last + (v - last + np.pi) % (2.0 * np.pi) - np.pi
        last = out[i]
    return out


def grow_obstacles(obstacles: tuple[Obstacle, ...], box: Box, margin_m: float) -> tuple[ObstacleSpec, ...]:
    """Each obstacle grown exactly by the checked box (Minkowski sum with bevels), then by the margin per facet.

    Parameters
    ----------
    obstacles
        The mission's convex obstacles.
    box
        Space the checked body occupies around the planned point.
    margin_m
        Safety distance kept beyond every facet of the box-grown obstacle (m).
    """
    out = []
    for o in obstacles:
        c = o.configuration(box)
        out.append(ObstacleSpec(o.name, c.normals, c.offsets_m, c.offsets_m + margin_m, c.n_faces))
    return tuple(out)


def check_points_clear(problem: PlanningProblem, points: list[tuple[str, np.ndarray]]) -> None:
    """Raise :class:`WaypointInObstacleError` for the first fixed point inside a grown obstacle.

    The rule is :func:`ffcommon.minkowski.point_intrusion`, the one the mission loader applies too. The
    error names the shortest way out: the nearest facet of the grown obstacle and how far beyond it the
    point must move.
    """
    for where, p in points:
        for obs in problem.obstacles:
            hit = point_intrusion(obs.normals, obs.grown_offsets_m, p)
            if hit is not None:
                raise WaypointInObstacleError(where, obs.name, tuple(float(x) for x in p), problem.phase, problem.box,
                                              problem.margin_m, hit.move_m, tuple(float(x) for x in hit.direction))


def check_points_in_workspace(problem: PlanningProblem, points: list[tuple[str, np.ndarray]]) -> None:
    """Raise :class:`PlanInfeasibleError` when a fixed point lies outside the allowed workspace (names the bound)."""
    lo, hi = problem.workspace_min_m, problem.workspace_max_m
    for where, p in points:
        over = np.concatenate([lo - p, p - hi])
        k = int(np.argmax(over))
        if over[k] > 0.0:
            a, side = k % 3, ("min" if k < 3 else "max")
            bound = (lo if k < 3 else hi)[a]
            shrunk = (" (the mission workspace shrunk by the formation offsets, so every follower stays inside)"
                      if problem.phase == "mission" else "")
            raise PlanInfeasibleError(f"{where} at {vec(p)} is {num(over[k])} m beyond the workspace's "
                                      f"{'xyz'[a]} {side} {num(bound)} m{shrunk}",
                                      f"move it inside or widen planner.workspace_{side}_m")


def check_separated(where: str, ids: list[int], points: np.ndarray, separation_m: np.ndarray) -> None:
    """Raise :class:`FormationSeparationError` when two fixed points are closer than the separation on every axis."""
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            d = np.abs(points[a] - points[b])
            if np.all(d < separation_m + 1e-9):
                raise FormationSeparationError(where, ids[a], ids[b], tuple(float(x) for x in d),
                                               tuple(float(x) for x in separation_m))


def check_thrust_time(problem: PlanningProblem) -> None:
    """A necessary condition: rest-to-rest over distance D in time T needs a peak acceleration of at least 4D/T².

    Raises
    ------
    ThrustLimitError
        When even that bound exceeds what the thrust can give (``T_max/m + g``).
    """
    veh = problem.vehicle
    a_max = veh.max_total_thrust_n / veh.mass_kg + GRAVITY_M_S2
    breaks = np.concatenate([[0.0], np.cumsum(problem.durations_s)])
    for task in problem.tasks:
        fixed = [i for i in range(len(breaks)) if not np.any(np.isnan(task.positions_m[i]))]
        for i, j in zip(fixed[:-1], fixed[1:]):
            dist = float(np.linalg.norm(task.positions_m[j] - task.positions_m[i]))
            dt = breaks[j] - breaks[i]
            rest = (i == 0 and task.rest_start) and (j == len(breaks) - 1 and task.rest_end)
            if not rest:
                continue  # intermediate waypoints leave the velocity free: no simple bound
            need = 4.0 * dist / dt ** 2
            if need > a_max:
                raise ThrustLimitError(task.vehicle_id, "thrust", veh.mass_kg * need, veh.max_total_thrust_n, breaks[i],
                                       f"{num(dist)} m rest to rest in {num(dt)} s needs at least {num(need, 1)} m/s^2",
                                       f"give the phase at least {num(np.sqrt(4.0 * dist / a_max), 1)} s")
