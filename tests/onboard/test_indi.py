"""INDI controller: motor inversion, saturation, equilibrium, gains from the mission file, input checks."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ffcommon.actuators import rotor_speed_command
from ffcommon.errors import MissionError
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import allocation_matrix, load_mission, yaw_inertia_matrix
from ffcommon.quaternion import from_euler_zyx, to_rotation_matrix
from ffcommon.reference import ReferenceSample
from onboard.errors import ControllerInputError, ControllerNotResetError
from onboard.indi import IndiController, allocate, attitude_error, predict_pose

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "roulette.toml"


def _hover_measurement(vehicle, position=(0.0, 0.0, -4.0), yaw=0.0) -> Measurement:
    w = vehicle.hover_rotor_speed_rad_s
    return Measurement(time_s=0.0, accel_frd=np.array([0.0, 0.0, -GRAVITY_M_S2]), gyro_frd=np.zeros(3),
                       position_ned=np.array(position, dtype=float), velocity_ned=np.zeros(3),
                       quaternion=from_euler_zyx(0.0, 0.0, yaw), rotor_speeds_rad_s=np.full(4, w))


def _matrices(vehicle):
    g1 = allocation_matrix(vehicle)
    return g1, np.linalg.inv(g1), yaw_inertia_matrix(vehicle)


def test_motor_inversion_recovers_rotor_speeds() -> None:
    v = load_mission(MISSION).vehicle
    g1, g1inv, g2 = _matrices(v)
    rng = np.random.default_rng(5)
    tau_m = v.motor_time_constant_s / 4.0
    for _ in range(200):
        w = rng.uniform(300.0, 700.0, 4)
        w_now = w + rng.normal(scale=20.0, size=4)
        nu = g1 @ (w * w) + g2 @ (w - w_now) / tau_m
        out = np.zeros(4)
        sat, yaw_scale = allocate(nu, w_now, g1, g1inv, g2, tau_m, v.rotor_speed_min_rad_s,
                                  v.rotor_speed_max_rad_s, out)
        assert not sat and yaw_scale == 1.0
        np.testing.assert_allclose(out, w, atol=1e-6)


def test_yaw_moment_is_given_up_first() -> None:
    v = load_mission(MISSION).vehicle
    g1, g1inv, g2 = _matrices(v)
    w_h = v.hover_rotor_speed_rad_s
    nu = g1 @ np.full(4, w_h ** 2)
    nu[0] = 0.05  # roll moment, feasible
    nu[2] = 0.5  # yaw moment far beyond what the rotors can give
    out = np.zeros(4)
    sat, yaw_scale = allocate(nu, np.full(4, w_h), g1, g1inv, np.zeros((4, 4)), v.motor_time_constant_s,
                              v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s, out)
    assert sat and 0.0 < yaw_scale < 1.0
    achieved = g1 @ (out * out)
    np.testing.assert_allclose(achieved[[0, 1, 3]], nu[[0, 1, 3]], rtol=1e-9, atol=1e-9)
    assert achieved[2] == pytest.approx(yaw_scale * nu[2], rel=1e-9)
    assert out.min() >= v.rotor_speed_min_rad_s - 1e-9 and out.max() <= v.rotor_speed_max_rad_s + 1e-9


def test_infeasible_thrust_is_shifted_not_dropped_to_nan() -> None:
    v = load_mission(MISSION).vehicle
    g1, g1inv, g2 = _matrices(v)
    nu = np.array([0.0, 0.0, 0.0, 2.0 * v.max_total_thrust_n])
    out = np.zeros(4)
    sat, _ = allocate(nu, np.full(4, 500.0), g1, g1inv, g2, 0.02, v.rotor_speed_min_rad_s,
                      v.rotor_speed_max_rad_s, out)
    assert sat
    np.testing.assert_allclose(out, v.rotor_speed_max_rad_s)


def test_hover_equilibrium_commands_hover_speed() -> None:
    m = load_mission(MISSION)
    c = IndiController(m.vehicle, m.controller.indi, m.sim.control_rate_hz)
    meas = _hover_measurement(m.vehicle)
    c.reset(meas)
    ref = ReferenceSample.hover(0.0, meas.position_ned)
    for _ in range(5):
        u = c.update(meas, ref)
    np.testing.assert_allclose(rotor_speed_command(u, m.vehicle, True), m.vehicle.hover_rotor_speed_rad_s, rtol=1e-9)
    d = c.diagnostics
    assert not d.saturated
    assert d.thrust_n == pytest.approx(m.vehicle.mass_kg * GRAVITY_M_S2, rel=1e-9)
    assert d.commanded_tilt_rad == pytest.approx(0.0, abs=1e-12)


def test_position_error_tilts_the_thrust_toward_the_reference() -> None:
    m = load_mission(MISSION)
    c = IndiController(m.vehicle, m.controller.indi, m.sim.control_rate_hz)
    meas = _hover_measurement(m.vehicle)
    c.reset(meas)
    u = c.update(meas, ReferenceSample.hover(0.0, meas.position_ned + [1.0, 0.0, 0.0]))
    w = rotor_speed_command(u, m.vehicle, True)
    # pitch forward (nose down, negative pitch moment): rear rotors 2, 4 faster than front rotors 1, 3
    assert w[1] + w[3] > w[0] + w[2]
    assert c.diagnostics.commanded_tilt_rad > 0.1


def test_feedforward_switch_changes_the_command_for_a_jerk_reference() -> None:
    m = load_mission(MISSION)
    meas = _hover_measurement(m.vehicle)
    p = np.zeros((5, 3))
    p[0] = meas.position_ned
    p[3] = [20.0, 0.0, 0.0]
    ref = ReferenceSample(0.0, p, np.zeros(3))
    outs = []
    for ff in (True, False):
        c = IndiController(m.vehicle, replace(m.controller.indi, feedforward=ff), m.sim.control_rate_hz)
        c.reset(meas)
        outs.append(c.update(meas, ref))
    assert not np.allclose(outs[0], outs[1])
    c = IndiController(m.vehicle, replace(m.controller.indi, feedforward=False), m.sim.control_rate_hz)
    c.reset(meas)
    np.testing.assert_allclose(c.update(meas, ReferenceSample.hover(0.0, meas.position_ned)), outs[1])


def test_attitude_error_separates_tilt_and_yaw() -> None:
    rot = np.eye(3)
    tilted = to_rotation_matrix(from_euler_zyx(0.2, 0.0, 0.0))
    xi, _ = attitude_error(rot, tilted[:, 2].copy(), tilted[:, 0].copy())
    np.testing.assert_allclose(xi, [0.2, 0.0, 0.0], atol=1e-12)
    yawed = to_rotation_matrix(from_euler_zyx(0.0, 0.0, 0.7))
    xi, _ = attitude_error(rot, yawed[:, 2].copy(), yawed[:, 0].copy())
    np.testing.assert_allclose(xi, [0.0, 0.0, 0.7], atol=1e-12)
    xi, _ = attitude_error(rot, np.array([0.0, 0.0, 1.0]), np.array([-1.0, 0.0, 0.0]))
    assert abs(xi[2]) == pytest.approx(np.pi)


def test_pose_prediction_compensates_latency() -> None:
    rot = to_rotation_matrix(from_euler_zyx(0.1, -0.2, 0.3))
    gyro = np.array([0.5, -1.0, 0.2])
    acc_ned = np.array([1.0, -2.0, 0.5])
    f = rot.T @ (acc_ned - [0.0, 0.0, GRAVITY_M_S2])
    dt = 0.004
    r2, p2, v2 = predict_pose(rot, np.array([1.0, 2.0, -4.0]), np.array([3.0, 0.0, -1.0]), f, gyro, dt)
    np.testing.assert_allclose(v2, [3.0, 0.0, -1.0] + acc_ned * dt, atol=1e-12)
    np.testing.assert_allclose(p2, [1.0, 2.0, -4.0] + np.array([3.0, 0.0, -1.0]) * dt + 0.5 * acc_ned * dt ** 2,
                               atol=1e-12)
    np.testing.assert_allclose(rot.T @ (r2 - rot) / dt, np.array([[0, -0.2, -1.0], [0.2, 0, -0.5], [1.0, 0.5, 0]]),
                               atol=5e-3)


def test_update_before_reset_and_bad_shapes_are_rejected() -> None:
    m = load_mission(MISSION)
    c = IndiController(m.vehicle, m.controller.indi, m.sim.control_rate_hz)
    meas = _hover_measurement(m.vehicle)
    with pytest.raises(ControllerNotResetError):
        c.update(meas, ReferenceSample.hover(0.0, meas.position_ned))
    with pytest.raises(ControllerInputError, match="quaternion"):
        c.reset(replace(meas, quaternion=np.ones(3)))
    with pytest.raises(ControllerInputError, match="control_rate_hz"):
        IndiController(m.vehicle, m.controller.indi, 0.0)


def test_gains_come_from_the_mission_file(tmp_path: Path) -> None:
    text = MISSION.read_text(encoding="utf-8").replace(
        '[controller]\nkind = "indi"',
        '[controller]\nkind = "indi"\n[controller.indi]\nk_x = [10.0, 11.0, 12.0]\nk_xi = [100.0, 100.0, 40.0]\n'
        'filter_cutoff_hz = 25.0\nfeedforward = false\nmotor_speed_gain = 1.5\n'
        '[controller.smc]\nsurface = [125.0, 75.0, 15.0]\nboundary_layer = 0.7')
    path = tmp_path / "gains.toml"
    path.write_text(text, encoding="utf-8")
    m = load_mission(path)
    g = m.controller.indi
    np.testing.assert_allclose(g.k_x, [10.0, 11.0, 12.0])
    np.testing.assert_allclose(g.k_xi, [100.0, 100.0, 40.0])
    assert g.filter_cutoff_hz == 25.0 and g.feedforward is False and g.motor_speed_gain == 1.5
    np.testing.assert_allclose(m.controller.smc.surface, [125.0, 75.0, 15.0])
    assert m.controller.smc.boundary_layer == 0.7
    c = IndiController(m.vehicle, g, m.sim.control_rate_hz)
    assert c.gains.k_x[1] == 11.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("k_x = [10.0, 11.0, 12.0]", "k_x = [10.0, -1.0, 12.0]"), encoding="utf-8")
    with pytest.raises(MissionError, match="controller.indi.k_x"):
        load_mission(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text(text.replace("motor_speed_gain", "motor_sped_gain"), encoding="utf-8")
    with pytest.raises(MissionError, match="motor_sped_gain"):
        load_mission(typo)


def test_make_controller_builds_the_missions_controller_with_its_latency() -> None:
    from onboard.controllers import make_controller, pose_latency
    from onboard.smc import SmcController

    m = load_mission(MISSION)
    c = make_controller(m)
    assert isinstance(c, IndiController) and c.gains.feedforward
    assert c.pose_latency_s == pytest.approx(0.004) == pytest.approx(pose_latency(m))
    assert make_controller(m, feedforward=False).gains.feedforward is False
    assert isinstance(make_controller(m, "smc"), SmcController)
    with pytest.raises(ControllerInputError, match="kind"):
        make_controller(m, "pid")
    with pytest.raises(ControllerInputError, match="feedforward"):
        make_controller(m, "smc", feedforward=False)
