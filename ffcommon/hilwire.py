"""The HIL wire between ``simlink`` and an on-board agent (MAVLink 2 over UDP).

Both ends live here so the simulator and the agent cannot drift apart:

* sim → agent, once per control period, one UDP datagram holding
  ``[HEARTBEAT] [HIL_STATE_QUATERNION] ESC_STATUS ODOMETRY HIL_SENSOR``
  (bracketed messages only at their lower rates), encoded by
  :class:`SensorFrameEncoder`, decoded into a
  :class:`ffcommon.measurement.Measurement` by :class:`SensorFrameDecoder`;
* agent → sim: ``HIL_ACTUATOR_CONTROLS`` (:class:`ActuatorEncoder`,
  :class:`ActuatorDecoder`).

The codec packs and parses with :mod:`struct` and precomputed message
layouts instead of pymavlink's generic machinery: at thousands of messages
per second that is the difference between a simulator that runs 20× real
time and one that does not. ``tests/simlink/test_hilwire.py`` proves the
frames byte-identical to pymavlink's. The agent's two per-period calls,
:meth:`SensorFrameDecoder.decode` and :meth:`ActuatorEncoder.encode`, run
as one compiled kernel each (:mod:`ffcommon.hilkernels`), tested value for
value and byte for byte against this struct code. Layouts, rates, ids and
the lockstep protocol are documented in ``docs/hil-wire.md``.

The CRC is MAVLink's X.25 (CRC-16/MCRF4XX). It is the bit-reflected form of
CRC-16/CCITT, which the standard library computes in C
(:func:`binascii.crc_hqx`), so :func:`x25_crc` reflects the bytes with
:meth:`bytes.translate` and reflects the result back.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ffcommon import hilkernels
from ffcommon.errors import FormflightError
from ffcommon.measurement import Measurement

# MAVLink constants used on this wire (values from common.xml / minimal.xml).
MAVLINK_STX_V2: int = 0xFD
"""Start byte of a MAVLink 2 frame."""
MAVLINK_IFLAG_SIGNED: int = 0x01
"""Incompatibility flag: the frame carries a 13-byte signature."""
MAV_TYPE_QUADROTOR: int = 2
"""HEARTBEAT.type of a quadrotor."""
MAV_AUTOPILOT_GENERIC: int = 0
"""HEARTBEAT.autopilot of a generic autopilot."""
MAV_MODE_FLAG_SAFETY_ARMED: int = 128
"""base_mode / HIL_ACTUATOR_CONTROLS.mode bit: motors armed."""
MAV_MODE_FLAG_HIL_ENABLED: int = 32
"""base_mode bit: hardware in the loop."""
MAV_STATE_STANDBY: int = 3
"""HEARTBEAT.system_status while disarmed."""
MAV_STATE_ACTIVE: int = 4
"""HEARTBEAT.system_status while armed."""
MAV_FRAME_LOCAL_NED: int = 1
"""ODOMETRY frame of position and (here) velocity."""
MAV_FRAME_BODY_FRD: int = 12
"""Body frame FRD."""
MAV_ESTIMATOR_TYPE_MOCAP: int = 6
"""ODOMETRY.estimator_type of motion capture."""
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP: int = 1
"""HIL_ACTUATOR_CONTROLS.flags bit: the sender runs in lockstep with the simulator."""
MAV_COMP_ID_AUTOPILOT1: int = 1
"""Component id the simulator uses: it stands in for the vehicle's flight hardware."""
MAV_COMP_ID_ONBOARD_COMPUTER: int = 191
"""Component id an agent uses on the HIL link."""
HIL_SENSOR_FIELDS_ACCEL_GYRO: int = 0x3F
"""HIL_SENSOR.fields_updated: x/y/z acceleration and x/y/z gyro are fresh."""

_HEADER = struct.Struct("<BBBBBBBHB")  # stx, len, incompat, compat, seq, sys, comp, msgid (24 bit as H+B)
_HEADER_LEN = 10
_CRC = struct.Struct("<H")
_SIGNATURE_LEN = 13
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
_EARTH_RADIUS_M = 6378137.0


class HilWireError(FormflightError, ValueError):
    """A value cannot be put on the HIL wire (wrong shape, out of range)."""


