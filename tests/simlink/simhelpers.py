"""Mission variants shared by the simulator's model tests (no I/O beyond reading the shipped missions)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ffcommon.mission import Disturbances, Mission, Obstacle, SensorNoise, Sinusoid3, load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def case_study() -> Mission:
    """The shipped 5-vehicle case study."""
    return load_mission(MISSIONS / "case_study.toml")


def no_disturbances() -> Disturbances:
    """Zero f_ext and μ_ext."""
    z = Sinusoid3(amplitude=np.zeros(3), frequency_hz=np.zeros(3), phase_rad=np.zeros(3))
    return Disturbances(force=z, moment=z)


def no_noise() -> SensorNoise:
    """Perfect sensors, no latency."""
    return SensorNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def quiet(mission: Mission | None = None, **vehicle_changes: object) -> Mission:
    """``mission`` (default: the case study) without disturbances, noise or obstacles."""
    m = case_study() if mission is None else mission
    vehicle = dataclasses.replace(m.vehicle, **vehicle_changes) if vehicle_changes else m.vehicle
    return dataclasses.replace(m, disturbances=no_disturbances(), sensors=no_noise(), obstacles=(),
                               vehicle=vehicle)


def box_obstacle(name: str, lo: list[float], hi: list[float]) -> Obstacle:
    """An axis-aligned box obstacle, NED (m)."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    corners = np.array([[x, y, z] for x in (lo_a[0], hi_a[0]) for y in (lo_a[1], hi_a[1])
                        for z in (lo_a[2], hi_a[2])])
    normals = np.vstack((np.eye(3), -np.eye(3)))
    offsets = np.concatenate((hi_a, -lo_a))
    return Obstacle(name=name, vertices=corners, normals=normals, offsets=offsets)
