"""The hover responder's control law (test tooling) holds hover in the simulated world."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ffcommon.mission import Disturbances, Sinusoid3, allocation_matrix, load_mission
from ffcommon.quaternion import from_euler_zyx
from simlink.hover_responder import HoverController, HoverPlan
from simlink.world import World
from tests.simlink._sitl import CASE_STUDY


def test_plan_is_a_rest_to_rest_quintic() -> None:
    plan = HoverPlan((1.0, 2.0, 0.0), (1.0, 2.0, -4.0), climb_time_s=4.0)
    for t in (-1.0, 0.0):
        assert plan.reference(t) == ((1.0, 2.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    p, v, a = plan.reference(2.0)
    assert p[2] == pytest.approx(-2.0) and v[2] == pytest.approx(-1.875) and a[2] == pytest.approx(0.0)
    p, v, a = plan.reference(9.0)
    assert p == (1.0, 2.0, -4.0) and v[2] == 0.0 and a[2] == 0.0


def _fly(mission, duration_s: float, climb_s: float = 4.0) -> np.ndarray:
    w = World(mission, (1,))
    p0 = tuple(float(x) for x in mission.team.member(1).initial_position_m)
    target = (p0[0], p0[1], -4.0)
    ctl = HoverController(mission.vehicle, HoverPlan(p0, target, climb_s))
    errors = []
    while w.time_s < duration_s - 1e-9:
        s = w.sensors(1)
        u = ctl.command(s.time_s, tuple(s.position_ned), tuple(s.velocity_ned), tuple(s.quaternion),
                        tuple(s.gyro_frd))
        w.step({1: np.array(u)}, {1: True})
        if w.time_s > climb_s + 2.0:
            errors.append(np.linalg.norm(w.state(1).position_ned - target))
    return np.array(errors)


def test_holds_hover_within_a_few_cm_under_the_case_study_disturbances() -> None:
    err = _fly(load_mission(CASE_STUDY), 14.0)
    assert err.max() < 0.04


def test_holds_hover_to_a_millimetre_without_disturbances_or_noise() -> None:
    m = load_mission(CASE_STUDY)
    z = np.zeros(3)
    quiet = dataclasses.replace(m.sensors, accel_noise_std_m_s2=0.0, gyro_noise_std_rad_s=0.0,
                                position_noise_std_m=0.0, velocity_noise_std_m_s=0.0, attitude_noise_std_rad=0.0,
                                rotor_speed_noise_std_rad_s=0.0)
    m = dataclasses.replace(m, disturbances=Disturbances(Sinusoid3(z, z, z), Sinusoid3(z, z, z)), sensors=quiet)
    err = _fly(m, 10.0)
    assert err.max() < 1e-3


def test_moments_are_kept_when_a_rotor_would_saturate() -> None:
    m = load_mission(CASE_STUDY)
    v = m.vehicle
    g1 = allocation_matrix(v)
    ctl = HoverController(v, HoverPlan((0.0, 0.0, -4.0), (0.0, 0.0, -4.0), 1.0))
    q = tuple(from_euler_zyx(0.1, 0.0, 0.0))
    u = np.array(ctl.command(5.0, (0.0, 0.0, -4.0), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0)))
    assert np.all((u >= 0.0) & (u <= 1.0)) and np.isclose(u.min(), 0.0)
    w = v.rotor_speed_min_rad_s + u * (v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s)
    mu = g1 @ w ** 2
    # the attitude PD's roll moment J ωn² e_R, unchanged; thrust went up instead
    assert mu[0] == pytest.approx(-v.inertia_kg_m2[0] * 22.0 ** 2 * np.sin(0.1) * 1.0, rel=0.02)
    assert mu[1] == pytest.approx(0.0, abs=1e-9) and mu[2] == pytest.approx(0.0, abs=1e-9)
    assert mu[3] > v.mass_kg * 9.80665
