"""The simulator's stepping loop: lockstep with the agents, or paced to the wall clock.

Lockstep (the default): every control period the simulator sends each
vehicle its sensor datagram stamped with the sim time, then waits until
every live vehicle has answered with a HIL_ACTUATOR_CONTROLS carrying that
same ``time_usec``; only then does the world advance one period. Results
therefore do not depend on CPU speed. A vehicle that has not answered the
current period within ``lost_timeout_s`` of wall time is declared lost: it
is logged, held at its last command and no longer waited for; it rejoins as
soon as it answers a current period again. Waiting is a blocking ``poll``
with a timeout, never a sleep loop.

Real time: the world advances one period per period of wall time, applying
whatever commands arrived meanwhile; it never waits for an agent.

The protocol is written down in ``docs/hil-wire.md``. :class:`LockstepBarrier`
is the bookkeeping alone (no I/O), :func:`run` the loop around a
:class:`simlink.world.World` and a :class:`simlink.hil.HilEndpoint`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from ffcommon.hilwire import SensorFrameEncoder
from simlink.errors import SimError
from simlink.hil import HilEndpoint
from simlink.hilpack import SensorBatchEncoder
from simlink.world import World

LOCKSTEP = "lockstep"
"""Mode name: step only when every live vehicle answered."""
REALTIME = "realtime"
"""Mode name: step at the wall-clock rate."""

_ABORT_CHECK_STEPS = 64
_MAX_WAIT_S = 0.25


class StartTimeoutError(SimError, TimeoutError):
    """Not every vehicle said hello before the start timeout.

    Attributes
    ----------
    missing
        Vehicle ids never heard from.
    ports
        Their HIL ports.
    """

    def __init__(self, missing: tuple[int, ...], ports: tuple[int, ...], timeout_s: float) -> None:
        self.missing = missing
        self.ports = ports
        pairs = ", ".join(f"{v} (port {p})" for v, p in zip(missing, ports))
        super().__init__(f"no agent said hello within {timeout_s:g} s on vehicle {pairs}: "
                         "start one agent per vehicle (or use --demo-hover)")


class RunAborted(SimError, RuntimeError):
    """The run was stopped by its ``abort`` callback (e.g. a child process died)."""


class GroundTruthSink(Protocol):
    """What the loop needs from a ground-truth log (:class:`simlink.groundtruth.GroundTruthLog`)."""

    def record(self) -> None:
        """Record the world's state after a step."""

    def event(self, event: dict) -> None:
        """Record a discrete event."""


@dataclass(frozen=True)
class LoopSettings:
    """How to run the loop."""

    duration_s: float
    """Simulated time to run (s)."""
    mode: str = LOCKSTEP
    """``"lockstep"`` or ``"realtime"``."""
    lost_timeout_s: float = 2.0
    """Wall time a vehicle may take to answer one period before it is declared lost (s)."""
    start_timeout_s: float = 60.0
    """Wall time to wait for every vehicle's hello before the first period (s); lockstep only."""
    heartbeat_period_s: float = 1.0
    """Sim-time period of the HEARTBEAT on the HIL link (s)."""
    state_quaternion_period_s: float = 0.1
    """Sim-time period of HIL_STATE_QUATERNION on the HIL link and to monitors (s)."""
    monitor_heartbeat_period_s: float = 1.0
    """Wall-time period of the HEARTBEATs sent to monitor endpoints (s)."""


@dataclass(frozen=True)
class LinkEvent:
    """A vehicle was declared lost, or came back."""

    kind: str
    """``"lost"`` or ``"rejoined"``."""
    vehicle_id: int
    """Which vehicle."""
    time_s: float
    """Sim time of the period it did (not) answer (s)."""
    wall_s: float
    """Wall time since the first period (s)."""


