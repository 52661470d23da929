"""Thin zenoh I/O of one agent: publish its sample, receive and validate its neighbours'.

One session per agent, configured by :func:`onboard.zenoh_security.session_config`
(peer mode, no scouting, endpoints along graph edges, access control, mTLS).
Subscribers are declared on the *exact* keys of the agents this one hears and
accept remote samples only. Every payload is decoded by
:mod:`onboard.consensus_wire` against the receiver's clock; rejects are
counted by reason. Received samples are kept per neighbour, indexed by their
control-step sequence, so a lockstep loop can wait for "step k of every live
neighbour" and a wall-clock loop can take the newest and extrapolate it
(:meth:`ConsensusTransport.extrapolated`).
"""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from ffcommon.credentials import AgentCredentials
from ffcommon.mission import CommunicationGraph, Team
from ffcommon.reference import ReferenceSample
from onboard.consensus_wire import (FLAG_CONVERGED, FLAG_LEADER, DropCounts, HealthMessage, Kind, SampleMessage,
                                    decode_health, decode_sample, encode_health, encode_sample)
from onboard.errors import WireError, ZenohSetupError
from onboard.health import HealthStatus
from onboard.observer import extrapolate
from onboard.zenoh_security import Auth, agent_keys, session_config

Clock = Callable[[], float]
"""Receiver's vehicle time (s)."""
_FIRST_PAUSE_S = 20e-6
"""First sleep of a reader waiting for a neighbour's sample (s); doubles up to ``_MAX_PAUSE_S``."""
_MAX_PAUSE_S = 250e-6


@dataclass
class TransportStats:
    """Counters of one agent's receiver (mutable, owned by the transport)."""

    received: dict[int, int] = field(default_factory=dict)
    """Valid samples per neighbour."""
    drops: DropCounts = field(default_factory=DropCounts)
    """Rejected payloads by reason."""
    latencies_ns: list[int] = field(default_factory=list)
    """Put-to-callback latency of valid samples (ns, same-host wall clock), the last ``max_latencies``."""
    published: int = 0
    """Samples this agent put."""


