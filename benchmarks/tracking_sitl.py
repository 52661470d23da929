"""The tracking benchmark flown by the real processes: ``onboard`` agent against ``simlink`` (lockstep).

The reference the in-process run tracks (:class:`onboard.trajectories.RunInReference`:
hover at the roulette's first point, C⁴ run-in, then the curve) is turned
into a formation-phase trajectory file of degree-9 Hermite segments
(position derivatives 0..4 and yaw 0..2 matched at both ends of every
segment), uploaded by MAVLink FTP to one agent, and scheduled in vehicle time
after a take-off that climbs straight to the curve's start. The Table I
figures come from the simulator's ground truth against the analytic
reference, with :func:`benchmarks.inprocess.tracking_metrics`, so they are
comparable with ``--via inprocess``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.inprocess import TrackingResult, flat_heading
from ffcommon import gcslink
from ffcommon.errors import FormflightError
from ffcommon.mission import Mission, Sinusoid3, load_mission
from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.trajfile import TrajectoryFile, encode
from groundstation.mission_control import MissionControl
from groundstation.sitl import SitlLayout, ensure_keys, start_agents, start_simulator
from groundstation.supervisor import ChildDied, ProcessSupervisor
from onboard.trajectories import ReferenceSource, RouletteReference, RunInReference
from simlink.groundtruth import load_groundtruth

TAKEOFF_TIME_S = 1.0
"""Vehicle time (s) of the scheduled take-off."""
HERMITE_ORDER = 9
"""Degree of the Hermite segments (derivatives 0..4 matched at both ends)."""


class SitlTrackingError(FormflightError):
    """The SITL tracking run could not be carried out (a process died, a step timed out)."""


@dataclass(frozen=True)
class SitlTracking:
    """Outcome of one SITL tracking run."""

    result: TrackingResult
    """Ground truth against the analytic reference; ``time_s`` is relative to the run-in start (s)."""
    fit_error_m: float
    """Largest position error (m) of the uploaded polynomial against the analytic reference."""
    fit_yaw_error_rad: float
    """Largest yaw error (rad) of the uploaded polynomial against the analytic reference."""
    formation_start_s: float
    """Vehicle time (s) at which the agent began the trajectory (run-in start)."""
    n_segments: int
    """Number of polynomial segments uploaded."""
    file_bytes: int
    """Size of the uploaded trajectory file (bytes)."""


def _hermite_basis_inverse(order: int) -> np.ndarray:
    """Inverse of the map from monomial coefficients on s ∈ [0, 1] to derivatives 0..(order−1)/2 at s = 0, 1."""
    n = order + 1
    m = np.zeros((n, n))
    half = n // 2
    for d in range(half):
        for j in range(d, n):
            f = math.perm(j, d)
            if j == d:
                m[d, j] = f  # s = 0
            m[half + d, j] = f  # s = 1
    return np.linalg.inv(m)


def hermite_polynomial(reference: ReferenceSource, t0: float, t1: float,
                       segment_s: float = 0.2) -> PiecewisePolynomial:
    """``reference`` on ``[t0, t1]`` as a 4-axis (x, y, z, ψ) piecewise degree-9 monomial polynomial.

    Parameters
    ----------
    reference
        Analytic reference (position derivatives 0..4, yaw 0..2).
    t0, t1
        Interval (s) of reference time; the polynomial starts at 0.
    segment_s
        Target segment length (s); the interval is split into equal segments.

    Returns
    -------
    PiecewisePolynomial
        Basis ``"monomial"`` in per-segment normalised time, start time 0.
    """
    n_seg = max(1, int(math.ceil((t1 - t0) / segment_s - 1e-9)))
    h = (t1 - t0) / n_seg
    inv = _hermite_basis_inverse(HERMITE_ORDER)
    knots = t0 + h * np.arange(n_seg + 1)
    scale = h ** np.arange(5)  # d/ds = h d/dt
    ends = np.zeros((n_seg + 1, 5, 4))
    for i, t in enumerate(knots):
        s = reference.sample(float(t))
        ends[i, :, :3] = np.asarray(s.position, dtype=float)
        ends[i, :3, 3] = np.asarray(s.yaw, dtype=float)
    ends *= scale[None, :, None]
    rhs = np.concatenate((ends[:-1], ends[1:]), axis=1)  # (n_seg, 10, 4)
    coeffs = np.einsum("jk,nka->naj", inv, rhs)
    return PiecewisePolynomial(0.0, np.full(n_seg, h), coeffs, "monomial")


def fit_error(poly: PiecewisePolynomial, reference: ReferenceSource, t0: float, n: int = 4001) -> tuple[float, float]:
    """Largest position (m) and yaw (rad) difference of ``poly`` (time 0 ↔ ``t0``) and ``reference``."""
    ts = np.linspace(0.0, poly.end_time_s, n)
    ep = 0.0
    ey = 0.0
    for t in ts:
        v = poly.evaluate(float(t), 0)[0]
        r = reference.sample(t0 + float(t))
        ep = max(ep, float(np.linalg.norm(v[:3] - r.position[0])))
        ey = max(ey, abs(float(v[3] - r.yaw[0])))
    return ep, ey


def advance_disturbances(mission: Mission, dt_s: float) -> Mission:
    """``mission`` with f_ext and μ_ext advanced by ``dt_s``: their value at t is the original one at t + ``dt_s``.

    The sinusoids are functions of simulation time, and the SITL flight
    starts the run-in ``formation_start_s`` later than the in-process run
    (take-off and settle first); an in-process run of this mission with
    ``dt_s = formation_start_s`` therefore meets the disturbance the SITL vehicle met.
    """
    d = mission.disturbances

    def advanced(s: Sinusoid3) -> Sinusoid3:
        return dataclasses.replace(s, phase_rad=s.phase_rad + 2.0 * np.pi * s.frequency_hz * dt_s)

    return dataclasses.replace(mission, disturbances=dataclasses.replace(d, force=advanced(d.force),
                                                                         moment=advanced(d.moment)))


def sitl_mission_text(source: Path, run_dir: Path, base_port: int, start_ned: np.ndarray,
                      feedforward: bool, seed: int | None) -> str:
    """The mission ``source`` with its own ports, keystore, start point on the ground and overrides."""
    text = source.read_text(encoding="utf-8")
    lines = [x for x in text.splitlines()
             if not x.strip().startswith(("hil_base_port", "gcs_base_port", "zenoh_base_port", "keystore"))]
    text = "\n".join(lines) + "\n"
    head = (f"[team]\nhil_base_port = {base_port}\ngcs_base_port = {base_port + 100}\n"
            f"zenoh_base_port = {base_port + 200}\n")
    text = text.replace("[team]\n", head, 1)
    text = text.replace("[security]\n", f"[security]\nkeystore = \"{run_dir / 'keys'}\"\n", 1)
    x0, y0 = float(start_ned[0]), float(start_ned[1])
    text, n = re.subn(r"(?m)^initial_position_m\s*=.*$", f"initial_position_m = [{x0!r}, {y0!r}, 0.0]", text,
                      count=1)
    if n != 1:
        raise SitlTrackingError(f"{source}: expected one vehicle with initial_position_m")
    if seed is not None:
        text = re.sub(r"(?m)^seed\s*=.*$", f"seed = {int(seed)}", text, count=1)
    if not feedforward:
        text += "\n[controller.indi]\nfeedforward = false\n"
    return text


def _result_from_groundtruth(mission: Mission, run_dir: Path, reference: ReferenceSource, t_f: float,
                             t_end: float) -> TrackingResult:
    gt = load_groundtruth(run_dir / "groundtruth")
    col = gt.column(mission.team.leader)
    time_s = np.asarray(gt.arrays["time_s"], dtype=float)
    keep = (time_s >= t_f - 1e-9) & (time_s < t_end - 1e-9)
    t = time_s[keep] - t_f
    pos = np.asarray(gt.arrays["position_ned"])[keep, col]
    quat = np.asarray(gt.arrays["quaternion"])[keep, col]
    omega = np.asarray(gt.arrays["rotor_speeds_rad_s"])[keep, col]
    u = np.asarray(gt.arrays["commands"])[keep, col]
    refs = [reference.sample(float(x)) for x in t]
    pref = np.array([r.position[0] for r in refs]).reshape(-1, 3)
    yref = np.array([float(r.yaw[0]) for r in refs])
    yaw = np.array([flat_heading(q) for q in quat])
    tilt = np.arccos(np.clip(1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2), -1.0, 1.0))
    v = mission.vehicle
    thrust = v.thrust_coefficient * np.sum(omega ** 2, axis=1) / v.max_total_thrust_n
    # the agent does not log its controller's diagnostics: a command at a rail stands for a saturated period
    saturated = np.any((u <= 1e-6) | (u >= 1.0 - 1e-6), axis=1)
    update_us = np.full(t.shape, np.nan)
    return TrackingResult(t, pos, pref, yaw, yref, tilt, thrust, saturated, update_us,
                          1.0 / mission.sim.control_rate_hz)


def fly_sitl(mission_path: Path, controller: str, feedforward: bool, run_in_s: float, duration_s: float,
             seed: int | None, *, base_port: int = 31000, work_dir: Path | None = None,
             segment_s: float = 0.2, timeout_s: float = 900.0) -> SitlTracking:
    """Fly the roulette (run-in + ``duration_s``) with the agent process against simlink in lockstep.

    Parameters
    ----------
    mission_path
        Mission with a ``[reference]`` table (one vehicle).
    controller
        ``"indi"`` or ``"smc"`` (``onboard --controller``).
    feedforward
        INDI jerk/snap feed-forward (a mission copy with ``[controller.indi] feedforward = false`` when off).
    run_in_s, duration_s
        Run-in and measured curve time (s).
    seed
        Sensor-noise seed override (None: the mission's).
    base_port
        HIL ports base, GCS +100, zenoh +200.
    work_dir
        Where the mission copy, keys and logs go (default: a temporary folder, removed afterwards).
    segment_s
        Polynomial segment length (s).
    timeout_s
        Wall-clock limit of the flight (s).

    Returns
    -------
    SitlTracking
    """
    if work_dir is None:
        with tempfile.TemporaryDirectory(prefix="ff-tracking-sitl-") as tmp:
            return fly_sitl(mission_path, controller, feedforward, run_in_s, duration_s, seed, base_port=base_port,
                            work_dir=Path(tmp), segment_s=segment_s, timeout_s=timeout_s)
    source = load_mission(mission_path)
    if source.reference is None:
        raise SitlTrackingError(f"{mission_path}: the mission has no [reference] table to track")
    if len(source.team.ids) != 1:
        raise SitlTrackingError(f"{mission_path}: the tracking benchmark flies one vehicle, "
                                f"the team has {len(source.team.ids)}")
    reference = RunInReference(RouletteReference.from_mission(source.reference), 0.0, run_in_s, duration_s)
    start = np.asarray(reference.sample(0.0).position[0], dtype=float)
    if abs(start[2] + source.takeoff.altitude_m) > 1e-6:
        raise SitlTrackingError(f"{mission_path}: the curve starts at altitude {-start[2]:g} m, the take-off "
                                f"climbs to {source.takeoff.altitude_m:g} m")
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    path = work_dir / Path(mission_path).name
    path.write_text(sitl_mission_text(Path(mission_path), work_dir, base_port, start, feedforward, seed),
                    encoding="utf-8")
    mission = load_mission(path)
    ensure_keys(mission)

    end = reference.end_time_s
    poly = hermite_polynomial(reference, 0.0, end, segment_s)
    fit_p, fit_y = fit_error(poly, reference, 0.0)
    vid = mission.team.leader
    data = encode(TrajectoryFile(vehicle_id=vid, phase="formation", mission_name=mission.name, polynomial=poly,
                                 formation_offset=np.zeros(4)))
    t_f = TAKEOFF_TIME_S + mission.takeoff.climb_time_s + mission.takeoff.settle_time_s
    t_end = t_f + end
    layout = SitlLayout(work_dir / "run")
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        start_agents(sup, path, mission, layout, agent_extra={vid: ("--controller", controller)})
        mc = MissionControl.connect(mission, None, lambda s: None, check=sup.check, require_sensors=False)
        try:
            link = mc.links[vid]
            link.upload_trajectory(data, "formation")
            # the roulette has no mission phase: take-off and the formation-phase file only
            ack = link.schedule_takeoff(TAKEOFF_TIME_S, mission.takeoff.altitude_m)
            if ack.result != 0:
                raise SitlTrackingError(f"scheduled take-off refused (MAV_RESULT {ack.result})")
            ack = link.start_trajectory("formation", t_f, gcslink.plan_crc(data))
            if ack.result != 0:
                raise SitlTrackingError(f"formation start refused (MAV_RESULT {ack.result})")
            start_simulator(sup, path, mission, layout, duration_s=t_end + 0.5)
            mc.check = lambda: sup.check(("simlink",))
            mc._wait(lambda: sup.children[-1].process.poll() is not None, timeout_s, "tracking",
                     lambda: f"simulator at t = {mc.vehicle_time_s():.2f} s of {t_end + 0.5:.2f} s")
            rc = sup.children[-1].process.poll()
            if rc != 0:
                raise SitlTrackingError(f"simlink exited with status {rc}: {sup.tail(sup.children[-1])}")
        except ChildDied as exc:
            raise SitlTrackingError(f"SITL process died during the tracking flight: {exc}") from None
        finally:
            mc.close()
            sup.stop_all()
    result = _result_from_groundtruth(mission, layout.run_dir, reference, t_f, t_end)
    return SitlTracking(result, fit_p, fit_y, t_f, poly.n_segments, len(data))