@dataclass(frozen=True)
class MessageSpec:
    """Wire layout of one MAVLink message (fields in MAVLink 2 wire order)."""

    name: str
    """Message name as in common.xml."""
    msg_id: int
    """Message id."""
    crc_extra: int
    """CRC_EXTRA seed byte of the message definition."""
    layout: struct.Struct
    """Little-endian packing of the full (untruncated) payload, extensions included."""

    @property
    def length(self) -> int:
        """Full payload length (bytes)."""
        return self.layout.size


HEARTBEAT = MessageSpec("HEARTBEAT", 0, 50, struct.Struct("<IBBBBB"))
"""custom_mode, type, autopilot, base_mode, system_status, mavlink_version."""
HIL_ACTUATOR_CONTROLS = MessageSpec("HIL_ACTUATOR_CONTROLS", 93, 47, struct.Struct("<QQ16fB"))
"""time_usec, flags, controls[16], mode."""
HIL_SENSOR = MessageSpec("HIL_SENSOR", 107, 108, struct.Struct("<Q13fIB"))
"""time_usec, acc xyz, gyro xyz, mag xyz, abs_pressure, diff_pressure, pressure_alt, temperature, fields_updated, id."""
HIL_STATE_QUATERNION = MessageSpec("HIL_STATE_QUATERNION", 115, 4, struct.Struct("<Q4f3f3i3h2H3h"))
"""time_usec, q[4], rates xyz, lat, lon, alt, v xyz, ind/true airspeed, acc xyz (mG)."""
ESC_STATUS = MessageSpec("ESC_STATUS", 291, 10, struct.Struct("<Q4i4f4fB"))
"""time_usec, rpm[4], voltage[4], current[4], index."""
ODOMETRY = MessageSpec("ODOMETRY", 331, 91, struct.Struct("<Q13f21f21f4Bb"))
"""time_usec, x y z, q[4], v xyz, rates xyz, pose_cov[21], vel_cov[21], frame_id, child_frame_id,
reset_counter, estimator_type, quality."""

SPECS: dict[int, MessageSpec] = {s.msg_id: s for s in (HEARTBEAT, HIL_ACTUATOR_CONTROLS, HIL_SENSOR,
                                                       HIL_STATE_QUATERNION, ESC_STATUS, ODOMETRY)}
"""The messages this codec knows, by id (read-only by convention)."""


def x25_crc(data: bytes, crc_extra: int | None = None) -> int:
    """MAVLink's X.25 checksum (CRC-16/MCRF4XX) of ``data``, then of ``crc_extra`` if given.

    Parameters
    ----------
    data
        The bytes after the start byte: header and payload.
    crc_extra
        The message's CRC_EXTRA byte, or None.

    Returns
    -------
    int
        The 16-bit checksum as it goes on the wire (little-endian).
    """
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    if crc_extra is not None:
        c = binascii.crc_hqx(_REV8[crc_extra:crc_extra + 1], c)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


@dataclass
class WireStats:
    """Counters of one receiving end (mutable; read them, do not reset them)."""

    datagrams: int = 0
    """Datagrams received."""
    frames: int = 0
    """Valid frames of known messages."""
    bad_crc: int = 0
    """Frames whose header looked right but whose checksum did not."""
    unknown: int = 0
    """Frames with a valid-looking header of a message this codec does not know (not checked, skipped)."""
    garbage_bytes: int = 0
    """Bytes that were not part of any valid frame."""
    garbage_datagrams: int = 0
    """Datagrams that held no valid frame at all."""
    implausible: int = 0
    """Sensor frames whose values were not finite or out of :class:`SensorLimits`
    (:meth:`SensorFrameDecoder.decode_checked` only)."""


class Frame(NamedTuple):
    """One checked MAVLink 2 frame (a named tuple: built thousands of times per second)."""

    msg_id: int
    """Message id."""
    system_id: int
    """Sender's system id."""
    component_id: int
    """Sender's component id."""
    seq: int
    """Sender's sequence number."""
    payload: bytes
    """Payload padded with zeros to the full length of the message."""


