"""The phase state machine of one agent (the phases of docs/architecture-notes.md and docs/gcs-link.md).

idle → armed → take-off → hover → formation (own uploaded trajectory) →
mission (leader: uploaded trajectory; follower: observer estimate + its
formation offset) → hover at target → landing → armed → idle.

Pure logic, no I/O: the agent feeds it commands (from the GCS link), the
time, the measured position and link health, and asks it for the
reference the controller must track. Failsafes (GCS link loss, observer
not converged, geofence) are decided here too, so they are unit-testable
and identical in every harness.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit

from ffcommon.polynomial import PiecewisePolynomial, bernstein_to_monomial_matrix, segment_derivatives
from ffcommon.quaternion import to_euler_zyx
from ffcommon.reference import ReferenceSample
from ffcommon.trajfile import TrajectoryFile
from onboard.plan_check import PlanLimits, check_plan, start_distance


class Phase(IntEnum):
    """Phases, with the numbers reported as HEARTBEAT ``custom_mode``."""

    IDLE = 0
    """Disarmed on the ground, rotors stopped."""
    ARMED = 1
    """Armed on the ground, rotors idling."""
    TAKEOFF = 2
    """Climbing to the take-off altitude."""
    HOVER = 3
    """Holding a point (after take-off, on a hold command, or a failsafe hold)."""
    FORMATION = 4
    """Flying the vehicle's own formation-phase trajectory."""
    MISSION = 5
    """Leader: its mission trajectory; follower: observer estimate + formation offset."""
    HOVER_TARGET = 6
    """Hovering at the target after the mission phase."""
    LANDING = 7
    """Descending to the ground."""


class Drive(IntEnum):
    """What the controller must do this period."""

    OFF = 0
    """Rotors stopped (disarmed)."""
    IDLE = 1
    """Rotors at idle (armed, on the ground)."""
    FLY = 2
    """Track the reference."""


class FailsafeAction(IntEnum):
    """What a failsafe does."""

    CONTINUE = 0
    """Keep flying the loaded plan, then hover."""
    HOLD = 1
    """Hold the current position."""
    LAND = 2
    """Land where it is."""
    HOLD_THEN_LAND = 3
    """Hold, then land after ``hold_then_land_s``."""


