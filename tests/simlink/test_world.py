"""World API: set-up, stepping, commands, external wrenches, errors, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Disturbances, Sinusoid3
from simlink.errors import InvalidInputError, SimError, UnknownVehicleError
from simlink.world import World
from tests.simlink.simhelpers import case_study, quiet


def test_defaults_come_from_the_mission() -> None:
    m = case_study()
    world = World(m)
    assert world.vehicle_ids == (1, 2, 3, 4, 5)
    assert world.control_period_s == pytest.approx(0.004)
    assert world.substeps == 4 and world.physics_step_s == pytest.approx(0.001)
    assert world.time_s == 0.0
    for member in m.team.members:
        s = world.state(member.id)
        np.testing.assert_array_equal(s.position_ned, member.initial_position_m)
        assert s.landed and not s.armed
        np.testing.assert_array_equal(s.rotor_speeds_rad_s, 0.0)
    world.step({}, {})
    world.step({}, {})
    assert world.time_s == pytest.approx(0.008) and world.steps == 2
    assert world.sensors(3).time_s == pytest.approx(0.008)


def test_vehicles_outside_the_team_start_in_a_row_and_ids_are_checked() -> None:
    world = World(case_study(), [2, 42, 43])
    np.testing.assert_array_equal(world.state(42).position_ned, [-5.0, 0.0, 0.0])
    np.testing.assert_array_equal(world.state(43).position_ned, [-5.0, 3.0, 0.0])
    with pytest.raises(InvalidInputError, match="duplicate"):
        World(case_study(), [1, 1])
    with pytest.raises(InvalidInputError, match="at least one"):
        World(case_study(), [])
    with pytest.raises(UnknownVehicleError, match="vehicle 7 is not simulated") as err:
        world.state(7)
    assert isinstance(err.value, KeyError) and isinstance(err.value, SimError)
    with pytest.raises(UnknownVehicleError):
        world.step({7: np.zeros(4)}, {})
    with pytest.raises(UnknownVehicleError):
        world.step({}, {7: True})


def test_bad_inputs_raise_clear_errors() -> None:
    world = World(case_study(), [1])
    with pytest.raises(InvalidInputError, match=r"commands\[1\]: expected 4 numbers"):
        world.step({1: np.zeros(3)}, {})
    with pytest.raises(InvalidInputError, match=r"commands\[1\]: expected 4 numbers"):
        world.step({1: 0.5}, {})
    with pytest.raises(InvalidInputError, match=r"commands\[1\]: not finite"):
        world.step({1: np.array([0.5, np.nan, 0.5, 0.5])}, {})
    with pytest.raises(InvalidInputError, match="below the ground"):
        world.set_initial_state(1, [0.0, 0.0, 0.5])
    with pytest.raises(InvalidInputError, match="position_ned"):
        world.set_initial_state(1, [0.0, 0.0])
    with pytest.raises(InvalidInputError, match="force_ned"):
        world.set_external_wrench(1, [np.inf, 0, 0], [0, 0, 0])


def test_absent_vehicles_keep_their_last_command_and_armed_flag() -> None:
    m = quiet()
    v = m.vehicle
    world = World(m, [1, 2])
    world.step({1: np.full(4, 0.7)}, {1: True})
    for _ in range(500):
        world.step({}, {})
    w_expected = v.rotor_speed_min_rad_s + 0.7 * (v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s)
    np.testing.assert_allclose(world.state(1).rotor_speeds_rad_s, w_expected, rtol=1e-9)
    assert world.state(1).armed and not world.state(2).armed
    np.testing.assert_array_equal(world.state(2).rotor_speeds_rad_s, 0.0)
    np.testing.assert_allclose(world.commands_array()[0], 0.7)
    assert world.state(1).position_ned[2] < -1.0  # 0.7 is above hover: it climbed


def test_external_force_step_accelerates_by_f_over_m() -> None:
    m = quiet()
    world = World(m, [1])
    world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
    world.set_external_wrench(1, [3.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # a 3 N step north
    n = 125
    for _ in range(n):
        world.step({}, {})
    t = world.time_s
    a = 3.0 / m.vehicle.mass_kg
    s = world.state(1)
    np.testing.assert_allclose(s.acceleration_ned, [a, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(s.position_ned, [0.5 * a * t * t, 0.0, -10.0], atol=1e-9)
    world.set_external_wrench(1, np.zeros(3), np.zeros(3))
    world.step({}, {})
    np.testing.assert_allclose(world.state(1).acceleration_ned, 0.0, atol=1e-9)


def test_mission_sinusoids_act_on_the_vehicle() -> None:
    m = case_study()
    world = World(m, [1])
    world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
    f0 = m.disturbances.force.value(0.0)
    np.testing.assert_allclose(world.state(1).acceleration_ned, f0 / m.vehicle.mass_kg, atol=1e-12)
    mu0 = m.disturbances.moment.value(0.0)
    np.testing.assert_allclose(world.state(1).angular_acceleration_frd, mu0 / m.vehicle.inertia_kg_m2, atol=1e-12)
    # A pure-force sinusoid integrates to the textbook displacement.
    amp, fr = 0.5, 0.25
    z = np.zeros(3)
    dist = Disturbances(force=Sinusoid3(np.array([amp, 0, 0]), np.array([fr, 0, 0]), z),
                                moment=Sinusoid3(z, z, z))
    m2 = dataclasses.replace(quiet(), disturbances=dist)
    world = World(m2, [1])
    world.set_initial_state(1, [0.0, 0.0, -10.0], hover=True)
    for _ in range(500):
        world.step({}, {})
    t, w = world.time_s, 2 * np.pi * fr
    x = amp / m2.vehicle.mass_kg * (t / w - np.sin(w * t) / w ** 2)
    assert world.state(1).position_ned[0] == pytest.approx(x, rel=1e-8)


def test_runs_are_deterministic_and_views_are_read_only() -> None:
    def run() -> np.ndarray:
        world = World(case_study())
        for v in world.vehicle_ids:
            world.set_initial_state(v, world.state(v).position_ned + [0, 0, -4], hover=True)
        u = {v: np.array([0.52, 0.5, 0.51, 0.49]) for v in world.vehicle_ids}
        armed = {v: True for v in world.vehicle_ids}
        for _ in range(100):
            world.step(u, armed)
        out = world.state_array().copy()
        return np.concatenate((out.ravel(), world.sensors(4).accel_frd))

    np.testing.assert_array_equal(run(), run())
    world = World(case_study())
    views = (world.state_array(), world.commands_array(), world.armed_array(), world.landed_array(),
             world.acceleration_array())
    for view in views:
        with pytest.raises(ValueError):
            view[0] = 1
    # Views taken once stay current while the world steps.
    world.step({2: np.full(4, 0.9)}, {2: True})
    for _ in range(100):
        world.step({}, {})
    np.testing.assert_array_equal(views[0][1, 0:3], world.state(2).position_ned)
    assert views[0][1, 2] < -0.1 and views[2][1] and not views[3][1]
    np.testing.assert_array_equal(views[4][1, 0:3], world.state(2).acceleration_ned)


def test_hover_helper_stays_on_ground_when_placed_there_and_gravity_reads_right() -> None:
    world = World(quiet(), [1])
    world.set_initial_state(1, [1.0, 1.0, 0.0], hover=True)
    for _ in range(50):
        world.step({}, {})
    s = world.state(1)
    # Exactly hover thrust on the ground: the net force does not lift it.
    assert s.landed and s.position_ned[2] == 0.0
    np.testing.assert_allclose(world.sensors(1).accel_frd, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-12)


def test_step_arrays_matches_step_with_mappings() -> None:
    a, b = World(case_study()), World(case_study())
    for w in (a, b):
        w.set_initial_state(1, [0.0, 0.0, -2.0], hover=True)
    rng = np.random.default_rng(3)
    u = b.commands_array().copy()
    armed = b.armed_array().copy()
    for k in range(50):
        cmd = {1: rng.uniform(0.3, 0.7, 4)} if k % 3 else {}
        a.step(cmd, {1: True} if cmd else {})
        if cmd:
            u[b.index_of(1)] = cmd[1]
            armed[b.index_of(1)] = True
        b.step_arrays(u, armed)
    assert np.array_equal(a.state_array(), b.state_array())
    assert np.array_equal(a.measurement_array(), b.measurement_array())
    assert np.array_equal(a.commands_array(), b.commands_array())
