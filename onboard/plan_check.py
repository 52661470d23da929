"""Onboard plausibility of an uploaded trajectory: the vehicle's limits and where it starts (pure math, no I/O).

A trajectory file that passes :func:`ffcommon.trajfile.decode` is well formed, not necessarily flyable: a
valid CRC says nothing about a 1e9 m/s segment, a start 1000 km away or a 20th-order wiggle. Before an
agent stages a file it checks, over the whole of every segment (not only at samples):

* position: every coordinate inside the planner's workspace grown by :data:`WORKSPACE_TOLERANCE_M`;
* speed: ``‖ṗ‖`` at most ``sqrt(2 (a_max + g) d)``, d the workspace diagonal: what a vehicle that starts
  at rest reaches at full thrust plus gravity across the whole workspace;
* thrust: ``‖p̈ − g e_z‖ ≤ a_max = T_max / m`` (four rotors at full speed);
* jerk: ``‖p⃛‖ ≤ Ω_max a_max``: the body rate ``‖ḃ_z‖ ≤ ‖p⃛‖/‖f‖`` the planner's certificate bounds by
  ``Ω_max`` means ``‖p⃛‖ ≤ Ω_max ‖f‖``;
* yaw rate: ``|ψ̇| ≤ Ω_max``;
* continuity: position, yaw and velocity agree at every segment joint (:data:`JOINT_JUMP_M`,
  :data:`JOINT_VELOCITY_JUMP_M_S`).

The planner certifies thrust, body rate and workspace exactly; here each limit is allowed
:data:`LIMIT_MARGIN` more, so a certified plan always passes and anything refused is far from what the
planner produces.

How a maximum over a whole segment is bounded: if a quantity ``q(t)`` has ``|q̇| ≤ L`` on the segment,
then between two samples ``δ`` apart ``q ≤ max(q at the samples) + L δ / 2``. ``L`` comes from the
Bernstein control points of the next derivative (a Bernstein polynomial lies in the hull of its control
points: a proven bound). The sample spacing of each segment is chosen so that ``L δ / 2`` is at most
half the allowance, so the sampled maximum plus the gap term is a proven upper bound that stays below
``limit · (1 + LIMIT_MARGIN)`` for every certified plan. A segment whose derivative bounds would need
more than :data:`MAX_SAMPLES_PER_SEGMENT` samples (or a file more than :data:`MAX_SAMPLES`) is checked
with that many, so its gap term is larger: a plan that wiggles so hard is refused, not flown.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Mission
from ffcommon.polynomial import PiecewisePolynomial, bernstein_to_monomial_matrix

LIMIT_MARGIN = 0.1
"""Relative allowance over the certified limits (thrust, jerk, yaw rate, speed)."""
WORKSPACE_TOLERANCE_M = 0.5
"""How far (m) a trajectory may reach outside the planner's workspace on any axis."""
START_TOLERANCE_M = 1.0
"""Largest distance (m) between a formation trajectory's start and the measured position of the vehicle
(3-D in the air; horizontal on the ground, where the trajectory starts at the take-off altitude)."""
JOINT_JUMP_M = 0.01
"""Largest jump of position (m) or yaw (rad) at a segment joint."""
JOINT_VELOCITY_JUMP_M_S = 0.05
"""Largest jump of the velocity (m/s) at a segment joint."""
MIN_SAMPLES_PER_SEGMENT = 9
MAX_SAMPLES_PER_SEGMENT = 1025
MAX_SAMPLES = 32768
"""Samples of one file over all segments: bounds the check's time (about 30 ms on one core for the largest file
the decoder accepts, 1000 segments of order 20)."""


