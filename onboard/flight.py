"""The per-period flight logic of one vehicle, without I/O.

Observer → health → phases and failsafes → flatness + INDI → log. The agent
process (:class:`onboard.agent.Agent`) wraps it with its sockets (sensors,
GCS link, zenoh); the in-process team harness (:mod:`benchmarks.inprocess_team`)
drives the very same object with neighbour samples handed over in memory, so
both run identical control logic and their cost can be compared.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffcommon.actuators import normalised_command
from ffcommon.measurement import Measurement
from ffcommon.mission import Mission
from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.reference import ReferenceSample
from onboard.controllers import make_controller
from onboard.health import HealthMonitor, HealthStatus
from onboard.indi import IndiController
from onboard.observer import LeaderObserver
from onboard.observer import warm_up as observer_warm_up
from onboard.phases import Drive, FailsafeSettings, PhaseMachine
from onboard.phases import warm_up as phases_warm_up
from onboard.smc import SmcController


class AgentLog:
    """Per-period record of the agent (for metrics and reports).

    Each period appends the raw float64 bytes of its rows to lists (cheaper than writing into preallocated
    arrays); :meth:`arrays` assembles them. ``capacity`` is kept for compatibility and is a hint only.
    """

    def __init__(self, capacity: int = 4096) -> None:
        self._t: list[float] = []
        self._phase: list[int] = []
        self._ref: list[bytes] = []
        self._est: list[bytes] = []
        self._pos: list[bytes] = []
        self._converged: list[bool] = []
        self._nan_row = np.full(18, np.nan).tobytes()

    def __len__(self) -> int:
        return len(self._t)

    def record(self, t: float, phase: int, ref: ReferenceSample | None, est: ReferenceSample | None,
               position: np.ndarray, converged: bool) -> None:
        """Append one period."""
        self._t.append(float(t))
        self._phase.append(int(phase))
        # ReferenceSample.to_vector's numbers: position rows 0..4, then yaw 0..2
        self._ref.append(self._nan_row if ref is None else (np.asarray(ref.position, dtype=float).tobytes()
                                                             + np.asarray(ref.yaw, dtype=float).tobytes()))
        self._est.append(self._nan_row if est is None else (np.asarray(est.position, dtype=float).tobytes()
                                                             + np.asarray(est.yaw, dtype=float).tobytes()))
        self._pos.append(np.asarray(position, dtype=float).tobytes())
        self._converged.append(bool(converged))

    def arrays(self) -> dict[str, np.ndarray]:
        """``time_s``, ``phase``, ``reference`` (n, 18), ``estimate`` (n, 18), ``position_ned``, ``converged``."""
        def rows(chunks: list[bytes], width: int) -> np.ndarray:
            return np.frombuffer(b"".join(chunks), dtype=np.float64).reshape(len(chunks), width).copy()

        return {"time_s": np.array(self._t, dtype=float), "phase": np.array(self._phase, dtype=np.int8),
                "reference": rows(self._ref, 18), "estimate": rows(self._est, 18),
                "position_ned": rows(self._pos, 3), "converged": np.array(self._converged, dtype=bool)}

    def save(self, path: Path) -> None:
        """Write :meth:`arrays` to ``path`` (``.npz``, compressed)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **self.arrays())


@dataclass(frozen=True)
class StepOutput:
    """What one control period produced (the I/O wrapper sends it)."""

    u: np.ndarray
    """Normalised rotor commands in [0, 1], shape (4,)."""
    armed: bool
    """Whether the rotors are armed."""
    sample: ReferenceSample | None
    """The sample to publish to the neighbours (leader: its reference; follower: its estimate), or None."""
    converged: bool
    """This vehicle's observer-health verdict (always True for the leader)."""
    events: tuple[str, ...]
    """Phase-machine messages of this period (for STATUSTEXT)."""


def default_failsafe(mission: Mission) -> FailsafeSettings:
    """An agent's failsafe settings before any parameter is set: the geofence is the planner's
    workspace grown by 2 m (never the ground)."""
    fence_max = mission.planner.workspace_max_m + 2.0
    fence_max[2] = 1.0  # the ground is never a breach
    return FailsafeSettings(geofence_min_m=tuple(mission.planner.workspace_min_m - 2.0),
                            geofence_max_m=tuple(fence_max))


