"""Cross-check of the vehicle model against an independent simulator, RotorPy's ``Multirotor``.

Both get the same open-loop, aggressive rotor-speed profile (zero-order hold
per control period), aerodynamics off, no external force (RotorPy has no
such input). The harness and the frame map are in
``benchmarks/model_accuracy.py``.
"""

from __future__ import annotations

import numpy as np

from benchmarks.model_accuracy import rotorpy_crosscheck, rotorpy_params
from tests.simlink.simhelpers import case_study


def test_open_loop_trajectory_agrees_with_rotorpy_to_a_centimetre_after_2_s() -> None:
    r = rotorpy_crosscheck(case_study(), seconds=2.0)
    assert abs(r["sim_seconds"] - 2.0) < 1e-9
    # An aggressive profile: the vehicle tilts past 90° and moves metres.
    assert r["max_tilt_rad"] > np.pi / 2
    assert r["travel_m"] > 2.0
    assert r["final_m"] < 0.01
    assert r["worst_m"] < 0.01
    assert r["velocity_m_s"] < 0.01
    assert r["attitude_rad"] < 1e-4
    assert r["rotor_rel"] < 1e-6


def test_the_crosscheck_catches_a_wrong_rotor_direction_or_motor_constant() -> None:
    m = case_study()
    spin_wrong = -rotorpy_params(m)["rotor_directions"]
    assert rotorpy_crosscheck(m, seconds=2.0, rotorpy_params_override={"rotor_directions": spin_wrong})["final_m"] > 0.05
    tau_wrong = 1.2 * m.vehicle.motor_time_constant_s
    assert rotorpy_crosscheck(m, seconds=2.0, rotorpy_params_override={"tau_m": tau_wrong})["final_m"] > 0.01