@dataclass(frozen=True)
class FailsafeSettings:
    """Failsafe configuration of one agent (also exposed as parameters)."""

    gcs_loss_timeout_s: float = 3.0
    """No GCS heartbeat for this long (vehicle time, s) means the GCS link is lost."""
    gcs_loss_action: FailsafeAction = FailsafeAction.CONTINUE
    """What to do on GCS link loss while airborne."""
    observer_loss_action: FailsafeAction = FailsafeAction.HOLD_THEN_LAND
    """What a follower does when its observer reports "not converged" in the mission phase."""
    hold_then_land_s: float = 5.0
    """Hold time (s) before landing, for HOLD_THEN_LAND."""
    geofence_min_m: tuple[float, float, float] = (-1e9, -1e9, -1e9)
    """Lower corner of the geofence, NED (m)."""
    geofence_max_m: tuple[float, float, float] = (1e9, 1e9, 1e9)
    """Upper corner of the geofence, NED (m)."""
    geofence_action: FailsafeAction = FailsafeAction.HOLD
    """What to do when the measured position leaves the geofence."""
    land_speed_m_s: float = 0.6
    """Descent speed of a landing (m/s)."""
    hold_brake_m_s2: float = 5.0
    """Peak deceleration (m/s²) of a hold at speed: the reference brakes and comes back to the hold point
    (:func:`brake_and_return`), so the controller gets the braking as feed-forward, not as a position step."""
    disarm_after_touchdown_s: float = 1.0
    """Time on the ground after a landing before disarming (s)."""


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a command: accepted, or refused with a reason."""

    accepted: bool
    """Whether the command took effect."""
    reason: str = ""
    """Why it was refused (or a note when accepted)."""
    code: str = ""
    """What kind of refusal: ``"limits"`` for a trajectory beyond the vehicle's limits or away from it;
    empty otherwise."""


@dataclass(frozen=True)
class _Staged:
    """A staged trajectory file and the limits it was checked against (None: unchecked)."""

    traj: TrajectoryFile
    limits: PlanLimits | None


FENCE_HOLD_INSET_M = 0.5
"""A geofence hold holds the breach point moved this far (m) inside the fence on the axes it crossed."""
VELOCITY_WINDOW_S = 0.05
"""The measured velocity of a hold is the mean over the ticks of the last this many seconds."""
HOLD_BRAKE_SPEED_M_S = 0.5
"""Below this measured speed (m/s) a hold is a hover at the hold point; above it the hold brakes first."""
_BRAKE_SHAPE = np.array([0.0, 1.0, 0.0, 0.0, -20.0, 45.0, -36.0, 10.0])
"""h(s) = s − 20s⁴ + 45s⁵ − 36s⁶ + 10s⁷: h(0) = 0, h'(0) = 1; h and its first three derivatives vanish
at s = 1; h ≥ 0 on [0, 1]."""
_BRAKE_PEAK = 5.0284
"""max |h''(s)| on [0, 1]."""
ARM_LEAD_S = 0.5
"""A scheduled take-off arms this long (s) before the climb, so the rotors idle first."""
MAX_SCHEDULE_AHEAD_S = 3600.0
"""A scheduled take-off or phase start may lie at most this far (s, vehicle time) ahead."""

_GROUND_DRIVE = {Phase.IDLE: Drive.OFF, Phase.ARMED: Drive.IDLE}
"""Drive of the phases on the ground; every other phase flies."""

_AIRBORNE = (Phase.TAKEOFF, Phase.HOVER, Phase.FORMATION, Phase.MISSION, Phase.HOVER_TARGET, Phase.LANDING)
_ON_GROUND = (Phase.IDLE, Phase.ARMED)
_PROFILE_PHASES = (Phase.TAKEOFF, Phase.FORMATION, Phase.MISSION, Phase.LANDING)
"""Phases whose reference is the current profile."""
_HOLD_PHASES = (Phase.HOVER, Phase.HOVER_TARGET)
"""Phases whose reference is the hold point."""


def rest_to_rest(start_time_s: float, duration_s: float, p0: np.ndarray, p1: np.ndarray,
                 yaw0: float, yaw1: float) -> PiecewisePolynomial:
    """A degree-7 rest-to-rest move (velocity, acceleration, jerk zero at both ends).

    s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷; axes x, y, z (m) and ψ (rad).
    """
    shape = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
    a = np.concatenate((np.asarray(p0, dtype=float), [yaw0]))
    b = np.concatenate((np.asarray(p1, dtype=float), [yaw1]))
    coeffs = np.zeros((1, 4, 8))
    coeffs[0] = np.outer(b - a, shape)
    coeffs[0, :, 0] += a
    return PiecewisePolynomial(start_time_s, np.array([max(duration_s, 1e-3)]), coeffs, "monomial")


def brake_and_return(start_time_s: float, p0: np.ndarray, v0: np.ndarray, yaw: float,
                     accel_m_s2: float) -> PiecewisePolynomial:
    """Leave ``p0`` (NED, m) with velocity ``v0`` (m/s), brake and come back to rest at ``p0`` (degree 7).

    ``p(τ) = p0 + v0 T h(τ)`` with the shape h of :data:`_BRAKE_SHAPE` and ``T = 5.03 ‖v0‖ / accel_m_s2``, so
    the peak acceleration is ``accel_m_s2``; the farthest point is ``1.14 ‖v0‖² / accel_m_s2`` beyond ``p0``
    (a constant deceleration stops in half that, with a jerk step at each end). The yaw is held.
    """
    v = np.asarray(v0, dtype=float)
    duration = max(_BRAKE_PEAK * float(np.linalg.norm(v)) / accel_m_s2, 1e-3)
    coeffs = np.zeros((1, 4, 8))
    coeffs[0, :3] = np.outer(v * duration, _BRAKE_SHAPE)
    coeffs[0, :3, 0] += np.asarray(p0, dtype=float)
    coeffs[0, 3, 0] = yaw
    return PiecewisePolynomial(start_time_s, np.array([duration]), coeffs, "monomial")


def sample_polynomial(poly: PiecewisePolynomial, t: float) -> ReferenceSample:
    """A 4-axis (x, y, z, ψ) polynomial as a reference sample at absolute time ``t``."""
    v = poly.evaluate(t, 4)
    return ReferenceSample(t, v[:, :3].copy(), v[:3, 3].copy())


@njit(cache=True)
def _sample_kernel(mono: np.ndarray, breaks: np.ndarray, durations: np.ndarray,
                   t: float) -> tuple:  # pragma: no cover - compiled
    """Position rows 0..4 (5, 3) and yaw rows 0..2 (3,) of a 4-axis monomial piecewise polynomial at ``t``.

    The operations of :meth:`ffcommon.polynomial.PiecewisePolynomial.evaluate` (segment search, the Horner
    recurrence, ``duration ** d``, the hold outside ``[start, end]``) in one compiled call, so the numbers
    are identical.
    """
    n_seg, n_axes, n = mono.shape
    out = np.zeros((5, n_axes))
    if t <= breaks[0] or t >= breaks[n_seg]:
        k = 0 if t <= breaks[0] else n_seg - 1
        s = 0.0 if t <= breaks[0] else 1.0
        for a in range(n_axes):
            acc = 0.0
            for j in range(n - 1, -1, -1):
                acc = acc * s + 1.0 * mono[k, a, j]
            out[0, a] = acc
    else:
        lo, hi = 0, n_seg + 1  # searchsorted(breaks, t, side="right")
        while lo < hi:
            mid = (lo + hi) // 2
            if t < breaks[mid]:
                hi = mid
            else:
                lo = mid + 1
        k = min(max(lo - 1, 0), n_seg - 1)
        duration = durations[k]
        out = segment_derivatives(mono[k], (t - breaks[k]) / duration, duration, 4)
    pos = np.empty((5, 3))
    yaw = np.empty(3)
    for d in range(5):
        for a in range(3):
            pos[d, a] = out[d, a]
    for d in range(3):
        yaw[d] = out[d, 3]
    return pos, yaw


def warm_up() -> None:
    """Load (or compile) the per-period sampling kernel, so the first flown period does not compile it."""
    _ProfileSampler(rest_to_rest(0.0, 1.0, np.zeros(3), np.ones(3), 0.0, 0.0)).sample(0.5)


class _ProfileSampler:
    """The arrays :func:`_sample_kernel` needs of one 4-axis profile, computed once per profile."""

    def __init__(self, poly: PiecewisePolynomial) -> None:
        self.poly = poly
        coeffs = poly.coefficients
        if poly.basis == "bernstein":
            # as PiecewisePolynomial converts it, so the coefficients (and samples) are bit-identical
            mono = np.einsum("ji,kai->kaj", bernstein_to_monomial_matrix(poly.order), coeffs)
        else:
            mono = coeffs.copy()
        self.mono = np.ascontiguousarray(mono, dtype=float)
        self.breaks = np.ascontiguousarray(poly.breaks_s, dtype=float)
        self.durations = np.ascontiguousarray(poly.durations_s, dtype=float)

    def sample(self, t: float) -> ReferenceSample:
        """The reference sample at ``t`` (as :func:`sample_polynomial`)."""
        pos, yaw = _sample_kernel(self.mono, self.breaks, self.durations, float(t))
        return ReferenceSample(t, pos, yaw)


def _schedule_problem(what: str, time_s: float, now: float) -> str:
    """Why a command's vehicle time ``time_s`` is not plausible at ``now`` (empty if it is)."""
    if not math.isfinite(time_s) or time_s < now:
        return f"{what} time {time_s:.3f} s is in the past or not a number (now {now:.3f} s)"
    if time_s > now + MAX_SCHEDULE_AHEAD_S:
        return (f"{what} time {time_s:.3f} s is more than {MAX_SCHEDULE_AHEAD_S:g} s ahead (now {now:.3f} s)")
    return ""