@dataclass(frozen=True)
class RunResult:
    """What a run did."""

    mode: str
    """``"lockstep"`` or ``"realtime"``."""
    steps: int
    """Control periods stepped."""
    control_period_s: float
    """Control period (s)."""
    sim_seconds: float
    """Simulated time (s)."""
    wall_seconds: float
    """Wall time from the first period to the end (s), start-up excluded."""
    cpu_seconds: float
    """CPU time (user + system) of the simulator process over the same span (s)."""
    send_seconds: float
    """Wall time spent encoding and sending the sensor datagrams (s)."""
    wait_seconds: float
    """Wall time spent waiting for and reading the agents' answers (s); lockstep: the round trip."""
    step_seconds: float
    """Wall time spent in ``world.step`` and the ground-truth log (s)."""
    start_wall_seconds: float
    """Wall time spent waiting for the agents' hellos (s)."""
    events: tuple[LinkEvent, ...]
    """Lost / rejoined vehicles, in order."""
    stale_commands: int
    """Commands that answered an older period (ignored in lockstep)."""
    invalid_commands: int
    """Commands with a NaN or infinite control value (dropped: they answer nothing)."""
    overruns: int
    """Real time: periods that ended more than one period late."""

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf

    @property
    def lost(self) -> tuple[int, ...]:
        """Vehicles lost at the end of the run."""
        state: dict[int, bool] = {}
        for e in self.events:
            state[e.vehicle_id] = e.kind == "lost"
        return tuple(sorted(v for v, gone in state.items() if gone))


@dataclass
class LockstepBarrier:
    """Who still has to answer the current period (pure bookkeeping, no I/O).

    Parameters
    ----------
    vehicle_ids
        The vehicles of the world.
    lost_timeout_s
        Wall time allowed to answer one period (s).
    """

    vehicle_ids: tuple[int, ...]
    lost_timeout_s: float
    time_us: int = -1
    """Sim time (µs) of the current period."""
    lost: set[int] = field(default_factory=set)
    """Vehicles declared lost."""
    waiting: set[int] = field(default_factory=set)
    """Live vehicles that have not answered the current period."""
    deadline: float = math.inf
    """Wall time (monotonic s) at which the waiting vehicles are declared lost."""

    def begin(self, time_us: int, now: float) -> None:
        """Start period ``time_us`` at wall time ``now``."""
        self.time_us = time_us
        self.waiting = set(self.vehicle_ids) - self.lost
        self.deadline = now + self.lost_timeout_s

    @property
    def done(self) -> bool:
        """Every live vehicle has answered."""
        return not self.waiting

    def answer(self, vehicle_id: int, time_us: int) -> str | None:
        """Book an answer; returns ``"ok"``, ``"rejoined"`` (a lost vehicle answered the current
        period) or None (stale: it answers another period, or it answered twice)."""
        if time_us != self.time_us:
            return None
        if vehicle_id in self.waiting:
            self.waiting.discard(vehicle_id)
            return "ok"
        if vehicle_id in self.lost:
            self.lost.discard(vehicle_id)
            return "rejoined"
        return None

    def expire(self, now: float) -> tuple[int, ...]:
        """Declare the waiting vehicles lost if the deadline has passed; returns them (sorted)."""
        if now < self.deadline or not self.waiting:
            return ()
        gone = tuple(sorted(self.waiting))
        self.lost.update(gone)
        self.waiting.clear()
        return gone


def _finite(controls: tuple[float, ...]) -> bool:
    return math.isfinite(controls[0] + controls[1] + controls[2] + controls[3])


def wait_for_hello(endpoint: HilEndpoint, timeout_s: float, *, tick: Callable[[], None] | None = None,
                   abort: Callable[[], str | None] | None = None) -> float:
    """Block until every vehicle port has received a valid frame.

    Parameters
    ----------
    endpoint
        The HIL ports.
    timeout_s
        Give up after this wall time (s).
    tick
        Called about every 0.25 s while waiting (monitor heartbeats).
    abort
        Returns a reason to stop, or None.

    Returns
    -------
    float
        Wall seconds waited.

    Raises
    ------
    StartTimeoutError
        Naming the silent vehicles and their ports.
    RunAborted
        If ``abort`` asked to stop.
    """
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    while True:
        missing = [v for v in endpoint.vehicle_ids if endpoint.stats[v].peer is None]
        if not missing:
            return time.monotonic() - t0
        now = time.monotonic()
        if now >= deadline:
            raise StartTimeoutError(tuple(missing), tuple(endpoint.address(v)[1] for v in missing), timeout_s)
        if tick is not None:
            tick()
        if abort is not None:
            reason = abort()
            if reason:
                raise RunAborted(reason)
        endpoint.receive(min(_MAX_WAIT_S, deadline - now))