def parse_frames(data: bytes, stats: WireStats) -> list[Frame]:
    """Every valid frame of a known message in ``data``; everything else is counted and dropped.

    Never raises on malformed input: random bytes, truncated frames,
    flipped bits and unknown messages all end up in ``stats``.

    Parameters
    ----------
    data
        One received datagram.
    stats
        Counters to update.
    """
    stats.datagrams += 1
    out: list[Frame] = []
    n = len(data)
    pos = 0
    used = 0
    while True:
        start = data.find(b"\xfd", pos)
        if start < 0 or n - start < _HEADER_LEN + 2:
            break
        _, plen, iflags, _, seq, sysid, compid, lo, hi = _HEADER.unpack_from(data, start)
        msg_id = lo | (hi << 16)
        end = start + _HEADER_LEN + plen + 2
        if iflags & MAVLINK_IFLAG_SIGNED:
            end += _SIGNATURE_LEN
        spec = SPECS.get(msg_id)
        if iflags & ~MAVLINK_IFLAG_SIGNED or end > n:
            pos = start + 1
            continue
        if spec is None:
            stats.unknown += 1
            pos = start + 1
            continue
        crc_end = start + _HEADER_LEN + plen
        if x25_crc(data[start + 1:crc_end], spec.crc_extra) != _CRC.unpack_from(data, crc_end)[0]:
            stats.bad_crc += 1
            pos = start + 1
            continue
        payload = data[start + _HEADER_LEN:crc_end]
        if plen < spec.length:
            payload = payload + bytes(spec.length - plen)
        elif plen > spec.length:
            payload = payload[:spec.length]
        out.append(Frame(msg_id, sysid, compid, seq, payload))
        used += end - start
        pos = end
    stats.frames += len(out)
    stats.garbage_bytes += n - used
    if not out:
        stats.garbage_datagrams += 1
    return out


class FrameEncoder:
    """Builds MAVLink 2 frames for one sender on one link (it owns the sequence number).

    Parameters
    ----------
    system_id, component_id
        The sender's MAVLink ids.
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        if not (0 <= system_id <= 255 and 0 <= component_id <= 255):
            raise HilWireError(f"MAVLink ids must be 0..255, got system {system_id}, component {component_id}")
        self.system_id = system_id
        self.component_id = component_id
        self._seq = 0

    def frame(self, spec: MessageSpec, *values: float | int) -> bytes:
        """One frame of ``spec`` with the payload fields ``values`` in wire order.

        Trailing zero bytes of the payload are cut, as MAVLink 2 requires
        (at least one byte stays).
        """
        payload = spec.layout.pack(*values).rstrip(b"\x00") or b"\x00"
        head = _HEADER.pack(MAVLINK_STX_V2, len(payload), 0, 0, self._seq, self.system_id, self.component_id,
                            spec.msg_id & 0xFFFF, spec.msg_id >> 16)
        self._seq = (self._seq + 1) & 0xFF
        body = head + payload
        return body + _CRC.pack(x25_crc(body[1:], spec.crc_extra))


# --------------------------------------------------------------------------
# sim -> agent
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class GeodeticOrigin:
    """Where NED (0, 0, 0) is on the globe, for HIL_STATE_QUATERNION's lat/lon/alt."""

    latitude_deg: float = 47.397742
    """Latitude of the local origin (deg); the default is PX4's SITL home."""
    longitude_deg: float = 8.545594
    """Longitude of the local origin (deg)."""
    altitude_m: float = 488.0
    """Altitude AMSL of the local origin (m)."""


def _int16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