@dataclass(frozen=True)
class PlanLimits:
    """What an uploaded trajectory must respect (derived from the mission by :func:`plan_limits`)."""

    workspace_min_m: tuple[float, float, float]
    """Lower corner of the allowed positions, NED (m): the planner's workspace less the tolerance."""
    workspace_max_m: tuple[float, float, float]
    """Upper corner of the allowed positions, NED (m): the planner's workspace plus the tolerance."""
    max_speed_m_s: float
    """Largest speed ‖ṗ‖ (m/s)."""
    max_thrust_accel_m_s2: float
    """Largest ‖p̈ − g e_z‖ (m/s², NED: the specific thrust)."""
    max_jerk_m_s3: float
    """Largest ‖p⃛‖ (m/s³)."""
    max_yaw_rate_rad_s: float
    """Largest |ψ̇| (rad/s)."""
    start_tolerance_m: float = START_TOLERANCE_M
    """Largest distance (m) between a formation trajectory's start and the vehicle (see :data:`START_TOLERANCE_M`)."""


@dataclass(frozen=True)
class PlanCheck:
    """The verdict of :func:`check_plan` and the proven figures behind it."""

    problem: str
    """Why the trajectory is refused (one line); empty when it passes."""
    max_speed_m_s: float
    """Proven upper bound of ‖ṗ‖ (m/s)."""
    max_thrust_accel_m_s2: float
    """Proven upper bound of ‖p̈ − g e_z‖ (m/s²)."""
    max_jerk_m_s3: float
    """Proven upper bound of ‖p⃛‖ (m/s³)."""
    max_yaw_rate_rad_s: float
    """Proven upper bound of |ψ̇| (rad/s)."""
    samples: int
    """Samples evaluated over all segments."""
    check_s: float
    """Wall time of the check (s)."""

    @property
    def passed(self) -> bool:
        """Whether the trajectory is within the limits."""
        return not self.problem


def plan_limits(mission: Mission) -> PlanLimits:
    """The limits of a mission's vehicle and workspace, with :data:`LIMIT_MARGIN` and the tolerances."""
    v, pl = mission.vehicle, mission.planner
    lo = np.asarray(pl.workspace_min_m, dtype=float)
    hi = np.asarray(pl.workspace_max_m, dtype=float)
    a_max = v.max_total_thrust_n / v.mass_kg
    diagonal = float(np.linalg.norm(hi - lo))
    grow = 1.0 + LIMIT_MARGIN
    return PlanLimits(workspace_min_m=tuple(float(x) for x in lo - WORKSPACE_TOLERANCE_M),
                      workspace_max_m=tuple(float(x) for x in hi + WORKSPACE_TOLERANCE_M),
                      max_speed_m_s=math.sqrt(2.0 * (a_max + GRAVITY_M_S2) * diagonal) * grow,
                      max_thrust_accel_m_s2=a_max * grow,
                      max_jerk_m_s3=v.max_body_rate_rad_s * a_max * grow,
                      max_yaw_rate_rad_s=v.max_body_rate_rad_s * grow)


def _monomial_to_bernstein_matrix(order: int) -> np.ndarray:
    """Matrix with ``bernstein_coeffs = M @ monomial_coeffs``: ``b_i = Σ_{j≤i} C(i,j)/C(n,j) m_j``."""
    n = order
    m = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for j in range(i + 1):
            m[i, j] = math.comb(i, j) / math.comb(n, j)
    return m


def _derivative_powers(order: int, s: np.ndarray, derivative: int) -> np.ndarray:
    """Rows: samples ``s``; columns j: ``d^derivative/ds^derivative s^j``."""
    out = np.zeros((s.size, order + 1))
    for j in range(derivative, order + 1):
        out[:, j] = math.perm(j, derivative) * s ** (j - derivative)
    return out


def _samples_needed(gap_rate: np.ndarray, durations: np.ndarray, allowance: float) -> np.ndarray:
    """Samples per segment so that ``gap_rate · δ / 2 ≤ allowance / 2`` (δ = duration / (N − 1))."""
    with np.errstate(over="ignore", invalid="ignore"):
        n = np.ceil(gap_rate * durations / allowance) + 1.0
    return np.where(np.isfinite(n), n, np.inf)


