"""The vehicle model: kernel vs plain-NumPy reference, equilibria, invariants, convergence, ground contact."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ffcommon import quaternion as quat
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import allocation_matrix, yaw_inertia_matrix
from simlink import dynamics as dyn
from simlink.world import World
from tests.simlink.simhelpers import case_study, quiet

G = GRAVITY_M_S2


def _random_state(rng: np.random.Generator, wmax: float) -> np.ndarray:
    y = dyn.initial_state(rng.uniform(-5, 5, 3) - [0, 0, 10], 0.0, rng.uniform(-3, 3, 3), 0.0)
    y[dyn.QUAT] = quat.normalize(rng.normal(size=4))
    y[dyn.RATES] = rng.uniform(-4, 4, 3)
    y[dyn.ROTORS] = rng.uniform(0.2, 0.9, 4) * wmax
    return y


def _run(y0: np.ndarray, omega_c: np.ndarray, model: dyn.ModelArrays, t0: float, h: float, steps: int,
         extra: np.ndarray | None = None) -> np.ndarray:
    """The numba kernel on one airborne vehicle."""
    st = y0[None].copy()
    landed = np.zeros(1, dtype=bool)
    ex = np.zeros((1, 6)) if extra is None else extra[None].copy()
    traj = np.zeros((1, steps + 1, 3))
    acc = np.zeros((1, 6))
    dyn.integrate(st, omega_c[None].copy(), landed, model.params, model.g1, model.g2, model.sinusoids, ex,
                  t0, h, steps, traj, acc, np.zeros(1))
    return st[0]


def test_kernel_matches_numpy_reference_with_every_term_on() -> None:
    m = case_study()
    vehicle = dataclasses.replace(m.vehicle, rotor_drag_coefficient=0.05)
    model = dyn.model_arrays(vehicle, m.disturbances)
    rng = np.random.default_rng(11)
    for _ in range(5):
        y = _random_state(rng, vehicle.rotor_speed_max_rad_s)
        wc = rng.uniform(0.1, 1.0, 4) * vehicle.rotor_speed_max_rad_s
        extra = rng.normal(size=6) * [1, 1, 1, 0.02, 0.02, 0.02]
        got = _run(y, wc, model, 1.3, 1e-3, 8, extra)
        want = dyn.rk4_reference(y, wc, model, 1.3, 1e-3, 8, extra)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert np.abs(got - y).max() > 1e-3  # the state did move


def test_derivative_kernel_matches_reference_and_g1_g2_form() -> None:
    m = case_study()
    vehicle = dataclasses.replace(m.vehicle, rotor_drag_coefficient=0.1)
    model = dyn.model_arrays(vehicle, m.disturbances)
    rng = np.random.default_rng(5)
    y = _random_state(rng, vehicle.rotor_speed_max_rad_s)
    wc = rng.uniform(0.1, 1.0, 4) * vehicle.rotor_speed_max_rad_s
    extra = np.array([0.3, -0.1, 0.2, 0.01, -0.02, 0.005])
    out = np.zeros((1, 6))
    dyn.derivatives(y[None].copy(), wc[None].copy(), np.zeros(1, dtype=bool), model.params, model.g1, model.g2,
                    model.sinusoids, extra[None].copy(), 0.8, out)
    f, mu = dyn.disturbance_reference(model.sinusoids, 0.8)
    ref = dyn.derivative_reference(y, wc, model, f + extra[:3], mu + extra[3:])
    np.testing.assert_allclose(out[0, :3], ref[dyn.VEL], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[0, 3:], ref[dyn.RATES], rtol=1e-12, atol=1e-12)
    # Independent statement of the wrench: [μ; T] = G1 ω² + G2 ω̇, thrust along −b_z.
    om = y[dyn.ROTORS]
    om_dot = (wc - om) / vehicle.motor_time_constant_s
    wrench = allocation_matrix(vehicle) @ om ** 2 + yaw_inertia_matrix(vehicle) @ om_dot
    r = quat.to_rotation_matrix(y[dyn.QUAT])
    vb = r.T @ y[dyn.VEL]
    drag = r @ (-0.1 * np.array([vb[0], vb[1], 0.0]))
    v_dot = np.array([0, 0, G]) + (r @ [0, 0, -wrench[3]] + f + extra[:3] + drag) / vehicle.mass_kg
    j = vehicle.inertia_kg_m2
    w = y[dyn.RATES]
    w_dot = (wrench[:3] + mu + extra[3:] - np.cross(w, j * w)) / j
    np.testing.assert_allclose(out[0, :3], v_dot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[0, 3:], w_dot, rtol=1e-12, atol=1e-12)


def test_hover_equilibrium_drifts_less_than_a_millimetre_in_10_s() -> None:
    m = quiet()
    world = World(m, [1])
    start = np.array([2.0, -1.0, -4.0])
    world.set_initial_state(1, start, yaw_rad=0.7, hover=True)
    for _ in range(int(round(10.0 / world.control_period_s))):
        world.step({}, {})
    s = world.state(1)
    assert world.time_s == pytest.approx(10.0)
    assert np.linalg.norm(s.position_ned - start) < 1e-3
    assert np.abs(s.body_rates_frd).max() < 1e-9
    assert quat.tilt_angle(s.quaternion) < 1e-9
    np.testing.assert_allclose(s.rotor_speeds_rad_s, m.vehicle.hover_rotor_speed_rad_s, rtol=1e-12)
    assert not s.landed and s.armed


def test_free_fall_with_rotors_stopped_matches_g() -> None:
    world = World(quiet(), [1])
    world.set_initial_state(1, [0.0, 0.0, -100.0], velocity_ned=[1.0, 0.0, -2.0])
    n = int(round(2.0 / world.control_period_s))
    for _ in range(n):
        world.step({}, {1: False})
    t = world.time_s
    s = world.state(1)
    # Constant acceleration: RK4 is exact up to rounding.
    np.testing.assert_allclose(s.position_ned, [1.0 * t, 0.0, -100.0 - 2.0 * t + 0.5 * G * t * t], atol=1e-9)
    np.testing.assert_allclose(s.velocity_ned, [1.0, 0.0, -2.0 + G * t], atol=1e-9)
    np.testing.assert_allclose(s.acceleration_ned, [0.0, 0.0, G], atol=1e-12)
    # An accelerometer in free fall reads zero specific force.
    np.testing.assert_allclose(world.sensors(1).accel_frd, 0.0, atol=1e-12)


@pytest.mark.parametrize("axis", [0, 2])
def test_torque_step_gives_j_inverse_mu(axis: int) -> None:
    """An external moment step about one principal axis at hover: Ω̇ = J⁻¹μ, Ω = J⁻¹μ t."""
    m = quiet()
    world = World(m, [1])
    world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
    mu = np.zeros(3)
    mu[axis] = 0.02
    world.set_external_wrench(1, np.zeros(3), mu)
    world.step({}, {})
    j = m.vehicle.inertia_kg_m2
    np.testing.assert_allclose(world.state(1).angular_acceleration_frd, mu / j, rtol=1e-12, atol=1e-15)
    for _ in range(24):
        world.step({}, {})
    t = world.time_s
    np.testing.assert_allclose(world.state(1).body_rates_frd, mu / j * t, rtol=1e-10, atol=1e-14)


def test_rotor_torques_roll_and_yaw_follow_g1_and_g2() -> None:
    """Unequal rotor speeds: roll from thrust differences, yaw from drag torque and rotor spin-up (G2)."""
    m = quiet()
    v = m.vehicle
    model = dyn.model_arrays(v, None)
    wh = v.hover_rotor_speed_rad_s
    # Rotors 1 (front-right) and 4 (rear-right) faster: negative roll (left wing down is +roll in FRD).
    om = np.array([wh + 20.0, wh - 20.0, wh - 20.0, wh + 20.0])
    y = dyn.initial_state([0, 0, -10], 0.0, None, 0.0)
    y[dyn.ROTORS] = om
    out = np.zeros((1, 6))
    args = (model.params, model.g1, model.g2, model.sinusoids, np.zeros((1, 6)), 0.0, out)
    dyn.derivatives(y[None].copy(), om[None].copy(), np.zeros(1, dtype=bool), *args)
    a = v.arm_length_m / np.sqrt(2.0)
    kf = v.thrust_coefficient
    roll = a * kf * (-(om[0] ** 2) + om[1] ** 2 + om[2] ** 2 - om[3] ** 2)
    assert roll < 0.0
    np.testing.assert_allclose(out[0, 3:], [roll / v.inertia_kg_m2[0], 0.0, 0.0], rtol=1e-12, atol=1e-9)
    # Counter-clockwise rotors (1, 2) faster, steady: yaw = k_m Σ spin ω² about +z FRD.
    om = np.array([wh + 30.0, wh + 30.0, wh - 30.0, wh - 30.0])
    y[dyn.ROTORS] = om
    dyn.derivatives(y[None].copy(), om[None].copy(), np.zeros(1, dtype=bool), *args)
    yaw = v.torque_coefficient * (om[0] ** 2 + om[1] ** 2 - om[2] ** 2 - om[3] ** 2)
    np.testing.assert_allclose(out[0, 3:], [0.0, 0.0, yaw / v.inertia_kg_m2[2]], rtol=1e-12, atol=1e-9)
    # Spinning the counter-clockwise rotors up adds I_r ω̇ to the yaw moment.
    wc = om + np.array([50.0, 50.0, 0.0, 0.0])
    dyn.derivatives(y[None].copy(), wc[None].copy(), np.zeros(1, dtype=bool), *args)
    spin_up = v.rotor_inertia_kg_m2 * 2 * 50.0 / v.motor_time_constant_s
    assert out[0, 5] == pytest.approx((yaw + spin_up) / v.inertia_kg_m2[2], rel=1e-12)


def test_motor_is_first_order_and_saturates() -> None:
    m = quiet()
    v = m.vehicle
    world = World(m, [1])
    world.set_initial_state(1, [0.0, 0.0, -50.0], hover=True)
    w0 = v.hover_rotor_speed_rad_s
    u = np.array([0.2, 0.5, 0.8, 3.0])  # the last one is clipped to full speed
    wc = v.rotor_speed_min_rad_s + np.clip(u, 0, 1) * (v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s)
    world.step({1: u}, {1: True})
    for _ in range(9):
        world.step({}, {})
    t = world.time_s
    expected = wc + (w0 - wc) * np.exp(-t / v.motor_time_constant_s)
    np.testing.assert_allclose(world.state(1).rotor_speeds_rad_s, expected, rtol=1e-6)  # RK4 at h/τ = 0.05
    for _ in range(200):
        world.step({}, {})
    assert world.state(1).rotor_speeds_rad_s.max() <= v.rotor_speed_max_rad_s
    np.testing.assert_allclose(world.state(1).rotor_speeds_rad_s[3], v.rotor_speed_max_rad_s, rtol=1e-10)
    world.step({}, {1: False})  # disarmed: commanded to stop
    for _ in range(100):
        world.step({}, {})
    assert world.state(1).rotor_speeds_rad_s.max() < 1e-3 * v.rotor_speed_max_rad_s


def test_attitude_stays_unit_and_orthonormal_while_tumbling() -> None:
    m = quiet()
    model = dyn.model_arrays(m.vehicle, case_study().disturbances)
    rng = np.random.default_rng(2)
    y = _random_state(rng, m.vehicle.rotor_speed_max_rad_s)
    y[dyn.RATES] = [6.0, -4.0, 9.0]
    y[2] = -1000.0  # far from the ground for the whole second
    wc = np.array([0.9, 0.3, 0.6, 0.1]) * m.vehicle.rotor_speed_max_rad_s
    for _ in range(250):
        y = _run(y, wc, model, 0.0, 1e-3, 4)
        q = y[dyn.QUAT]
        assert abs(np.linalg.norm(q) - 1.0) < 1e-13
    r = quat.to_rotation_matrix(y[dyn.QUAT])
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.abs(y[dyn.RATES]).max() > 1.0  # it did tumble


def test_torque_free_rotation_conserves_energy_and_angular_momentum() -> None:
    m = quiet(inertia_kg_m2=np.array([0.03, 0.05, 0.08]))
    model = dyn.model_arrays(m.vehicle, None)
    j = m.vehicle.inertia_kg_m2
    y = dyn.initial_state([0, 0, -1000], 0.3, None, 0.0)
    y[dyn.RATES] = [0.5, 4.0, 0.8]  # near the unstable intermediate axis: a lively tumble
    wc = np.zeros(4)

    def invariants(s: np.ndarray) -> tuple[float, np.ndarray]:
        w = s[dyn.RATES]
        return 0.5 * float(w @ (j * w)), quat.to_rotation_matrix(s[dyn.QUAT]) @ (j * w)

    e0, h0 = invariants(y)
    w_start = y[dyn.RATES].copy()
    for _ in range(5):
        y = _run(y, wc, model, 0.0, 1e-3, 1000)
        e, h = invariants(y)
        assert abs(e - e0) / e0 < 1e-9
        assert np.linalg.norm(h - h0) / np.linalg.norm(h0) < 1e-9
    assert np.linalg.norm(y[dyn.RATES] - w_start) > 1.0  # the rates did change a lot


def test_rk4_converges_with_order_four() -> None:
    m = case_study()
    model = dyn.model_arrays(dataclasses.replace(m.vehicle, rotor_drag_coefficient=0.05), m.disturbances)
    y0 = dyn.initial_state([0, 0, -50], 0.2, [2.0, -1.0, 0.5], 0.0)
    y0[dyn.RATES] = [3.0, -2.0, 1.5]
    y0[dyn.ROTORS] = [300.0, 600.0, 450.0, 500.0]
    wc = np.array([700.0, 350.0, 500.0, 600.0])
    horizon = 1.0

    def final(h: float) -> np.ndarray:
        return _run(y0, wc, model, 0.0, h, int(round(horizon / h)))

    ref = final(horizon / 4096)
    errors = [np.linalg.norm(final(horizon / n)[:13] - ref[:13]) for n in (128, 256, 512)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for r in ratios:
        assert 12.0 < r < 20.0, (errors, ratios)


def test_landed_vehicle_stays_put_then_lifts_off_and_lands_without_falling_through() -> None:
    m = case_study()  # with its sinusoidal disturbances (|f_z| ≤ 0.3 N ≪ weight)
    v = m.vehicle
    world = World(m, [2])
    p0 = world.state(2).position_ned.copy()
    assert world.state(2).landed
    span = v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s

    def u_for(thrust_fraction_of_weight: float) -> np.ndarray:
        w = np.sqrt(thrust_fraction_of_weight * v.mass_kg * G / (4 * v.thrust_coefficient))
        return np.full(4, (w - v.rotor_speed_min_rad_s) / span)

    world.step({2: u_for(0.9)}, {2: True})
    for _ in range(250):
        world.step({}, {})
        s = world.state(2)
        assert s.landed
        np.testing.assert_array_equal(s.position_ned, p0)
        np.testing.assert_array_equal(s.velocity_ned, 0.0)
        np.testing.assert_array_equal(s.body_rates_frd, 0.0)
    world.step({2: u_for(1.3)}, {})
    for _ in range(250):
        world.step({}, {})
    s = world.state(2)
    assert not s.landed and s.position_ned[2] < -0.3
    world.step({}, {2: False})  # cut the motors: it falls back
    lowest = -np.inf
    landed_at = None
    for k in range(1000):
        world.step({}, {})
        s = world.state(2)
        lowest = max(lowest, s.position_ned[2])
        if s.landed and landed_at is None:
            landed_at = k
    assert lowest <= 0.0
    assert landed_at is not None
    s = world.state(2)
    assert s.position_ned[2] == 0.0 and s.landed
    np.testing.assert_array_equal(s.velocity_ned, 0.0)
    assert quat.tilt_angle(s.quaternion) < 1e-12


def test_rotor_drag_opposes_horizontal_body_velocity() -> None:
    d = 0.2
    m = quiet(rotor_drag_coefficient=d)
    world = World(m, [1])
    world.set_initial_state(1, [0.0, 0.0, -20.0], velocity_ned=[3.0, -1.0, 0.5], hover=True)
    a = world.state(1).acceleration_ned
    np.testing.assert_allclose(a, [-d * 3.0 / m.vehicle.mass_kg, d * 1.0 / m.vehicle.mass_kg, 0.0], atol=1e-12)
