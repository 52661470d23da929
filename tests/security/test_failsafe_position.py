"""Defect 5 of the issue "Hardening": a failsafe hold (and a landing) acts where the vehicle is, not where the plan
says it should be, so a runaway plan that crosses the geofence is not flown on.

A hold at speed brakes along a reference that leaves the hold point with the measured velocity and comes back to
rest on it; a bare position step would leave the braking to the controller's capped feedback, which overshoots by
many metres and oscillates (at 10 m/s, down to the ground). The unit tests fly a runaway plan through the phase
machine; the process test flies a real agent against simlink up through a geofence ceiling at 4 m/s.
Ports 16250-16499.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ffcommon.trajfile import TrajectoryFile
from onboard.flight import default_failsafe
from onboard.phases import FailsafeAction, FailsafeSettings, Phase, PhaseMachine, rest_to_rest
from tests.security._traj_support import SingleAgent

BASE = 16250
WORKSPACE = "[planner]\nworkspace_min_m = [-100.0, -100.0, -6.0]\n\n"
"""The roulette mission's planner workspace with a low top: the geofence ceiling (2 m above it) is at 8 m."""
FENCE = FailsafeSettings(geofence_min_m=(-20.0, -20.0, -10.0), geofence_max_m=(20.0, 20.0, 1.0))


