"""Sensor models: noise statistics, biases, seeding per vehicle, pose latency, specific force."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ffcommon import quaternion as quat
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Mission, SensorNoise
from simlink import sensors as sen
from simlink.world import World
from tests.simlink.simhelpers import case_study, quiet

NOISY = SensorNoise(accel_noise_std_m_s2=0.2, accel_bias_std_m_s2=0.5, gyro_noise_std_rad_s=0.01,
                    gyro_bias_std_rad_s=0.05, position_noise_std_m=0.01, velocity_noise_std_m_s=0.02,
                    attitude_noise_std_rad=0.004, pose_latency_s=0.0, rotor_speed_noise_std_rad_s=3.0)


def _noisy(latency_s: float = 0.0) -> Mission:
    return dataclasses.replace(quiet(), sensors=dataclasses.replace(NOISY, pose_latency_s=latency_s))


def _hover_samples(world: World, vid: int, n: int) -> dict[str, np.ndarray]:
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("acc", "gyro", "pos", "vel", "att", "rot")}
    for _ in range(n):
        world.step({}, {})
        m = world.sensors(vid)
        s = world.state(vid)
        out["acc"].append(m.accel_frd)
        out["gyro"].append(m.gyro_frd - s.body_rates_frd)
        out["pos"].append(m.position_ned - s.position_ned)
        out["vel"].append(m.velocity_ned - s.velocity_ned)
        d = quat.multiply(quat.conjugate(s.quaternion), m.quaternion)
        out["att"].append(2.0 * np.sign(d[0]) * d[1:])
        out["rot"].append(m.rotor_speeds_rad_s - s.rotor_speeds_rad_s)
    return {k: np.array(v) for k, v in out.items()}


def test_noise_statistics_and_constant_biases_match_the_mission() -> None:
    world = World(_noisy(), [1, 2])
    for v in (1, 2):
        world.set_initial_state(v, [0.0, 5.0 * v, -10.0], hover=True)
    n = 4000
    x = _hover_samples(world, 1, n)
    tol = 4.0 / np.sqrt(n)  # relative tolerance on a std estimate (≈ 4.5 σ of the estimator)
    np.testing.assert_allclose(x["acc"].std(axis=0), NOISY.accel_noise_std_m_s2, rtol=tol)
    np.testing.assert_allclose(x["gyro"].std(axis=0), NOISY.gyro_noise_std_rad_s, rtol=tol)
    np.testing.assert_allclose(x["pos"].std(axis=0), NOISY.position_noise_std_m, rtol=tol)
    np.testing.assert_allclose(x["vel"].std(axis=0), NOISY.velocity_noise_std_m_s, rtol=tol)
    np.testing.assert_allclose(x["att"].std(axis=0), NOISY.attitude_noise_std_rad, rtol=tol)
    np.testing.assert_allclose(x["rot"].std(axis=0), NOISY.rotor_speed_noise_std_rad_s, rtol=tol)
    # Pose and rotor noise are unbiased; IMU readings carry the vehicle's constant bias.
    for k, s in (("pos", NOISY.position_noise_std_m), ("vel", NOISY.velocity_noise_std_m_s),
                 ("rot", NOISY.rotor_speed_noise_std_rad_s)):
        assert np.abs(x[k].mean(axis=0)).max() < 5 * s / np.sqrt(n)
    acc_bias = x["acc"].mean(axis=0) - [0.0, 0.0, -GRAVITY_M_S2]
    gyro_bias = x["gyro"].mean(axis=0)
    b_acc, b_gyro = world.sensor_biases(1)
    np.testing.assert_allclose(acc_bias, b_acc, atol=5 * NOISY.accel_noise_std_m_s2 / np.sqrt(n))
    np.testing.assert_allclose(gyro_bias, b_gyro, atol=5 * NOISY.gyro_noise_std_rad_s / np.sqrt(n))
    assert np.abs(b_acc - world.sensor_biases(2)[0]).max() > 1e-3  # each vehicle has its own
    assert np.abs(acc_bias).max() > 0.05 and np.abs(gyro_bias).max() > 0.005  # biases were drawn at all
    # Unit quaternions come out.
    assert abs(np.linalg.norm(world.sensors(1).quaternion) - 1.0) < 1e-12


def test_same_seed_gives_identical_readings_and_different_seeds_do_not() -> None:
    def readings(seed: int | None) -> np.ndarray:
        world = World(_noisy(), [1, 2], seed=seed)
        world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
        rows = []
        for _ in range(50):
            world.step({}, {})
            m = world.sensors(1)
            rows.append(np.concatenate((m.accel_frd, m.gyro_frd, m.position_ned, m.quaternion)))
        return np.array(rows)

    a, b = readings(4), readings(4)
    np.testing.assert_array_equal(a, b)
    c = readings(5)
    assert np.abs(a - c).max() > 1e-3
    # seed=None takes the mission's sim.seed
    world_default = World(_noisy(), [1])
    world_explicit = World(_noisy(), [1], seed=_noisy().sim.seed)
    assert world_default.seed == world_explicit.seed
    np.testing.assert_array_equal(world_default.sensors(1).accel_frd, world_explicit.sensors(1).accel_frd)


def test_adding_a_vehicle_does_not_change_the_others_noise_and_vehicles_are_independent() -> None:
    def noise_of(ids: list[int], vid: int, n: int) -> np.ndarray:
        world = World(_noisy(), ids, seed=9)
        for v in ids:
            world.set_initial_state(v, [0.0, 4.0 * v, -10.0], hover=True)
        rows = []
        for _ in range(n):
            world.step({}, {})
            rows.append(world.sensors(vid).accel_frd)
        return np.array(rows)

    alone = noise_of([3], 3, 200)
    with_others = noise_of([1, 2, 3, 4], 3, 200)
    np.testing.assert_array_equal(alone, with_others)
    a, b = noise_of([1, 2], 1, 3000), noise_of([1, 2], 2, 3000)
    for k in range(3):
        rho = np.corrcoef(a[:, k], b[:, k])[0, 1]
        assert abs(rho) < 0.08, rho


def test_sensors_are_drawn_once_per_instant() -> None:
    world = World(_noisy(), [1])
    world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
    world.step({}, {})
    m1, m2 = world.sensors(1), world.sensors(1)
    np.testing.assert_array_equal(m1.accel_frd, m2.accel_frd)
    np.testing.assert_array_equal(m1.position_ned, m2.position_ned)
    assert m1.time_s == world.time_s


@pytest.mark.parametrize(("latency_s", "periods"), [(0.0, 0), (0.004, 1), (0.012, 3), (0.005, 1), (0.007, 2)])
def test_pose_latency_is_whole_control_periods(latency_s: float, periods: int) -> None:
    m = dataclasses.replace(quiet(), sensors=dataclasses.replace(quiet().sensors, pose_latency_s=latency_s))
    assert sen.latency_periods(latency_s, m.sim.control_period_s) == periods
    world = World(m, [1])
    start = np.array([0.0, 0.0, -10.0])
    world.set_initial_state(1, start, velocity_ned=[2.0, -1.0, 0.0], hover=True)
    truth = [world.state(1)]
    for k in range(12):
        world.step({}, {})
        truth.append(world.state(1))
        meas = world.sensors(1)
        old = truth[max(0, len(truth) - 1 - periods)]
        np.testing.assert_allclose(meas.position_ned, old.position_ned, atol=1e-12)
        np.testing.assert_allclose(meas.velocity_ned, old.velocity_ned, atol=1e-12)
        np.testing.assert_allclose(meas.quaternion, old.quaternion, atol=1e-12)
        # IMU and rotor speeds are not delayed.
        np.testing.assert_allclose(meas.gyro_frd, truth[-1].body_rates_frd, atol=1e-12)
        np.testing.assert_allclose(meas.rotor_speeds_rad_s, truth[-1].rotor_speeds_rad_s, atol=1e-12)
    assert np.linalg.norm(truth[-1].position_ned - truth[-2].position_ned) > 1e-3  # it moves, so delay shows


def test_specific_force_is_minus_g_on_the_ground_and_in_hover_and_tilts_with_the_body() -> None:
    world = World(quiet(), [1, 2])
    world.set_initial_state(2, [0.0, 5.0, -10.0], hover=True)
    world.step({}, {})
    np.testing.assert_allclose(world.sensors(1).accel_frd, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-12)  # landed
    np.testing.assert_allclose(world.sensors(2).accel_frd, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-9)  # hover
    # Rolled and pitched at hover thrust: the accelerometer sees the thrust along −b_z only.
    q = quat.from_euler_zyx(0.4, -0.3, 1.0)
    world.set_initial_state(2, [0.0, 5.0, -10.0], hover=True, quaternion=q)
    v = quiet().vehicle
    thrust_acc = 4 * v.thrust_coefficient * v.hover_rotor_speed_rad_s ** 2 / v.mass_kg
    np.testing.assert_allclose(world.sensors(2).accel_frd, [0.0, 0.0, -thrust_acc], atol=1e-9)
    np.testing.assert_allclose(world.state(2).acceleration_ned,
                               quat.rotate(q, [0.0, 0.0, -thrust_acc]) + [0.0, 0.0, GRAVITY_M_S2], atol=1e-9)
    # Tumbling in free fall: zero specific force whatever the attitude.
    world.set_initial_state(2, [0.0, 5.0, -10.0], quaternion=q)
    world.step({}, {2: False})
    np.testing.assert_allclose(world.sensors(2).accel_frd, 0.0, atol=1e-9)


def test_case_study_sensor_settings_resolve() -> None:
    m = case_study()
    model = sen.sensor_model(m.sensors, m.sim.control_period_s)
    assert model.latency_periods == 1  # 4 ms at 250 Hz
    np.testing.assert_allclose(model.stds, [0.05, 0.003, 0.0005, 0.005, 0.001, 1.0])


def test_readings_do_not_depend_on_how_often_sensors_are_read() -> None:
    def final(read_every_step: bool) -> np.ndarray:
        world = World(_noisy(), [1, 2], seed=21)
        world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
        for _ in range(300):  # more than one noise block
            world.step({}, {})
            if read_every_step:
                world.sensors(1)
                world.sensors(2)
        m = world.sensors(2)
        return np.concatenate((m.accel_frd, m.gyro_frd, m.position_ned, m.rotor_speeds_rad_s))

    np.testing.assert_array_equal(final(True), final(False))


def test_measured_rotor_speeds_of_stopped_rotors_are_never_negative() -> None:
    world = World(_noisy(), [1])
    readings = []
    for _ in range(200):
        world.step({}, {})
        readings.append(world.sensors(1).rotor_speeds_rad_s)
    r = np.array(readings)
    assert (r >= 0.0).all()
    assert 0.3 < np.mean(r == 0.0) < 0.7  # about half the draws are clipped at zero
