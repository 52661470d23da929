"""A stand-in for the mission-phase leader plan until the MIQP planner lands.

A smooth rest-to-rest piecewise polynomial through the mission's leader
waypoints: on each gap p(t) = p_a + (p_b − p_a) S(s), s = (t − t_a)/T, with the
degree-9 polynomial S(s) = 126 s⁵ − 420 s⁶ + 540 s⁷ − 315 s⁸ + 70 s⁹ whose
derivatives 1..4 vanish at both ends (so position is continuous up to snap
across waypoints). Yaw follows the same shape between waypoint yaws. Anything
with the same interface — a callable ``time_s -> ReferenceSample`` — can replace
it, e.g. the planner's mission-phase trajectory.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ffcommon.mission import Mission
from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.reference import ReferenceSample

ReferenceSource = Callable[[float], ReferenceSample]
"""A leader reference: vehicle time (s) → reference sample."""

_REST_TO_REST = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0])


def standin_plan(mission: Mission, start_time_s: float = 0.0) -> PiecewisePolynomial:
    """Rest-to-rest polynomial through ``mission.mission_phase`` waypoints (axes x, y, z, ψ).

    Parameters
    ----------
    mission
        A mission with a mission phase of at least two waypoints.
    start_time_s
        Absolute time (s) of the first waypoint.
    """
    if mission.mission_phase is None or len(mission.mission_phase.waypoints) < 2:
        raise ValueError(f"{mission.path}: the stand-in plan needs a mission phase with >= 2 waypoints")
    wps = mission.mission_phase.waypoints
    durations = np.array([b.time_s - a.time_s for a, b in zip(wps[:-1], wps[1:])])
    coeffs = np.zeros((len(wps) - 1, 4, _REST_TO_REST.size))
    for k, (a, b) in enumerate(zip(wps[:-1], wps[1:])):
        start = np.append(a.position_m, a.yaw_rad)
        delta = np.append(b.position_m, b.yaw_rad) - start
        coeffs[k] = np.outer(delta, _REST_TO_REST)
        coeffs[k, :, 0] += start
    return PiecewisePolynomial(start_time_s + wps[0].time_s, durations, coeffs, basis="monomial")


def plan_source(plan: PiecewisePolynomial) -> ReferenceSource:
    """A :data:`ReferenceSource` evaluating a 4-axis (x, y, z, ψ) plan."""

    def source(time_s: float) -> ReferenceSample:
        v = plan.evaluate(time_s, 4)
        return ReferenceSample(float(time_s), v[:, :3].copy(), v[:3, 3].copy())

    return source


def standin_source(mission: Mission, start_time_s: float = 0.0) -> ReferenceSource:
    """:func:`plan_source` of :func:`standin_plan`."""
    return plan_source(standin_plan(mission, start_time_s))
