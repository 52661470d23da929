"""Accuracy figures of the simulator's vehicle model, and the open-loop cross-check against RotorPy.

Reports: hover drift over 10 s, RK4 error ratios when the step is halved,
energy / angular-momentum drift of a torque-free tumble, and the position
difference to RotorPy's ``Multirotor`` after 2 s of an aggressive open-loop
rotor-speed profile (aero off, same zero-order-hold input). The tests in
``tests/simlink/`` assert thresholds on the same functions.

    python benchmarks/model_accuracy.py --json out.json

RotorPy works in a z-up world with FLU body axes; the map used here is the
rotation by π about x for both frames, F = diag(1, −1, −1): p' = F p,
v' = F v, Ω' = F Ω, R' = F R F, i.e. q' = [w, x, −y, −z]. Our rotor i sits
at F r_i, and its yaw-moment sign about FLU +z is −spin_i.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ffcommon import quaternion as quat
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Disturbances, Mission, SensorNoise, Sinusoid3, load_mission, rotor_layout
from simlink import dynamics as dyn
from simlink.world import World

DEFAULT_MISSION = Path(__file__).resolve().parents[1] / "missions" / "case_study.toml"
FLIP = np.diag([1.0, -1.0, -1.0])
"""NED/FRD ↔ RotorPy's z-up world / FLU body: rotation by π about x."""


def quiet_mission(mission: Mission, **vehicle_changes: Any) -> Mission:
    """``mission`` without disturbances, sensor noise or obstacles (vehicle fields optionally replaced)."""
    z = Sinusoid3(amplitude=np.zeros(3), frequency_hz=np.zeros(3), phase_rad=np.zeros(3))
    vehicle = dataclasses.replace(mission.vehicle, **vehicle_changes) if vehicle_changes else mission.vehicle
    return dataclasses.replace(mission, disturbances=Disturbances(force=z, moment=z), obstacles=(),
                               sensors=SensorNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), vehicle=vehicle)


def hover_drift_m(mission: Mission, seconds: float = 10.0) -> float:
    """Position drift (m) of an open-loop hover (hover command held, no disturbance) after ``seconds``."""
    world = World(quiet_mission(mission), [mission.team.leader])
    v = mission.team.leader
    start = np.array([2.0, -1.0, -4.0])
    world.set_initial_state(v, start, yaw_rad=0.7, hover=True)
    for _ in range(int(round(seconds / world.control_period_s))):
        world.step({}, {})
    return float(np.linalg.norm(world.state(v).position_ned - start))


def rk4_error_ratios(mission: Mission) -> tuple[list[float], list[float]]:
    """State errors after 1 s of an aggressive airborne case for h = 1/128, 1/256, 1/512 s, and their ratios."""
    model = dyn.model_arrays(dataclasses.replace(mission.vehicle, rotor_drag_coefficient=0.05), mission.disturbances)
    y0 = dyn.initial_state([0, 0, -50], 0.2, [2.0, -1.0, 0.5], 0.0)
    y0[dyn.RATES] = [3.0, -2.0, 1.5]
    y0[dyn.ROTORS] = [300.0, 600.0, 450.0, 500.0]
    wc = np.array([700.0, 350.0, 500.0, 600.0])

    def final(n: int) -> np.ndarray:
        st = y0[None].copy()
        dyn.integrate(st, wc[None].copy(), np.zeros(1, dtype=bool), model.params, model.g1, model.g2,
                      model.sinusoids, np.zeros((1, 6)), 0.0, 1.0 / n, n, np.zeros((1, n + 1, 3)), np.zeros((1, 6)),
                      np.zeros(1))
        return st[0]

    ref = final(4096)
    errors = [float(np.linalg.norm(final(n)[:13] - ref[:13])) for n in (128, 256, 512)]
    return errors, [errors[0] / errors[1], errors[1] / errors[2]]


