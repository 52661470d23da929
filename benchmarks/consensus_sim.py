"""In-process harness of the distributed observer (ideal links, shared clock).

Drives the same :class:`onboard.observer.LeaderObserver` the agents run. At
each control step k every agent "publishes" what it has at t_k (the leader
its reference, a follower its estimate); every follower then steps to
t_{k+1} with the samples of the agents it hears — a synchronous exchange,
which is what the lockstep agent processes reproduce over zenoh.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from benchmarks.standin_reference import ReferenceSource
from ffcommon.mission import CommunicationGraph
from ffcommon.observer_config import ObserverConfig
from ffcommon.reference import ReferenceSample
from onboard.observer import LeaderObserver


@dataclass(frozen=True)
class ConsensusRun:
    """Errors of every follower's estimate over a run."""

    times_s: np.ndarray
    """Sample times t_k (s), shape (K,)."""
    followers: tuple[int, ...]
    """Follower ids, the order of axis 1 below."""
    position_error: np.ndarray
    """‖x̂_d − x_d^leader‖ per derivative order d = 0..4, shape (K, F, 5) (m/s^d)."""
    yaw_error: np.ndarray
    """|ψ̂_d − ψ_d^leader| per order d = 0..2, shape (K, F, 3) (rad/s^d)."""
    feedforward_snap_error: np.ndarray
    """‖low-passed snap − leader snap‖, shape (K, F) (m/s⁴)."""
    max_adaptive_gain: float
    """Largest Δ̂ seen on any follower and channel."""


def line_graph(followers: int) -> CommunicationGraph:
    """Leader 1 → 2, then followers 2 – 3 – … – (followers + 1) in a line (multi-hop)."""
    edges = [(1, 2)] + [(i, i + 1) for i in range(2, followers + 1)]
    return CommunicationGraph(leader=1, edges=tuple(edges))


def cold_start(position_m: Iterable[float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.5) -> Callable[[int, float], ReferenceSample]:
    """Initial estimate factory: every follower starts at rest at ``position_m`` with yaw ``yaw_rad``."""
    p = np.asarray(tuple(position_m), dtype=float)

    def make(_vehicle_id: int, time_s: float) -> ReferenceSample:
        return ReferenceSample.hover(time_s, p, yaw_rad)

    return make


def simulate(graph: CommunicationGraph, config: ObserverConfig, source: ReferenceSource,
             start_time_s: float, duration_s: float, period_s: float,
             initial: Callable[[int, float], ReferenceSample],
             cut_edges: Iterable[tuple[int, int]] = ()) -> ConsensusRun:
    """Run the observers of every follower of ``graph`` against ``source``.

    Parameters
    ----------
    graph
        Who hears whom.
    config
        Observer gains.
    source
        The leader reference.
    start_time_s, duration_s, period_s
        Time span and step (s).
    initial
        ``(vehicle_id, time_s) -> ReferenceSample``: initial estimates.
    cut_edges
        Follower pairs whose link is down for the whole run (both directions).
    """
    cut = {frozenset(e) for e in cut_edges}
    ids = sorted({v for e in graph.edges for v in e})
    followers = tuple(i for i in ids if i != graph.leader)
    heard = {i: tuple(j for j in graph.neighbours_heard_by(i) if frozenset((i, j)) not in cut) for i in followers}
    observers = {i: LeaderObserver(config, initial(i, start_time_s), {j: 1.0 for j in graph.neighbours_heard_by(i)})
                 for i in followers}
    steps = int(round(duration_s / period_s))
    times = start_time_s + period_s * np.arange(steps + 1)
    pos_err = np.zeros((steps + 1, len(followers), 5))
    yaw_err = np.zeros((steps + 1, len(followers), 3))
    ff_err = np.zeros((steps + 1, len(followers)))
    gain = 0.0
    for k, t in enumerate(times):
        truth = source(float(t))
        published = {graph.leader: truth}
        for n, i in enumerate(followers):
            est = observers[i].estimate
            published[i] = est
            pos_err[k, n] = np.linalg.norm(est.position - truth.position, axis=1)
            yaw_err[k, n] = np.abs(est.yaw - truth.yaw)
            ff_err[k, n] = np.linalg.norm(observers[i].feedforward().position[4] - truth.position[4])
            gain = max(gain, float(observers[i].adaptive_gain.max()))
        if k == steps:
            break
        t_next = float(times[k + 1])
        for i in followers:
            observers[i].step(t_next, {j: published[j] for j in heard[i]})
    return ConsensusRun(times, followers, pos_err, yaw_err, ff_err, gain)


def convergence_time(times_s: np.ndarray, error: np.ndarray, threshold: float) -> float:
    """First time after which ``error`` (shape (K, ...)) stays below ``threshold`` everywhere.

    Returns ``inf`` when it never settles (the last sample is above the threshold).
    """
    worst = error.reshape(error.shape[0], -1).max(axis=1)
    above = np.nonzero(worst >= threshold)[0]
    if above.size == 0:
        return float(times_s[0])
    if above[-1] == worst.size - 1:
        return float("inf")
    return float(times_s[above[-1] + 1])


def simulate_asynchronous(graph: CommunicationGraph, config: ObserverConfig, source: ReferenceSource,
                          duration_s: float, mean_interval_s: float, seed: int,
                          initial: Callable[[int, float], ReferenceSample]) -> tuple[np.ndarray, np.ndarray]:
    """Free-running agents on one shared clock, scheduled at random (an overloaded host).

    Events are spaced uniformly at random so that each follower steps on
    average every ``mean_interval_s``; the stepping follower uses the latest
    sample of each agent it hears (the leader refreshes its reference with
    probability 0.3 per event). Returns the event times and the stepping
    follower's position error at each event.
    """
    rng = np.random.default_rng(seed)
    ids = sorted({v for e in graph.edges for v in e})
    followers = [i for i in ids if i != graph.leader]
    observers = {i: LeaderObserver(config, initial(i, 0.0), {j: 1.0 for j in graph.neighbours_heard_by(i)})
                 for i in followers}
    latest: dict[int, ReferenceSample] = {graph.leader: source(0.0)}
    latest.update({i: observers[i].estimate for i in followers})
    times, errors = [], []
    t = 0.0
    while t < duration_s:
        t += rng.uniform(0.0, 2.0 * mean_interval_s / len(followers))
        if rng.uniform() < 0.3:
            latest[graph.leader] = source(t)
        i = followers[int(rng.integers(len(followers)))]
        est = observers[i].step(t, {j: latest[j] for j in graph.neighbours_heard_by(i)})
        latest[i] = est
        times.append(t)
        errors.append(float(np.linalg.norm(est.position[0] - source(t).position[0])))
    return np.array(times), np.array(errors)
