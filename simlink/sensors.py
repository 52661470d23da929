"""Sensor models: IMU, pose (mocap/estimator) with latency, rotor speeds. Seeded, per vehicle.

Every vehicle has its own ``numpy.random.Generator`` made from
``(sim.seed, vehicle_id)`` (:func:`vehicle_rng`), so adding a vehicle to a
world does not change the noise of the others. A generator first draws the
vehicle's constant biases (accelerometer, gyro: 6 numbers), then one block of
:data:`NOISE_SIZE` standard normals per control instant, in the order
accelerometer (3), gyro (3), position (3), velocity (3), attitude (3),
rotor speeds (4).

Models (σ from ``mission.sensors``; n ~ N(0, 1))::

    accel  = Rᵀ (v̇ − g i_z) + b_a + σ_a n        specific force, FRD (≈ (0, 0, −g) in hover)
    gyro   = Ω + b_g + σ_g n                      FRD
    pos    = p(t − L T) + σ_p n                    NED
    vel    = v(t − L T) + σ_v n                    NED
    quat   = q(t − L T) ∘ exp(½ σ_θ n)             small body-frame rotation
    rotors = max(0, ω + σ_ω n)

with ``L = round(pose_latency_s / T)`` whole control periods of latency on
the pose (position, velocity, attitude); IMU and rotor speeds are current.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import SensorNoise

NOISE_SIZE: int = 19
"""Standard normals drawn per vehicle per control instant."""
OUTPUT_SIZE: int = 20
"""Numbers of one composed measurement: accel (3), gyro (3), position (3), velocity (3), quaternion (4), rotors (4)."""
POSE_SIZE: int = 10
"""Numbers of one pose sample in the delay line: position (3), velocity (3), quaternion (4)."""


@dataclass(frozen=True)
class SensorModel:
    """Noise and latency of the simulated sensors, resolved for one control period."""

    stds: np.ndarray
    """``(6,)`` noise σ: accel (m/s²), gyro (rad/s), position (m), velocity (m/s), attitude (rad), rotor speed (rad/s)."""
    accel_bias_std_m_s2: float
    """σ of the constant accelerometer bias drawn per vehicle (m/s²)."""
    gyro_bias_std_rad_s: float
    """σ of the constant gyro bias drawn per vehicle (rad/s)."""
    latency_periods: int
    """Pose latency L in whole control periods."""


def latency_periods(pose_latency_s: float, control_period_s: float) -> int:
    """Pose latency rounded to whole control periods (≥ 0)."""
    return max(0, int(round(pose_latency_s / control_period_s)))


def sensor_model(noise: SensorNoise, control_period_s: float) -> SensorModel:
    """Resolve ``mission.sensors`` for a control period of ``control_period_s`` seconds."""
    stds = np.array([noise.accel_noise_std_m_s2, noise.gyro_noise_std_rad_s, noise.position_noise_std_m,
                     noise.velocity_noise_std_m_s, noise.attitude_noise_std_rad, noise.rotor_speed_noise_std_rad_s])
    return SensorModel(stds=stds, accel_bias_std_m_s2=noise.accel_bias_std_m_s2,
                       gyro_bias_std_rad_s=noise.gyro_bias_std_rad_s,
                       latency_periods=latency_periods(noise.pose_latency_s, control_period_s))


def vehicle_rng(seed: int, vehicle_id: int) -> np.random.Generator:
    """The noise generator of one vehicle: a function of ``(seed, vehicle_id)`` only."""
    return np.random.default_rng(np.random.SeedSequence([abs(int(seed)), int(seed < 0), int(vehicle_id)]))


def draw_biases(rng: np.random.Generator, model: SensorModel) -> np.ndarray:
    """The constant biases of one vehicle: ``(6,)`` accelerometer (m/s², FRD) then gyro (rad/s, FRD)."""
    n = rng.standard_normal(6)
    n[:3] *= model.accel_bias_std_m_s2
    n[3:] *= model.gyro_bias_std_rad_s
    return n


class PoseDelayLine:
    """Ring buffer of the last ``L + 1`` true poses of every vehicle (pose latency in whole periods).

    Parameters
    ----------
    vehicles
        Number of vehicles.
    latency_periods
        L; ``0`` gives the current pose.
    """

    def __init__(self, vehicles: int, latency_periods: int) -> None:
        self._buf = np.zeros((latency_periods + 1, vehicles, POSE_SIZE))
        self._head = 0

    def push(self, states: np.ndarray) -> None:
        """Store the current poses of ``(N, 17)`` states (the newest sample)."""
        self._head = (self._head + 1) % self._buf.shape[0]
        self._buf[self._head] = states[:, :POSE_SIZE]

    def reset(self, vehicle: int, state: np.ndarray) -> None:
        """Fill vehicle ``vehicle``'s whole history with the pose of ``(17,)`` ``state`` (a fresh start)."""
        self._buf[:, vehicle] = state[:POSE_SIZE]

    def delayed(self) -> np.ndarray:
        """``(N, 10)`` poses L periods old (the oldest sample); a view, do not keep it."""
        return self._buf[(self._head + 1) % self._buf.shape[0]]