class ConsensusTransport:
    """The zenoh side of one agent.

    Parameters
    ----------
    mission_name, team, graph
        From the mission (``team`` may carry test ports).
    vehicle_id
        This agent.
    credentials
        Its zenoh credentials.
    clock
        Receiver's vehicle time (s), used to reject stale samples.
    max_age_s
        Largest accepted sample age (s).
    auth
        ``"mtls"`` or ``"usrpwd"``.
    host
        Override of ``team.host``.
    history
        Samples kept per neighbour.
    max_latencies
        Latency samples kept.
    reliable
        Block instead of dropping when the link's queue is full (lockstep needs
        every step; a free-running agent prefers fresh data to old).
    """

    def __init__(self, mission_name: str, team: Team, graph: CommunicationGraph, vehicle_id: int,
                 credentials: AgentCredentials | None, clock: Clock, max_age_s: float, *, auth: Auth = "mtls",
                 host: str | None = None, history: int = 256, max_latencies: int = 200_000,
                 reliable: bool = False) -> None:
        self.vehicle_id = vehicle_id
        self.is_leader = vehicle_id == graph.leader
        self.heard_ids = graph.neighbours_heard_by(vehicle_id)
        self._listeners = graph.listeners_of(vehicle_id)
        self.edge_peers = len(set(self.heard_ids) | set(self._listeners))
        """Transports this agent has when every graph edge it is on is up."""
        self.keys = agent_keys(mission_name, vehicle_id)
        self._neighbour_keys = {j: agent_keys(mission_name, j) for j in self.heard_ids}
        self._leader = graph.leader
        self._config = session_config(mission_name, team, graph, vehicle_id, credentials, auth, host)
        self._clock = clock
        self._max_age = max_age_s
        self._history = history
        self._max_latencies = max_latencies
        self._congestion = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        self._lock = threading.Lock()
        self._samples: dict[int, OrderedDict[int, SampleMessage]] = {j: OrderedDict() for j in self.heard_ids}
        self._ids = tuple(sorted(self._samples))
        """The heard neighbours in id order (every dict handed out is in this order)."""
        self._newest: dict[int, SampleMessage] = {}
        """Per neighbour, the kept sample with the latest timestamp (the first kept of equal ones)."""
        self._health: dict[int, HealthMessage] = {}
        self._heard_at: dict[int, float] = {}
        self._stats = TransportStats(received={j: 0 for j in self.heard_ids})
        self._session: zenoh.Session | None = None
        self._subs: dict[tuple[int, str], object] = {}
        self._sample_subs: list[tuple[int, Kind, zenoh.Subscriber]] = []
        """(neighbour, kind, subscriber with a ring channel) per heard neighbour, in id order."""
        self._pub_sample = None
        self._pub_health = None

    @property
    def stats(self) -> TransportStats:
        """The receiver's counters, with every sample waiting in zenoh's channels taken in first."""
        with self._lock:
            self._drain()
        return self._stats

    @property
    def config(self) -> dict:
        """The generated zenoh configuration (JSON-able)."""
        return self._config

    # -- lifecycle -----------------------------------------------------------
    def open(self) -> "ConsensusTransport":
        """Open the session, declare publishers and the neighbour subscribers."""
        try:
            self._session = zenoh.open(zenoh.Config.from_json5(json.dumps(self._config)))
        except zenoh.ZError as exc:
            raise ZenohSetupError(self.vehicle_id, f"cannot open session: {exc}") from None
        s = self._session
        own_sample_key = self.keys.ref if self.is_leader else self.keys.est
        self._pub_sample = s.declare_publisher(own_sample_key, congestion_control=self._congestion,
                                               priority=zenoh.Priority.REAL_TIME, express=True)
        self._pub_health = s.declare_publisher(self.keys.health, congestion_control=zenoh.CongestionControl.DROP,
                                               priority=zenoh.Priority.DATA_HIGH, express=True)
        for j in self.heard_ids:
            k = self._neighbour_keys[j]
            sample_key = k.ref if j == self._leader else k.est
            kind = Kind.REF if j == self._leader else Kind.EST
            # Samples wait in a ring channel inside zenoh and are read by the agent's own thread when it
            # needs them (:meth:`_drain`): no Python callback on zenoh's receiving thread, so no GIL hand-off
            # and no thread wake-up per sample. The ring only overflows if the reader stalls for
            # ``history`` samples, and then drops the oldest, never blocking zenoh.
            self._sample_subs.append((j, kind, s.declare_subscriber(
                sample_key, zenoh.handlers.RingChannel(self._history), allowed_origin=zenoh.Locality.REMOTE)))
            self._subs[(j, "health")] = s.declare_subscriber(
                k.health, zenoh.handlers.Callback(self._health_callback(j), indirect=False),
                allowed_origin=zenoh.Locality.REMOTE)
        return self

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._session is not None:
            session, self._session = self._session, None
            try:
                session.close()
            except zenoh.ZError:
                # zenoh gives up closing a transport whose link is dead ("close operation timed out"):
                # the session is gone for us either way, and a shutdown must not fail on it
                pass

    def __enter__(self) -> "ConsensusTransport":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connected_peers(self) -> int:
        """Number of zenoh peers this session currently has a transport with."""
        if self._session is None:
            return 0
        return len(self._session.info.peers_zid())

    def wait_connected(self, peers: int, timeout_s: float) -> bool:
        """Wait until at least ``peers`` transports are up and our sample key has a remote subscriber
        (when anyone listens to this agent); returns whether that happened in time."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            matched = self._pub_sample.matching_status if self._listeners else True
            if self.connected_peers() >= peers and matched:
                return True
            time.sleep(0.01)
        return False

    def drop_neighbour(self, vehicle_id: int) -> None:
        """Stop listening to ``vehicle_id`` (undeclare its subscribers): cuts that data link."""
        with self._lock:
            for j, _, sub in self._sample_subs:
                if j == vehicle_id:
                    sub.undeclare()
            self._sample_subs = [entry for entry in self._sample_subs if entry[0] != vehicle_id]
        sub = self._subs.pop((vehicle_id, "health"), None)
        if sub is not None:
            sub.undeclare()

    # -- receive -------------------------------------------------------------
    def _drain(self) -> None:
        """Take every sample waiting in the subscribers' channels into the per-neighbour buffers.

        Called with ``self._lock`` held, by every reader method, in the reader's thread.
        """
        for j, kind, sub in self._sample_subs:
            while True:
                sample = sub.try_recv()
                if sample is None:
                    break
                self._accept(j, kind, sample.payload.to_bytes(), time.time_ns())

    def _accept(self, j: int, kind: Kind, payload: bytes, arrived_ns: int) -> None:
        try:
            msg = decode_sample(payload, j, self._clock(), self._max_age, kind)
        except WireError as exc:
            self._stats.drops.add(exc.reason)
            return
        buf = self._samples[j]
        replaced = buf.get(msg.sequence)
        buf[msg.sequence] = msg
        newest = self._newest.get(j)
        evicted = replaced is not None and replaced is newest
        while len(buf) > self._history:
            evicted |= buf.popitem(last=False)[1] is newest
        if evicted:  # rare: rescan what is kept
            self._newest[j] = max(buf.values(), key=lambda m: m.sample.time_s)
        elif newest is None or msg.sample.time_s > newest.sample.time_s:
            self._newest[j] = msg
        self._heard_at[j] = self._clock()
        self._stats.received[j] += 1
        if len(self._stats.latencies_ns) < self._max_latencies:
            self._stats.latencies_ns.append(arrived_ns - msg.sent_unix_ns)

    def _health_callback(self, j: int) -> Callable[[zenoh.Sample], None]:
        def on_health(sample: zenoh.Sample) -> None:
            try:
                msg = decode_health(sample.payload.to_bytes(), j, self._clock(), self._max_age)
            except WireError as exc:
                with self._lock:
                    self._stats.drops.add(exc.reason)
                return
            with self._lock:
                self._health[j] = msg
        return on_health

    def latest(self) -> dict[int, ReferenceSample]:
        """Newest valid sample of every neighbour heard so far (sorted by id)."""
        with self._lock:
            self._drain()
            return {j: self._newest[j].sample for j in sorted(self._samples) if j in self._newest}

    def extrapolated(self, time_s: float) -> dict[int, ReferenceSample]:
        """:meth:`latest`, each Taylor-extrapolated to ``time_s`` with the derivatives it carries."""
        return {j: extrapolate(s, time_s) for j, s in self.latest().items()}

    def heard_at(self) -> dict[int, float]:
        """Receiver time (s) of the last valid sample per neighbour."""
        with self._lock:
            self._drain()
            return dict(self._heard_at)

    def neighbour_health(self) -> dict[int, HealthMessage]:
        """Latest health verdict of every neighbour."""
        with self._lock:
            return dict(self._health)

    def latest_sequence(self, vehicle_id: int) -> int | None:
        """Highest step index received from ``vehicle_id`` (None before the first)."""
        with self._lock:
            self._drain()
            buf = self._samples.get(vehicle_id)
            return max(buf) if buf else None

    def samples_at(self, sequence: int) -> dict[int, ReferenceSample]:
        """Samples of step ``sequence`` received so far (sorted by id)."""
        with self._lock:
            self._drain()
            return {j: self._samples[j][sequence].sample for j in sorted(self._samples)
                    if sequence in self._samples[j]}

    def wait_for_step(self, sequence: int, neighbours: tuple[int, ...], timeout_s: float) -> dict[int, ReferenceSample]:
        """Block until every id in ``neighbours`` has delivered step ``sequence`` or ``timeout_s`` passes.

        Returns the samples of that step that did arrive.
        """
        return self.wait_for_step_and_latest(sequence, neighbours, timeout_s)[0]

    def wait_for_step_and_latest(self, sequence: int, neighbours: tuple[int, ...],
                                 timeout_s: float) -> tuple[dict[int, ReferenceSample], dict[int, ReferenceSample]]:
        """:meth:`wait_for_step`, and :meth:`latest` taken under the same lock (one call per control period).

        Returns
        -------
        (dict, dict)
            The samples of step ``sequence`` that arrived, and the newest sample of every neighbour heard.
        """
        samples = self._samples
        with self._lock:
            self._drain()
            missing = [j for j in neighbours if sequence not in samples.get(j, ())]
            if missing:
                deadline = time.monotonic() + timeout_s
                pause = _FIRST_PAUSE_S
                while missing:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        break
                    # the sample is on its way (lockstep: put before the sender answered the simulator):
                    # let zenoh's threads run, then look again, backing off to a quarter millisecond (a reader
                    # that oversleeps holds up the whole lockstep team; one that polls often burns CPU)
                    self._lock.release()
                    try:
                        time.sleep(min(pause, remaining))
                    finally:
                        self._lock.acquire()
                    pause = min(2.0 * pause, _MAX_PAUSE_S)
                    self._drain()
                    missing = [j for j in missing if sequence not in samples.get(j, ())]
            got = {}
            for j in self._ids:
                msg = samples[j].get(sequence)
                if msg is not None:
                    got[j] = msg.sample
            newest = self._newest
            return got, {j: newest[j].sample for j in self._ids if j in newest}

    # -- send ----------------------------------------------------------------
    def publish(self, sequence: int, sample: ReferenceSample, converged: bool) -> None:
        """Put this agent's sample: the leader's reference or a follower's estimate."""
        flags = (FLAG_CONVERGED if converged else 0) | (FLAG_LEADER if self.is_leader else 0)
        kind = Kind.REF if self.is_leader else Kind.EST
        self._pub_sample.put(encode_sample(kind, self.vehicle_id, sequence, sample, time.time_ns(), flags))
        self._stats.published += 1

    def publish_health(self, sequence: int, status: HealthStatus) -> None:
        """Put this agent's health verdict."""
        self._pub_health.put(encode_health(self.vehicle_id, sequence, status.time_s, time.time_ns(),
                                           status.converged, status.disagreement_m, status.newest_age_s,
                                           len(status.live_neighbours)))
