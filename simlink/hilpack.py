"""Compiled (numba) hot paths of the HIL wire, byte-for-byte equal to :mod:`ffcommon.hilwire`.

* :class:`SensorBatchEncoder`: the sensor datagrams of every vehicle of a
  period in one call, straight from the world's ``(N, 20)`` measurement
  array (:meth:`simlink.world.World.measurement_array`). The struct encoder
  :class:`ffcommon.hilwire.SensorFrameEncoder` takes about 10 µs per vehicle.
* :class:`ActuatorDatagramDecoder`: the simulator's receive side of a port
  (frames, CRC, HIL_ACTUATOR_CONTROLS, the same counters as
  :class:`ffcommon.hilwire.ActuatorDecoder`).
* :class:`SensorDatagramDecoder`: the hover responder's decoder (test tooling).

``tests/simlink/test_hilwire.py`` checks each against the struct codec,
which is itself checked against pymavlink. Message layouts and field
meanings: ``docs/hil-wire.md``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ffcommon import hilwire
from ffcommon.hilkernels import load_payload, next_frame, write_frame

_MAX_DATAGRAM = 512  # HEARTBEAT 21 + HIL_STATE_QUATERNION 76 + ESC_STATUS 69 + ODOMETRY 245 + HIL_SENSOR 77 = 488


class SensorBatchEncoder:
    """Encodes the sensor datagrams of all vehicles of a world in one call.

    Parameters
    ----------
    system_ids
        MAVLink system id of each row of the measurement array.
    origin
        Geodetic origin of HIL_STATE_QUATERNION (as :class:`ffcommon.hilwire.SensorFrameEncoder`).
    """

    def __init__(self, system_ids: tuple[int, ...], origin: hilwire.GeodeticOrigin | None = None) -> None:
        n = len(system_ids)
        self.system_ids = tuple(system_ids)
        self._sysid = np.asarray(system_ids, dtype=np.int64)
        self._seq = np.zeros(n, dtype=np.int64)
        self._out = np.zeros((n, _MAX_DATAGRAM), dtype=np.uint8)
        self._len = np.zeros(n, dtype=np.int64)
        self._pay = np.zeros(256, dtype=np.uint8)
        o = origin if origin is not None else hilwire.GeodeticOrigin()
        deg_per_m_lat = 180.0 / (math.pi * 6378137.0)
        self._geo = np.array([o.latitude_deg, o.longitude_deg, o.altitude_m, deg_per_m_lat,
                              deg_per_m_lat / math.cos(math.radians(o.latitude_deg))])
        self._rows = [memoryview(self._out[i]) for i in range(n)]
        self.encode(0, np.tile(np.array([0.0] * 12 + [1.0, 0.0, 0.0, 0.0] + [0.0] * 4), (n, 1)),
                    np.zeros(n, dtype=bool), heartbeat=True, state_quaternion=True)  # compile now
        self._seq[:] = 0

    def encode(self, time_us: int, measurements: np.ndarray, armed: np.ndarray, *, heartbeat: bool = False,
               state_quaternion: bool = False) -> list[memoryview]:
        """The datagram of every vehicle for one period.

        Parameters
        ----------
        time_us
            Simulation time (µs).
        measurements
            ``(N, 20)`` sensor rows (accel, gyro, position, velocity, quaternion, rotor speeds).
        armed
            ``(N,)`` armed flags (HEARTBEAT base_mode / system_status).
        heartbeat, state_quaternion
            Prepend HEARTBEAT / HIL_STATE_QUATERNION.

        Returns
        -------
        list of memoryview
            One datagram per row, views into an internal buffer that the next call overwrites.
        """
        _pack_all(measurements, self._sysid, self._seq, int(time_us), bool(heartbeat), bool(state_quaternion),
                  np.asarray(armed, dtype=np.bool_), self._geo, self._pay, self._out, self._len)
        return [r[:k] for r, k in zip(self._rows, self._len.tolist())]


@numba.njit(cache=True)
def _round_int(x):  # pragma: no cover - compiled
    """Python's round() to an integer (half to even), as the struct encoder does."""
    return np.int64(np.round(x))


@numba.njit(cache=True)
def _clamp16(x):  # pragma: no cover - compiled
    v = _round_int(x)
    return max(-32768, min(32767, v))