@numba.njit(cache=True)
def compose(states: np.ndarray, accel: np.ndarray, delayed: np.ndarray, noise: np.ndarray,
            biases: np.ndarray, stds: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Measurements of every vehicle into ``out`` (``(N, 20)``, layout :data:`OUTPUT_SIZE`).

    Parameters
    ----------
    states
        ``(N, 17)`` true states now.
    accel
        ``(N, 6)`` true v̇ (NED) and Ω̇ (FRD) now.
    delayed
        ``(N, 10)`` true poses L periods ago.
    noise
        ``(N, 19)`` standard normals of this instant.
    biases
        ``(N, 6)`` accelerometer and gyro biases.
    stds
        ``(6,)`` noise σ (see :class:`SensorModel`).
    """
    g = GRAVITY_M_S2
    for i in range(states.shape[0]):
        y = states[i]
        qw, qx, qy, qz = y[6], y[7], y[8], y[9]
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        ax, ay, az = accel[i, 0], accel[i, 1], accel[i, 2] - g
        out[i, 0] = r00 * ax + r10 * ay + r20 * az + biases[i, 0] + stds[0] * noise[i, 0]
        out[i, 1] = r01 * ax + r11 * ay + r21 * az + biases[i, 1] + stds[0] * noise[i, 1]
        out[i, 2] = r02 * ax + r12 * ay + r22 * az + biases[i, 2] + stds[0] * noise[i, 2]
        for k in range(3):
            out[i, 3 + k] = y[10 + k] + biases[i, 3 + k] + stds[1] * noise[i, 3 + k]
            out[i, 6 + k] = delayed[i, k] + stds[2] * noise[i, 6 + k]
            out[i, 9 + k] = delayed[i, 3 + k] + stds[3] * noise[i, 9 + k]
        # q_meas = q ∘ exp(½ δθ), δθ small body-frame rotation.
        ex, ey, ez = stds[4] * noise[i, 12], stds[4] * noise[i, 13], stds[4] * noise[i, 14]
        ang = np.sqrt(ex * ex + ey * ey + ez * ez)
        dw = np.cos(0.5 * ang)
        sc = 0.5 if ang == 0.0 else np.sin(0.5 * ang) / ang
        dx, dy, dz = sc * ex, sc * ey, sc * ez
        pw, px, py, pz = delayed[i, 6], delayed[i, 7], delayed[i, 8], delayed[i, 9]
        mw = pw * dw - px * dx - py * dy - pz * dz
        mx = pw * dx + px * dw + py * dz - pz * dy
        my = pw * dy - px * dz + py * dw + pz * dx
        mz = pw * dz + px * dy - py * dx + pz * dw
        nrm = np.sqrt(mw * mw + mx * mx + my * my + mz * mz)
        out[i, 12] = mw / nrm
        out[i, 13] = mx / nrm
        out[i, 14] = my / nrm
        out[i, 15] = mz / nrm
        for k in range(4):
            w = y[13 + k] + stds[5] * noise[i, 15 + k]
            out[i, 16 + k] = w if w > 0.0 else 0.0
