"""Take-off from the ground in closed loop (the agent's FlightCore on the simulator's World), both controllers.

The SMC used to diverge here: its dynamic extension started from the idle
thrust measured on the ground, the thrust integrator wound up against the
ground (the rotors' spin-up reads as jerk while the vehicle cannot move), the
vehicle shot up at lift-off, the thrust fell to its minimum and the residual
horizontal thrust tipped it over (z reached −23 m, then it crashed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from onboard.flight import FlightCore, default_failsafe
from onboard.phases import Phase
from simlink.world import World

ROOT = Path(__file__).resolve().parents[2]
TAKEOFF_AT_S = 1.0


@pytest.mark.parametrize("controller", ["indi", "smc"])
def test_takeoff_from_the_ground_climbs_to_altitude_and_holds(controller: str) -> None:
    mission = load_mission(ROOT / "missions" / "case_study.toml")
    v = mission.team.leader
    world = World(mission, (v,), seed=mission.sim.seed)
    core = FlightCore(mission, v, default_failsafe(mission), controller)
    assert core.phases.schedule_takeoff(0.0, TAKEOFF_AT_S, mission.takeoff.altitude_m).accepted
    start = world.state_array()[0, 0:3]
    target = np.array([start[0], start[1], -mission.takeoff.altitude_m])
    hold_from = TAKEOFF_AT_S + mission.takeoff.climb_time_s + mission.takeoff.settle_time_s
    end = hold_from + 3.0
    worst_climb = worst_hold = 0.0
    while world.time_s < end:
        out = core.step(world.sensors(v), None, True)
        world.step({v: out.u}, {v: out.armed})
        p = world.state_array()[0, 0:3]
        if world.time_s < hold_from:
            worst_climb = max(worst_climb, float(-p[2]))  # never far above the take-off altitude
        else:
            worst_hold = max(worst_hold, float(np.linalg.norm(p - target)))
    assert core.phases.phase == Phase.HOVER
    assert worst_climb < mission.takeoff.altitude_m + 0.3, worst_climb
    assert worst_hold < 0.1, worst_hold
    assert len(world.collisions) == 0, world.collisions