class SensorFrameEncoder:
    """The simulator's side of one vehicle port: one datagram per control period.

    Parameters
    ----------
    system_id
        The vehicle's MAVLink system id (the simulator speaks for the vehicle's hardware).
    origin
        Geodetic origin used by HIL_STATE_QUATERNION.
    """

    def __init__(self, system_id: int, origin: GeodeticOrigin | None = None) -> None:
        self._frames = FrameEncoder(system_id, MAV_COMP_ID_AUTOPILOT1)
        o = origin if origin is not None else GeodeticOrigin()
        self._lat0 = o.latitude_deg
        self._lon0 = o.longitude_deg
        self._alt0 = o.altitude_m
        self._deg_per_m_lat = 180.0 / (math.pi * _EARTH_RADIUS_M)
        self._deg_per_m_lon = self._deg_per_m_lat / math.cos(math.radians(o.latitude_deg))

    def heartbeat(self, armed: bool) -> bytes:
        """A HEARTBEAT of the simulated vehicle."""
        base = MAV_MODE_FLAG_HIL_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        status = MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY
        return self._frames.frame(HEARTBEAT, 0, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC, base, status, 3)

    def encode(self, time_us: int, m: Measurement, *, heartbeat: bool = False, state_quaternion: bool = False,
               armed: bool = False) -> bytes:
        """The datagram of one control period.

        Parameters
        ----------
        time_us
            Simulation time (µs); every message of the datagram carries it.
        m
            The vehicle's sensor sample.
        heartbeat
            Prepend a HEARTBEAT (the simulator does so once per simulated second).
        state_quaternion
            Prepend a HIL_STATE_QUATERNION (the low-rate message for generic tools).
        armed
            Whether the vehicle is armed (HEARTBEAT base_mode and system_status).
        """
        acc = m.accel_frd.tolist()
        gyro = m.gyro_frd.tolist()
        pos = m.position_ned.tolist()
        vel = m.velocity_ned.tolist()
        q = m.quaternion.tolist()
        w = m.rotor_speeds_rad_s
        parts: list[bytes] = []
        if heartbeat:
            parts.append(self.heartbeat(armed))
        if state_quaternion:
            parts.append(self._state_quaternion(time_us, acc, gyro, pos, vel, q))
        f = self._frames.frame
        rpm = [int(round(float(x) * _RPM_PER_RAD_S)) for x in w]
        parts.append(f(ESC_STATUS, time_us, *rpm, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0))
        parts.append(f(ODOMETRY, time_us, *pos, *q, *vel, *gyro, math.nan, *_ZEROS20, math.nan, *_ZEROS20,
                       MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, 0, MAV_ESTIMATOR_TYPE_MOCAP, 100))
        parts.append(f(HIL_SENSOR, time_us, *acc, *gyro, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                       HIL_SENSOR_FIELDS_ACCEL_GYRO, 0))
        return b"".join(parts)

    def state_quaternion(self, time_us: int, m: Measurement) -> bytes:
        """A HIL_STATE_QUATERNION frame alone (for monitors; see :meth:`encode` for the fields)."""
        return self._state_quaternion(time_us, m.accel_frd.tolist(), m.gyro_frd.tolist(), m.position_ned.tolist(),
                                      m.velocity_ned.tolist(), m.quaternion.tolist())

    def _state_quaternion(self, time_us: int, acc: list[float], gyro: list[float], pos: list[float],
                          vel: list[float], q: list[float]) -> bytes:
        lat = int(round((self._lat0 + pos[0] * self._deg_per_m_lat) * 1e7))
        lon = int(round((self._lon0 + pos[1] * self._deg_per_m_lon) * 1e7))
        alt = int(round((self._alt0 - pos[2]) * 1000.0))
        speed = min(65535, int(round(100.0 * math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2))))
        mg = 1000.0 / 9.80665
        return self._frames.frame(HIL_STATE_QUATERNION, time_us, *q, *gyro, lat, lon, alt,
                                  _int16(100.0 * vel[0]), _int16(100.0 * vel[1]), _int16(100.0 * vel[2]),
                                  speed, speed, _int16(acc[0] * mg), _int16(acc[1] * mg), _int16(acc[2] * mg))


_ZEROS20 = (0.0,) * 20


