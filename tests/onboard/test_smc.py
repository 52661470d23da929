"""SMC baseline: equilibrium, sliding variable, jerk measurement, input checks."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ffcommon.actuators import rotor_speed_command
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import load_mission
from ffcommon.quaternion import from_euler_zyx
from ffcommon.reference import ReferenceSample
from onboard.errors import ControllerNotResetError
from onboard.smc import SmcController

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "roulette.toml"


def _hover(vehicle, position=(0.0, 0.0, -4.0)) -> Measurement:
    return Measurement(time_s=0.0, accel_frd=np.array([0.0, 0.0, -GRAVITY_M_S2]), gyro_frd=np.zeros(3),
                       position_ned=np.array(position, dtype=float), velocity_ned=np.zeros(3),
                       quaternion=from_euler_zyx(0.0, 0.0, 0.0),
                       rotor_speeds_rad_s=np.full(4, vehicle.hover_rotor_speed_rad_s))


def test_hover_equilibrium_holds() -> None:
    m = load_mission(MISSION)
    c = SmcController(m.vehicle, m.controller.smc, m.sim.control_rate_hz)
    meas = _hover(m.vehicle)
    c.reset(meas)
    for _ in range(10):
        u = c.update(meas, ReferenceSample.hover(0.0, meas.position_ned))
    np.testing.assert_allclose(rotor_speed_command(u, m.vehicle, True), m.vehicle.hover_rotor_speed_rad_s, rtol=1e-9)
    np.testing.assert_allclose(c.diagnostics.sliding_variable, 0.0, atol=1e-9)
    assert not c.diagnostics.saturated


def test_sliding_variable_weights_position_error_by_lambda0() -> None:
    m = load_mission(MISSION)
    g = m.controller.smc
    c = SmcController(m.vehicle, g, m.sim.control_rate_hz)
    meas = _hover(m.vehicle)
    c.reset(meas)
    c.update(meas, ReferenceSample.hover(0.0, meas.position_ned + [0.01, -0.02, 0.0]))
    np.testing.assert_allclose(c.diagnostics.sliding_variable, g.surface[0] * np.array([0.01, -0.02, 0.0]),
                               rtol=1e-9, atol=1e-12)


def test_measured_jerk_enters_the_surface() -> None:
    """A pitch rate at hover thrust is a jerk τ R (Ω × e_z) = −g Ω_y i_x, so s_x = j_ref,x − j_x = +g Ω_y."""
    m = load_mission(MISSION)
    c = SmcController(m.vehicle, replace(m.controller.smc, filter_cutoff_hz=120.0), m.sim.control_rate_hz)
    meas = _hover(m.vehicle)
    c.reset(replace(meas, gyro_frd=np.array([0.0, 0.1, 0.0])))
    c.update(replace(meas, gyro_frd=np.array([0.0, 0.1, 0.0])), ReferenceSample.hover(0.0, meas.position_ned))
    s = c.diagnostics.sliding_variable
    assert s[0] == pytest.approx(GRAVITY_M_S2 * 0.1, rel=1e-6)
    assert abs(s[1]) < 1e-9


def test_update_needs_reset() -> None:
    m = load_mission(MISSION)
    c = SmcController(m.vehicle, m.controller.smc, m.sim.control_rate_hz)
    with pytest.raises(ControllerNotResetError):
        c.update(_hover(m.vehicle), ReferenceSample.hover(0.0, np.zeros(3)))