def check_plan(poly: PiecewisePolynomial, limits: PlanLimits) -> PlanCheck:
    """Check a 4-axis (x, y, z in m NED, ψ in rad) trajectory against ``limits`` over its whole duration.

    Parameters
    ----------
    poly
        The trajectory (phase-relative time; only the segment durations and coefficients matter).
    limits
        The vehicle's limits.

    Returns
    -------
    PlanCheck
        The verdict (the first problem found, or none) and the proven figures.
    """
    started = time.perf_counter()
    coeffs = np.asarray(poly.coefficients, dtype=float)
    order = poly.order
    durations = np.asarray(poly.durations_s, dtype=float)
    if poly.basis == "bernstein":
        bern = coeffs
        mono = np.einsum("ji,kai->kaj", bernstein_to_monomial_matrix(order), coeffs)
    else:
        mono = coeffs
        bern = np.einsum("ji,kai->kaj", _monomial_to_bernstein_matrix(order), coeffs)
    with np.errstate(over="ignore", invalid="ignore"):
        # hull[d][k, a]: bound of |d^d/dt^d axis a| over segment k, from the Bernstein control points
        hull = [np.abs(bern).max(axis=2)]
        for d in range(1, 5):
            if d > order:
                hull.append(np.zeros_like(hull[0]))
                continue
            ctrl = np.diff(bern, n=d, axis=2) * math.perm(order, d)
            hull.append(np.abs(ctrl).max(axis=2) / durations[:, None] ** d)
        rate = {  # |d/dt| of each checked quantity (triangle inequality on the axes' bounds)
            "position": hull[1][:, :3].max(axis=1),
            "speed": np.linalg.norm(hull[2][:, :3], axis=1),
            "thrust": np.linalg.norm(hull[3][:, :3], axis=1),
            "jerk": np.linalg.norm(hull[4][:, :3], axis=1),
            "yaw rate": hull[2][:, 3],
        }
    allowance = {"position": WORKSPACE_TOLERANCE_M, "speed": LIMIT_MARGIN * limits.max_speed_m_s,
                 "thrust": LIMIT_MARGIN * limits.max_thrust_accel_m_s2, "jerk": LIMIT_MARGIN * limits.max_jerk_m_s3,
                 "yaw rate": LIMIT_MARGIN * limits.max_yaw_rate_rad_s}
    need = np.full(durations.shape, float(MIN_SAMPLES_PER_SEGMENT))
    for name, r in rate.items():
        need = np.maximum(need, _samples_needed(r, durations, allowance[name]))
    # powers of two plus one: few distinct sample sets, and every set contains the segment's ends
    steps = 2.0 ** np.ceil(np.log2(np.clip(need, MIN_SAMPLES_PER_SEGMENT, MAX_SAMPLES_PER_SEGMENT) - 1.0))
    counts = (np.minimum(steps, MAX_SAMPLES_PER_SEGMENT - 1) + 1).astype(int)
    while counts.sum() > MAX_SAMPLES and counts.max() > MIN_SAMPLES_PER_SEGMENT:
        big = counts == counts.max()
        counts[big] = (counts[big] - 1) // 2 + 1
    worst = {name: (-np.inf, 0, 0.0) for name in ("speed", "thrust", "jerk", "yaw rate")}
    breaks = np.concatenate(([0.0], np.cumsum(durations)))
    lo, hi = np.asarray(limits.workspace_min_m), np.asarray(limits.workspace_max_m)
    position_problem = ""
    for n in np.unique(counts):
        ks = np.nonzero(counts == n)[0]
        s = np.linspace(0.0, 1.0, int(n))
        seg = mono[ks]
        dur = durations[ks][:, None]
        gap = dur[:, 0] / (n - 1) / 2.0  # δ / 2 (s)
        with np.errstate(over="ignore", invalid="ignore"):
            vals = [(seg @ _derivative_powers(order, s, d).T) / dur[:, :, None] ** d for d in range(4)]
            pos, vel, acc, jerk = vals
            acc = acc.copy()
            acc[:, 2] -= GRAVITY_M_S2
            figures = {"speed": np.linalg.norm(vel[:, :3], axis=1), "thrust": np.linalg.norm(acc[:, :3], axis=1),
                       "jerk": np.linalg.norm(jerk[:, :3], axis=1), "yaw rate": np.abs(vel[:, 3])}
            for name, q in figures.items():
                q = np.where(np.isnan(q), np.inf, q)
                i = np.argmax(q, axis=1)
                bound = q[np.arange(len(ks)), i] + rate[name][ks] * gap
                bound = np.where(np.isnan(bound), np.inf, bound)
                j = int(np.argmax(bound))
                if bound[j] > worst[name][0]:
                    worst[name] = (float(bound[j]), int(ks[j]), float(breaks[ks[j]] + s[i[j]] * dur[j, 0]))
            if not position_problem:
                reach = rate["position"][ks] * gap
                low = pos[:, :3].min(axis=2) - reach[:, None]
                high = pos[:, :3].max(axis=2) + reach[:, None]
                bad = ~((low >= lo) & (high <= hi))  # NaN counts as outside
                if bad.any():
                    k, a = (int(x) for x in np.argwhere(bad)[0])
                    position_problem = (f"{'xyz'[a]} reaches [{low[k, a]:.4g}, {high[k, a]:.4g}] m in segment "
                                        f"{int(ks[k])}, outside the allowed [{lo[a]:g}, {hi[a]:g}] m")
    caps = {"speed": (limits.max_speed_m_s, "m/s"), "thrust": (limits.max_thrust_accel_m_s2, "m/s²"),
            "jerk": (limits.max_jerk_m_s3, "m/s³"), "yaw rate": (limits.max_yaw_rate_rad_s, "rad/s")}
    problem = position_problem
    for name, (cap, unit) in caps.items():
        value, k, t = worst[name]
        if not problem and not value <= cap:
            what = "thrust acceleration" if name == "thrust" else name
            problem = (f"{what} up to {value:.4g} {unit} in segment {k} (t = {t:.3f} s), "
                       f"limit {cap:.4g} {unit}")
    if not problem:
        problem = _joint_problem(mono, durations)
    return PlanCheck(problem=problem, max_speed_m_s=worst["speed"][0], max_thrust_accel_m_s2=worst["thrust"][0],
                     max_jerk_m_s3=worst["jerk"][0], max_yaw_rate_rad_s=worst["yaw rate"][0],
                     samples=int(counts.sum()), check_s=time.perf_counter() - started)