@numba.njit(cache=True)
def _pack_all(meas, sysid, seq, time_us, heartbeat, state_q, armed, geo, pay, out, lengths):  # pragma: no cover - compiled
    f32 = pay.view(np.float32)
    i32 = pay.view(np.int32)
    u32 = pay.view(np.uint32)
    i16 = pay.view(np.int16)
    u16 = pay.view(np.uint16)
    u64 = pay.view(np.uint64)
    rpm_per = 60.0 / (2.0 * math.pi)
    mg = 1000.0 / 9.80665
    for i in range(meas.shape[0]):
        m = meas[i]
        row = out[i]
        pos = 0
        s = seq[i]
        if heartbeat:
            pay[:9] = 0
            base = 32 + (128 if armed[i] else 0)
            pay[4] = 2          # MAV_TYPE_QUADROTOR
            pay[5] = 0          # MAV_AUTOPILOT_GENERIC
            pay[6] = base
            pay[7] = 4 if armed[i] else 3
            pay[8] = 3
            pos = write_frame(row, pos, pay, 9, 0, 50, s, sysid[i], 1)
            s += 1
        if state_q:
            pay[:64] = 0
            u64[0] = time_us
            for k in range(4):
                f32[2 + k] = m[12 + k]
            for k in range(3):
                f32[6 + k] = m[3 + k]
            i32[9] = _round_int((geo[0] + m[6] * geo[3]) * 1e7)
            i32[10] = _round_int((geo[1] + m[7] * geo[4]) * 1e7)
            i32[11] = _round_int((geo[2] - m[8]) * 1000.0)
            for k in range(3):
                i16[24 + k] = _clamp16(100.0 * m[9 + k])
            speed = min(65535, _round_int(100.0 * math.sqrt(m[9] ** 2 + m[10] ** 2 + m[11] ** 2)))
            u16[27] = speed
            u16[28] = speed
            for k in range(3):
                i16[29 + k] = _clamp16(m[k] * mg)
            pos = write_frame(row, pos, pay, 64, 115, 4, s, sysid[i], 1)
            s += 1
        # ESC_STATUS: time_usec, rpm[4], voltage[4], current[4], index
        pay[:57] = 0
        u64[0] = time_us
        for k in range(4):
            i32[2 + k] = _round_int(m[16 + k] * rpm_per)
        pos = write_frame(row, pos, pay, 57, 291, 10, s, sysid[i], 1)
        s += 1
        # ODOMETRY: time_usec, xyz, q, v, rates, pose_cov[21], vel_cov[21], frame ids, reset, estimator, quality
        pay[:233] = 0
        u64[0] = time_us
        for k in range(3):
            f32[2 + k] = m[6 + k]
        for k in range(4):
            f32[5 + k] = m[12 + k]
        for k in range(3):
            f32[9 + k] = m[9 + k]
            f32[12 + k] = m[3 + k]
        f32[15] = np.nan
        f32[36] = np.nan
        pay[228] = 1      # frame_id MAV_FRAME_LOCAL_NED
        pay[229] = 1      # child_frame_id MAV_FRAME_LOCAL_NED (velocity frame)
        pay[231] = 6      # MAV_ESTIMATOR_TYPE_MOCAP
        pay[232] = 100    # quality
        pos = write_frame(row, pos, pay, 233, 331, 91, s, sysid[i], 1)
        s += 1
        # HIL_SENSOR: time_usec, acc, gyro, mag, pressures, temperature, fields_updated, id
        pay[:65] = 0
        u64[0] = time_us
        for k in range(6):
            f32[2 + k] = m[k]
        u32[15] = 0x3F
        pos = write_frame(row, pos, pay, 65, 107, 108, s, sysid[i], 1)
        s += 1
        seq[i] = s & 0xFF
        lengths[i] = pos


class SensorDatagramDecoder:
    """Compiled decoder of the simulator's datagrams for the hover responder (test tooling).

    Same result as :meth:`ffcommon.hilwire.SensorFrameDecoder.decode_raw` (checked in the tests),
    in about a microsecond: frames are found, CRC-checked (unknown ids and bad frames are counted
    in :attr:`dropped_bytes` and skipped) and unpacked in one numba call.
    """

    def __init__(self) -> None:
        self._vals = np.zeros(21)  # time_us, acc 3, gyro 3, pos 3, vel 3, q 4, rpm 4
        self._vals[13] = 1.0
        self._pay = np.zeros(8, dtype=np.uint64).view(np.uint8)  # 8-byte aligned scratch
        self._count = np.zeros(len(COUNTERS), dtype=np.int64)
        self.decode(b"\xfd")  # compile now
        self._count[:] = 0

    @property
    def dropped_bytes(self) -> int:
        """Bytes that were not part of a valid frame of a known message."""
        return int(self._count[4])

    def decode(self, data: bytes) -> np.ndarray | None:
        """``(21,)`` [time_us, accel (3), gyro (3), position (3), velocity (3), quaternion (4), rpm (4)]
        if ``data`` held a HIL_SENSOR, else None. The array is reused by the next call."""
        if not _unpack_sensor(np.frombuffer(data, dtype=np.uint8), self._vals, self._pay, self._count):
            return None
        return self._vals


