"""In-process closed loop of a whole team: one :class:`simlink.world.World` and one
:class:`onboard.flight.FlightCore` per vehicle, no processes, sockets or zenoh.

The cores are the very objects the agent processes run (observer, health,
phase machine, INDI, log), fed the same way as in lockstep SITL: at step k a
follower gets its neighbours' samples of step k − 1 (nothing at k = 0), the
timeline is scheduled in vehicle time before the first step exactly as
:meth:`groundstation.mission_control.MissionControl.schedule` does, and every
vehicle is told to land once the team has hovered at the target for the
mission's hover time. The run is written as a SITL run folder (ground truth,
summary, agent logs), so :func:`groundstation.metrics.compute_metrics` gives
the same figures for both and the cost of real processes can be measured
side by side (``benchmarks/e2e.py``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

import numpy as np

from ffcommon import trajfile
from ffcommon.mission import Mission
from ffcommon.reference import ReferenceSample
from groundstation.mission_control import FlightTimes
from groundstation.planfiles import PlanFiles
from groundstation.sitl import SitlLayout
from onboard.flight import FlightCore, default_failsafe
from onboard.phases import Phase
from simlink.world import World


@dataclass(frozen=True)
class TeamRun:
    """Outcome of one in-process team run."""

    times: FlightTimes
    """Vehicle times of the sequence (s), as the GCS would have recorded them."""
    sim_seconds: float
    """Simulated time flown (s)."""
    wall_seconds: float
    """Wall time of the closed loop, set-up excluded (s)."""
    steps: int
    """Control periods stepped."""
    core_seconds: float
    """Wall time spent inside the agents' :meth:`FlightCore.step` calls (s)."""
    world_seconds: float
    """Wall time spent inside :meth:`World.step` (s)."""

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf


def run_team(mission: Mission, plan: PlanFiles, layout: SitlLayout | None = None, *,
             takeoff_time_s: float = 1.0, controller: str = "indi", land_timeout_s: float = 60.0) -> TeamRun:
    """Fly ``mission`` with ``plan`` in one process; optionally write a run folder to ``layout``.

    Parameters
    ----------
    mission
        The mission (team, graph, vehicle, disturbances, sensors, seed).
    plan
        The encoded plan (as uploaded to the agents).
    layout
        Where to write ``groundtruth/``, ``agents/`` (None: write nothing).
    takeoff_time_s
        Vehicle time of the scheduled take-off (s).
    controller
        ``"indi"`` or ``"smc"``.
    land_timeout_s
        Simulated time allowed for the landing after the hover at the target (s).

    Returns
    -------
    TeamRun
    """
    ids = mission.team.ids
    leader = mission.team.leader
    world = World(mission)
    cores = {v: FlightCore(mission, v, default_failsafe(mission), controller) for v in ids}
    m = mission
    t_f = takeoff_time_s + m.takeoff.climb_time_s + m.takeoff.settle_time_s
    t_m = t_f + plan.formation_duration_s()
    duration = plan.mission_duration_s()
    for v, core in cores.items():
        ph = core.phases
        ph.stage(trajfile.decode(plan.formation[v], expected_vehicle_id=v))
        if v == leader:
            ph.stage(trajfile.decode(plan.mission[v], expected_vehicle_id=v))
        _accepted(ph.schedule_takeoff(0.0, takeoff_time_s, m.takeoff.altitude_m), v)
        _accepted(ph.start("formation", t_f, 0.0), v)
        _accepted(ph.start("mission", t_m, 0.0, 0.0 if v == leader else duration), v)
    times = FlightTimes(formation_start_s=t_f, mission_start_s=t_m, mission_end_s=t_m + duration)
    hover_s = m.mission_phase.hover_time_s if m.mission_phase is not None else 0.0
    period = world.control_period_s
    followers = {v: cores[v].heard_ids for v in ids if v != leader}
    n_max = int(math.ceil((t_m + duration + hover_s + 120.0 + land_timeout_s) / period))
    n = len(ids)
    gt_t = np.zeros(n_max)
    gt_p = np.zeros((n_max, n, 3))
    state = world.state_array()
    previous: dict[int, ReferenceSample] = {}
    commands: dict[int, np.ndarray] = {}
    armed: dict[int, bool] = {}
    land_at = math.inf
    core_s = world_s = 0.0
    perf = time.perf_counter
    k = 0
    wall0 = perf()
    while k < n_max:
        now = world.time_s
        gt_t[k] = now
        gt_p[k] = state[:, 0:3]
        current: dict[int, ReferenceSample] = {}
        c0 = perf()
        for v, core in cores.items():
            meas = world.sensors(v)
            heard = followers.get(v)
            neighbours = None
            if heard is not None:
                neighbours = {j: previous[j] for j in heard if j in previous}
                for j, s in neighbours.items():
                    core.health.heard(j, s.time_s)
            out = core.step(meas, neighbours, True)
            if out.sample is not None:
                current[v] = out.sample
            commands[v] = out.u
            armed[v] = out.armed
        w0 = perf()
        world.step(commands, armed)
        w1 = perf()
        core_s += w0 - c0
        world_s += w1 - w0
        previous = current
        k += 1
        phases = [c.phases.phase for c in cores.values()]
        if math.isnan(times.at_target_s) and all(p == Phase.HOVER_TARGET for p in phases):
            times.at_target_s = world.time_s
            land_at = world.time_s + hover_s
        if world.time_s >= land_at - 1e-9:
            for core in cores.values():
                core.phases.land(world.time_s, "commanded")
            land_at = math.inf
        if not math.isnan(times.at_target_s) and all(p == Phase.IDLE for p in phases):
            times.landed_s = world.time_s
            break
    wall = perf() - wall0
    if layout is not None:
        _write(layout, mission, world, cores, gt_t[:k], gt_p[:k])
    return TeamRun(times, k * period, wall, k, core_s, world_s)


def _accepted(result, vehicle_id: int) -> None:
    if not result.accepted:
        raise RuntimeError(f"vehicle {vehicle_id} refused the scheduled timeline: {result.reason}")


def _write(layout: SitlLayout, mission: Mission, world: World, cores: dict[int, FlightCore],
           t: np.ndarray, p: np.ndarray) -> None:
    """The run folder files :func:`groundstation.metrics.load_run` reads."""
    gt = layout.groundtruth_dir
    gt.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(gt / "groundtruth.npz", time_s=t, vehicle_ids=np.array(world.vehicle_ids),
                        position_ned=p)
    obstacle, separation = world.min_clearances()
    summary = {"mission": mission.name, "samples": int(len(t)), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
               "collision_count": len(world.collisions), "lost_vehicles": [],
               "min_obstacle_clearance_m": obstacle if math.isfinite(obstacle) else None,
               "min_vehicle_separation_m": separation if math.isfinite(separation) else None}
    (gt / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    for v, core in cores.items():
        core.log.save(layout.agents_dir / f"agent_{v}.npz")
