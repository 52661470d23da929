"""Tracking-controller gains from the mission's ``[controller]`` table.

Owned by the control code (``onboard.indi``, ``onboard.smc``); parsed here so
the mission file is validated completely on load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffcommon.tomlreader import TableReader


@dataclass(frozen=True)
class IndiGains:
    """Gains of the INDI + flatness controller ([14]); diagonal entries, axes NED/FRD."""

    k_x: np.ndarray
    """Position gain K_x (1/s²)."""
    k_v: np.ndarray
    """Velocity gain K_v (1/s)."""
    k_a: np.ndarray
    """Acceleration gain K_a (dimensionless)."""
    k_xi: np.ndarray
    """Attitude-error gain K_ξ (1/s²)."""
    k_omega: np.ndarray
    """Body-rate gain K_Ω (1/s)."""
    filter_cutoff_hz: float
    """Cut-off of the second-order Butterworth filters on IMU and rotor speeds (Hz)."""
    feedforward: bool
    """Jerk/snap feed-forward (Ω_ref, Ω̇_ref) on; false is the ablation."""
    max_feedback_acceleration_m_s2: float = float("inf")
    """Bound on ‖K_x e_p + K_v e_v + K_a e_a‖ (m/s²): keeps the commanded tilt within what the attitude loop
    can follow after a large error (a step disturbance), so the position loop does not wind up."""
    motor_speed_gain: float = 0.0
    """k_ω: proportional rotor-speed feedback on the measured rotor speeds (dimensionless);
    ``ω_cmd = ω_d + k_ω (ω_d − ω)`` shortens the first-order motor's time constant to τ_m/(1 + k_ω)
    (the closed-loop motor speed control of [14]); 0 sends ω_d as is."""


@dataclass(frozen=True)
class SmcGains:
    """Gains of the sliding-mode baseline (see ``onboard.smc``); diagonal entries."""

    surface: np.ndarray
    """λ: sliding-surface coefficients ``[λ0, λ1, λ2]`` on position error, velocity and acceleration (1/s³, 1/s², 1/s)."""
    switching_gain: np.ndarray
    """η: switching gain per axis (m/s⁴)."""
    boundary_layer: float
    """Width of the boundary layer that replaces sign(s) by a saturation (m/s³)."""
    k_xi: np.ndarray
    """Attitude gain of the inner loop (1/s²)."""
    k_omega: np.ndarray
    """Body-rate gain of the inner loop (1/s)."""
    filter_cutoff_hz: float = 30.0
    """Cut-off of the Butterworth filters on IMU and rotor speeds (Hz), as INDI's."""
    max_feedback_snap_m_s4: float = 150.0
    """Bound on the feedback part of the snap command ‖s_c − s_ref‖ (m/s⁴): the SMC's counterpart of INDI's
    feedback-acceleration bound, against wind-up after a large error."""


@dataclass(frozen=True)
class ControllerConfig:
    """All tracking-controller settings."""

    kind: str
    """Controller the agent flies: ``"indi"`` or ``"smc"``."""
    indi: IndiGains
    """INDI gains."""
    smc: SmcGains
    """SMC gains."""


def _diag(t: TableReader, key: str, default: list[float]) -> np.ndarray:
    return t.vector(key, 3, default, minimum=0.0)


def parse_controller(t: TableReader) -> ControllerConfig:
    """Parse ``[controller]``, ``[controller.indi]`` and ``[controller.smc]``."""
    kind = t.str("kind", "indi", choices=("indi", "smc"))
    it = t.table_reader("indi", required=False)
    indi = IndiGains(
        k_x=_diag(it, "k_x", [36.0, 36.0, 27.0]),
        k_v=_diag(it, "k_v", [11.7, 11.7, 8.85]),
        k_a=_diag(it, "k_a", [0.5, 0.5, 0.3]),
        k_xi=_diag(it, "k_xi", [262.0, 262.0, 200.0]),
        k_omega=_diag(it, "k_omega", [25.0, 25.0, 30.0]),
        filter_cutoff_hz=it.float("filter_cutoff_hz", 30.0, positive=True),
        feedforward=it.bool("feedforward", True),
        max_feedback_acceleration_m_s2=it.float("max_feedback_acceleration_m_s2", 3.0, positive=True),
        motor_speed_gain=it.float("motor_speed_gain", 3.0, minimum=0.0, maximum=20.0),
    )
    it.finish()
    st = t.table_reader("smc", required=False)
    smc = SmcGains(
        surface=st.vector("surface", 3, [1000.0, 300.0, 30.0], minimum=0.0),
        switching_gain=_diag(st, "switching_gain", [120.0, 120.0, 120.0]),
        boundary_layer=st.float("boundary_layer", 2.0, positive=True),
        k_xi=_diag(st, "k_xi", [175.0, 175.0, 82.0]),
        k_omega=_diag(st, "k_omega", [19.0, 19.5, 19.2]),
        filter_cutoff_hz=st.float("filter_cutoff_hz", 30.0, positive=True),
        max_feedback_snap_m_s4=st.float("max_feedback_snap_m_s4", 150.0, positive=True),
    )
    st.finish()
    t.finish()
    return ControllerConfig(kind=kind, indi=indi, smc=smc)
