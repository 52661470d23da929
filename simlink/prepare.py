"""Compile the simulator's kernels ahead of a run (``simlink --prepare-only``).

A run on a cold kernel cache compiles its numba kernels during its first
periods, while the agents wait for sensor frames. ``gcs run`` prepares the
simulator and the agents once, in one process each, before it starts the
team, so every process of the run loads its kernels from the cache
(:mod:`ffcommon.kernelcache`).
"""

from __future__ import annotations

import numpy as np

from ffcommon.actuators import normalised_command
from ffcommon.hilwire import SensorFrameEncoder
from ffcommon.mission import Mission
from simlink.hilpack import ActuatorDatagramDecoder, SensorBatchEncoder
from simlink.world import World

PREPARE_STEPS = 3
"""Periods the world is stepped (each kernel compiles at its first call)."""


def prepare(mission: Mission) -> None:
    """Run every kernel of a simulator run once, without sockets: world steps (lockstep and real-time
    paths), the sensor batch encoder, the actuator decoder and the monitor encoder.

    Parameters
    ----------
    mission
        The mission whose team and vehicle the run simulates.
    """
    world = World(mission)
    ids = world.vehicle_ids
    u = normalised_command(np.full(4, mission.vehicle.hover_rotor_speed_rad_s), mission.vehicle)
    commands = np.tile(u, (len(ids), 1))
    armed = np.ones(len(ids), dtype=bool)
    batch = SensorBatchEncoder(ids)
    for k in range(PREPARE_STEPS):
        batch.encode(k, world.measurement_array(), world.armed_array(), heartbeat=k == 0, state_quaternion=k == 0)
        world.step_arrays(commands, armed)
    world.step({v: tuple(u) for v in ids}, {v: True for v in ids})
    world.min_clearances()
    ActuatorDatagramDecoder()
    monitor = SensorFrameEncoder(ids[0])
    monitor.heartbeat(True)
    monitor.state_quaternion(0, world.sensors(ids[0]))
