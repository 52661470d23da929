"""Hover responder: a tiny controller that keeps one vehicle hovering over the HIL wire.

Test and benchmark tooling, not the product controller (that is INDI in
``onboard/``). It arms, climbs from where the vehicle stands to the
mission's take-off altitude along a quintic profile, and holds there with a
PID on position, a geometric PD on attitude and the inverse of the mixer
G1 (when a rotor would leave its range, all four shift together: the
moments are kept and the thrust gives way). It runs as its own OS process (``python -m simlink.hover_responder``),
answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS carrying the same
``time_usec``, and exits when the simulator goes quiet.

The control law is written with plain floats: a 3-vector NumPy operation
costs about a microsecond, and this process runs once per control period
per vehicle, next to the simulator, on the same cores.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import signal
import socket
import sys
import time
from dataclasses import dataclass

import numba
import numpy as np

from ffcommon.errors import MissionError
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.hilwire import HEARTBEAT, ActuatorEncoder, FrameEncoder
from ffcommon.mission import VehicleParams, allocation_matrix, load_mission
from simlink.hilpack import SensorDatagramDecoder

_MAV_TYPE_ONBOARD_CONTROLLER = 18
_MAV_AUTOPILOT_INVALID = 8
_PR_SET_PDEATHSIG = 1
_WARM_UP = 100


@dataclass(frozen=True)
class HoverGains:
    """Gains of the hover responder (per axis, same on x, y, z unless noted)."""

    kp: float = 36.0
    """Position gain (1/s²)."""
    kd: float = 11.0
    """Velocity gain (1/s)."""
    ki: float = 30.0
    """Integral gain (1/s³)."""
    integral_limit_m_s2: float = 2.0
    """Bound of the integral term (m/s²)."""
    attitude_natural_rad_s: float = 22.0
    """Natural frequency of the attitude loop (rad/s)."""
    attitude_damping: float = 0.8
    """Damping ratio of the attitude loop."""
    yaw_natural_rad_s: float = 6.0
    """Natural frequency of the yaw loop (rad/s); low, because the yaw moment k_m ω² is small and noise
    through a stiff yaw loop would saturate the motors."""
    yaw_moment_limit_nm: float = 0.1
    """Bound of the commanded yaw moment (N·m), so yaw never takes the thrust and roll/pitch authority."""
    max_tilt_rad: float = 0.5
    """Largest commanded tilt (rad)."""


@dataclass(frozen=True)
class HoverPlan:
    """Where and when to hover."""

    start_ned: tuple[float, float, float]
    """Start position (m, NED), normally on the ground."""
    hover_ned: tuple[float, float, float]
    """Hover position (m, NED)."""
    climb_time_s: float
    """Duration of the quintic climb from start to hover (s)."""
    yaw_rad: float = 0.0
    """Yaw held throughout (rad)."""

    def reference(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                           tuple[float, float, float]]:
        """Position, velocity and acceleration (NED) of the plan at time ``t`` (s)."""
        T = self.climb_time_s
        s = min(max(t / T, 0.0), 1.0)
        h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        dh = 30.0 * s * s * (1.0 - s) ** 2 / T if 0.0 < s < 1.0 else 0.0
        ddh = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T) if 0.0 < s < 1.0 else 0.0
        a, b = self.start_ned, self.hover_ned
        d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
        return ((a[0] + h * d[0], a[1] + h * d[1], a[2] + h * d[2]),
                (dh * d[0], dh * d[1], dh * d[2]), (ddh * d[0], ddh * d[1], ddh * d[2]))


class HoverController:
    """PID position + geometric attitude PD → rotor speeds → normalised commands.

    Parameters
    ----------
    vehicle
        The vehicle model (mass, inertia, mixer, rotor limits).
    plan
        Climb and hover.
    gains
        Controller gains.
    """

    def __init__(self, vehicle: VehicleParams, plan: HoverPlan, gains: HoverGains | None = None) -> None:
        self.plan = plan
        self.gains = gains if gains is not None else HoverGains()
        g = self.gains
        self._params = np.concatenate([
            [plan.start_ned[0], plan.start_ned[1], plan.start_ned[2], plan.hover_ned[0], plan.hover_ned[1],
             plan.hover_ned[2], plan.climb_time_s, plan.yaw_rad, g.kp, g.kd, g.ki, g.integral_limit_m_s2,
             g.attitude_natural_rad_s, g.attitude_damping, g.max_tilt_rad, vehicle.mass_kg],
            np.asarray(vehicle.inertia_kg_m2, dtype=float),
            [vehicle.rotor_speed_min_rad_s, vehicle.rotor_speed_max_rad_s, GRAVITY_M_S2],
            np.linalg.inv(allocation_matrix(vehicle)).reshape(-1),
            [g.yaw_natural_rad_s, g.yaw_moment_limit_nm],
        ])
        self._memory = np.array([0.0, 0.0, 0.0, np.nan])
        # compile (or load from numba's cache) the process path now, not on the first period
        warm = np.zeros(21)
        warm[13] = 1.0
        _hover_from_sample(warm, self._memory.copy(), self._params)

    def command(self, t: float, pos: tuple, vel: tuple, q: tuple, rates: tuple) -> tuple[float, float, float, float]:
        """Normalised rotor commands u ∈ [0, 1] (rotors 1..4).

        Parameters
        ----------
        t
            Vehicle time (s).
        pos, vel
            Position (m) and velocity (m/s), NED.
        q
            Attitude [w, x, y, z], body-to-NED.
        rates
            Body rates (rad/s), FRD.
        """
        return _hover_law(float(t), tuple(map(float, pos)), tuple(map(float, vel)), tuple(map(float, q)),
                          tuple(map(float, rates)), self._memory, self._params)

    def command_from_sample(self, sample: np.ndarray) -> tuple[float, float, float, float]:
        """:meth:`command` for a decoded sample of :class:`simlink.hilpack.SensorDatagramDecoder`."""
        return _hover_from_sample(sample, self._memory, self._params)


@numba.njit(cache=True)
def _hover_from_sample(v, memory, p):  # pragma: no cover - compiled
    """``v`` = [time_us, accel 3, gyro 3, position 3, velocity 3, quaternion 4, rpm 4]."""
    return _hover_law(v[0] * 1e-6, v[7:10], v[10:13], v[13:17], v[4:7], memory, p)


@numba.njit(cache=True)
def _hover_law(t, pos, vel, q, rates, memory, p):  # pragma: no cover - compiled
    """The control law of :class:`HoverController` (packed ``p`` as built in its constructor).

    ``memory`` = [integral x, y, z (m/s²), previous t (s) or NaN], updated in place.
    """
    # quintic climb from start to hover
    T = p[6]
    s = min(max(t / T, 0.0), 1.0)
    h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    dh = 30.0 * s * s * (1.0 - s) ** 2 / T
    ddh = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)
    kp, kd, ki, ilim = p[8], p[9], p[10], p[11]
    dt = 0.0 if math.isnan(memory[3]) else max(0.0, t - memory[3])
    memory[3] = t
    a_des = np.empty(3)
    for k in range(3):
        d = p[3 + k] - p[k]
        e = p[k] + h * d - pos[k]
        memory[k] = min(max(memory[k] + ki * e * dt, -ilim), ilim)
        a_des[k] = ddh * d + kp * e + kd * (dh * d - vel[k]) + memory[k]
    g = p[21]
    # thrust direction: -T b_z = m (a_des - g e_z)  =>  b_z,des || (g e_z - a_des), tilt limited
    fx, fy, fz = -a_des[0], -a_des[1], max(g - a_des[2], 0.2 * g)
    horiz = math.hypot(fx, fy)
    limit = math.tan(p[14]) * fz
    if horiz > limit:
        fx, fy = fx * limit / horiz, fy * limit / horiz
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    z0, z1, z2 = fx / n, fy / n, fz / n
    w, x, y, z = q
    r = np.empty((3, 3))
    r[0, 0], r[0, 1], r[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r[1, 0], r[1, 1], r[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r[2, 0], r[2, 1], r[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    thrust = p[15] * (fx * r[0, 2] + fy * r[1, 2] + fz * r[2, 2])
    # desired frame: b_y = b_z x r_psi / |.|, b_x = b_y x b_z
    cy, sy = math.cos(p[7]), math.sin(p[7])
    y0, y1, y2 = -z2 * sy, z2 * cy, z0 * sy - z1 * cy
    ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
    rd = np.empty((3, 3))
    rd[0, 0], rd[1, 0], rd[2, 0] = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
    rd[0, 1], rd[1, 1], rd[2, 1] = y0, y1, y2
    rd[0, 2], rd[1, 2], rd[2, 2] = z0, z1, z2
    m = rd.T @ r
    # e_R = 1/2 vee(R_d^T R - R^T R_d), mu = J (-wn^2 e_R - 2 zeta wn Omega)
    wn, zeta = p[12], p[13]
    wrench = np.empty(4)
    er = (0.5 * (m[2, 1] - m[1, 2]), 0.5 * (m[0, 2] - m[2, 0]), 0.5 * (m[1, 0] - m[0, 1]))
    for k in range(2):
        wrench[k] = p[16 + k] * (-wn * wn * er[k] - 2.0 * zeta * wn * rates[k])
    wy, ylim = p[38], p[39]
    wrench[2] = min(max(p[18] * (-wy * wy * er[2] - 2.0 * zeta * wy * rates[2]), -ylim), ylim)
    wrench[3] = thrust
    wmin, wmax = p[19], p[20]
    lo2, hi2 = wmin * wmin, wmax * wmax
    w2 = np.zeros(4)
    for i in range(4):
        for j in range(4):
            w2[i] += p[22 + 4 * i + j] * wrench[j]
    # keep the moments, give up thrust: a common shift of ω² changes only T on a quad-X
    if w2.min() < lo2:
        w2 += lo2 - w2.min()
    if w2.max() > hi2:
        w2 -= w2.max() - hi2
    u = np.empty(4)
    for i in range(4):
        u[i] = (math.sqrt(min(max(w2[i], lo2), hi2)) - wmin) / (wmax - wmin)
    return u[0], u[1], u[2], u[3]


@dataclass(frozen=True)
class ResponderStats:
    """What one responder run did."""

    sent: int
    """Commands sent."""
    cpu_s: float
    """Process CPU time (user + system) from the warm-up-th command to the end (s); NaN if too few."""
    wall_s: float
    """Wall time over the same span (s), the final idle wait included."""


def warm_up(vehicle: VehicleParams) -> None:
    """Compile the responder's kernels into numba's on-disk cache (a parent calls this once before
    starting many responders, which then load instead of each compiling)."""
    HoverController(vehicle, HoverPlan((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 1.0))
    SensorDatagramDecoder()


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this process when its parent dies (no orphans)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def run(host: str, port: int, vehicle_id: int, controller: HoverController, *, silent_after_s: float | None = None,
        idle_exit_s: float = 10.0, hello_period_s: float = 0.1, start_timeout_s: float = 120.0) -> ResponderStats:
    """Serve one vehicle port until the simulator goes quiet for ``idle_exit_s``.

    Parameters
    ----------
    host, port
        The simulator's HIL port of the vehicle.
    vehicle_id
        System id used in the frames.
    controller
        The control law.
    silent_after_s
        Stop answering (but keep reading) once sim time passes this (s): a vehicle that goes silent.
    idle_exit_s
        Wall time without sensor data after which the responder exits (s).
    hello_period_s
        Period of the hello HEARTBEAT until the first sensor datagram arrives (s).
    start_timeout_s
        Give up if the simulator has not sent sensors within this wall time (s).

    Returns
    -------
    ResponderStats
    """
    dec = SensorDatagramDecoder()
    act = ActuatorEncoder(vehicle_id)
    hello = FrameEncoder(vehicle_id, 191).frame(HEARTBEAT, 0, _MAV_TYPE_ONBOARD_CONTROLLER, _MAV_AUTOPILOT_INVALID,
                                                 0, 0, 3)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, port))
    silent_after_us = None if silent_after_s is None else int(round(silent_after_s * 1e6))
    sent = 0
    # CPU is measured from the _WARM_UP-th command on: start-up effects stay out
    cpu0 = wall0 = 0.0

    def stats() -> ResponderStats:
        if sent <= _WARM_UP:
            return ResponderStats(sent, math.nan, math.nan)
        return ResponderStats(sent, time.process_time() - cpu0, time.monotonic() - wall0)

    try:
        # hello until the simulator answers (it may still be starting: its port may not exist yet)
        sock.settimeout(hello_period_s)
        deadline = time.monotonic() + start_timeout_s
        data = b""
        while True:
            if time.monotonic() > deadline:
                return stats()
            try:
                sock.send(hello)
                data = sock.recv(65535)
            except (TimeoutError, socket.timeout):
                continue
            except ConnectionRefusedError:
                time.sleep(hello_period_s)
                continue
            if dec.decode(data) is not None:
                break
        sock.settimeout(idle_exit_s)
        while True:
            sample = dec.decode(data)
            if sample is not None:
                time_us = int(sample[0])
                if silent_after_us is None or time_us < silent_after_us:
                    u = controller.command_from_sample(sample)
                    try:
                        sock.send(act.encode(time_us, u, armed=True))
                        sent += 1
                        if sent == _WARM_UP:
                            cpu0, wall0 = time.process_time(), time.monotonic()
                    except ConnectionRefusedError:
                        pass
            try:
                data = sock.recv(65535)
            except (TimeoutError, socket.timeout):
                return stats()
            except ConnectionRefusedError:
                data = b""
    finally:
        sock.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m simlink.hover_responder --mission FILE --vehicle I``: hover one vehicle."""
    ap = argparse.ArgumentParser(prog="simlink.hover_responder", description=__doc__.splitlines()[0])
    ap.add_argument("--mission", required=True, help="mission file (TOML)")
    ap.add_argument("--vehicle", type=int, required=True, help="vehicle (system) id")
    ap.add_argument("--host", help="simulator host (default: team.host)")
    ap.add_argument("--port", type=int, help="simulator HIL port (default: the vehicle's hil_port)")
    ap.add_argument("--altitude", type=float, help="hover altitude above ground, m (default: takeoff.altitude_m)")
    ap.add_argument("--silent-after", type=float, help="stop answering after this sim time, s (fault injection)")
    ap.add_argument("--idle-exit", type=float, default=10.0, help="exit after this many wall seconds without sensors")
    ap.add_argument("--stats", action="store_true", help="print commands sent and CPU time per command at exit")
    args = ap.parse_args(argv)
    _die_with_parent()
    try:
        mission = load_mission(args.mission)
        member = mission.team.member(args.vehicle)
    except MissionError as exc:
        print(f"hover_responder: {exc}", file=sys.stderr)
        return 2
    except KeyError:
        print(f"hover_responder: {args.mission}: team.vehicle: no vehicle {args.vehicle} "
              f"(ids {list(mission.team.ids)})",
              file=sys.stderr)
        return 2
    p0 = tuple(float(x) for x in member.initial_position_m)
    alt = args.altitude if args.altitude is not None else mission.takeoff.altitude_m
    plan = HoverPlan(start_ned=p0, hover_ned=(p0[0], p0[1], -alt), climb_time_s=mission.takeoff.climb_time_s,
                     yaw_rad=member.initial_yaw_rad)
    ctl = HoverController(mission.vehicle, plan)
    try:
        st = run(args.host or mission.team.host, args.port or member.hil_port, args.vehicle, ctl,
                 silent_after_s=args.silent_after, idle_exit_s=args.idle_exit)
    except KeyboardInterrupt:
        return 130
    if args.stats:
        per = 1e6 * st.cpu_s / (st.sent - _WARM_UP) if st.sent > _WARM_UP else math.nan
        print(f"hover_responder {args.vehicle}: {st.sent} commands, {per:.1f} µs CPU per command", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
