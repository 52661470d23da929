"""One agent's consensus loop: observer + health + zenoh transport, per control step.

The agent process embeds a :class:`ConsensusNode` and calls one of its step
methods every control period:

* :meth:`ConsensusNode.lockstep_step` — the shared clock is driven by the
  messages: step k publishes this agent's sample of t_k, then waits for the
  step-k samples of its live neighbours (a neighbour that misses the wait
  timeout is skipped until it is heard again) and advances the observer to
  t_{k+1}. With all links up this reproduces the in-process harness exactly.
* :meth:`ConsensusNode.wall_step` — free-running on the vehicle clock: the
  observer advances to "now" with the newest sample of each neighbour
  (extrapolated by the observer with the derivatives it carries), then the
  new estimate is published.

The leader publishes its reference; followers their estimate. Everybody
publishes a health verdict.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from ffcommon.observer_config import ObserverConfig
from ffcommon.reference import ReferenceSample
from onboard.health import HealthMonitor, HealthStatus
from onboard.observer import LeaderObserver, warm_up
from onboard.zenoh_transport import ConsensusTransport

ReferenceSource = Callable[[float], ReferenceSample]
"""The leader's reference: vehicle time (s) → sample."""


class ConsensusNode:
    """Consensus side of one agent.

    Parameters
    ----------
    config
        Observer gains and health thresholds.
    transport
        An opened :class:`ConsensusTransport` for this agent.
    start_time_s
        Vehicle time at which the loop starts (s).
    initial
        Follower: initial estimate. Ignored for the leader.
    reference
        Leader: its reference. Ignored for followers.
    """

    def __init__(self, config: ObserverConfig, transport: ConsensusTransport, start_time_s: float,
                 initial: ReferenceSample | None = None, reference: ReferenceSource | None = None) -> None:
        self.config = config
        self.transport = transport
        self.is_leader = transport.is_leader
        self.neighbours = transport.heard_ids
        if self.is_leader and reference is None:
            raise ValueError("the leader's node needs its reference source")
        if not self.is_leader and initial is None:
            raise ValueError("a follower's node needs an initial estimate")
        self.reference = reference
        warm_up()
        self.observer = None if self.is_leader else LeaderObserver(config, initial, {j: 1.0 for j in self.neighbours})
        self.health = HealthMonitor(config, self.neighbours, self.is_leader, start_time_s)
        self.status = HealthStatus(start_time_s, self.is_leader, "leader" if self.is_leader else "isolated",
                                   (), 0.0, float("inf"))
        self._waiting = set(self.neighbours)
        self._last_published: tuple[int, ReferenceSample] | None = None
        self.missed_steps = 0
        """Lockstep: (step, neighbour) pairs that the step went without."""

    def current(self, time_s: float) -> ReferenceSample:
        """What this agent publishes at ``time_s``: the reference (leader) or the raw estimate."""
        if self.is_leader:
            return self.reference(time_s)
        return self.observer.estimate

    def _publish(self, sequence: int, sample: ReferenceSample, time_s: float) -> None:
        self.transport.publish(sequence, sample, self.status.converged)
        self.transport.publish_health(sequence, self.status)

    def lockstep_step(self, sequence: int, time_s: float, next_time_s: float, timeout_s: float,
                      resend_s: float = 0.02) -> HealthStatus:
        """Publish step ``sequence`` (time ``time_s``), gather the neighbours' step, advance to ``next_time_s``.

        While waiting, this agent's previous and current samples are re-sent
        every ``resend_s``: a sample put before a neighbour's subscription had
        reached this agent (start-up, reconnection) is lost, and neighbours in
        lockstep are never more than one step apart, so the two newest samples
        are all a neighbour can still be waiting for. A neighbour that has not
        delivered the step after ``timeout_s`` is skipped until it catches up.
        """
        sample = self.current(time_s)
        if self.is_leader:
            self.status = self._assess(time_s, {})
        self._publish(sequence, sample, time_s)  # a follower's flag is the verdict of the step before
        previous = self._last_published
        self._last_published = (sequence, sample)
        if self.is_leader:
            return self.status
        deadline = time.monotonic() + timeout_s
        while True:
            waiting = tuple(j for j in sorted(self._waiting)
                            if self.transport.latest_sequence(j) is None
                            or self.transport.latest_sequence(j) <= sequence + 1)
            got = self.transport.wait_for_step(sequence, waiting, min(resend_s, max(0.0, deadline - time.monotonic())))
            if all(j in got for j in waiting) or time.monotonic() >= deadline:
                break
            if previous is not None:
                self.transport.publish(previous[0], previous[1], self.status.converged)
            self.transport.publish(sequence, sample, self.status.converged)
        for j in self.neighbours:
            if j in got:
                self._waiting.add(j)
                self.health.heard(j, time_s)
            else:
                self._waiting.discard(j)
                self.missed_steps += 1
        # a neighbour skipped earlier rejoins the wait once it is at this step or the next
        for j in self.neighbours:
            last = self.transport.latest_sequence(j)
            if last is not None and sequence <= last <= sequence + 1:
                self._waiting.add(j)
        self.status = self._assess(time_s, got)
        self.observer.step(next_time_s, got)
        return self.status

    def wall_step(self, sequence: int, time_s: float) -> HealthStatus:
        """Advance to ``time_s`` with the newest neighbour samples, then publish (free-running mode)."""
        if not self.is_leader:
            for j, t in self.transport.heard_at().items():
                self.health.heard(j, t)
            self.observer.step(time_s, self.transport.latest())
        self.status = self._assess(time_s, self.transport.latest())
        self._publish(sequence, self.current(time_s), time_s)
        return self.status

    def _assess(self, time_s: float, samples: dict[int, ReferenceSample]) -> HealthStatus:
        if self.is_leader:
            return self.health.assess(time_s, self.reference(time_s), {})
        return self.health.assess(time_s, self.observer.estimate, samples)

    def feedforward(self) -> ReferenceSample:
        """What the follower's controller tracks before adding its formation offset."""
        if self.is_leader:
            raise ValueError("the leader flies its own reference")
        return self.observer.feedforward()