class FlightCore:
    """Observer, health, phase machine, controller and log of one vehicle.

    Parameters
    ----------
    mission
        The mission.
    vehicle_id
        This vehicle's system id.
    failsafe
        Initial failsafe settings (the agent replaces ``phases.failsafe`` as parameters change).
    controller
        ``"indi"`` or ``"smc"``.
    """

    def __init__(self, mission: Mission, vehicle_id: int, failsafe: FailsafeSettings,
                 controller: str = "indi") -> None:
        self.mission = mission
        self.vehicle_id = vehicle_id
        self._controller_kind = controller
        member = mission.team.member(vehicle_id)
        self.is_leader = vehicle_id == mission.team.leader
        offset = np.concatenate((member.formation_offset_m, [member.formation_offset_yaw_rad]))
        self.phases = PhaseMachine(vehicle_id, self.is_leader, offset, mission.takeoff.climb_time_s, failsafe)
        self.controller: IndiController | SmcController = make_controller(mission, controller)
        self._warm_up()
        self.heard_ids = mission.graph.neighbours_heard_by(vehicle_id)
        self.observer: LeaderObserver | None = None
        self.health = HealthMonitor(mission.observer, self.heard_ids, self.is_leader, 0.0)
        self.health_status = HealthStatus(0.0, True, "leader" if self.is_leader else "starting", (), 0.0, math.inf)
        self.log = AgentLog()
        self._last_ff: ReferenceSample | None = None

    def _warm_up(self) -> None:
        """Run the controller once on a synthetic hover so its compiled kernels are ready.

        Compiling mid-flight would stall the first control period by seconds and,
        in lockstep, get the vehicle declared lost. The controller is rebuilt after;
        the observer's, the phase machine's and the trajectory evaluation's kernels are loaded too.
        """
        v = self.mission.vehicle
        hover = Measurement(time_s=0.0, accel_frd=np.array([0.0, 0.0, -9.80665]), gyro_frd=np.zeros(3),
                            position_ned=np.array([0.0, 0.0, -1.0]), velocity_ned=np.zeros(3),
                            quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
                            rotor_speeds_rad_s=np.full(4, v.hover_rotor_speed_rad_s))
        self.controller.reset(hover)
        self.controller.update(hover, ReferenceSample.hover(0.0, hover.position_ned))
        self.controller = make_controller(self.mission, self._controller_kind)
        observer_warm_up()
        phases_warm_up()
        PiecewisePolynomial(0.0, np.ones(1), np.zeros((1, 4, 2)), "monomial").evaluate(0.5, 4)

    def _controlled(self, meas: Measurement, ref: ReferenceSample, now: float) -> np.ndarray:
        """The controller's rotor commands; a fault in it is a failsafe, never an exception out of the period.

        A fault is any exception from the update, or commands that are not finite. The first try after one
        restarts the filters on this measurement and updates again (reported); if that fails too, this period
        gets hover thrust and the phase machine lands the vehicle where it is (:meth:`PhaseMachine.fault`).
        The measurement itself is checked on the wire (finite, in range: ``ffcommon.hilwire.SensorLimits``),
        so no known input reaches this; the one cause seen before, a ZeroDivisionError of the motor inversion
        at stopped rotors, is fixed in ``onboard.indi``.
        """
        try:
            u = self.controller.update(meas, ref)
            if math.isfinite(sum(u.tolist())):  # NaN or inf in any of the four (a quarter of np.isfinite's cost)
                return u
            problem = "commands not finite"
        except Exception as exc:  # noqa: BLE001 — whatever the kernel raises, the vehicle must stay controlled
            problem = type(exc).__name__
        self.phases.events.append(f"controller restarted at t = {now:.3f} s ({problem})")
        try:
            self.controller.reset(meas)
            u = self.controller.update(meas, ref)
            if math.isfinite(sum(u.tolist())):
                return u
            problem = "commands not finite"
        except Exception as exc:  # noqa: BLE001
            problem = type(exc).__name__
        self.phases.fault(now, f"controller failed at t = {now:.3f} s ({problem}), hover thrust")
        return normalised_command(np.full(4, self.mission.vehicle.hover_rotor_speed_rad_s), self.mission.vehicle)

    def step(self, meas: Measurement, neighbours: Mapping[int, ReferenceSample] | None,
             gcs_alive: bool) -> StepOutput:
        """One control period.

        Parameters
        ----------
        meas
            This period's measurement (its ``time_s`` is the vehicle time).
        neighbours
            The neighbours' samples of the previous period (followers in a team),
            or None when there is no consensus (leader, single vehicle).
        gcs_alive
            Whether the GCS link is within its loss time-out.

        Returns
        -------
        StepOutput
        """
        now = meas.time_s
        est: ReferenceSample | None = None
        if neighbours is not None:
            if self.observer is None:
                self.observer = LeaderObserver(self.mission.observer, ReferenceSample.hover(now, meas.position_ned),
                                               {j: 1.0 for j in self.heard_ids})
            est = self.observer.step(now, neighbours)
            self.health_status = self.health.assess(now, est, neighbours)
            self._last_ff = self.observer.feedforward()
        phases = self.phases
        was_flying = phases.drive() == Drive.FLY
        phases.tick(now, meas.position_ned, gcs_alive=gcs_alive, observer_ok=self.health_status.converged,
                    measured_quaternion=meas.quaternion)
        events: tuple[str, ...] = ()
        if phases.events:
            events = tuple(phases.events)
            phases.events.clear()
        ref = phases.reference(now, self._last_ff)
        drive = phases.drive()
        if drive == Drive.FLY and ref is not None:
            if not was_flying:
                # the climb begins: the filters start from this period's measurement (they run only while
                # flying, so a reset at arming would leave them stale by the idle time). Stopped-rotor readings
                # (0, the sensor clips there) are no hazard: the motor inversion starts Newton at ω_min or
                # above, whose Jacobian is regular (onboard.indi.invert_motor_model)
                self.controller.reset(meas)
            u = self._controlled(meas, ref, now)
        else:
            u = np.zeros(4)
        if self.is_leader:
            sample = ref if ref is not None else ReferenceSample.hover(now, meas.position_ned)
        else:
            sample = est
        converged = self.health_status.converged
        self.log.record(now, int(phases.phase), ref, est, meas.position_ned, converged)
        return StepOutput(u, drive != Drive.OFF, sample, converged, events)
