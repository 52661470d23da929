"""A stand-in vehicle for the GCS server's standalone runner: the real phase machine, perfect tracking.

The position is the reference the :class:`onboard.phases.PhaseMachine`
asks for (no dynamics, no controller), the attitude is level at the
reference yaw, and vehicle time is wall time since start. Enough for a
ground station (MAVSDK, MAVProxy, ``gcs``) to arm, take off, upload, start
phases and land against a real process; the flying agent replaces it with
its own :class:`onboard.gcs_server.AgentPort`.
"""

from __future__ import annotations

import math

import time
from collections.abc import Callable

import numpy as np

from ffcommon.mission import Mission
from ffcommon.trajfile import TrajectoryFile
from onboard.gcs_server import VehicleState
from onboard.phases import CommandResult, PhaseMachine


class KinematicAgent:
    """PhaseMachine + perfect tracking, implementing :class:`onboard.gcs_server.AgentPort`.

    Parameters
    ----------
    mission
        The mission (take-off climb time, formation offsets, leader).
    vehicle_id
        This vehicle's id.
    clock
        Monotonic clock (s); vehicle time is ``clock() - clock()@start``.
    """

    def __init__(self, mission: Mission, vehicle_id: int, clock: Callable[[], float] = time.monotonic) -> None:
        member = mission.team.member(vehicle_id)
        offset = np.concatenate((member.formation_offset_m, [member.formation_offset_yaw_rad]))
        self.machine = PhaseMachine(vehicle_id, vehicle_id == mission.team.leader, offset, mission.takeoff.climb_time_s)
        self._clock = clock
        self._t0 = clock()
        self._position = np.array(member.initial_position_m, dtype=float)
        self._velocity = np.zeros(3)
        self._yaw = float(member.initial_yaw_rad)
        self._default_altitude_m = mission.takeoff.altitude_m

    def now(self) -> float:
        """Vehicle time (s)."""
        return self._clock() - self._t0

    def tick(self, *, gcs_alive: bool = True, observer_ok: bool = True) -> None:
        """Advance the phase machine and move the vehicle onto its reference."""
        now = self.now()
        self.machine.tick(now, self._position, gcs_alive=gcs_alive, observer_ok=observer_ok)
        ref = self.machine.reference(now)
        if ref is not None:
            self._position = np.array(ref.position[0], dtype=float)
            self._velocity = np.array(ref.position[1], dtype=float)
            self._yaw = float(ref.yaw[0])
        else:
            self._velocity = np.zeros(3)

    def drain_events(self) -> list[str]:
        """Phase-machine messages since the last call."""
        out = list(self.machine.events)
        self.machine.events.clear()
        return out

    # -- AgentPort ---------------------------------------------------------------
    def vehicle_state(self) -> VehicleState:
        """Current state."""
        half = 0.5 * self._yaw
        return VehicleState(time_s=self.now(), position_m=self._position.copy(), velocity_m_s=self._velocity.copy(),
                            quaternion=np.array([np.cos(half), 0.0, 0.0, np.sin(half)]),
                            angular_velocity_rad_s=np.zeros(3), phase=self.machine.phase,
                            failsafe=bool(self.machine.failsafe_reason))

    def arm(self) -> CommandResult:
        """Arm."""
        return self.machine.arm(self.now())

    def disarm(self, force: bool) -> CommandResult:
        """Disarm."""
        return self.machine.disarm(self.now(), force)

    def takeoff(self, altitude_m: float) -> CommandResult:
        """Take off from where the vehicle stands."""
        return self.machine.takeoff(self.now(), self._position, self._yaw, altitude_m)

    def land(self) -> CommandResult:
        """Land."""
        return self.machine.land(self.now())

    def hold(self) -> CommandResult:
        """Hold."""
        return self.machine.hold(self.now())

    def stage(self, traj: TrajectoryFile) -> CommandResult:
        """Stage a checked file."""
        return self.machine.stage(traj)

    def start(self, phase: str, start_time_s: float, follower_duration_s: float) -> CommandResult:
        """Schedule a phase."""
        return self.machine.start(phase, start_time_s, self.now(), follower_duration_s)

    def schedule_takeoff(self, start_time_s: float, altitude_m: float) -> CommandResult:
        """Arm and take off at a vehicle time."""
        if not math.isfinite(altitude_m) or altitude_m <= 0.0:
            altitude_m = self._default_altitude_m
        return self.machine.schedule_takeoff(self.now(), start_time_s, altitude_m)
