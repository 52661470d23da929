"""In-process closed loop: the simulator's :class:`simlink.world.World` and an on-board controller.

The same controller classes the agent process runs (:class:`onboard.indi.IndiController`,
:class:`onboard.smc.SmcController`) are driven here at the control rate,
without processes or sockets, for fast tests and accuracy benchmarks. One
call of :func:`run_tracking` flies one vehicle along a reference source and
returns the time series; :func:`tracking_metrics` turns them into the
paper's Table I figures.

Each control period: read ``world.sensors`` (noisy, delayed as the mission
says), evaluate the reference at the measurement time, ``controller.update``,
``world.step``. Ground truth is recorded *before* the step, at the same
instant as the reference sample.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from ffcommon.measurement import Measurement
from ffcommon.mission import Mission
from ffcommon.quaternion import to_rotation_matrix
from ffcommon.reference import ReferenceSample
from onboard.controllers import make_controller
from onboard.flatness import state_from_flat
from onboard.trajectories import ReferenceSource
from simlink.world import World


class TrackingController(Protocol):
    """What :func:`run_tracking` needs from a controller (IndiController, SmcController)."""

    def reset(self, measurement: Measurement) -> None:
        """Initialise internal filters from a measurement."""
        ...

    def update(self, measurement: Measurement, reference: ReferenceSample) -> np.ndarray:
        """Normalised motor commands (4,)."""
        ...


ControllerFactory = Callable[[Mission], TrackingController]
"""Builds a fresh controller for a mission (vehicle, gains, control rate)."""


def indi_factory(feedforward: bool | None = None) -> ControllerFactory:
    """Factory of :class:`IndiController` with the mission's gains (``feedforward`` overrides the gain file)."""

    def make(mission: Mission) -> TrackingController:
        return make_controller(mission, "indi", feedforward)

    return make


def smc_factory() -> ControllerFactory:
    """Factory of :class:`SmcController` with the mission's gains."""

    def make(mission: Mission) -> TrackingController:
        return make_controller(mission, "smc")

    return make


@dataclass(frozen=True)
class TrackingResult:
    """Time series of one closed-loop run (one row per control period)."""

    time_s: np.ndarray
    """Simulation time (s), shape (n,)."""
    position_ned: np.ndarray
    """True position (m, NED), shape (n, 3)."""
    reference_position_ned: np.ndarray
    """Reference position (m, NED), shape (n, 3)."""
    yaw_rad: np.ndarray
    """True heading in the flat sense (``b_y ⊥ r_ψ``, rad), shape (n,)."""
    reference_yaw_rad: np.ndarray
    """Reference yaw ψ_ref (rad), shape (n,)."""
    tilt_rad: np.ndarray
    """True tilt (angle between b_z and i_z, rad), shape (n,)."""
    thrust_fraction: np.ndarray
    """True total rotor thrust over the maximum total thrust, shape (n,)."""
    saturated: np.ndarray
    """Whether the controller reported a rotor-speed limit in that period, shape (n,), bool."""
    update_us: np.ndarray
    """Wall time of each ``controller.update`` call (µs), shape (n,)."""
    control_period_s: float
    """Control period (s)."""

    @property
    def position_error_m(self) -> np.ndarray:
        """‖p − p_ref‖ (m), shape (n,)."""
        return np.linalg.norm(self.position_ned - self.reference_position_ned, axis=1)

    @property
    def yaw_error_rad(self) -> np.ndarray:
        """|ψ − ψ_ref| wrapped to [0, π] (rad), shape (n,)."""
        d = self.yaw_rad - self.reference_yaw_rad
        return np.abs(np.arctan2(np.sin(d), np.cos(d)))

    def window(self, t_from: float, t_to: float = np.inf) -> "TrackingResult":
        """The rows with ``t_from ≤ t < t_to``."""
        k = (self.time_s >= t_from - 1e-9) & (self.time_s < t_to - 1e-9)
        return TrackingResult(self.time_s[k], self.position_ned[k], self.reference_position_ned[k], self.yaw_rad[k],
                              self.reference_yaw_rad[k], self.tilt_rad[k], self.thrust_fraction[k],
                              self.saturated[k], self.update_us[k], self.control_period_s)


def tracking_metrics(result: TrackingResult) -> dict[str, float]:
    """Paper Table I figures and the extras of the tracking benchmark.

    Returns
    -------
    dict
        ``e_p_rms``, ``e_p_max``, ``e_p_ise`` (m, m, m²·s), ``e_psi_rms``,
        ``e_psi_max``, ``e_psi_ise`` (rad, rad, rad²·s), ``max_tilt_rad``,
        ``max_thrust_fraction``, ``saturation_time_s`` (s),
        ``controller_update_us`` (median µs), ``controller_update_us_p99``,
        ``duration_s``.
    """
    h = result.control_period_s
    ep = result.position_error_m
    ey = result.yaw_error_rad
    if ep.size == 0:
        raise ValueError("no samples in the tracking window")
    return {
        "e_p_rms": float(np.sqrt(np.mean(ep ** 2))),
        "e_p_max": float(np.max(ep)),
        "e_p_ise": float(np.sum(ep ** 2) * h),
        "e_psi_rms": float(np.sqrt(np.mean(ey ** 2))),
        "e_psi_max": float(np.max(ey)),
        "e_psi_ise": float(np.sum(ey ** 2) * h),
        "max_tilt_rad": float(np.max(result.tilt_rad)),
        "max_thrust_fraction": float(np.max(result.thrust_fraction)),
        "saturation_time_s": float(np.count_nonzero(result.saturated) * h),
        "controller_update_us": float(np.median(result.update_us)),
        "controller_update_us_p99": float(np.percentile(result.update_us, 99)),
        "duration_s": float(ep.size * h),
    }


