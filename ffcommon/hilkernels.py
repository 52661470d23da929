"""Compiled (numba) building blocks of the HIL wire: CRC, frame scan, frame write, and the agent's hot paths.

Both ends use them: the agent's :class:`ffcommon.hilwire.SensorFrameDecoder`
and :class:`ffcommon.hilwire.ActuatorEncoder`, and the simulator's batch codec
:mod:`simlink.hilpack` (the agent must not import ``simlink``, so the shared
parts live here). The :mod:`struct` code of :mod:`ffcommon.hilwire`
(:func:`ffcommon.hilwire.parse_frames`, :class:`ffcommon.hilwire.FrameEncoder`)
is the reference these kernels are tested against, byte for byte and value
for value.

Receive counters are int64 arrays in the order of
:class:`ffcommon.hilwire.WireStats`: datagrams, frames, bad_crc, unknown,
garbage_bytes, garbage_datagrams.
"""

from __future__ import annotations

import math

import numba
import numpy as np

SENSOR_STATE_LEN = 20
"""Length of the decoder's float state: accel 3, gyro 3 (last HIL_SENSOR), ODOMETRY x y z qw qx qy qz vx vy vz
p q r (13), time_s of the last HIL_SENSOR."""
SENSOR_INTS_LEN = 16
"""Length of the decoder's int state: counter deltas of the last datagram (7: the six
:class:`~ffcommon.hilwire.WireStats` counters, then HEARTBEATs), HIL_SENSOR time_usec, ODOMETRY time_usec
(both uint64 bits), rpm (4), ODOMETRY seen (0/1), spare (2)."""
MEASUREMENT_LEN = 20
"""Length of a decoded measurement row: accel, gyro, position, velocity, quaternion [w x y z], rotor speeds."""
DECODED_SENSOR = 1
"""Bit of :func:`decode_sensor_datagram`'s result: the datagram held a HIL_SENSOR."""
DECODED_RARE = 2
"""Bit of :func:`decode_sensor_datagram`'s result: a counter other than datagrams/frames changed."""
DECODED_FRAMES_SHIFT = 2
""":func:`decode_sensor_datagram`'s result shifted right by this is the number of valid frames."""
ACTUATOR_FRAME_MAX = 12 + 81
"""Longest HIL_ACTUATOR_CONTROLS frame (header, full payload, CRC)."""


