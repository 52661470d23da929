"""The agent's phase machine: nominal sequence, refusals, failsafes."""

from __future__ import annotations

import numpy as np
import pytest

from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.quaternion import from_euler_zyx, to_euler_zyx
from ffcommon.reference import ReferenceSample
from ffcommon.trajfile import TrajectoryFile
from onboard.phases import (Drive, FailsafeAction, FailsafeSettings, Phase, PhaseMachine, _ProfileSampler,
                            rest_to_rest, sample_polynomial)


def _traj(vid: int, phase: str, p0: np.ndarray, p1: np.ndarray, duration: float) -> TrajectoryFile:
    poly = rest_to_rest(0.0, duration, p0, p1, 0.0, 0.0)
    return TrajectoryFile(vehicle_id=vid, phase=phase, mission_name="t", polynomial=poly, formation_offset=np.zeros(4))


def _airborne(machine: PhaseMachine, t: float = 0.0) -> float:
    assert machine.arm(t).accepted
    assert machine.takeoff(t, np.zeros(3), 0.0, 4.0).accepted
    t += 4.01
    machine.tick(t, np.array([0, 0, -4.0]), gcs_alive=True, observer_ok=True)
    assert machine.phase == Phase.HOVER
    return t


def test_rest_to_rest_endpoints() -> None:
    p = rest_to_rest(2.0, 3.0, np.zeros(3), np.array([1.0, 2.0, -3.0]), 0.0, 0.5)
    np.testing.assert_allclose(p.evaluate(2.0)[0], [0, 0, 0, 0], atol=1e-12)
    end = p.evaluate(5.0 - 1e-9)
    np.testing.assert_allclose(end[0], [1, 2, -3, 0.5], atol=1e-6)
    np.testing.assert_allclose(end[1:4], 0.0, atol=1e-5)