@dataclass(frozen=True)
class SensorLimits:
    """Plausible ranges of one decoded sensor frame: a frame with a value outside them, or not finite, is counted
    and not flown (:meth:`SensorFrameDecoder.decode_checked`)."""

    accel_m_s2: float = 16.0 * 9.80665
    """Largest |specific force| per axis (m/s², FRD): ±16 g, the accelerometer full scale PX4 configures on the
    usual flight-controller IMUs (e.g. ICM-42688-P); such a sensor cannot read beyond it."""
    gyro_rad_s: float = math.radians(2000.0)
    """Largest |body rate| per axis (rad/s, FRD): ±2000 °/s, the gyro full scale of the same IMUs."""
    position_m: float = 10_000.0
    """Largest |coordinate| of the pose (m, NED): this wire's local frame is a flying field's (flat earth around
    :class:`GeodeticOrigin`); 10 km is far past any mission's workspace, and float32 still resolves 1 mm there."""
    velocity_m_s: float = 100.0
    """Largest |velocity| per axis (m/s, NED): twice the speed of the fastest racing multirotors."""
    quaternion_norm_tolerance: float = 1e-3
    """Largest |‖q‖ − 1| of the attitude quaternion: the simulator sends unit quaternions in float32 (‖q‖ within
    about 1e-7 of 1); 1e-3 leaves room for any estimator's rounding, a zero or garbage quaternion has none."""
    rotor_speed_rad_s: float = 100_000.0 / _RPM_PER_RAD_S
    """Largest measured rotor speed (rad/s; ESC_STATUS rpm): 100 000 rpm, above the no-load speed of the fastest
    small brushless motors (11 000 KV on 8.4 V: 92 400 rpm). The smallest is 0: the rotors here never reverse."""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of a measurement row (:data:`ffcommon.hilkernels.MEASUREMENT_LEN` values)."""
        a, g, p, v = self.accel_m_s2, self.gyro_rad_s, self.position_m, self.velocity_m_s
        q = 1.0 + self.quaternion_norm_tolerance
        upper = np.array([a] * 3 + [g] * 3 + [p] * 3 + [v] * 3 + [q] * 4 + [self.rotor_speed_rad_s] * 4)
        lower = -upper
        lower[16:20] = 0.0
        return lower, upper


class SensorFrameDecoder:
    """The agent's side: turns the simulator's datagrams into measurements.

    ODOMETRY and ESC_STATUS are remembered; a :class:`Measurement` is
    produced when a HIL_SENSOR arrives (the simulator sends it last in
    each datagram).

    Frames are found, checked and unpacked by one compiled call
    (:func:`ffcommon.hilkernels.decode_sensor_datagram`, loaded when the
    decoder is built): the same frames, values and counters as
    :func:`parse_frames` and :mod:`struct` give, checked in the tests.
    :meth:`decode` is the codec alone; :meth:`decode_checked`, what an agent
    flies on, also refuses values that are not finite or not plausible.

    Parameters
    ----------
    limits
        The plausible ranges of :meth:`decode_checked` (default :class:`SensorLimits`).
    """

    def __init__(self, limits: SensorLimits | None = None) -> None:
        self.stats = WireStats()
        """Receive counters."""
        self.heartbeats = 0
        """HEARTBEATs received."""
        self.limits = limits if limits is not None else SensorLimits()
        """The plausible ranges of :meth:`decode_checked`."""
        self._lower, self._upper = self.limits.bounds()
        self._q_tol = float(self.limits.quaternion_norm_tolerance)
        self._state = np.zeros(hilkernels.SENSOR_STATE_LEN)
        self._ints = np.zeros(hilkernels.SENSOR_INTS_LEN, dtype=np.int64)
        self._pay = np.zeros(8, dtype=np.uint64).view(np.uint8)  # 8-byte aligned scratch
        self._row = np.zeros(hilkernels.MEASUREMENT_LEN)
        self._last_row = self._row
        self.decode(b"\xfd")  # compile or load the kernels now, not in the first control period
        hilkernels.measurement_in_range(self._row, self._lower, self._upper, self._q_tol)
        self.stats = WireStats()

    def _unpack(self, data: bytes, out: np.ndarray) -> bool:
        """Run the kernel on one datagram, update the counters; whether it held a HIL_SENSOR."""
        if type(data) is not bytes:
            data = bytes(data)
        r = hilkernels.decode_sensor_datagram(data, self._state, self._ints, self._pay, out)
        st = self.stats
        st.datagrams += 1
        st.frames += r >> hilkernels.DECODED_FRAMES_SHIFT
        if r & hilkernels.DECODED_RARE:
            self._count_rare()
        return bool(r & hilkernels.DECODED_SENSOR)

    def _count_rare(self) -> None:
        """Add the last datagram's bad, unknown and garbage counts and HEARTBEATs."""
        _, _, bad_crc, unknown, garbage_bytes, garbage_datagrams, heartbeats = self._ints[:7].tolist()
        st = self.stats
        st.bad_crc += bad_crc
        st.unknown += unknown
        st.garbage_bytes += garbage_bytes
        st.garbage_datagrams += garbage_datagrams
        self.heartbeats += heartbeats

    def decode_raw(self, data: bytes) -> tuple | None:
        """The newest sample in ``data`` as plain numbers, or None.

        Returns
        -------
        tuple or None
            ``(time_us, accel(3), gyro(3), odometry(time_us, x, y, z, qw, qx, qy, qz, vx, vy, vz, p, q, r), rpm(4))``;
            for a controller that wants no arrays.
        """
        if not self._unpack(data, self._row):
            return None
        s = self._state.tolist()
        ints = self._ints.tolist()
        if ints[13]:
            odometry = (ints[8] & 0xFFFF_FFFF_FFFF_FFFF, *s[6:19])
        else:
            odometry = (0.0,) * 14
        return ints[7] & 0xFFFF_FFFF_FFFF_FFFF, tuple(s[0:3]), tuple(s[3:6]), odometry, tuple(ints[9:13])

    def decode(self, data: bytes) -> Measurement | None:
        """The newest :class:`Measurement` in ``data``, or None if it held no HIL_SENSOR."""
        # _unpack inlined: this runs once per control period
        if type(data) is not bytes:
            data = bytes(data)
        row = np.empty(hilkernels.MEASUREMENT_LEN)  # fresh: the measurement's arrays are views of it
        r = hilkernels.decode_sensor_datagram(data, self._state, self._ints, self._pay, row)
        st = self.stats
        st.datagrams += 1
        st.frames += r >> hilkernels.DECODED_FRAMES_SHIFT
        if r & hilkernels.DECODED_RARE:
            self._count_rare()
        if not r & hilkernels.DECODED_SENSOR:
            return None
        self._last_row = row
        # time_s, accel_frd, gyro_frd, position_ned, velocity_ned, quaternion, rotor_speeds_rad_s
        return Measurement(self._state.item(19), row[0:3], row[3:6], row[6:9], row[9:12], row[12:16], row[16:20])

    def decode_checked(self, data: bytes) -> Measurement | None:
        """:meth:`decode`, and None for a measurement with a value that is not finite or outside :attr:`limits`
        (counted in ``stats.implausible``): what a vehicle may fly on."""
        m = self.decode(data)
        if m is None or hilkernels.measurement_in_range(self._last_row, self._lower, self._upper, self._q_tol):
            return m
        self.stats.implausible += 1
        return None