def torque_free_drift(mission: Mission, seconds: float = 5.0) -> tuple[float, float]:
    """Relative drift of kinetic energy and of world-frame angular momentum of a torque-free tumble."""
    j = np.array([0.03, 0.05, 0.08])
    model = dyn.model_arrays(dataclasses.replace(mission.vehicle, inertia_kg_m2=j), None)
    y = dyn.initial_state([0, 0, -1000], 0.3, None, 0.0)
    y[dyn.RATES] = [0.5, 4.0, 0.8]
    n = int(round(seconds * 1000))
    st = y[None].copy()
    dyn.integrate(st, np.zeros((1, 4)), np.zeros(1, dtype=bool), model.params, model.g1, model.g2, model.sinusoids,
                  np.zeros((1, 6)), 0.0, 1e-3, n, np.zeros((1, n + 1, 3)), np.zeros((1, 6)), np.zeros(1))

    def inv(s: np.ndarray) -> tuple[float, np.ndarray]:
        w = s[dyn.RATES]
        return 0.5 * float(w @ (j * w)), quat.to_rotation_matrix(s[dyn.QUAT]) @ (j * w)

    e0, h0 = inv(y)
    e1, h1 = inv(st[0])
    return abs(e1 - e0) / e0, float(np.linalg.norm(h1 - h0) / np.linalg.norm(h0))


def rotorpy_params(mission: Mission) -> dict[str, Any]:
    """RotorPy ``quad_params`` for our vehicle, aerodynamics off."""
    v = mission.vehicle
    pos, spin = rotor_layout(v.arm_length_m)
    j = v.inertia_kg_m2
    return {
        "mass": v.mass_kg, "Ixx": j[0], "Iyy": j[1], "Izz": j[2], "Ixy": 0.0, "Iyz": 0.0, "Ixz": 0.0,
        "num_rotors": 4, "rotor_radius": 0.127,
        "rotor_pos": {f"r{i + 1}": FLIP @ pos[i] for i in range(4)},
        "rotor_directions": -spin,
        "rI": np.zeros(3),
        "c_Dx": 0.0, "c_Dy": 0.0, "c_Dz": 0.0,
        "k_eta": v.thrust_coefficient, "k_m": v.torque_coefficient,
        "k_d": 0.0, "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0,
        "tau_m": v.motor_time_constant_s,
        "rotor_speed_min": 0.0, "rotor_speed_max": v.rotor_speed_max_rad_s,
        "motor_noise_std": 0.0,
    }


def aggressive_profile(t: float, hover_rad_s: float) -> np.ndarray:
    """Rotor speeds (rad/s) that tumble the vehicle through more than 90° of tilt within two seconds."""
    f = np.array([1.3, 0.7, 2.1, 1.7])
    phase = np.array([0.0, 1.9, 3.1, 4.4])
    return hover_rad_s * (1.0 + 0.22 * np.sin(2.0 * np.pi * f * t + phase) + 0.05 * np.array([1, -1, 1, -1]) * t)