def test_nominal_leader_sequence() -> None:
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=4.0)
    assert m.drive() == Drive.OFF
    assert not m.takeoff(0.0, np.zeros(3), 0.0, 4.0).accepted  # not armed
    t = _airborne(m)
    ref = m.reference(t)
    assert ref is not None and ref.position[0, 2] == pytest.approx(-4.0, abs=1e-6)
    assert m.stage(_traj(1, "formation", np.array([0, 0, -4.0]), np.array([6, 0, -4.0]), 5.0)).accepted
    assert m.stage(_traj(1, "mission", np.array([6, 0, -4.0]), np.array([20, 0, -4.0]), 10.0)).accepted
    assert m.start("formation", t + 1.0, t).accepted
    assert m.start("mission", t + 6.0, t).accepted
    m.tick(t + 0.5, np.array([0, 0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.HOVER
    m.tick(t + 1.0, np.array([0, 0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.FORMATION
    mid = m.reference(t + 3.5)
    assert mid is not None and 0.0 < mid.position[0, 0] < 6.0
    m.tick(t + 6.0, np.array([6, 0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.MISSION
    m.tick(t + 16.1, np.array([20, 0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.HOVER_TARGET
    assert m.land(t + 17.0).accepted and m.phase == Phase.LANDING
    for k in range(200):
        m.tick(t + 17.0 + 0.1 * k, np.array([20, 0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.IDLE


def test_refusals() -> None:
    m = PhaseMachine(2, False, np.array([1.0, 0, 0, 0]), climb_time_s=2.0)
    t = _airborne(m)
    assert not m.start("formation", t + 1.0, t).accepted  # nothing staged
    assert not m.stage(_traj(3, "formation", np.zeros(3), np.ones(3), 1.0)).accepted  # other vehicle
    assert not m.stage(_traj(2, "mission", np.zeros(3), np.ones(3), 1.0)).accepted  # follower mission file
    assert not m.start("mission", t - 1.0, t, 10.0).accepted  # past
    assert not m.disarm(t).accepted  # in flight
    assert m.disarm(t, force=True).accepted and m.phase == Phase.IDLE


def test_follower_tracks_estimate_plus_offset_and_observer_failsafe() -> None:
    fs = FailsafeSettings(observer_loss_action=FailsafeAction.HOLD_THEN_LAND, hold_then_land_s=2.0)
    m = PhaseMachine(2, False, np.array([3.5, -3.5, 0.0, 0.0]), climb_time_s=2.0, failsafe=fs)
    t = _airborne(m)
    assert m.start("mission", t + 0.1, t, 10.0).accepted
    m.tick(t + 0.1, np.array([13.4, -3.4, -4.1]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.MISSION and m.follows_observer
    est = ReferenceSample.hover(t + 0.1, np.array([10.0, 0.0, -4.0]))
    ref = m.reference(t + 0.1, est)
    np.testing.assert_allclose(ref.position[0], [13.5, -3.5, -4.0])
    m.tick(t + 0.2, np.array([13.4, -3.4, -4.1]), gcs_alive=True, observer_ok=False)
    assert m.phase == Phase.HOVER and "observer" in m.failsafe_reason
    np.testing.assert_allclose(m.reference(t + 0.3).position[0], [13.4, -3.4, -4.1])  # where it is, not the plan
    m.tick(t + 2.3, np.zeros(3), gcs_alive=True, observer_ok=False)
    assert m.phase == Phase.LANDING


@pytest.mark.parametrize("action,expected", [(FailsafeAction.CONTINUE, Phase.FORMATION),
                                             (FailsafeAction.HOLD, Phase.HOVER),
                                             (FailsafeAction.LAND, Phase.LANDING)])
def test_gcs_loss_actions(action: FailsafeAction, expected: Phase) -> None:
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=2.0, failsafe=FailsafeSettings(gcs_loss_action=action))
    t = _airborne(m)
    m.stage(_traj(1, "formation", np.array([0, 0, -4.0]), np.array([6, 0, -4.0]), 5.0))
    m.start("formation", t, t)
    m.tick(t, np.array([0, 0, -4.0]), gcs_alive=True, observer_ok=True)
    m.tick(t + 1.0, np.array([0, 0, -4.0]), gcs_alive=False, observer_ok=True)
    assert m.phase == expected
    assert "GCS link lost" in m.failsafe_reason


def test_geofence_hold() -> None:
    fs = FailsafeSettings(geofence_min_m=(-5, -5, -6), geofence_max_m=(5, 5, 0), geofence_action=FailsafeAction.LAND)
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=2.0, failsafe=fs)
    t = _airborne(m)
    m.tick(t + 0.1, np.array([6.0, 0.0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.LANDING and "geofence" in m.failsafe_reason


def test_polynomial_start_offset_respected() -> None:
    poly = PiecewisePolynomial(0.5, np.array([2.0]), np.zeros((1, 4, 6)))
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=1.0)
    t = _airborne(m)
    m.stage(TrajectoryFile(1, "formation", "t", poly, np.zeros(4)))
    m.start("formation", t + 1.0, t)
    m.tick(t + 1.0, np.zeros(3), gcs_alive=True, observer_ok=True)
    assert m._profile is not None and m._profile.start_time_s == pytest.approx(t + 1.5)


def test_scheduled_takeoff_then_phases_from_the_ground() -> None:
    m = PhaseMachine(1, True, np.zeros(4), climb_time_s=4.0)
    assert not m.start("formation", 3.0, 0.0).accepted  # nothing scheduled, on the ground
    assert not m.schedule_takeoff(5.0, 1.0, 4.0).accepted  # in the past
    assert m.schedule_takeoff(0.0, 1.0, 4.0).accepted
    m.stage(_traj(1, "formation", np.array([0, 0, -4.0]), np.array([6, 0, -4.0]), 5.0))
    assert not m.start("formation", 4.0, 0.0).accepted  # before the climb is over
    assert m.start("formation", 6.0, 0.0).accepted
    m.tick(0.4, np.zeros(3), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.IDLE and m.drive() == Drive.OFF
    m.tick(0.6, np.zeros(3), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.ARMED and m.drive() == Drive.IDLE
    m.tick(1.0, np.array([0.0, 0.0, 0.0]), gcs_alive=True, observer_ok=True, measured_yaw=0.2)
    assert m.phase == Phase.TAKEOFF
    assert m.reference(1.0).yaw[0] == pytest.approx(0.2)
    m.tick(5.0, np.array([0.0, 0.0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.HOVER
    m.tick(6.0, np.array([0.0, 0.0, -4.0]), gcs_alive=True, observer_ok=True)
    assert m.phase == Phase.FORMATION


@pytest.mark.parametrize("basis", ["bernstein", "monomial"])
def test_profile_sampler_is_bit_identical_to_sample_polynomial(basis: str) -> None:
    """The per-period sampler evaluates exactly like PiecewisePolynomial.evaluate, inside, on and outside."""
    rng = np.random.default_rng(3)
    poly = PiecewisePolynomial(2.5, rng.uniform(0.3, 2.0, 4), rng.standard_normal((4, 4, 10)), basis)
    sampler = _ProfileSampler(poly)
    times = np.concatenate((rng.uniform(1.0, poly.end_time_s + 1.0, 300), poly.breaks_s, [poly.end_time_s + 5.0]))
    for t in times:
        a, b = sample_polynomial(poly, float(t)), sampler.sample(float(t))
        assert a.time_s == b.time_s
        assert np.array_equal(a.position, b.position) and np.array_equal(a.yaw, b.yaw)


def test_scheduled_takeoff_yaw_from_quaternion() -> None:
    m = PhaseMachine(1, True, np.zeros(4), 2.0)
    m.schedule_takeoff(0.0, 1.0, 2.0)
    q = from_euler_zyx(0.0, 0.0, 0.7)
    m.tick(1.0, np.zeros(3), gcs_alive=True, observer_ok=True, measured_quaternion=q)
    assert m.phase == Phase.TAKEOFF
    assert m.reference(1.0).yaw[0] == to_euler_zyx(q)[2]