MAX_FRAME_TIME_S = 1e6
"""Latest sensor-frame time an agent accepts (s, 11.6 days): no run is that long, and the control-step numbers
the consensus wire carries as uint32 stay far from wrapping (2.5e8 at 250 Hz)."""


class FrameTimeGate:
    """Which sensor-frame times a vehicle flies on.

    A frame is admitted if it is newer than the last accepted one and at
    most ``max_ahead_s`` ahead of it; older, repeated and far-future frames
    are counted (:attr:`old`, :attr:`ahead`) and not flown. The first frame
    may have any time up to :data:`MAX_FRAME_TIME_S` (an agent may join a
    run late). When no frame was admitted for ``rebase_after_s`` of wall
    time, the next one is admitted whatever its time (the simulator was
    restarted, or ran on while this vehicle was declared lost), and
    :meth:`accept` says so.

    Parameters
    ----------
    max_ahead_s
        Largest step of vehicle time from one accepted frame to the next (s).
    rebase_after_s
        Wall time without an admitted frame after which the time base may change (s).
    """

    def __init__(self, max_ahead_s: float, rebase_after_s: float) -> None:
        if not (0.0 < max_ahead_s < math.inf and 0.0 < rebase_after_s < math.inf):
            raise HilWireError(f"frame time gate: bounds must be positive seconds, got max_ahead_s {max_ahead_s}, "
                               f"rebase_after_s {rebase_after_s}")
        self.max_ahead_s = float(max_ahead_s)
        """Largest step of vehicle time between accepted frames (s)."""
        self.rebase_after_s = float(rebase_after_s)
        """Wall time without an admitted frame after which any time is admitted once (s)."""
        self.last_s: float | None = None
        """Time of the last accepted frame (s), None before the first."""
        self.old = 0
        """Frames refused as not newer than the last accepted one (replayed, repeated, reordered)."""
        self.ahead = 0
        """Frames refused as more than ``max_ahead_s`` ahead of the last accepted one, or past
        :data:`MAX_FRAME_TIME_S`."""
        self.rebases = 0
        """Times the time base changed after ``rebase_after_s`` without an admitted frame."""
        self._last_wall = -math.inf

    def admits(self, time_s: float, wall_s: float) -> bool:
        """Whether a frame stamped ``time_s`` arriving at monotonic wall time ``wall_s`` may be flown (refusals
        are counted)."""
        last = self.last_s
        if last is not None and last < time_s <= last + self.max_ahead_s:
            return True
        if not time_s <= MAX_FRAME_TIME_S:
            self.ahead += 1
            return False
        if last is None or wall_s - self._last_wall > self.rebase_after_s:
            return True
        if time_s <= last:
            self.old += 1
        else:
            self.ahead += 1
        return False

    def accept(self, time_s: float, wall_s: float) -> bool:
        """Fly the admitted frame stamped ``time_s``; True if it changed the time base (see the class)."""
        last = self.last_s
        rebased = last is not None and not last < time_s <= last + self.max_ahead_s
        if rebased:
            self.rebases += 1
        self.last_s = float(time_s)
        self._last_wall = wall_s
        return rebased