def rotorpy_crosscheck(mission: Mission, seconds: float = 2.0,
                       rotorpy_params_override: dict[str, Any] | None = None) -> dict[str, float]:
    """Feed the same open-loop rotor-speed profile to our ``World`` and to RotorPy's ``Multirotor``.

    Parameters
    ----------
    mission
        Supplies the vehicle (its rotor inertia is set to 0: RotorPy has no G2 term).
    seconds
        Length of the run (s).
    rotorpy_params_override
        Entries replacing RotorPy's parameters (to show that a wrong mapping is caught).

    Returns
    -------
    dict
        ``final_m``, ``worst_m`` (position differences), ``velocity_m_s`` (final velocity difference),
        ``attitude_rad`` (final attitude difference), ``rotor_rel`` (final relative rotor-speed
        difference), ``travel_m``, ``max_tilt_rad``.
    """
    from rotorpy.vehicles.multirotor import Multirotor  # test dependency

    m = quiet_mission(mission, rotor_inertia_kg_m2=0.0, rotor_speed_min_rad_s=0.0)
    v = m.vehicle
    wh = v.hover_rotor_speed_rad_s
    vid = m.team.leader
    p0, v0, rates0, yaw0 = np.array([1.0, -2.0, -30.0]), np.array([0.5, 0.3, -0.2]), np.array([0.3, -0.2, 0.5]), 0.4
    world = World(m, [vid])
    world.set_initial_state(vid, p0, yaw_rad=yaw0, velocity_ned=v0, hover=True, body_rates_frd=rates0)
    q0 = world.state(vid).quaternion
    params = rotorpy_params(m)
    params.update(rotorpy_params_override or {})
    rp = Multirotor(params,
                    initial_state={"x": FLIP @ p0, "v": FLIP @ v0, "q": np.array([q0[1], -q0[2], -q0[3], q0[0]]),
                                   "w": FLIP @ rates0, "wind": np.zeros(3), "rotor_speeds": np.full(4, wh)},
                    control_abstraction="cmd_motor_speeds", aero=False, enable_ground=False,
                    integrator_kwargs={"method": "DOP853", "rtol": 1e-10, "atol": 1e-10})
    rp.g = GRAVITY_M_S2  # RotorPy's own constant is 9.81
    rp.weight = np.array([0.0, 0.0, -v.mass_kg * GRAVITY_M_S2])
    state = rp.initial_state
    dt = world.control_period_s
    span = v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s
    worst = 0.0
    max_tilt = 0.0
    for k in range(int(round(seconds / dt))):
        wc = aggressive_profile(k * dt, wh)
        world.step({vid: (wc - v.rotor_speed_min_rad_s) / span}, {vid: True})
        state = rp.step(state, {"cmd_motor_speeds": wc}, dt)
        s = world.state(vid)
        worst = max(worst, float(np.linalg.norm(FLIP @ state["x"] - s.position_ned)))
        max_tilt = max(max_tilt, quat.tilt_angle(s.quaternion))
    s = world.state(vid)
    qr = state["q"]
    q_ned = np.array([qr[3], qr[0], -qr[1], -qr[2]])
    return {
        "final_m": float(np.linalg.norm(FLIP @ state["x"] - s.position_ned)),
        "worst_m": worst,
        "velocity_m_s": float(np.linalg.norm(FLIP @ state["v"] - s.velocity_ned)),
        "attitude_rad": float(2.0 * np.arccos(min(1.0, abs(float(q_ned @ s.quaternion))))),
        "rotor_rel": float(np.max(np.abs(state["rotor_speeds"] - s.rotor_speeds_rad_s) / s.rotor_speeds_rad_s)),
        "travel_m": float(np.linalg.norm(s.position_ned - p0)),
        "max_tilt_rad": max_tilt,
        "sim_seconds": world.time_s,
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: ``--mission FILE --json OUT``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", type=Path, default=DEFAULT_MISSION, help="mission file (default: the case study)")
    ap.add_argument("--json", type=Path, default=None, help="write the result as one flat JSON object here")
    args = ap.parse_args(argv)
    try:
        mission = load_mission(args.mission)
    except ValueError as exc:
        print(f"model_accuracy: {exc}", file=sys.stderr)
        return 2
    errors, ratios = rk4_error_ratios(mission)
    energy, momentum = torque_free_drift(mission)
    rp = rotorpy_crosscheck(mission)
    out = {
        "benchmark": "model_accuracy",
        "mission": mission.name,
        "hover_drift_10s_m": hover_drift_m(mission),
        "rk4_error_h128": errors[0], "rk4_error_h256": errors[1], "rk4_error_h512": errors[2],
        "rk4_ratio_1": ratios[0], "rk4_ratio_2": ratios[1],
        "torque_free_energy_rel_drift_5s": energy, "torque_free_momentum_rel_drift_5s": momentum,
        **{f"rotorpy_{k}": v for k, v in rp.items()},
    }
    print(f"model_accuracy: hover drift {out['hover_drift_10s_m']:.1e} m/10 s, RK4 ratios "
          f"{ratios[0]:.1f} {ratios[1]:.1f}, energy drift {energy:.1e}, RotorPy |Δp| after 2 s "
          f"{rp['final_m']:.1e} m (travel {rp['travel_m']:.1f} m, tilt up to {np.degrees(rp['max_tilt_rad']):.0f}°)")
    if args.json is not None:
        args.json.write_text(json.dumps(out) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