class _Monitor:
    """Heartbeats (wall clock) and HIL_STATE_QUATERNION (sim rate) to the monitor endpoints."""

    def __init__(self, world: World, endpoint: HilEndpoint, period_s: float) -> None:
        self._world = world
        self._endpoint = endpoint
        self._period_s = period_s
        self._encoders = {v: SensorFrameEncoder(v) for v in world.vehicle_ids}
        self._next = 0.0
        self.enabled = bool(endpoint.monitors)

    def tick(self) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self._period_s
        armed = self._world.armed_array()
        for i, v in enumerate(self._world.vehicle_ids):
            self._endpoint.send_monitors(self._encoders[v].heartbeat(bool(armed[i])))

    def state(self, time_us: int) -> None:
        if not self.enabled:
            return
        for v in self._world.vehicle_ids:
            self._endpoint.send_monitors(self._encoders[v].state_quaternion(time_us, self._world.sensors(v)))


def run(world: World, endpoint: HilEndpoint, settings: LoopSettings, *, log: GroundTruthSink | None = None,
        abort: Callable[[], str | None] | None = None, on_event: Callable[[LinkEvent], None] | None = None,
        on_start: Callable[[], None] | None = None) -> RunResult:
    """Run the world against its agents for ``settings.duration_s`` of sim time.

    Parameters
    ----------
    world
        The world, at its initial state.
    endpoint
        Its HIL ports (one per world vehicle).
    settings
        Mode, duration, timeouts and rates.
    log
        Ground-truth log: ``record()`` at the start and after every step, ``event()`` for lost/rejoined.
    abort
        Polled about every 64 steps and while waiting; a non-empty string stops the run.
    on_event
        Called for every lost/rejoined event (e.g. to print it).
    on_start
        Called once just before the first period (after the hellos in lockstep).

    Returns
    -------
    RunResult

    Raises
    ------
    StartTimeoutError
        Lockstep: not every vehicle said hello in time.
    RunAborted
        When ``abort`` asked to stop.
    """
    if settings.mode not in (LOCKSTEP, REALTIME):
        raise SimError(f"unknown loop mode {settings.mode!r} (lockstep or realtime)")
    ids = world.vehicle_ids
    period_s = world.control_period_s
    period_us = int(round(period_s * 1e6))
    n_steps = int(round(settings.duration_s / period_s))
    hb_every = max(1, int(round(settings.heartbeat_period_s / period_s)))
    sq_every = max(1, int(round(settings.state_quaternion_period_s / period_s)))
    batch = SensorBatchEncoder(ids)
    monitor = _Monitor(world, endpoint, settings.monitor_heartbeat_period_s)
    lockstep = settings.mode == LOCKSTEP

    start_wall = 0.0
    if lockstep:
        start_wall = wait_for_hello(endpoint, settings.start_timeout_s, tick=monitor.tick, abort=abort)

    if on_start is not None:
        on_start()
    events: list[LinkEvent] = []
    stale = 0
    invalid = 0
    overruns = 0
    barrier = LockstepBarrier(ids, settings.lost_timeout_s)
    last_heard = {v: time.monotonic() for v in ids}
    rt_lost: set[int] = set()
    t0 = time.monotonic()
    cpu0 = time.process_time()

    def note(kind: str, vid: int, t_s: float) -> None:
        ev = LinkEvent(kind, vid, t_s, time.monotonic() - t0)
        events.append(ev)
        if log is not None:
            log.event({"type": kind, "vehicle_id": vid, "time_s": t_s, "wall_s": ev.wall_s})
        if on_event is not None:
            on_event(ev)

    def check_abort() -> None:
        if abort is not None:
            reason = abort()
            if reason:
                raise RunAborted(reason)

    if log is not None:
        log.record()
    send_batch = endpoint.send_batch
    receive = endpoint.receive
    receive_rows = endpoint.receive_rows
    measurements = world.measurement_array()
    armed_now = world.armed_array()
    # Lockstep fills these in place (a silent vehicle keeps its row) and hands them to world.step_arrays.
    u_next = world.commands_array().copy()
    armed_next = world.armed_array().copy()
    row_of = {v: i for i, v in enumerate(ids)}
    waiting = barrier.waiting
    isfinite = math.isfinite
    monotonic = time.monotonic
    t_send = t_wait = t_step = 0.0
    for k in range(n_steps):
        ta = monotonic()
        t_us = k * period_us
        hb = k % hb_every == 0
        sq = k % sq_every == 0
        send_batch(ids, batch.encode(t_us, measurements, armed_now, heartbeat=hb, state_quaternion=sq))
        if sq:
            monitor.state(t_us)
        if k % _ABORT_CHECK_STEPS == 0:
            monitor.tick()
            check_abort()
        tb = monotonic()
        t_send += tb - ta
        if lockstep:
            barrier.begin(t_us, tb)
            waiting = barrier.waiting
            deadline = barrier.deadline
            now = tb
            while waiting:
                wait = deadline - now
                got = receive_rows(min(wait, _MAX_WAIT_S)) if wait > 0 else receive_rows(0.0)
                for vid, rows in got:
                    for r in rows:
                        if not isfinite(r[1] + r[2] + r[3] + r[4]):
                            invalid += 1
                            continue
                        r_us = int(r[0])
                        # the usual answer inline; barrier.answer for the rest (stale, twice, rejoined)
                        if r_us == t_us and vid in waiting:
                            waiting.discard(vid)
                            verdict = "ok"
                        else:
                            verdict = barrier.answer(vid, r_us)
                            if verdict is None:
                                stale += 1
                                continue
                        i = row_of[vid]
                        u_next[i] = r[1:5]
                        armed_next[i] = r[5] > 0.0
                        if verdict == "rejoined":
                            note("rejoined", vid, t_us * 1e-6)
                if not got:
                    monitor.tick()
                    check_abort()
                now = monotonic()
                if now >= deadline:
                    for vid in barrier.expire(now):
                        note("lost", vid, t_us * 1e-6)
            tc = monotonic()
            t_wait += tc - tb
            world.step_arrays(u_next, armed_next)
        else:
            commands: dict[int, tuple[float, ...]] = {}
            armed: dict[int, bool] = {}
            deadline = t0 + (k + 1) * period_s
            while True:
                now = monotonic()
                if now >= deadline:
                    break
                for a in receive(deadline - now):
                    last_heard[a.vehicle_id] = now
                    for c in a.commands:
                        if not _finite(c.controls):
                            invalid += 1
                            continue
                        commands[a.vehicle_id] = c.controls
                        armed[a.vehicle_id] = c.armed
            now = monotonic()
            if now - deadline > period_s:
                overruns += 1
            for vid in ids:
                silent = now - last_heard[vid] > settings.lost_timeout_s
                if silent and vid not in rt_lost:
                    rt_lost.add(vid)
                    note("lost", vid, t_us * 1e-6)
                elif not silent and vid in rt_lost:
                    rt_lost.discard(vid)
                    note("rejoined", vid, t_us * 1e-6)
            tc = monotonic()
            t_wait += tc - tb
            world.step(commands, armed)
        if log is not None:
            log.record()
        t_step += monotonic() - tc
    wall = time.monotonic() - t0
    return RunResult(mode=settings.mode, steps=n_steps, control_period_s=period_s, sim_seconds=n_steps * period_s,
                     wall_seconds=wall, cpu_seconds=time.process_time() - cpu0, send_seconds=t_send,
                     wait_seconds=t_wait, step_seconds=t_step, start_wall_seconds=start_wall,
                     events=tuple(events), stale_commands=stale, invalid_commands=invalid, overruns=overruns)
