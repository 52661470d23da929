"""Motor-model inversion with stopped rotors: readings of 0 (the sensor clips there) never divide by zero.

Newton on ``G1 ω² + G2 (ω − ω_now)/τ_m = ν`` used to start from the
readings; at ω_i = 0 rotor i's Jacobian column is G2's alone (rank 3 with two
stopped rotors, rank 1 with four), the 4×4 solve had no pivot guard and the
kernel raised ZeroDivisionError.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ffcommon.actuators import rotor_speed_command
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import VehicleParams, allocation_matrix, load_mission, yaw_inertia_matrix
from ffcommon.quaternion import from_euler_zyx
from ffcommon.reference import ReferenceSample
from onboard.indi import IndiController, _solve4, allocate, invert_motor_model
from onboard.smc import SmcController
from simlink.world import World

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "roulette.toml"


def _jacobian(vehicle: VehicleParams, omega: np.ndarray, tau_m: float) -> np.ndarray:
    """``2 G1 diag(ω) + G2/τ_m``, the Jacobian of the motor model at ω."""
    return 2.0 * allocation_matrix(vehicle) * omega[None, :] + yaw_inertia_matrix(vehicle) / tau_m


def _stopped_measurement(vehicle: VehicleParams, **changes: object) -> Measurement:
    """Level hover pose at 4 m with every rotor reading 0, fields replaced by ``changes``."""
    meas = Measurement(time_s=0.0, accel_frd=np.array([0.0, 0.0, -GRAVITY_M_S2]), gyro_frd=np.zeros(3),
                       position_ned=np.array([0.0, 0.0, -4.0]), velocity_ned=np.zeros(3),
                       quaternion=from_euler_zyx(0.0, 0.0, 0.0), rotor_speeds_rad_s=np.zeros(4))
    return replace(meas, **changes)


@pytest.mark.parametrize("stopped", [(0, 1), (0, 1, 2, 3)])
def test_solve4_gives_no_step_for_a_singular_matrix(stopped: tuple[int, ...]) -> None:
    v = load_mission(MISSION).vehicle
    omega = np.full(4, 500.0)
    omega[list(stopped)] = 0.0
    jac = _jacobian(v, omega, v.motor_time_constant_s)
    assert np.linalg.matrix_rank(jac) == (3 if len(stopped) == 2 else 1)
    x, regular = _solve4(jac, np.array([0.1, -0.2, 0.3, 4.0]))
    assert not regular
    np.testing.assert_array_equal(x, np.zeros(4))
    x, regular = _solve4(np.zeros((4, 4)), np.ones(4))
    assert not regular
    np.testing.assert_array_equal(x, np.zeros(4))


def test_solve4_solves_a_regular_matrix() -> None:
    v = load_mission(MISSION).vehicle
    jac = _jacobian(v, np.array([300.0, 450.0, 600.0, 750.0]), v.motor_time_constant_s)
    b = np.array([0.1, -0.2, 0.3, 4.0])
    x, regular = _solve4(jac, b)
    assert regular
    np.testing.assert_allclose(x, np.linalg.solve(jac, b), rtol=1e-12)


@pytest.mark.parametrize("stopped", [(0,), (1, 2), (0, 1, 2, 3)])
def test_inversion_from_stopped_rotors_recovers_rotor_speeds(stopped: tuple[int, ...]) -> None:
    # the rotors spin up from the readings: ν = G1 ω² + G2 (ω − ω_now)/τ_m, solved back for ω
    v = load_mission(MISSION).vehicle
    g1, g2 = allocation_matrix(v), yaw_inertia_matrix(v)
    tau_m = v.motor_time_constant_s / 4.0
    rng = np.random.default_rng(7)
    for _ in range(100):
        w = rng.uniform(300.0, 700.0, 4)
        w_now = w + rng.normal(scale=20.0, size=4)
        w_now[list(stopped)] = 0.0
        nu = g1 @ (w * w) + g2 @ (w - w_now) / tau_m
        out = np.zeros(4)
        sat, yaw_scale = allocate(nu, w_now, g1, np.linalg.inv(g1), g2, tau_m, v.rotor_speed_min_rad_s,
                                  v.rotor_speed_max_rad_s, out)
        assert not sat and yaw_scale == 1.0
        # five Newton iterations from far off (a stopped rotor's reading is raised only to ω_min): within 0.04 %
        np.testing.assert_allclose(out, w, rtol=4e-4)


def test_inversion_from_stopped_rotors_with_zero_wrench_and_zero_omega_min() -> None:
    # ν = 0 from ω_now = 0: the readings have the smaller residual, so Newton started at them (rank-1 Jacobian)
    v = load_mission(MISSION).vehicle
    g1, g2 = allocation_matrix(v), yaw_inertia_matrix(v)
    for omega_min in (v.rotor_speed_min_rad_s, 0.0):
        out = np.zeros(4)
        sat, _ = allocate(np.zeros(4), np.zeros(4), g1, np.linalg.inv(g1), g2, v.motor_time_constant_s,
                          omega_min, v.rotor_speed_max_rad_s, out)
        assert sat == (omega_min > 0.0)
        assert np.all((out >= omega_min) & (out <= v.rotor_speed_max_rad_s))
        w = invert_motor_model(np.zeros(4), np.zeros(4), g1, g2, v.motor_time_constant_s, omega_min)
        assert np.all(np.isfinite(w))


@pytest.mark.parametrize("changes", [
    {"quaternion": from_euler_zyx(0.1, 0.0, 0.0)},  # rolled right
    {"gyro_frd": np.array([0.0, 0.0, 0.1])},  # yawing
    {"velocity_ned": np.array([0.5, 0.0, 0.0])},
], ids=["tilted", "yawing", "moving"])
def test_update_with_all_rotors_reading_zero_commands_within_limits(changes: dict[str, np.ndarray]) -> None:
    m = load_mission(MISSION)
    v = m.vehicle
    meas = _stopped_measurement(v, **changes)
    c = IndiController(v, m.controller.indi, m.sim.control_rate_hz)
    c.reset(meas)
    u = c.update(meas, ReferenceSample.hover(0.0, meas.position_ned))
    assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0))
    w = c.diagnostics.rotor_speed_command_rad_s
    assert np.all((w >= v.rotor_speed_min_rad_s) & (w <= v.rotor_speed_max_rad_s))
    np.testing.assert_array_equal(rotor_speed_command(u, v, True), w)
    if "quaternion" in changes:
        # the roll is still corrected: negative roll moment, rotors 1 and 4 (left) faster than 2 and 3
        assert c.diagnostics.commanded_wrench[0] < 0.0
        assert w[0] + w[3] > w[1] + w[2]


def test_update_with_all_rotors_reading_zero_and_a_position_error_tilts_toward_it() -> None:
    m = load_mission(MISSION)
    v = m.vehicle
    meas = _stopped_measurement(v)
    c = IndiController(v, m.controller.indi, m.sim.control_rate_hz)
    c.reset(meas)
    ref = ReferenceSample.hover(0.0, meas.position_ned + np.array([1.0, 0.0, -1.0]))
    for _ in range(5):
        u = c.update(meas, ref)
        assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0))
    d = c.diagnostics
    assert d.commanded_tilt_rad > 0.1
    # pitch forward (negative pitch moment): rear rotors 2 and 4 faster than front rotors 1 and 3
    assert d.commanded_wrench[1] < 0.0
    w = d.rotor_speed_command_rad_s
    assert w[1] + w[3] > w[0] + w[2]
    assert np.all((w >= v.rotor_speed_min_rad_s) & (w <= v.rotor_speed_max_rad_s))


@pytest.mark.parametrize("controller", ["indi", "smc"])
@pytest.mark.parametrize("stopped", [(1,), (0, 2)], ids=["rotor 2", "rotors 1 and 3"])
def test_rotor_readings_dropping_to_zero_in_flight_keep_commands_finite(controller: str,
                                                                        stopped: tuple[int, ...]) -> None:
    # closed loop in hover; from 0.5 s on the readings of the stopped rotors are 0 (the rotors themselves
    # still follow their commands: only what the controller sees stops)
    m = load_mission(MISSION)
    vid = m.team.leader
    world = World(m, (vid,), seed=m.sim.seed)
    hold = np.array([0.0, 0.0, -5.0])
    world.set_initial_state(vid, hold, hover=True)
    c = (IndiController(m.vehicle, m.controller.indi, m.sim.control_rate_hz) if controller == "indi"
         else SmcController(m.vehicle, m.controller.smc, m.sim.control_rate_hz))
    c.reset(world.sensors(vid))
    ref = ReferenceSample.hover(0.0, hold)
    worst = 0.0
    while world.time_s < 2.0:
        meas = world.sensors(vid)
        if world.time_s >= 0.5:
            w = meas.rotor_speeds_rad_s.copy()
            w[list(stopped)] = 0.0
            meas = replace(meas, rotor_speeds_rad_s=w)
        u = c.update(meas, ref)
        assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0)), (world.time_s, u)
        world.step({vid: u}, {vid: True})
        worst = max(worst, float(np.linalg.norm(world.state_array()[0, 0:3] - hold)))
    assert worst < 4.0, worst  # misled, but still flying near the hold point
    assert len(world.collisions) == 0, world.collisions