@numba.njit(cache=True)
def crc_accumulate(crc: int, byte: int) -> int:  # pragma: no cover - compiled
    """One byte of MAVLink's X.25 checksum (CRC-16/MCRF4XX), as ``crc_accumulate`` in MAVLink's C library."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@numba.njit(cache=True)
def frame_crc(buf, first: int, stop: int, crc_extra: int) -> int:  # pragma: no cover - compiled
    """X.25 checksum of ``buf[first:stop]`` followed by the CRC_EXTRA byte ``crc_extra``."""
    crc = 0xFFFF
    for k in range(first, stop):
        crc = crc_accumulate(crc, np.int64(buf[k]))
    return crc_accumulate(crc, crc_extra)


@numba.njit(cache=True)
def message_layout(msg_id: int) -> tuple[int, int]:  # pragma: no cover - compiled
    """``(full payload length, CRC_EXTRA)`` of a message of :data:`ffcommon.hilwire.SPECS`, ``(-1, -1)`` else."""
    if msg_id == 107:
        return 65, 108
    if msg_id == 331:
        return 233, 91
    if msg_id == 291:
        return 57, 10
    if msg_id == 93:
        return 81, 47
    if msg_id == 0:
        return 9, 50
    if msg_id == 115:
        return 64, 4
    return -1, -1


@numba.njit(cache=True)
def next_frame(buf, pos: int, counts, actuators: bool) -> tuple[int, int, int, int]:  # pragma: no cover - compiled
    """The next valid MAVLink 2 frame of a known message in ``buf`` at or after ``pos``.

    The rules of :func:`ffcommon.hilwire.parse_frames`: a frame starts at a
    0xFD with a whole header; it is skipped (the scan goes on one byte after
    its start) if it has incompatibility flags other than "signed" or runs
    past the end, is counted in ``counts[3]`` (unknown) if its message is not
    known, in ``counts[2]`` (bad CRC) if its checksum is wrong.

    Parameters
    ----------
    buf
        The datagram (bytes or a uint8 array).
    pos
        Where to start looking.
    counts
        int64 counters in :class:`~ffcommon.hilwire.WireStats` order (only bad_crc and unknown are touched).
    actuators
        Whether HIL_ACTUATOR_CONTROLS is a known message (False: it counts as unknown).

    Returns
    -------
    tuple of int
        ``(start, end, payload length, message id)``; ``start`` is -1 when there is no further frame.
    """
    n = len(buf)
    while pos + 12 <= n:
        if buf[pos] != 0xFD:
            pos += 1
            continue
        plen = np.int64(buf[pos + 1])
        iflags = np.int64(buf[pos + 2])
        msg = np.int64(buf[pos + 7]) | (np.int64(buf[pos + 8]) << 8) | (np.int64(buf[pos + 9]) << 16)
        end = pos + 12 + plen + (13 if iflags & 1 else 0)
        if iflags & 0xFE or end > n:
            pos += 1
            continue
        full, extra = message_layout(msg)
        if full < 0 or (msg == 93 and not actuators):
            counts[3] += 1
            pos += 1
            continue
        crc_at = pos + 10 + plen
        if frame_crc(buf, pos + 1, crc_at, extra) != (np.int64(buf[crc_at]) | (np.int64(buf[crc_at + 1]) << 8)):
            counts[2] += 1
            pos += 1
            continue
        return pos, end, plen, msg
    return -1, n, 0, 0


@numba.njit(cache=True)
def load_payload(buf, start: int, plen: int, pay, size: int) -> None:  # pragma: no cover - compiled
    """``pay[:size]`` = the first ``size`` payload bytes of the frame at ``start``, zero past its ``plen`` bytes."""
    m = min(plen, size)
    for k in range(m):
        pay[k] = buf[start + 10 + k]
    for k in range(m, size):
        pay[k] = 0


@numba.njit(cache=True)
def write_frame(out, pos: int, pay, plen_full: int, msg_id: int, crc_extra: int, seq: int, sysid: int,
                compid: int) -> int:  # pragma: no cover - compiled
    """Write one unsigned MAVLink 2 frame of payload ``pay[:plen_full]`` at ``out[pos]``.

    Trailing zero bytes of the payload are cut (one byte stays), as
    :meth:`ffcommon.hilwire.FrameEncoder.frame` does.

    Returns
    -------
    int
        The position after the frame.
    """
    plen = plen_full
    while plen > 1 and pay[plen - 1] == 0:
        plen -= 1
    out[pos] = 0xFD
    out[pos + 1] = plen
    out[pos + 2] = 0
    out[pos + 3] = 0
    out[pos + 4] = seq & 0xFF
    out[pos + 5] = sysid
    out[pos + 6] = compid
    out[pos + 7] = msg_id & 0xFF
    out[pos + 8] = (msg_id >> 8) & 0xFF
    out[pos + 9] = (msg_id >> 16) & 0xFF
    for k in range(plen):
        out[pos + 10 + k] = pay[k]
    crc = frame_crc(out, pos + 1, pos + 10 + plen, crc_extra)
    out[pos + 10 + plen] = crc & 0xFF
    out[pos + 11 + plen] = crc >> 8
    return pos + 12 + plen


@numba.njit(cache=True)
def decode_sensor_datagram(buf, state, ints, pay, out) -> int:  # pragma: no cover - compiled
    """Every frame of one simulator datagram, for :class:`ffcommon.hilwire.SensorFrameDecoder`.

    ODOMETRY and ESC_STATUS update the remembered pose and rpm; the last
    HIL_SENSOR gives accel, gyro and time. The counters of this datagram go
    to ``ints[0:7]`` (replaced, not added to).

    Parameters
    ----------
    buf
        The datagram (bytes).
    state
        float64 (:data:`SENSOR_STATE_LEN`,) decoder state, updated.
    ints
        int64 (:data:`SENSOR_INTS_LEN`,) decoder state, updated.
    pay
        uint8 scratch of at least 64 bytes, 8-byte aligned.
    out
        float64 (:data:`MEASUREMENT_LEN`,): the measurement row, written if the datagram held a HIL_SENSOR.

    Returns
    -------
    int
        valid frames << :data:`DECODED_FRAMES_SHIFT` | :data:`DECODED_RARE` | :data:`DECODED_SENSOR`.
    """
    f32 = pay.view(np.float32)
    i32 = pay.view(np.int32)
    i64 = pay.view(np.int64)
    u64 = pay.view(np.uint64)
    for k in range(7):
        ints[k] = 0
    pos = 0
    used = 0
    frames = 0
    got = False
    while True:
        start, end, plen, msg = next_frame(buf, pos, ints, True)
        if start < 0:
            break
        if msg == 107:  # HIL_SENSOR: time_usec, acc xyz, gyro xyz, ...
            load_payload(buf, start, plen, pay, 32)
            ints[7] = i64[0]
            state[19] = np.float64(u64[0]) * 1e-6
            for k in range(6):
                state[k] = f32[2 + k]
            got = True
        elif msg == 331:  # ODOMETRY: time_usec, x y z, q, v xyz, rates, ...
            load_payload(buf, start, plen, pay, 60)
            ints[8] = i64[0]
            for k in range(13):
                state[6 + k] = f32[2 + k]
            ints[13] = 1
        elif msg == 291:  # ESC_STATUS: time_usec, rpm[4], ...
            load_payload(buf, start, plen, pay, 24)
            for k in range(4):
                ints[9 + k] = i32[2 + k]
        elif msg == 0:
            ints[6] += 1
        frames += 1
        used += end - start
        pos = end
    ints[1] = frames
    ints[4] = len(buf) - used
    if frames == 0:
        ints[5] = 1
    result = frames << DECODED_FRAMES_SHIFT
    if ints[2] or ints[3] or ints[4] or ints[5] or ints[6]:
        result |= DECODED_RARE
    if got:
        result |= DECODED_SENSOR
        rpm_per_rad_s = 60.0 / (2.0 * math.pi)
        for k in range(6):
            out[k] = state[k]
        for k in range(3):
            out[6 + k] = state[6 + k]     # position
            out[9 + k] = state[13 + k]    # velocity
        for k in range(4):
            out[12 + k] = state[9 + k]    # quaternion
            out[16 + k] = np.float64(ints[9 + k]) / rpm_per_rad_s
    return result


@numba.njit(cache=True)
def encode_actuator_controls(out, time_us: int, flags: int, u1: float, u2: float, u3: float, u4: float, mode: int,
                             seq: int, sysid: int, compid: int) -> int:  # pragma: no cover - compiled
    """One HIL_ACTUATOR_CONTROLS frame (controls 5..16 zero) into ``out``, as the struct encoder builds it.

    Returns
    -------
    int
        The frame length, or -1 if a control is finite but too large for a float32 (the struct encoder raises).
    """
    pay = np.zeros(88, dtype=np.uint8)
    u64 = pay.view(np.uint64)
    f32 = pay.view(np.float32)
    u64[0] = time_us
    u64[1] = flags
    for k, u in enumerate((u1, u2, u3, u4)):
        v = np.float32(u)
        if np.isinf(v) and not np.isinf(u):
            return -1
        f32[4 + k] = v
    pay[80] = mode
    return write_frame(out, 0, pay, 81, 93, 47, seq, sysid, compid)


@numba.njit(cache=True)
def measurement_in_range(row, lower, upper, quaternion_tolerance: float) -> bool:  # pragma: no cover - compiled
    """Whether a decoded measurement row is finite, within ``[lower, upper]`` value by value, and its quaternion
    (``row[12:16]``) of unit norm within ``quaternion_tolerance``.

    One call per control period for :meth:`ffcommon.hilwire.SensorFrameDecoder.decode_checked`; NaN fails
    every comparison, so it is never in range.
    """
    for k in range(row.shape[0]):
        x = row[k]
        if not (lower[k] <= x <= upper[k]):
            return False
    n2 = row[12] * row[12] + row[13] * row[13] + row[14] * row[14] + row[15] * row[15]
    return abs(math.sqrt(n2) - 1.0) <= quaternion_tolerance