@numba.njit(cache=True)
def _unpack_sensor(buf, vals, pay, count):  # pragma: no cover - compiled
    """Frames of ``buf`` (HIL_ACTUATOR_CONTROLS counts as unknown): the sample into ``vals``; whether it had one."""
    f32 = pay.view(np.float32)
    i32 = pay.view(np.int32)
    u64 = pay.view(np.uint64)
    pos = 0
    used = 0
    got = False
    while True:
        start, end, plen, msg = next_frame(buf, pos, count, False)
        if start < 0:
            break
        if msg == 107:
            load_payload(buf, start, plen, pay, 32)
            vals[0] = u64[0]
            for k in range(6):
                vals[1 + k] = f32[2 + k]
            got = True
        elif msg == 331:
            load_payload(buf, start, plen, pay, 60)
            for k in range(3):
                vals[7 + k] = f32[2 + k]
                vals[10 + k] = f32[9 + k]
            for k in range(4):
                vals[13 + k] = f32[5 + k]
        elif msg == 291:
            load_payload(buf, start, plen, pay, 24)
            for k in range(4):
                vals[17 + k] = i32[2 + k]
        used += end - start
        count[1] += 1
        pos = end
    count[4] += buf.shape[0] - used
    return got


MAX_COMMANDS_PER_DATAGRAM = 8
"""HIL_ACTUATOR_CONTROLS frames read from one datagram; more are counted as garbage."""

COUNTERS = ("datagrams", "frames", "bad_crc", "unknown", "garbage_bytes", "garbage_datagrams")
"""Order of the receive counters (the fields of :class:`ffcommon.hilwire.WireStats`)."""


class ActuatorDatagramDecoder:
    """Compiled receive side of one simulator port: the same frames and counters as
    :class:`ffcommon.hilwire.ActuatorDecoder` (checked in the tests), without per-frame Python objects."""

    def __init__(self) -> None:
        self._pay = np.zeros(11, dtype=np.uint64).view(np.uint8)  # 8-byte aligned scratch
        self.commands = np.zeros((MAX_COMMANDS_PER_DATAGRAM, 8))
        """Rows [time_us, u1, u2, u3, u4, armed, lockstep, system id] of the last :meth:`decode`."""
        self.counts = np.zeros(len(COUNTERS), dtype=np.int64)
        """Receive counters in :data:`COUNTERS` order (cumulative)."""
        self.decode(b"\xfd")  # compile now, for read-only (bytes) and writable (receive buffer) arrays
        self.decode_array(np.full(1, 0xFD, dtype=np.uint8))
        self.counts[:] = 0

    def decode(self, data: bytes) -> tuple[int, int]:
        """Parse one datagram; returns (commands found, valid frames of any known message).

        The commands are the first rows of :attr:`commands`, in arrival order.
        """
        r = _unpack_actuators(np.frombuffer(data, dtype=np.uint8), self.commands, self._pay, self.counts)
        return int(r[0]), int(r[1])

    def decode_array(self, buf: np.ndarray) -> tuple[int, int]:
        """:meth:`decode` of a ``uint8`` array (e.g. a view of a receive buffer), without the bytes copy."""
        return _unpack_actuators(buf, self.commands, self._pay, self.counts)

    def stats(self) -> hilwire.WireStats:
        """The counters as a :class:`ffcommon.hilwire.WireStats` snapshot."""
        return hilwire.WireStats(*(int(x) for x in self.counts))


@numba.njit(cache=True)
def _unpack_actuators(buf, cmds, pay, count):  # pragma: no cover - compiled
    """Frames of ``buf``: HIL_ACTUATOR_CONTROLS into ``cmds``; any known message counts as valid."""
    f32 = pay.view(np.float32)
    u64 = pay.view(np.uint64)
    pos = 0
    used = 0
    valid = 0
    ncmd = 0
    count[0] += 1
    while True:
        start, end, plen, msg = next_frame(buf, pos, count, True)
        if start < 0:
            break
        if msg == 93:
            if ncmd == cmds.shape[0]:
                pos = start + 1
                continue
            load_payload(buf, start, plen, pay, 81)
            # time_usec, flags, controls[16], mode
            cmds[ncmd, 0] = u64[0]
            for k in range(4):
                cmds[ncmd, 1 + k] = f32[4 + k]
            cmds[ncmd, 5] = 1.0 if pay[80] & 128 else 0.0
            cmds[ncmd, 6] = 1.0 if pay[8] & 1 else 0.0
            cmds[ncmd, 7] = buf[start + 5]
            ncmd += 1
        valid += 1
        used += end - start
        pos = end
    count[1] += valid
    count[4] += buf.shape[0] - used
    if valid == 0:
        count[5] += 1
    return ncmd, valid
