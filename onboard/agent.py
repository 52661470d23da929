"""The on-board agent of one vehicle: the product's main loop.

Per control period, driven by the flight hardware's sensor frames (in SITL
the simulator's ``HIL_SENSOR`` clock is the only clock)::

    read sensors → GCS link → neighbours (zenoh) → observer → phases and
    failsafes → flatness + INDI → write motors → publish own sample → log

Lockstep determinism: every agent publishes its sample of step k before it
answers the simulator, and the simulator sends step k + 1 only when every
agent answered; so when a follower handles step k + 1 its neighbours' step-k
samples are already on the wire, and it waits for them (briefly: a
neighbour that missed its deadline is not waited for again until it is
heard from) before stepping its observer. Runs are then reproducible.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffcommon import hilwire
from ffcommon.credentials import load_agent_credentials
from ffcommon.measurement import Measurement
from ffcommon.mission import Mission
from ffcommon.quaternion import to_euler_zyx
from ffcommon.reference import ReferenceSample
from ffcommon.trajfile import TrajectoryFile
from onboard.errors import AgentError
from onboard.flight import AgentLog, FlightCore, default_failsafe
from onboard.gcs_server import GcsServer, ServerConfig, VehicleState
from onboard.health import HealthMonitor, HealthStatus
from onboard.indi import IndiController
from onboard.observer import LeaderObserver
from onboard.params import standard_parameters
from onboard.phases import CommandResult, FailsafeAction, FailsafeSettings, Phase, PhaseMachine
from onboard.plan_check import plan_limits
from onboard.smc import SmcController
from onboard.signing import agent_link_signing
from onboard.zenoh_transport import ConsensusTransport

CONSENSUS_READY_TIMEOUT_S = 20.0
"""Longest wall time an agent waits, before the simulator starts, to hear each of its neighbours once."""
HELLO_SEQUENCE = 0
"""Consensus sequence number of the samples an agent publishes before the simulator starts; step k is k + 1."""
HELLO_TIME_S = -0.5
"""Timestamp of those hello samples: before any real one, so they are never flown."""


@dataclass(frozen=True)
class AgentOptions:
    """How one agent process is wired."""

    sim_host: str
    """Host of the simulator's HIL endpoint."""
    sim_port: int
    """UDP port of the simulator's HIL endpoint for this vehicle."""
    gcs_host: str
    """Address the GCS server binds."""
    gcs_port: int
    """UDP port of the GCS server."""
    signing: bool
    """Whether the GCS link is signed."""
    staging_dir: Path
    """FTP staging folder."""
    log_dir: Path | None
    """Where to write ``agent_<id>.npz`` at exit (None: no log)."""
    controller: str
    """``"indi"`` or ``"smc"``."""
    zenoh: bool
    """Whether to join the consensus over zenoh (off only for single-vehicle runs)."""
    zenoh_auth: str
    """``"mtls"`` or ``"usrpwd"``."""
    startup_timeout_s: float
    """Wall time to wait for the simulator's first sensor frame (s)."""
    sim_timeout_s: float
    """Wall time without sensor frames after which the simulator link is lost (s)."""


def prepare_flight_code(mission: Mission, vehicle_id: int, controller: str,
                        ) -> tuple[FlightCore, hilwire.SensorFrameDecoder, hilwire.ActuatorEncoder]:
    """Build one vehicle's flight core and HIL codec, compiling their kernels or loading them from the cache.

    Parameters
    ----------
    mission
        The mission.
    vehicle_id
        The vehicle's system id.
    controller
        ``"indi"`` or ``"smc"``.

    Returns
    -------
    tuple
        The flight core (initial failsafe settings), the sensor-frame decoder and the actuator encoder.
    """
    return (FlightCore(mission, vehicle_id, default_failsafe(mission), controller), hilwire.SensorFrameDecoder(),
            hilwire.ActuatorEncoder(vehicle_id))