def _joint_problem(mono: np.ndarray, durations: np.ndarray) -> str:
    """The first segment joint where position, yaw or velocity jumps more than allowed."""
    if mono.shape[0] < 2:
        return ""
    order = mono.shape[2] - 1
    end = mono.sum(axis=2)[:-1]  # s = 1 of segments 0..K-2
    start = mono[1:, :, 0]
    end_rate = (mono[:-1] * np.arange(order + 1)).sum(axis=2) / durations[:-1, None]
    start_rate = mono[1:, :, 1] / durations[1:, None] if order >= 1 else np.zeros_like(start)
    jump = np.abs(end - start)
    rate_jump = np.linalg.norm(end_rate[:, :3] - start_rate[:, :3], axis=1)
    for k in range(jump.shape[0]):
        if not jump[k].max() <= JOINT_JUMP_M:
            return (f"position/yaw jumps by {jump[k].max():.4g} between segments {k} and {k + 1} "
                    f"(at most {JOINT_JUMP_M:g})")
        if not rate_jump[k] <= JOINT_VELOCITY_JUMP_M_S:
            return (f"velocity jumps by {rate_jump[k]:.4g} m/s between segments {k} and {k + 1} "
                    f"(at most {JOINT_VELOCITY_JUMP_M_S:g} m/s)")
    return ""


def start_distance(poly: PiecewisePolynomial, position: np.ndarray, horizontal: bool) -> float:
    """Distance (m) from ``position`` (NED) to the trajectory's first point; only x, y when ``horizontal``."""
    first = poly.evaluate(poly.start_time_s, 0)[0, :3]
    delta = first - np.asarray(position, dtype=float)
    return float(np.linalg.norm(delta[:2] if horizontal else delta))