# --------------------------------------------------------------------------
# agent -> sim
# --------------------------------------------------------------------------
class ActuatorCommand(NamedTuple):
    """One HIL_ACTUATOR_CONTROLS as the simulator reads it (a named tuple: one per vehicle and period)."""

    time_us: int
    """The HIL_SENSOR time (µs) this command answers."""
    controls: tuple[float, float, float, float]
    """u_i ∈ [0, 1] for rotors 1..4 (PX4 quad_x order); see :mod:`ffcommon.actuators`."""
    armed: bool
    """MAV_MODE_FLAG_SAFETY_ARMED was set in ``mode``."""
    lockstep: bool
    """HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP was set in ``flags``."""
    system_id: int
    """Sender's system id."""


class ActuatorEncoder:
    """The agent's side of the actuator message.

    Parameters
    ----------
    system_id
        The vehicle's system id.
    component_id
        The agent's component id on the HIL link.
    """

    def __init__(self, system_id: int, component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER) -> None:
        self._frames = FrameEncoder(system_id, component_id)
        self._out = np.zeros(hilkernels.ACTUATOR_FRAME_MAX, dtype=np.uint8)
        # compile or load the kernel now, not in the first control period (into scratch: no sequence number used)
        hilkernels.encode_actuator_controls(np.zeros_like(self._out), 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0)

    def encode(self, time_us: int, controls: tuple[float, ...] | list[float] | np.ndarray, armed: bool,
               lockstep: bool = True) -> bytes:
        """A HIL_ACTUATOR_CONTROLS frame.

        Parameters
        ----------
        time_us
            The HIL_SENSOR time (µs) this command answers (lockstep matches on it).
        controls
            Four normalised rotor commands u ∈ [0, 1].
        armed
            Motors armed.
        lockstep
            Set HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP.
        """
        if len(controls) != 4:
            raise HilWireError(f"expected 4 rotor commands, got {len(controls)}")
        mode = MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        flags = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
        if type(controls) is np.ndarray and controls.dtype is _FLOAT64 and controls.ndim == 1:
            u1, u2, u3, u4 = controls.tolist()  # the same floats as float(c), without four numpy scalars
        else:
            u1, u2, u3, u4 = [float(c) for c in controls]
        fr = self._frames
        # The compiled frame is the struct one byte for byte; anything it does not take (a time that is
        # no plain int64 >= 0, a control too large for a float32) goes the struct way, errors included.
        if type(time_us) is int and 0 <= time_us < 1 << 63:
            n = hilkernels.encode_actuator_controls(self._out, time_us, flags, u1, u2, u3, u4, mode, fr._seq,
                                                    fr.system_id, fr.component_id)
            if n > 0:
                fr._seq = (fr._seq + 1) & 0xFF
                return self._out[:n].tobytes()
        return fr.frame(HIL_ACTUATOR_CONTROLS, time_us, flags, u1, u2, u3, u4, *_ZEROS12, mode)


_ZEROS12 = (0.0,) * 12
_FLOAT64 = np.dtype(np.float64)


class ActuatorDecoder:
    """The simulator's receive side of one vehicle port."""

    def __init__(self) -> None:
        self.stats = WireStats()
        """Receive counters."""

    def decode(self, data: bytes) -> tuple[list[ActuatorCommand], int]:
        """Actuator commands in ``data`` and the number of valid frames of any known kind.

        A datagram with at least one valid frame counts as the sender being alive
        (the "hello" of the lockstep start).
        """
        frames = parse_frames(data, self.stats)
        cmds: list[ActuatorCommand] = []
        for fr in frames:
            if fr.msg_id == 93:
                v = HIL_ACTUATOR_CONTROLS.layout.unpack(fr.payload)
                cmds.append(ActuatorCommand(time_us=v[0], controls=v[2:6],
                                            armed=bool(v[18] & MAV_MODE_FLAG_SAFETY_ARMED),
                                            lockstep=bool(v[1] & HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP),
                                            system_id=fr.system_id))
        return cmds, len(frames)