class Agent:
    """One vehicle's agent; implements the GCS server's ``AgentPort``.

    Parameters
    ----------
    mission
        The mission.
    vehicle_id
        This vehicle's system id.
    options
        Process wiring.
    """

    def __init__(self, mission: Mission, vehicle_id: int, options: AgentOptions) -> None:
        self.mission = mission
        self.vehicle_id = vehicle_id
        self.options = options
        self.is_leader = vehicle_id == mission.team.leader
        self.period_s = mission.sim.control_period_s
        self.failsafe = default_failsafe(mission)
        self.core: FlightCore | None = None
        """The per-period flight logic (observer, phases, controller, log), shared with in-process harnesses;
        built by :meth:`prepare`."""
        self.params = standard_parameters(mission, vehicle_id, self.failsafe, options.controller)
        self._params_applied = -1
        """``params.version`` the failsafe settings were last derived from."""
        self.heard_ids = mission.graph.neighbours_heard_by(vehicle_id)
        self.meas: Measurement | None = None
        self.now = 0.0
        self.step_index = -1
        self._late: set[int] = set()
        self.stopping = False
        """Set (e.g. by a signal handler) to end :meth:`prepare` or :meth:`run`."""
        self.neighbour_timeouts = 0
        """Waits for a neighbour's previous-step sample that ran out (each one a loss of determinism)."""
        self.neighbour_wait_s = 0.5 * mission.sim.lost_timeout_s
        """Longest wall time a follower waits for a neighbour's previous-step sample; below the
        simulator's lost time-out, so a dead neighbour never gets this vehicle declared lost."""
        self._warned_not_ready = False
        self._decoder: hilwire.SensorFrameDecoder | None = None
        self._actuators: hilwire.ActuatorEncoder | None = None
        self.transport: ConsensusTransport | None = None
        self._hil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # On one host, stay on loopback; across hosts the simulator's address is not ours: any local one.
        self._hil.bind((options.sim_host if options.sim_host.startswith("127.") else "", 0))
        self._hil.setblocking(False)
        self._sim_addr = (options.sim_host, options.sim_port)
        # Connected: the kernel delivers only the simulator's datagrams, whoever else sends to this port.
        try:
            self._hil.connect(self._sim_addr)
        except OSError as exc:
            self._hil.close()
            raise AgentError(vehicle_id, f"simulator address {options.sim_host}:{options.sim_port}: "
                             f"{exc.strerror or exc}") from None
        self.frame_times = hilwire.FrameTimeGate(mission.sim.lost_timeout_s, mission.sim.lost_timeout_s)
        """Which sensor-frame times are flown: in lockstep a live vehicle's frames come one period apart, in real
        time they may skip, but a vehicle silent for ``lost_timeout_s`` is declared lost by the simulator: a
        frame further ahead than that is not this run's next one (docs/hil-wire.md)."""
        signing = agent_link_signing(mission, vehicle_id, enabled=options.signing)
        # The GCS link opens first: the vehicle answers (HEARTBEAT, MAV_STATE_BOOT) while prepare() runs.
        self.server = GcsServer(ServerConfig(vehicle_id=vehicle_id, port=options.gcs_port, host=options.gcs_host,
                                             staging_dir=options.staging_dir), self, self.params, signing)

    def prepare(self) -> float | None:
        """Build what flying needs: the compiled kernels and HIL codec in a thread while the GCS link is served,
        then the zenoh session.

        Compiling on a cold kernel cache takes tens of seconds; meanwhile the
        GCS server answers (HEARTBEAT with MAV_STATE_BOOT, parameters) and
        refuses flight commands as temporarily rejected.

        Returns
        -------
        float or None
            Wall seconds it took, or None when :attr:`stopping` was set first.

        Raises
        ------
        FormflightError
            What building failed with (e.g. missing zenoh credentials).
        """
        started = time.monotonic()
        outcome: list[tuple[FlightCore, hilwire.SensorFrameDecoder, hilwire.ActuatorEncoder] | BaseException] = []

        def build() -> None:
            try:
                outcome.append(prepare_flight_code(self.mission, self.vehicle_id, self.options.controller))
            except BaseException as exc:  # noqa: BLE001 — handed to the main thread, which raises it
                outcome.append(exc)

        worker = threading.Thread(target=build, name=f"agent-{self.vehicle_id}-prepare", daemon=True)
        worker.start()
        fd = self.server.fileno()
        while worker.is_alive():
            if self.stopping:
                return None
            select.select([fd], [], [], 0.05)
            self.server.poll()
        done = outcome[0]
        if isinstance(done, BaseException):
            raise done
        # zenoh here, in the main thread: a session opened by a worker left running after a stop is never closed
        self.transport = self._open_transport()
        self._decoder, self._actuators = done[1], done[2]
        self.core = done[0]  # last: the server reports STANDBY from now on
        took = time.monotonic() - started
        self.server.statustext(f"flight code ready in {took:.0f} s")
        return took

    def _open_transport(self) -> ConsensusTransport | None:
        """The zenoh session of the consensus (None without one)."""
        opts = self.options
        if not opts.zenoh or len(self.mission.team.members) <= 1:
            return None
        creds = (load_agent_credentials(self.mission.security.keystore, self.vehicle_id)
                 if opts.zenoh_auth == "mtls" else None)
        return ConsensusTransport(self.mission.name, self.mission.team, self.mission.graph, self.vehicle_id, creds,
                                  lambda: self.now, max_age_s=1.0, auth=opts.zenoh_auth,
                                  reliable=True).open()  # lockstep loses no step

    def _flight(self) -> FlightCore:
        if self.core is None:
            raise AgentError(self.vehicle_id, "the flight code is not prepared yet (Agent.prepare)")
        return self.core

    # -- the flight core's parts, by their old names ---------------------------------------------
    @property
    def phases(self) -> PhaseMachine:
        """The phase machine."""
        return self._flight().phases

    @property
    def controller(self) -> IndiController | SmcController:
        """The tracking controller (INDI or the SMC baseline)."""
        return self._flight().controller

    @property
    def observer(self) -> LeaderObserver | None:
        """The leader observer (followers, once the first period ran)."""
        return self._flight().observer

    @property
    def health(self) -> HealthMonitor:
        """The observer-health monitor."""
        return self._flight().health

    @property
    def health_status(self) -> HealthStatus:
        """The latest health verdict."""
        return self._flight().health_status

    @property
    def log(self) -> AgentLog:
        """The per-period log."""
        return self._flight().log

    # -- AgentPort -------------------------------------------------------------------------------
    def vehicle_state(self) -> VehicleState:
        """The latest measured state."""
        m = self.meas
        if m is None or self.core is None:
            z = np.zeros(3)
            return VehicleState(0.0, z, z, np.array([1.0, 0, 0, 0]), z, Phase.IDLE, False, booting=self.core is None)
        return VehicleState(m.time_s, m.position_ned, m.velocity_ned, m.quaternion, m.gyro_frd, self.phases.phase,
                            bool(self.phases.failsafe_reason))

    def arm(self) -> CommandResult:
        """Arm (the controller's filters start from the current measurement)."""
        if self.meas is None:
            return CommandResult(False, "no sensor data yet")
        result = self.phases.arm(self.now)
        if result.accepted:
            self.controller.reset(self.meas)
        return result

    def disarm(self, force: bool) -> CommandResult:
        """Disarm."""
        return self.phases.disarm(self.now, force)

    def takeoff(self, altitude_m: float) -> CommandResult:
        """Climb to ``altitude_m`` (m above ground)."""
        if self.meas is None:
            return CommandResult(False, "no sensor data yet")
        if not math.isfinite(altitude_m) or altitude_m <= 0.0:
            altitude_m = self.params.get("MIS_TAKEOFF_ALT")
        yaw = to_euler_zyx(self.meas.quaternion)[2]
        return self.phases.takeoff(self.now, self.meas.position_ned, yaw, altitude_m)

    def schedule_takeoff(self, start_time_s: float, altitude_m: float) -> CommandResult:
        """Arm and take off at vehicle time ``start_time_s`` (accepted before the simulator runs, too)."""
        if not math.isfinite(altitude_m) or altitude_m <= 0.0:
            altitude_m = self.params.get("MIS_TAKEOFF_ALT")
        return self.phases.schedule_takeoff(self.now, start_time_s, altitude_m)

    def land(self) -> CommandResult:
        """Land where the vehicle is."""
        return self.phases.land(self.now, "commanded")

    def hold(self) -> CommandResult:
        """Hold position."""
        return self.phases.hold(self.now, "commanded")

    def stage(self, traj: TrajectoryFile) -> CommandResult:
        """Keep a checked trajectory file: one of this mission, within the vehicle's limits, starting where
        the vehicle is (:meth:`onboard.phases.PhaseMachine.stage`)."""
        if traj.mission_name != self.mission.name:
            return CommandResult(False, f"file is for mission {traj.mission_name!r}, not {self.mission.name!r}")
        return self.phases.stage(traj, plan_limits(self.mission))

    def start(self, phase: str, start_time_s: float, follower_duration_s: float) -> CommandResult:
        """Schedule ``phase`` at vehicle time ``start_time_s``."""
        return self.phases.start(phase, start_time_s, self.now, follower_duration_s)

    # -- loop ------------------------------------------------------------------------------------
    def _apply_params(self) -> None:
        p = self.params
        if p.version == self._params_applied:
            return
        self._params_applied = p.version
        fs = FailsafeSettings(
            gcs_loss_timeout_s=p.get("FS_GCS_TIMEOUT"), gcs_loss_action=FailsafeAction(int(p.get("FS_GCS_ACTION"))),
            observer_loss_action=FailsafeAction(int(p.get("FS_OBS_ACTION"))), hold_then_land_s=p.get("FS_HOLD_LAND_T"),
            geofence_min_m=self.failsafe.geofence_min_m, geofence_max_m=self.failsafe.geofence_max_m,
            geofence_action=FailsafeAction(int(p.get("FS_GEOF_ACTION"))), land_speed_m_s=p.get("FF_LAND_SPEED"),
            disarm_after_touchdown_s=self.failsafe.disarm_after_touchdown_s)
        self.failsafe = fs
        self.phases.failsafe = fs
        self.phases.climb_time_s = p.get("FF_CLIMB_TIME")
        # gains between two periods: the control law keeps no state that depends on them, and retune carries
        # the filters' state across a new cut-off, so the command does not step
        from onboard.params import indi_gains, indi_parameter_names

        controller = self.controller
        if isinstance(controller, IndiController):
            if "IND_FILT_HZ" in p:
                controller.retune(indi_gains(p, controller.gains))
        else:  # the table offers INDI's gains, but this agent flies the SMC: refuse them rather than drop them
            for name in indi_parameter_names():
                if name in p:
                    p.make_read_only(name)

    def _neighbours(self) -> dict[int, ReferenceSample]:
        """The neighbours' samples of the previous control step (lockstep-deterministic).

        A neighbour may already have published the current step: only samples
        strictly older than now are used, so the result does not depend on
        which process ran first. A neighbour that missed the wait is not waited
        for again until it is heard from; its newest older sample stands in.
        """
        assert self.transport is not None
        previous = self.step_index - 1
        late = self._late
        waited_for = tuple(j for j in self.heard_ids if j not in late) if late else self.heard_ids
        if previous >= 0:
            got, latest = self.transport.wait_for_step_and_latest(previous + 1, waited_for, self.neighbour_wait_s)
        else:
            got, latest = {}, self.transport.latest()
        heard = self.health.heard
        for j, s in latest.items():
            heard(j, s.time_s)
        timed_out = {j for j in waited_for if j not in got} if previous >= 0 else None
        if timed_out:
            self.neighbour_timeouts += len(timed_out)
            if self.neighbour_timeouts <= 5:
                print(f"agent {self.vehicle_id}: t = {self.now:.3f} s: no step-{previous} sample from "
                      f"{sorted(timed_out)} within {self.neighbour_wait_s:g} s; not waiting for them until they "
                      f"are heard again", flush=True)
            late = late | timed_out
        if late:
            late = late - set(got)
            for j in late:
                s = latest.get(j)
                if s is not None and HELLO_TIME_S < s.time_s < self.now - 1e-9:
                    got[j] = s
        self._late = late
        return got

    def step(self, meas: Measurement) -> tuple[np.ndarray, bool]:
        """One control period: returns the rotor commands u (4,) and the armed flag."""
        self.meas = meas
        self.now = meas.time_s
        self.step_index = int(round(meas.time_s / self.period_s))  # the simulator's period number
        self.server.send_due()  # its datagrams are read by the run loop as they arrive
        self._apply_params()
        consensus = self.transport is not None and not self.is_leader
        neighbours = self._neighbours() if consensus else None
        gcs_alive = self.server.gcs_heartbeat_age_s() < self.failsafe.gcs_loss_timeout_s
        out = self._flight().step(meas, neighbours, gcs_alive)
        for text in out.events:
            self.server.statustext(text)
        if self.transport is not None and out.sample is not None:
            self.transport.publish(self.step_index + 1, out.sample, out.converged)
        return out.u, out.armed

    def run(self) -> int:
        """Serve until the simulator link is lost or the process is told to stop; the exit code.

        Only the simulator's address reaches the HIL socket (it is connected). A sensor frame is flown only
        if its values are finite and plausible (:meth:`ffcommon.hilwire.SensorFrameDecoder.decode_checked`)
        and its time passes :attr:`frame_times`; others are counted, reported (STATUSTEXT and stdout, at
        counts 1, 2, 4, 8, ...) and not answered: to the simulator, this vehicle skipped that period.
        """
        opts = self.options
        started = False
        last_rx = time.monotonic()
        first_try = last_rx
        hello_due = 0.0
        hil_fd, gcs_fd = self._hil.fileno(), self.server.fileno()
        poller = select.poll()
        poller.register(hil_fd, select.POLLIN)
        poller.register(gcs_fd, select.POLLIN)
        if self._decoder is None or self._actuators is None:
            raise AgentError(self.vehicle_id, "the flight code is not prepared yet (Agent.prepare)")
        recv, send, encode = self._hil.recv, self._hil.send, self._actuators.encode
        decode, wire = self._decoder.decode_checked, self._decoder.stats
        gate = self.frame_times
        admits = gate.admits
        refused_reported = 0
        monotonic = time.monotonic

        def report(text: str) -> None:
            print(f"agent {self.vehicle_id}: {text}", flush=True)
            self.server.statustext(text)

        while not self.stopping:
            if not started:
                now_wall = monotonic()
                if now_wall >= hello_due:
                    hello_due = now_wall + 0.1
                    if self._consensus_ready(now_wall - first_try):
                        try:
                            send(encode(0, (0.0, 0.0, 0.0, 0.0), False))
                        except ConnectionRefusedError:
                            pass  # the simulator's port is not open yet (ICMP port unreachable)
            hil_ready = False
            for fd, _ in poller.poll(200):
                if fd == gcs_fd:
                    self.server.poll()
                else:
                    hil_ready = True
            if hil_ready:
                newest: Measurement | None = None
                now_wall = monotonic()
                while True:  # in real-time mode frames may queue up: fly on the newest only
                    try:
                        data = recv(65535)
                    except (BlockingIOError, ConnectionRefusedError):
                        break
                    meas = decode(data)
                    if meas is not None and admits(meas.time_s, now_wall) and (
                            newest is None or meas.time_s > newest.time_s):
                        newest = meas
                refused = wire.implausible + gate.old + gate.ahead
                if refused.bit_length() > refused_reported.bit_length():
                    refused_reported = refused
                    report(f"sensor frames refused: {wire.implausible} implausible, {gate.old} old, "
                           f"{gate.ahead} too far ahead; last flown t = {gate.last_s or 0.0:.3f} s")
                if newest is not None:
                    if gate.accept(newest.time_s, now_wall) and started:
                        report(f"sensor time base changed to t = {newest.time_s:.3f} s after "
                               f"{gate.rebase_after_s:g} s without a usable frame")
                        self.phases.fault(newest.time_s, "sensor time base changed")
                    started = True
                    u, armed = self.step(newest)
                    try:
                        send(encode(int(round(newest.time_s * 1e6)), u, armed))
                    except ConnectionRefusedError:
                        pass  # the simulator went away: the time-out below notices
                    last_rx = monotonic()
            elapsed = monotonic() - (last_rx if started else first_try)
            if started and elapsed > opts.sim_timeout_s:
                print(f"agent {self.vehicle_id}: simulator link lost ({elapsed:.1f} s without sensor frames); exiting",
                      flush=True)
                return 0
            if not started and elapsed > opts.startup_timeout_s:
                raise AgentError(self.vehicle_id, f"no sensor frames from the simulator at "
                                 f"{opts.sim_host}:{opts.sim_port} within {opts.startup_timeout_s:g} s")
        return 0

    def _consensus_ready(self, waited_s: float) -> bool:
        """Before the first sensor frame: announce ourselves on zenoh and hear every neighbour once.

        The simulator starts when every agent has said hello on the HIL wire,
        so holding the hello until each graph link has carried a message means
        no sample of the first control periods is lost to a link still being
        set up (which would make runs differ).
        """
        if self.transport is None:
            return True
        self.transport.publish(HELLO_SEQUENCE, ReferenceSample.hover(HELLO_TIME_S, np.zeros(3)), False)
        heard = self.transport.samples_at(HELLO_SEQUENCE)
        ready = all(j in heard for j in self.heard_ids)
        if not ready and waited_s > CONSENSUS_READY_TIMEOUT_S:
            if not self._warned_not_ready:
                missing = [j for j in self.heard_ids if j not in heard]
                print(f"agent {self.vehicle_id}: still not hearing neighbours {missing} after "
                      f"{waited_s:.0f} s; starting anyway", flush=True)
                self._warned_not_ready = True
            return True
        return ready

    def close(self) -> None:
        """Save the log and release sockets and the zenoh session."""
        if self.transport is not None:
            heard = ", ".join(f"{j} at t = {t:.3f} s" for j, t in sorted(self.transport.heard_at().items()))
            print(f"agent {self.vehicle_id}: {self.step_index + 1} control periods, "
                  f"{self.neighbour_timeouts} neighbour wait time-outs"
                  + (f", last sample heard from {heard}" if heard else ""), flush=True)
        if self.options.log_dir is not None and self.core is not None:
            self.log.save(self.options.log_dir / f"agent_{self.vehicle_id}.npz")
        if self.transport is not None:
            self.transport.close()
        self.server.close()
        self._hil.close()