def _hovering(fs: FailsafeSettings = FENCE) -> PhaseMachine:
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=1.0, failsafe=fs)
    m.arm(0.0)
    m.takeoff(0.0, np.zeros(3), 0.0, 4.0)
    m.tick(1.01, np.array([0.0, 0.0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.HOVER
    return m


def _runaway(m: PhaseMachine, t0: float) -> None:
    """Fly a plan that leaves the fence at 30 m/s (staged unchecked, as a harness without limits does)."""
    poly = rest_to_rest(0.0, 2.0, np.array([0.0, 0.0, -4.0]), np.array([60.0, 0.0, -4.0]), 0.0, 0.0)
    assert m.stage(TrajectoryFile(1, "formation", "t", poly, np.zeros(4))).accepted
    assert m.start("formation", t0, t0).accepted


@pytest.mark.parametrize("action", [FailsafeAction.HOLD, FailsafeAction.HOLD_THEN_LAND])
def test_a_geofence_hold_brakes_from_the_breach_point_and_comes_back(action: FailsafeAction) -> None:
    fs = FailsafeSettings(geofence_min_m=FENCE.geofence_min_m, geofence_max_m=FENCE.geofence_max_m,
                          geofence_action=action, hold_then_land_s=2.0)
    m = _hovering(fs)
    _runaway(m, 1.1)
    m.tick(1.1, np.array([0.0, 0.0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.FORMATION
    t, x = 2.0, 19.0
    while m.phase == Phase.FORMATION:  # the vehicle lags the plan at 10 m/s and crosses x = 20 m
        t, x = t + 0.004, x + 0.04
        planned = m.reference(t).position[0, 0]
        m.tick(t, np.array([x, 0.3, -4.0]), gcs_alive=True, observer_ok=True)
    t_breach = t
    assert planned > 29.0  # the plan was 9 m further out: a hold there flies on
    assert m.phase == Phase.HOVER and "geofence" in m.failsafe_reason and x > 20.0
    ref = m.reference(t_breach)
    assert ref.position[0].tolist() == [19.5, 0.3, -4.0]  # the breach point, 0.5 m inside the fence
    np.testing.assert_allclose(m.reference(t_breach + 0.004).position[1], [10.0, 0.0, 0.0], atol=1e-3)  # as measured
    farthest = 0.0
    while t < t_breach + 15.0 and m.phase == Phase.HOVER:  # the vehicle tracks the braking reference
        t += 0.004
        ref = m.reference(t)
        farthest = max(farthest, float(ref.position[0, 0]))
        m.tick(t, ref.position[0].copy(), gcs_alive=True, observer_ok=True)
    assert sum("geofence breach" in e for e in m.events) == 1  # outside for seconds, acted on once
    if action == FailsafeAction.HOLD_THEN_LAND:  # lands once its hold time is over, though still outside
        assert m.phase == Phase.LANDING and t == pytest.approx(t_breach + 2.0, abs=0.005)
        return
    assert m.phase == Phase.HOVER
    # braked at 5 m/s² at most: the farthest point is 1.14 v²/a beyond, then back at rest on the hold point
    assert farthest == pytest.approx(19.5 + 1.1406 * 10.0 ** 2 / fs.hold_brake_m_s2, abs=0.01)
    end = m.reference(t)
    np.testing.assert_allclose(end.position[0], [19.5, 0.3, -4.0], atol=1e-9)
    assert not end.position[1:].any()


def test_commanded_hold_and_land_act_where_the_vehicle_is() -> None:
    m = _hovering()
    _runaway(m, 1.1)
    m.tick(1.1, np.array([0.0, 0.0, -4.0]), gcs_alive=True, observer_ok=True)
    m.tick(2.1, np.array([2.0, 0.1, -4.2]), gcs_alive=True, observer_ok=True)
    assert m.reference(2.1).position[0, 0] == pytest.approx(30.0)  # the plan is far ahead of the vehicle
    assert m.hold(2.1, "commanded").accepted
    np.testing.assert_allclose(m.reference(2.2).position[0], [2.0, 0.1, -4.2])
    assert m.land(2.2).accepted
    np.testing.assert_allclose(m.reference(2.2).position[0], [2.0, 0.1, -4.2])
    np.testing.assert_allclose(m.reference(20.0).position[0], [2.0, 0.1, 0.05])  # straight down from there


@pytest.fixture(scope="module")
def breach(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[SingleAgent, dict, list[str]]]:
    """A take-off to 10 m through a geofence ceiling at 8 m (workspace up to 6 m); the agent's log after 12 s."""
    a = SingleAgent(tmp_path_factory.mktemp("failsafe"), BASE, {"[controller]": WORKSPACE + "[controller]"})
    try:
        link = a.link
        a.fly(60.0)
        link.arm()
        link.takeoff(10.0)
        t0 = link._clock()  # noqa: SLF001
        a.pump_until(lambda: any("geofence breach" in t for t in a.texts_since(t0)), 60.0)
        t_hold = link.telemetry.time_boot_s
        a.pump_until(lambda: link.telemetry.time_boot_s > t_hold + 12.0, 120.0)
        texts = a.texts_since(t0)
    finally:
        a.close()
    log = dict(np.load(Path(a.layout.agents_dir) / "agent_1.npz"))
    yield a, log, texts


@pytest.mark.slow
def test_the_geofence_hold_brakes_at_the_breach_point_and_stays_inside(breach: tuple[SingleAgent, dict, list[str]]
                                                                      ) -> None:
    agent, log, texts = breach
    fence = default_failsafe(agent.mission)
    top = fence.geofence_min_m[2]  # NED: the ceiling is the lowest z (-8 m)
    t, z = log["time_s"], log["position_ned"][:, 2]
    k = int(np.argmax(z < top))  # the period the vehicle crossed the ceiling
    assert k > 0 and log["phase"][k] == Phase.HOVER and log["phase"][k - 1] == Phase.TAKEOFF
    hold = log["reference"][k, 0:3]
    inside = np.clip(log["position_ned"][k], np.add(fence.geofence_min_m, 0.5), np.subtract(fence.geofence_max_m, 0.5))
    assert hold.tolist() == inside.tolist()  # the measured breach point, 0.5 m below the ceiling
    speed = float(np.linalg.norm(log["position_ned"][k] - log["position_ned"][k - 12]) / (t[k] - t[k - 12]))
    assert 3.0 < speed < 6.0  # climbing through the ceiling at speed
    peak = float(-z[k:].min())
    reach = 1.1406 * speed ** 2 / 5.0  # the braking reference's farthest point beyond the hold point (m)
    assert -hold[2] + 0.5 * reach < peak < -hold[2] + reach + 0.3  # braked along the reference, not past it
    np.testing.assert_allclose(log["reference"][-1, 0:3], hold, atol=1e-9)  # the reference: at rest on it
    assert not log["reference"][-1, 3:15].any()
    np.testing.assert_allclose(log["position_ned"][-1], hold, atol=0.05)  # back, at rest, inside the fence
    assert sum("failsafe: geofence breach" in x for x in texts) == 1  # one breach, one action
