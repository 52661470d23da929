"""Cross-check of the vehicle model against an independent simulator, RotorPy's ``Multirotor``.

Both get the same open-loop, aggressive rotor-speed profile (zero-order hold
per control period), aerodynamics off, no external force (RotorPy has no
such input). RotorPy works in a z-up world with FLU body axes; the map used
here is the rotation by π about x for both frames, F = diag(1, −1, −1):
p' = F p, v' = F v, Ω' = F Ω, R' = F R F, i.e. q' = [w, x, −y, −z]. Our
rotor i sits at F r_i, and its yaw-moment sign about FLU +z is −spin_i.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from rotorpy.vehicles import multirotor

from ffcommon import quaternion as quat
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Mission, rotor_layout
from simlink.world import World
from tests.simlink.simhelpers import quiet


F = np.diag([1.0, -1.0, -1.0])


def _rotorpy_params(mission: Mission) -> dict:
    v = mission.vehicle
    pos, spin = rotor_layout(v.arm_length_m)
    j = v.inertia_kg_m2
    return {
        "mass": v.mass_kg, "Ixx": j[0], "Iyy": j[1], "Izz": j[2], "Ixy": 0.0, "Iyz": 0.0, "Ixz": 0.0,
        "num_rotors": 4, "rotor_radius": 0.127,
        "rotor_pos": {f"r{i + 1}": F @ pos[i] for i in range(4)},
        "rotor_directions": -spin,
        "rI": np.zeros(3),
        "c_Dx": 0.0, "c_Dy": 0.0, "c_Dz": 0.0,
        "k_eta": v.thrust_coefficient, "k_m": v.torque_coefficient,
        "k_d": 0.0, "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0,
        "tau_m": v.motor_time_constant_s,
        "rotor_speed_min": 0.0, "rotor_speed_max": v.rotor_speed_max_rad_s,
        "motor_noise_std": 0.0,
    }


def _profile(t: float, hover: float) -> np.ndarray:
    """Rotor speeds (rad/s) that flip the vehicle around all three axes within two seconds."""
    f = np.array([1.3, 0.7, 2.1, 1.7])
    phase = np.array([0.0, 1.9, 3.1, 4.4])
    return hover * (1.0 + 0.22 * np.sin(2.0 * np.pi * f * t + phase) + 0.05 * np.array([1, -1, 1, -1]) * t)


def test_open_loop_trajectory_agrees_with_rotorpy_to_a_centimetre_after_2_s() -> None:
    m = quiet(rotor_inertia_kg_m2=0.0)  # RotorPy has no rotor-inertia (G2) term
    m = dataclasses.replace(m, vehicle=dataclasses.replace(m.vehicle, rotor_speed_min_rad_s=0.0))
    v = m.vehicle
    wh = v.hover_rotor_speed_rad_s
    p0 = np.array([1.0, -2.0, -30.0])
    v0 = np.array([0.5, 0.3, -0.2])
    yaw0 = 0.4
    rates0 = np.array([0.3, -0.2, 0.5])

    world = World(m, [1])
    world.set_initial_state(1, p0, yaw_rad=yaw0, velocity_ned=v0, hover=True, body_rates_frd=rates0)

    q0 = world.state(1).quaternion
    q_flu = np.array([q0[0], q0[1], -q0[2], -q0[3]])
    rp = multirotor.Multirotor(
        _rotorpy_params(m),
        initial_state={"x": F @ p0, "v": F @ v0, "q": np.r_[q_flu[1:], q_flu[0]], "w": F @ rates0,
                       "wind": np.zeros(3), "rotor_speeds": np.full(4, wh)},
        control_abstraction="cmd_motor_speeds", aero=False, enable_ground=False,
        integrator_kwargs={"method": "DOP853", "rtol": 1e-10, "atol": 1e-10})
    rp.g = GRAVITY_M_S2
    rp.weight = np.array([0.0, 0.0, -v.mass_kg * GRAVITY_M_S2])
    state = rp.initial_state

    dt = world.control_period_s
    span = v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s
    worst = 0.0
    max_tilt = 0.0
    for k in range(int(round(2.0 / dt))):
        wc = _profile(k * dt, wh)
        world.step({1: (wc - v.rotor_speed_min_rad_s) / span}, {1: True})
        state = rp.step(state, {"cmd_motor_speeds": wc}, dt)
        s = world.state(1)
        worst = max(worst, float(np.linalg.norm(F @ state["x"] - s.position_ned)))
        max_tilt = max(max_tilt, quat.tilt_angle(s.quaternion))
    s = world.state(1)
    assert world.time_s == pytest.approx(2.0)
    # An aggressive profile: the vehicle tilts past 90° and moves metres.
    assert max_tilt > np.pi / 2
    assert np.linalg.norm(s.position_ned - p0) > 2.0
    final = float(np.linalg.norm(F @ state["x"] - s.position_ned))
    print(f"rotorpy cross-check: final |Δp| = {final:.3e} m, worst {worst:.3e} m, "
          f"travel {np.linalg.norm(s.position_ned - p0):.2f} m, max tilt {np.degrees(max_tilt):.0f} deg, "
          f"max |Ω| {np.abs(s.body_rates_frd).max():.1f} rad/s")
    assert final < 0.01
    assert worst < 0.01
    np.testing.assert_allclose(F @ state["v"], s.velocity_ned, atol=0.01)
    np.testing.assert_allclose(state["rotor_speeds"], s.rotor_speeds_rad_s, rtol=1e-6)
    qr = state["q"]
    q_ned = np.array([qr[3], qr[0], -qr[1], -qr[2]])
    assert abs(abs(float(q_ned @ s.quaternion)) - 1.0) < 1e-6