class PhaseMachine:
    """Phases and failsafes of one agent.

    Parameters
    ----------
    vehicle_id
        System id.
    is_leader
        Whether this vehicle leads (flies its mission trajectory itself).
    formation_offset
        δσ = [dx, dy, dz, dψ] of this vehicle (m NED, rad).
    climb_time_s
        Duration of a take-off climb (s).
    failsafe
        Failsafe settings.
    """

    def __init__(self, vehicle_id: int, is_leader: bool, formation_offset: np.ndarray, climb_time_s: float,
                 failsafe: FailsafeSettings | None = None) -> None:
        self.vehicle_id = vehicle_id
        self.is_leader = is_leader
        self.formation_offset = np.asarray(formation_offset, dtype=float).reshape(4)
        self.climb_time_s = climb_time_s
        self.failsafe = failsafe if failsafe is not None else FailsafeSettings()
        self.phase = Phase.IDLE
        self._profile: PiecewisePolynomial | None = None  # take-off / landing / phase trajectory
        self._hold: ReferenceSample | None = None
        self._staged: dict[str, _Staged] = {}
        # phase -> (start time, follower duration, the file the start pinned: what it flies whatever is staged later)
        self._pending: dict[str, tuple[float, float, _Staged | None]] = {}
        self._measured: np.ndarray | None = None  # the measured position of the last tick (NED, m)
        self._track: deque[tuple[float, np.ndarray]] = deque(maxlen=6)  # (time, measured position), last ticks
        self._fence_breached = False  # acted on a breach that has not ended (back inside, done braking)
        self._scheduled_takeoff: tuple[float, float] | None = None  # (vehicle time, altitude)
        self._mission_end_s = np.inf
        self._last_ref: ReferenceSample | None = None
        self._touchdown_s: float | None = None
        self._land_at_s: float | None = None
        self._gcs_lost = False
        self.failsafe_reason = ""
        self.events: list[str] = []
        self._sampler: _ProfileSampler | None = None  # of the last sampled profile
        self._fence: tuple = (None, (), ())  # (settings, lower corner, upper corner) as floats

    # -- commands ------------------------------------------------------------
    def arm(self, now: float) -> CommandResult:
        """Arm on the ground."""
        if self.phase == Phase.ARMED:
            return CommandResult(True, "already armed")
        if self.phase != Phase.IDLE:
            return CommandResult(False, f"cannot arm in phase {self.phase.name}")
        return self._enter(Phase.ARMED, now)

    def disarm(self, now: float, force: bool = False) -> CommandResult:
        """Disarm; in flight only with ``force`` (a kill switch)."""
        if self.phase in _AIRBORNE and not force:
            return CommandResult(False, f"refusing to disarm in flight (phase {self.phase.name}); land first")
        self._profile, self._pending, self._scheduled_takeoff = None, {}, None
        return self._enter(Phase.IDLE, now)

    def takeoff(self, now: float, position: np.ndarray, yaw: float, altitude_m: float) -> CommandResult:
        """Climb from ``position`` to ``altitude_m`` above ground, then hover."""
        if self.phase != Phase.ARMED:
            return CommandResult(False, f"take-off needs phase ARMED, not {self.phase.name}")
        if not 0.2 < altitude_m < math.inf:
            return CommandResult(False, f"take-off altitude {altitude_m} m is too low or not a number")
        p0 = np.asarray(position, dtype=float)
        p1 = np.array([p0[0], p0[1], -altitude_m])
        self._profile = rest_to_rest(now, self.climb_time_s, p0, p1, yaw, yaw)
        return self._enter(Phase.TAKEOFF, now)

    def schedule_takeoff(self, now: float, start_time_s: float, altitude_m: float) -> CommandResult:
        """Arm and take off at vehicle time ``start_time_s`` (a synchronised start of the team)."""
        if self.phase not in (Phase.IDLE, Phase.ARMED):
            return CommandResult(False, f"a scheduled take-off needs the vehicle on the ground, not {self.phase.name}")
        late = _schedule_problem("take-off", start_time_s, now)
        if late:
            return CommandResult(False, late)
        if not 0.2 < altitude_m < math.inf:
            return CommandResult(False, f"take-off altitude {altitude_m} m is too low or not a number")
        self._scheduled_takeoff = (float(start_time_s), float(altitude_m))
        return CommandResult(True, f"take-off to {altitude_m:g} m at t = {start_time_s:.3f} s")

    def land(self, now: float, reason: str = "") -> CommandResult:
        """Descend from where the vehicle is (the measured position of the last tick) and disarm on the ground."""
        if self.phase not in _AIRBORNE:
            return CommandResult(False, f"not flying (phase {self.phase.name})")
        if self.phase == Phase.LANDING:
            return CommandResult(True, "already landing")
        ref = self._current_reference(now)
        p0 = (self._measured if self._measured is not None else ref.position[0]).copy()
        p1 = np.array([p0[0], p0[1], 0.05])  # aim slightly below ground so contact is certain
        duration = max(abs(p1[2] - p0[2]) / self.failsafe.land_speed_m_s, 1.0)
        self._profile = rest_to_rest(now, duration, p0, p1, float(ref.yaw[0]), float(ref.yaw[0]))
        self._pending = {}
        self._land_at_s = None
        return self._enter(Phase.LANDING, now, reason)

    def hold(self, now: float, reason: str = "", at: np.ndarray | None = None) -> CommandResult:
        """Hold where the vehicle is: ``at``, else the measured position of the last tick (NED, m).

        Not the reference: when the plan runs away from the vehicle (or the vehicle lags it at speed) the
        reference is somewhere the vehicle must not go. In normal flight this is PX4's hold. Faster than
        :data:`HOLD_BRAKE_SPEED_M_S` (measured over the last ticks) the reference brakes from the measured
        velocity and comes back to the hold point (:func:`brake_and_return`): a bare position step would
        leave the braking to the controller's capped feedback, which overshoots by many metres and
        oscillates. The yaw held is the reference's.
        """
        if self.phase not in _AIRBORNE or self.phase == Phase.LANDING:
            return CommandResult(False, f"cannot hold in phase {self.phase.name}")
        ref = self._current_reference(now)
        point = np.array(at if at is not None else self._measured if self._measured is not None else ref.position[0],
                         dtype=float)
        yaw = float(ref.yaw[0])
        self._hold = ReferenceSample.hover(now, point, yaw)
        velocity = self._measured_velocity()
        self._profile = None
        if float(np.linalg.norm(velocity)) > HOLD_BRAKE_SPEED_M_S:  # at speed: brake, then come back to the point
            self._profile = brake_and_return(now, point, velocity, yaw, self.failsafe.hold_brake_m_s2)
        self._pending = {}
        return self._enter(Phase.HOVER, now, reason)

    def _braking(self, now: float) -> bool:
        """Whether a hold at speed is still braking (its profile leaves the hold point and comes back)."""
        return self.phase in _HOLD_PHASES and self._profile is not None and now < self._profile.end_time_s

    def _measured_velocity(self) -> np.ndarray:
        """Velocity (NED, m/s) from the measured positions of the last ticks within :data:`VELOCITY_WINDOW_S`
        (zero without two of them)."""
        t1, p1 = self._track[-1] if self._track else (0.0, None)
        for t0, p0 in self._track:
            if t1 - VELOCITY_WINDOW_S <= t0 < t1:
                return (p1 - p0) / (t1 - t0)
        return np.zeros(3)

    def stage(self, traj: TrajectoryFile, limits: PlanLimits | None = None) -> CommandResult:
        """Keep a checked trajectory file until a start command flies it.

        With ``limits`` the trajectory must lie within them over its whole duration
        (:func:`onboard.plan_check.check_plan`), and a formation-phase one must start within
        ``limits.start_tolerance_m`` of the vehicle (when its position is known); the start and the
        phase's beginning check the start position again. A refusal keeps the previously staged file.
        """
        if traj.vehicle_id != self.vehicle_id:
            return CommandResult(False, f"file is for vehicle {traj.vehicle_id}")
        if traj.phase == "mission" and not self.is_leader:
            return CommandResult(False, "followers fly the observer in the mission phase, not a file")
        if limits is not None:
            verdict = check_plan(traj.polynomial, limits)
            if not verdict.passed:
                return CommandResult(False, f"{traj.phase} trajectory beyond the vehicle's limits: {verdict.problem}",
                                     "limits")
            far = self._start_problem(traj, limits) if traj.phase == "formation" else ""
            if far:
                return CommandResult(False, far, "limits")
        self._staged[traj.phase] = _Staged(traj, limits)
        return CommandResult(True, f"{traj.phase} trajectory staged ({traj.polynomial.n_segments} segments)")

    def staged(self, phase: str) -> TrajectoryFile | None:
        """The staged file of ``phase``, if any."""
        entry = self._staged.get(phase)
        return entry.traj if entry is not None else None

    def _start_problem(self, traj: TrajectoryFile, limits: PlanLimits) -> str:
        """Why ``traj`` does not start where the vehicle is (empty if it does, or the position is unknown).

        On the ground and in the climb only the horizontal distance counts: the trajectory starts at the
        take-off altitude.
        """
        if self._measured is None:
            return ""
        horizontal = self.phase in (Phase.IDLE, Phase.ARMED, Phase.TAKEOFF)
        d = start_distance(traj.polynomial, self._measured, horizontal)
        if d <= limits.start_tolerance_m:
            return ""
        where = "horizontally " if horizontal else ""
        return (f"the {traj.phase} trajectory starts {d:.2f} m {where}from the vehicle at "
                f"{np.round(self._measured, 2).tolist()} (at most {limits.start_tolerance_m:g} m)")

    def start(self, phase: str, start_time_s: float, now: float, follower_duration_s: float = 0.0) -> CommandResult:
        """Schedule a phase at absolute vehicle time ``start_time_s``.

        ``follower_duration_s`` is the mission-phase length a follower flies
        on its observer before hovering at the target.
        """
        if phase not in ("formation", "mission"):
            return CommandResult(False, f"unknown phase {phase!r}")
        late = _schedule_problem("start", start_time_s, now)
        if late:
            return CommandResult(False, late)
        grounded_but_scheduled = (self._scheduled_takeoff is not None and self.phase in (Phase.IDLE, Phase.ARMED)
                                  and start_time_s >= self._scheduled_takeoff[0] + self.climb_time_s)
        if self.phase not in (Phase.TAKEOFF, Phase.HOVER, Phase.FORMATION) and not grounded_but_scheduled:
            return CommandResult(False, f"cannot schedule the {phase} phase in phase {self.phase.name}")
        needs_file = phase == "formation" or self.is_leader
        if needs_file and phase not in self._staged:
            return CommandResult(False, f"no valid {phase} trajectory staged")
        if not needs_file and not follower_duration_s > 0.0:
            return CommandResult(False, "a follower's mission start needs its duration")
        pinned = self._staged[phase] if needs_file else None
        if pinned is not None and pinned.limits is not None and phase == "formation":
            far = self._start_problem(pinned.traj, pinned.limits)
            if far:
                return CommandResult(False, far, "limits")
        # the start keeps the file it was given: an upload before the start time is staged for a later start
        self._pending[phase] = (start_time_s, follower_duration_s, pinned)
        return CommandResult(True, f"{phase} phase at t = {start_time_s:.3f} s")

    # -- per period ------------------------------------------------------------
    def tick(self, now: float, measured_position: np.ndarray, *, gcs_alive: bool, observer_ok: bool,
             measured_yaw: float = 0.0, measured_quaternion: np.ndarray | None = None) -> None:
        """Advance transitions and failsafes to time ``now``; new messages go to :attr:`events`.

        The yaw a scheduled take-off holds is ``measured_yaw``, or, when ``measured_quaternion`` is given,
        the yaw of that attitude (computed only in the period the take-off starts).
        """
        pos = np.asarray(measured_position, dtype=float)
        self._measured = pos
        self._track.append((now, pos))
        if self._scheduled_takeoff is not None:
            t0, altitude = self._scheduled_takeoff
            if self.phase == Phase.IDLE and now >= t0 - ARM_LEAD_S:
                self.arm(now)  # rotors spin up to idle before the climb
            if now >= t0:
                self._scheduled_takeoff = None
                yaw = measured_yaw if measured_quaternion is None else to_euler_zyx(measured_quaternion)[2]
                result = self.takeoff(now, pos, yaw, altitude)
                if not result.accepted:
                    self.events.append(f"scheduled take-off failed: {result.reason}")
        if self._pending:
            for phase, (t0, dur, pinned) in sorted(self._pending.items(), key=lambda kv: kv[1][0]):
                if now >= t0 and phase in self._pending:  # a refused begin holds, which drops the later starts
                    del self._pending[phase]
                    self._begin(phase, t0, dur, pinned, now)
        if self.phase == Phase.TAKEOFF and self._profile is not None and now >= self._profile.end_time_s:
            self._hold = self._sample(now)
            self._hold = ReferenceSample.hover(now, self._hold.position[0], float(self._hold.yaw[0]))
            self._profile = None
            self._enter(Phase.HOVER, now)
        elif self.phase == Phase.FORMATION and self._profile is not None and now >= self._profile.end_time_s:
            pass  # hold the end point until the mission phase begins
        elif self.phase == Phase.MISSION and now >= self._mission_end_s:
            ref = self._current_reference(now)
            self._hold = ReferenceSample.hover(now, ref.position[0], float(ref.yaw[0]))
            self._profile = None
            self._enter(Phase.HOVER_TARGET, now)
        elif self.phase == Phase.LANDING and self._profile is not None and now >= self._profile.end_time_s:
            if self._touchdown_s is None:
                self._touchdown_s = now
            if now - self._touchdown_s >= self.failsafe.disarm_after_touchdown_s:
                self._profile, self._touchdown_s = None, None
                self._enter(Phase.IDLE, now, "landed")
        self._failsafes(now, pos, gcs_alive, observer_ok)

    def _failsafes(self, now: float, pos: np.ndarray, gcs_alive: bool, observer_ok: bool) -> None:
        fs = self.failsafe
        flying = self.phase in _AIRBORNE and self.phase != Phase.LANDING
        if self._land_at_s is not None and now >= self._land_at_s and flying:
            self._land_at_s = None
            self.land(now, "failsafe: hold time over, landing")
            return
        if flying and self._outside_fence(fs, pos):
            if not self._fence_breached:  # act once per breach: a hold repeated every period would chase the vehicle
                self._fence_breached = True
                # hold a little inside: a vehicle hovering on the fence would breach it again on every noise crossing
                inside = np.clip(pos, np.add(fs.geofence_min_m, FENCE_HOLD_INSET_M),
                                 np.subtract(fs.geofence_max_m, FENCE_HOLD_INSET_M))
                self._act(fs.geofence_action, now, f"failsafe: geofence breach at {np.round(pos, 2).tolist()}",
                          hold_at=inside)
            return
        if self._fence_breached and not self._braking(now):  # the breach ends inside, once the hold has braked
            self._fence_breached = False
        if not gcs_alive and flying and not self._gcs_lost:
            self._gcs_lost = True
            self._act(fs.gcs_loss_action, now, "failsafe: GCS link lost")
        elif gcs_alive and self._gcs_lost:
            self._gcs_lost = False
            self.events.append("GCS link back")
        if self.phase == Phase.MISSION and not self.is_leader and not observer_ok:
            self._act(fs.observer_loss_action, now, "failsafe: observer not converged / neighbours lost")

    def _outside_fence(self, fs: FailsafeSettings, pos: np.ndarray) -> bool:
        """Whether ``pos`` is below the lower or above the upper geofence corner on any axis."""
        cached, lo, hi = self._fence
        if cached is not fs:
            # the corners as floats, per settings object (the agent replaces the settings on parameter changes)
            lo = tuple(float(v) for v in np.asarray(fs.geofence_min_m, dtype=float))
            hi = tuple(float(v) for v in np.asarray(fs.geofence_max_m, dtype=float))
            self._fence = (fs, lo, hi)
        if pos.shape != (3,):
            return bool(np.any(pos < np.asarray(lo)) or np.any(pos > np.asarray(hi)))
        x, y, z = pos.tolist()
        return x < lo[0] or y < lo[1] or z < lo[2] or x > hi[0] or y > hi[1] or z > hi[2]

    def fault(self, now: float, reason: str) -> None:
        """A fault outside the phase logic (the controller failed, the sensor clock jumped): a failsafe that
        lands where the vehicle is if it flies, and on the ground cancels a scheduled take-off and phases
        (timed on a clock that is no longer trusted); reported in :attr:`events` and :attr:`failsafe_reason`."""
        self._act(FailsafeAction.LAND, now, f"failsafe: {reason}")
        if self.phase not in _AIRBORNE:
            self._scheduled_takeoff, self._pending = None, {}
            self.events.append(f"failsafe: {reason} (on the ground: schedule cancelled)")

    def _act(self, action: FailsafeAction, now: float, reason: str, hold_at: np.ndarray | None = None) -> None:
        """Carry out a failsafe ``action``; a hold holds ``hold_at`` if given, else the measured position."""
        self.failsafe_reason = reason
        if action == FailsafeAction.CONTINUE:
            self.events.append(reason + ": continuing the loaded plan")
        elif action == FailsafeAction.HOLD:
            self.hold(now, reason + ": holding", hold_at)
        elif action == FailsafeAction.LAND:
            self.land(now, reason + ": landing")
        else:
            self.hold(now, reason + f": holding, landing in {self.failsafe.hold_then_land_s:g} s", hold_at)
            self._land_at_s = now + self.failsafe.hold_then_land_s

    def _begin(self, phase: str, t0: float, duration: float, pinned: _Staged | None, now: float) -> None:
        """Begin ``phase`` (its start time ``t0`` has come) with the file its start pinned."""
        if pinned is not None and pinned.limits is not None:
            d = start_distance(pinned.traj.polynomial, self._measured, False) if self._measured is not None else 0.0
            if d > pinned.limits.start_tolerance_m:
                self.hold(now, f"{phase} phase not begun: its trajectory starts {d:.2f} m from the vehicle "
                               f"(at most {pinned.limits.start_tolerance_m:g} m)")
                return
        if phase == "formation":
            traj = pinned.traj
            self._profile = traj.polynomial.shifted(t0 + traj.polynomial.start_time_s)
            self._enter(Phase.FORMATION, now)
        elif self.is_leader:
            traj = pinned.traj
            self._profile = traj.polynomial.shifted(t0 + traj.polynomial.start_time_s)
            self._mission_end_s = self._profile.end_time_s
            self._enter(Phase.MISSION, now)
        else:
            self._profile = None
            self._mission_end_s = t0 + duration
            self._enter(Phase.MISSION, now, "following the observer")

    def _enter(self, phase: Phase, now: float, note: str = "") -> CommandResult:
        """Switch to ``phase`` and report it."""
        old = self.phase
        self.phase = phase
        if phase != Phase.LANDING:
            self._touchdown_s = None
        msg = f"phase {old.name} -> {phase.name} at t = {now:.3f} s" + (f" ({note})" if note else "")
        self.events.append(msg)
        return CommandResult(True, msg)

    # -- reference ------------------------------------------------------------
    @property
    def airborne(self) -> bool:
        """Whether the vehicle is (meant to be) in the air."""
        return self.phase in _AIRBORNE

    @property
    def follows_observer(self) -> bool:
        """Whether the reference comes from the observer now."""
        return self.phase == Phase.MISSION and not self.is_leader

    def drive(self) -> Drive:
        """What the controller must do."""
        return _GROUND_DRIVE.get(self.phase, Drive.FLY)

    def reference(self, now: float, leader_estimate: ReferenceSample | None = None) -> ReferenceSample | None:
        """The reference to track at ``now`` (None when not flying).

        A follower in the mission phase tracks ``leader_estimate`` + δσ; if
        no estimate is given it holds its last reference.
        """
        phase = self.phase
        if phase in _ON_GROUND:
            self._last_ref = None
            return None
        if phase == Phase.MISSION and not self.is_leader:  # follows_observer
            if leader_estimate is not None:
                # ReferenceSample.offset with the time stamp ``now``, without the intermediate sample
                off = self.formation_offset
                p = np.array(leader_estimate.position, dtype=float)
                p[0] = p[0] + off[:3]
                y = np.array(leader_estimate.yaw, dtype=float)
                y[0] = y[0] + float(off[3])
                self._last_ref = ReferenceSample(now, p, y)
            elif self._last_ref is None:
                self._last_ref = ReferenceSample.hover(now, np.zeros(3))
            return self._last_ref
        self._last_ref = self._current_reference(now)
        return self._last_ref

    def _sample(self, now: float) -> ReferenceSample:
        """The current profile at ``now`` (as :func:`sample_polynomial`), through a sampler kept per profile."""
        sampler = self._sampler
        if sampler is None or sampler.poly is not self._profile:
            sampler = self._sampler = _ProfileSampler(self._profile)
        return sampler.sample(now)

    def _current_reference(self, now: float) -> ReferenceSample:
        # a hold phase has a profile only while a hold at speed brakes (it ends at rest at the hold point)
        if self._profile is not None and (self.phase in _PROFILE_PHASES or self.phase in _HOLD_PHASES):
            return self._sample(now)
        if self._hold is not None and self.phase in _HOLD_PHASES:
            return ReferenceSample(now, self._hold.position, self._hold.yaw)
        if self._last_ref is not None:
            return ReferenceSample.hover(now, self._last_ref.position[0], float(self._last_ref.yaw[0]))
        return ReferenceSample.hover(now, np.zeros(3))