def flat_heading(quaternion: np.ndarray) -> float:
    """Heading ψ of an attitude in the flat sense (``b_y ⊥ [cos ψ, sin ψ, 0]``), rad."""
    r = to_rotation_matrix(quaternion)
    psi = float(np.arctan2(-r[0, 1], r[1, 1]))
    if r[2, 2] < 0.0:
        psi = float(np.arctan2(-np.sin(psi), -np.cos(psi)))
    return psi


def run_tracking(mission: Mission, controller_factory: ControllerFactory, reference: ReferenceSource,
                 duration_s: float, *, start: Literal["hover", "on_trajectory"] = "hover",
                 vehicle_id: int | None = None, seed: int | None = None,
                 wrench: Callable[[float], tuple[np.ndarray, np.ndarray]] | None = None) -> TrackingResult:
    """Fly one vehicle of ``mission`` along ``reference`` for ``duration_s`` of simulated time.

    Parameters
    ----------
    mission
        Vehicle, disturbances, sensor noise, rates and seed.
    controller_factory
        Builds the controller (e.g. :func:`indi_factory`, :func:`smc_factory`).
    reference
        Reference source; sampled at the measurement time every period.
    duration_s
        Simulated time to run (s), from t = 0.
    start
        ``"hover"``: the vehicle starts hovering (armed, rotors at hover
        speed, level, at rest) at the reference position at t = 0.
        ``"on_trajectory"``: at the reference's position, velocity,
        flat attitude and body rates at t = 0 (:func:`onboard.flatness.state_from_flat`);
        the rotors still start at the hover speed, so the first ~20 ms carry a
        thrust transient when the reference asks for more than 1 g.
    vehicle_id
        Which team member flies (default: the leader).
    seed
        Overrides the mission's sensor-noise seed.
    wrench
        Optional ``t ↦ (force_ned, moment_frd)`` extra external wrench (N, N·m)
        applied on top of the mission's sinusoids (e.g. a 3 N step).

    Returns
    -------
    TrackingResult
    """
    vid = mission.team.leader if vehicle_id is None else int(vehicle_id)
    world = World(mission, [vid], seed=seed)
    r0 = reference.sample(0.0)
    p0 = np.asarray(r0.position, dtype=float)
    if start == "on_trajectory":
        flat = state_from_flat(r0)
        world.set_initial_state(vid, p0[0], velocity_ned=p0[1], hover=True, quaternion=flat.quaternion,
                                body_rates_frd=flat.body_rates)
    else:
        world.set_initial_state(vid, p0[0], yaw_rad=float(r0.yaw[0]), hover=True)
    controller = controller_factory(mission)
    controller.reset(world.sensors(vid))
    n = int(round(duration_s / world.control_period_s))
    vehicle = mission.vehicle
    kf = vehicle.thrust_coefficient
    tmax = vehicle.max_total_thrust_n
    t = np.zeros(n)
    pos = np.zeros((n, 3))
    pref = np.zeros((n, 3))
    yaw = np.zeros(n)
    yref = np.zeros(n)
    tilt = np.zeros(n)
    thrust = np.zeros(n)
    sat = np.zeros(n, dtype=bool)
    cost = np.zeros(n)
    armed = {vid: True}
    perf = time.perf_counter_ns
    for k in range(n):
        m = world.sensors(vid)
        ref = reference.sample(m.time_s)
        if wrench is not None:
            f, mu = wrench(m.time_s)
            world.set_external_wrench(vid, f, mu)
        t0 = perf()
        u = controller.update(m, ref)
        cost[k] = (perf() - t0) * 1e-3
        s = world.state(vid)
        t[k] = s.time_s
        pos[k] = s.position_ned
        pref[k] = ref.position[0]
        yaw[k] = flat_heading(s.quaternion)
        yref[k] = ref.yaw[0]
        q = s.quaternion
        tilt[k] = float(np.arccos(np.clip(1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]), -1.0, 1.0)))
        thrust[k] = kf * float(s.rotor_speeds_rad_s @ s.rotor_speeds_rad_s) / tmax
        diag = getattr(controller, "diagnostics", None)
        sat[k] = bool(getattr(diag, "saturated", False))
        world.step({vid: u}, armed)
    return TrackingResult(t, pos, pref, yaw, yref, tilt, thrust, sat, cost, world.control_period_s)
