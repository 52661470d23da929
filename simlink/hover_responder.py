"""Hover responder: a tiny controller that keeps one vehicle hovering over the HIL wire.

Test and benchmark tooling, not the product controller (that is INDI in
``onboard/``). It arms, climbs from where the vehicle stands to the
mission's take-off altitude along a quintic profile, and holds there with a
PID on position, a geometric PD on attitude and the inverse of the mixer
G1. It runs as its own OS process (``python -m simlink.hover_responder``),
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

import numpy as np

from ffcommon.errors import MissionError
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.hilwire import HEARTBEAT, ActuatorEncoder, FrameEncoder, SensorFrameDecoder
from ffcommon.mission import VehicleParams, allocation_matrix, load_mission

_MAV_TYPE_ONBOARD_CONTROLLER = 18
_MAV_AUTOPILOT_INVALID = 8
_PR_SET_PDEATHSIG = 1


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
        self._m = vehicle.mass_kg
        self._j = tuple(float(x) for x in vehicle.inertia_kg_m2)
        self._g1inv = [list(map(float, row)) for row in np.linalg.inv(allocation_matrix(vehicle))]
        self._wmin = vehicle.rotor_speed_min_rad_s
        self._wmax = vehicle.rotor_speed_max_rad_s
        self._integral = [0.0, 0.0, 0.0]
        self._last_t: float | None = None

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
        g = self.gains
        pr, vr, ar = self.plan.reference(t)
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        a_des = [0.0, 0.0, 0.0]
        for k in range(3):
            e = pr[k] - pos[k]
            self._integral[k] = min(max(self._integral[k] + g.ki * e * dt, -g.integral_limit_m_s2), g.integral_limit_m_s2)
            a_des[k] = ar[k] + g.kp * e + g.kd * (vr[k] - vel[k]) + self._integral[k]
        # thrust direction: -T b_z = m (a_des - g e_z)  ⇒  b_z,des ∥ (g e_z - a_des)
        fx, fy, fz = -a_des[0], -a_des[1], GRAVITY_M_S2 - a_des[2]
        fz = max(fz, 0.2 * GRAVITY_M_S2)
        horiz = math.hypot(fx, fy)
        limit = math.tan(g.max_tilt_rad) * fz
        if horiz > limit:
            fx, fy = fx * limit / horiz, fy * limit / horiz
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        zd = (fx / n, fy / n, fz / n)
        w, x, y, z = q
        # rotation matrix columns of the current attitude (body-to-NED)
        r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
             (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
             (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
        bz = (r[0][2], r[1][2], r[2][2])
        thrust = self._m * (fx * bz[0] + fy * bz[1] + fz * bz[2])
        # desired frame from b_z and the yaw heading
        cy, sy = math.cos(self.plan.yaw_rad), math.sin(self.plan.yaw_rad)
        yd = (zd[1] * 0.0 - zd[2] * sy, zd[2] * cy - zd[0] * 0.0, zd[0] * sy - zd[1] * cy)
        ny = math.sqrt(yd[0] ** 2 + yd[1] ** 2 + yd[2] ** 2)
        yd = (yd[0] / ny, yd[1] / ny, yd[2] / ny)
        xd = (yd[1] * zd[2] - yd[2] * zd[1], yd[2] * zd[0] - yd[0] * zd[2], yd[0] * zd[1] - yd[1] * zd[0])
        rd = ((xd[0], yd[0], zd[0]), (xd[1], yd[1], zd[1]), (xd[2], yd[2], zd[2]))
        # e_R = ½ vee(R_dᵀ R − Rᵀ R_d)
        m_ = [[sum(rd[k][i] * r[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        er = (0.5 * (m_[2][1] - m_[1][2]), 0.5 * (m_[0][2] - m_[2][0]), 0.5 * (m_[1][0] - m_[0][1]))
        wn, zeta = g.attitude_natural_rad_s, g.attitude_damping
        mu = [self._j[k] * (-wn * wn * er[k] - 2.0 * zeta * wn * rates[k]) for k in range(3)]
        wrench = (mu[0], mu[1], mu[2], thrust)
        out = []
        lo2, hi2 = self._wmin ** 2, self._wmax ** 2
        span = self._wmax - self._wmin
        for row in self._g1inv:
            w2 = row[0] * wrench[0] + row[1] * wrench[1] + row[2] * wrench[2] + row[3] * wrench[3]
            w2 = min(max(w2, lo2), hi2)
            out.append((math.sqrt(w2) - self._wmin) / span)
        return out[0], out[1], out[2], out[3]


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this process when its parent dies (no orphans)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def run(host: str, port: int, vehicle_id: int, controller: HoverController, *, silent_after_s: float | None = None,
        idle_exit_s: float = 10.0, hello_period_s: float = 0.1, start_timeout_s: float = 120.0) -> int:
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
    int
        Number of commands sent.
    """
    dec = SensorFrameDecoder()
    act = ActuatorEncoder(vehicle_id)
    hello = FrameEncoder(vehicle_id, 191).frame(HEARTBEAT, 0, _MAV_TYPE_ONBOARD_CONTROLLER, _MAV_AUTOPILOT_INVALID,
                                                 0, 0, 3)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, port))
    sent = 0
    try:
        # hello until the simulator answers (it may still be starting: its port may not exist yet)
        sock.settimeout(hello_period_s)
        deadline = time.monotonic() + start_timeout_s
        data = b""
        while True:
            if time.monotonic() > deadline:
                return sent
            try:
                sock.send(hello)
                data = sock.recv(65535)
            except (TimeoutError, socket.timeout):
                continue
            except ConnectionRefusedError:
                time.sleep(hello_period_s)
                continue
            if dec.decode_raw(data) is not None:
                break
        sock.settimeout(idle_exit_s)
        while True:
            raw = dec.decode_raw(data)
            if raw is not None:
                time_us, _, gyro, od, _ = raw
                t = time_us * 1e-6
                if silent_after_s is None or t < silent_after_s:
                    u = controller.command(t, od[1:4], od[8:11], od[4:8], gyro)
                    try:
                        sock.send(act.encode(time_us, u, armed=True))
                        sent += 1
                    except ConnectionRefusedError:
                        pass
            try:
                data = sock.recv(65535)
            except (TimeoutError, socket.timeout):
                return sent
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
    args = ap.parse_args(argv)
    _die_with_parent()
    try:
        mission = load_mission(args.mission)
        member = mission.team.member(args.vehicle)
    except MissionError as exc:
        print(f"hover_responder: {exc}", file=sys.stderr)
        return 2
    except KeyError:
        print(f"hover_responder: {args.mission}: team.vehicle: no vehicle {args.vehicle} (ids {list(mission.team.ids)})",
              file=sys.stderr)
        return 2
    p0 = tuple(float(x) for x in member.initial_position_m)
    alt = args.altitude if args.altitude is not None else mission.takeoff.altitude_m
    plan = HoverPlan(start_ned=p0, hover_ned=(p0[0], p0[1], -alt), climb_time_s=mission.takeoff.climb_time_s,
                     yaw_rad=member.initial_yaw_rad)
    ctl = HoverController(mission.vehicle, plan)
    try:
        run(args.host or mission.team.host, args.port or member.hil_port, args.vehicle, ctl,
            silent_after_s=args.silent_after, idle_exit_s=args.idle_exit)
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
