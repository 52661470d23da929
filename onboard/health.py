"""Liveliness of neighbours and the "converged" verdict of a follower's observer (pure).

A follower is **not converged** when

* it has heard no neighbour for ``neighbour_timeout_s`` (vehicle time), or
* its position estimate differs from a live neighbour's fresh sample (not
  older than ``max_sample_age_s``, extrapolated to the same instant) by more
  than ``disagreement_bound_m``.

The agent turns a "not converged" verdict into a failsafe (hold/land). The
leader is always converged: it publishes its own reference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ffcommon.observer_config import ObserverConfig
from ffcommon.reference import ReferenceSample
from onboard.observer import _position_offset_into


@dataclass(frozen=True)
class HealthStatus:
    """The verdict at one instant."""

    time_s: float
    """Vehicle time of the verdict (s)."""
    converged: bool
    """Whether the estimate may be flown."""
    reason: str
    """``"ok"``, ``"leader"``, ``"isolated"`` or ``"disagreement"``."""
    live_neighbours: tuple[int, ...]
    """Neighbours heard within the timeout."""
    disagreement_m: float
    """Largest position disagreement with a live neighbour (m); 0 when none is live."""
    newest_age_s: float
    """Age of the newest neighbour sample (s); inf when none was ever heard."""


class HealthMonitor:
    """Tracks when each neighbour was last heard and judges the estimate.

    Parameters
    ----------
    config
        ``neighbour_timeout_s`` and ``disagreement_bound_m`` are used.
    neighbours
        Ids this agent hears (empty for the leader).
    is_leader
        The leader is always "converged".
    start_time_s
        Vehicle time at which listening began: the timeout runs from here
        until the first sample arrives.
    """

    def __init__(self, config: ObserverConfig, neighbours: tuple[int, ...], is_leader: bool,
                 start_time_s: float) -> None:
        self.config = config
        self.neighbours = tuple(neighbours)
        self.is_leader = is_leader
        self._start = float(start_time_s)
        self._heard: dict[int, float] = {}
        self._offset = np.empty(3)  # scratch of assess

    def heard(self, vehicle_id: int, time_s: float) -> None:
        """Record a valid sample of ``vehicle_id`` received at receiver time ``time_s``."""
        if vehicle_id in self.neighbours:
            self._heard[vehicle_id] = max(time_s, self._heard.get(vehicle_id, -np.inf))

    def live(self, time_s: float) -> tuple[int, ...]:
        """Neighbours heard within ``neighbour_timeout_s`` before ``time_s``."""
        limit = self.config.neighbour_timeout_s
        heard = self._heard
        for j in self.neighbours:
            t = heard.get(j)
            if t is None or not time_s - t <= limit:
                break
        else:
            return self.neighbours  # the usual case: everyone is live
        return tuple(j for j in self.neighbours if j in heard and time_s - heard[j] <= limit)

    def assess(self, time_s: float, estimate: ReferenceSample,
               neighbour_samples: Mapping[int, ReferenceSample]) -> HealthStatus:
        """The verdict at ``time_s`` for ``estimate`` given the neighbours' latest samples."""
        heard = self._heard
        age = float(time_s - max(heard.values())) if heard else float("inf")
        if self.is_leader:
            return HealthStatus(time_s, True, "leader", (), 0.0, 0.0)
        live = self.live(time_s)
        if not live:
            return HealthStatus(time_s, False, "isolated", (), 0.0, age)
        own = np.asarray(estimate.position, dtype=float)
        offset = self._offset
        worst = 0.0
        max_age = self.config.max_sample_age_s
        for j in live:
            s = neighbour_samples.get(j)
            if s is None or time_s - s.time_s > max_age:
                continue  # what the observer does not use is not held against it
            _position_offset_into(own, np.asarray(s.position, dtype=float), float(time_s) - s.time_s, offset)
            # sqrt(x·x) is what np.linalg.norm computes for a vector (the same dot product, so the same bits)
            worst = max(worst, math.sqrt(offset.dot(offset)))
        if worst > self.config.disagreement_bound_m:
            return HealthStatus(time_s, False, "disagreement", live, worst, age)
        return HealthStatus(time_s, True, "ok", live, worst, age)
