"""The trajectory file: what the GCS uploads to an agent by MAVLink FTP.

Versioned, little-endian, self-describing, ending with a CRC-32. Layout
(version 1; byte offsets; documented in ``docs/trajectory-file.md``)::

    0   4s   magic  b"FFTJ"
    4   u16  version (1)
    6   u16  header size in bytes (96)
    8   u8   phase (1 formation, 2 mission)
    9   u8   basis (0 Bernstein, 1 monomial in normalised segment time)
    10  u8   order n_p
    11  u8   axes (4: x, y, z in m NED, ψ in rad)
    12  u8   vehicle system id
    13  3x   reserved (zero)
    16  u32  number of segments
    20  u32  reserved (zero)
    24  f64  start offset (s) relative to the activation time
    32  4f64 formation offset δσ = [dx, dy, dz (m, NED), dψ (rad)]
    64  32s  mission name, UTF-8, zero padded
    96  f64 × n_segments                       segment durations (s)
    ..  f64 × n_segments × axes × (order+1)     coefficients [segment][axis][k]
    ..  u32  CRC-32 (zlib/IEEE 802.3) of every byte before it
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from ffcommon.errors import TrajectoryFileError
from ffcommon.polynomial import PiecewisePolynomial

MAGIC = b"FFTJ"
VERSION = 1
_HEADER = struct.Struct("<4sHHBBBBB3sIId4d32s")
HEADER_SIZE = _HEADER.size
PHASES = {1: "formation", 2: "mission"}
BASES = {0: "bernstein", 1: "monomial"}
MAX_SEGMENTS = 1000
MAX_ORDER = 20
MIN_SEGMENT_DURATION_S = 1.0e-3
"""Shortest segment (s): one control period at 1 kHz; below it ``T**4`` in the derivatives' divisions
underflows toward zero (a 1e-300 s segment divided by zero) and no vehicle could follow it anyway."""
MAX_SEGMENT_DURATION_S = 3600.0
MAX_ABS_COEFFICIENT = 1.0e6

assert HEADER_SIZE == 96


@dataclass(frozen=True)
class TrajectoryFile:
    """The contents of one trajectory file."""

    vehicle_id: int
    """System id of the vehicle that must fly it."""
    phase: str
    """``"formation"`` or ``"mission"``."""
    mission_name: str
    """Name of the mission it was planned for."""
    polynomial: PiecewisePolynomial
    """x, y, z (m, NED), ψ (rad); ``start_time_s`` is the offset from activation (s)."""
    formation_offset: np.ndarray
    """δσ = [dx, dy, dz, dψ] (m, NED; rad) the vehicle adds in the mission phase."""


def encode(traj: TrajectoryFile) -> bytes:
    """Serialise ``traj`` (validated first, as the decoder would)."""
    poly = traj.polynomial
    phase = {v: k for k, v in PHASES.items()}.get(traj.phase)
    basis = {v: k for k, v in BASES.items()}.get(poly.basis)
    if phase is None:
        raise TrajectoryFileError("phase", f"unknown phase {traj.phase!r}")
    if basis is None:
        raise TrajectoryFileError("basis", f"unknown basis {poly.basis!r}")
    if poly.n_axes != 4:
        raise TrajectoryFileError("axes", f"expected 4 axes (x, y, z, yaw), got {poly.n_axes}")
    name = traj.mission_name.encode("utf-8")
    if len(name) > 32:
        raise TrajectoryFileError("name", "mission name longer than 32 bytes")
    offset = np.asarray(traj.formation_offset, dtype="<f8").reshape(4)
    head = _HEADER.pack(MAGIC, VERSION, HEADER_SIZE, phase, basis, poly.order, poly.n_axes, traj.vehicle_id,
                        bytes(3), poly.n_segments, 0, float(poly.start_time_s), *offset.tolist(), name)
    body = head + np.asarray(poly.durations_s, dtype="<f8").tobytes() + np.asarray(poly.coefficients, dtype="<f8").tobytes()
    out = body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)
    decode(out)  # never emit a file our own decoder would refuse
    return out


def decode(data: bytes, expected_vehicle_id: int | None = None, expected_phase: str | None = None) -> TrajectoryFile:
    """Parse and check a trajectory file.

    Raises
    ------
    TrajectoryFileError
        With ``reason`` one of ``truncated``, ``magic``, ``version``, ``size``,
        ``crc``, ``reserved``, ``phase``, ``basis``, ``order``, ``axes``, ``vehicle``,
        ``segments``, ``durations``, ``coefficients``, ``name``, ``header``.
    """
    if len(data) < HEADER_SIZE + 4:
        raise TrajectoryFileError("truncated", f"{len(data)} bytes is shorter than the {HEADER_SIZE + 4}-byte minimum")
    (magic, version, header_size, phase, basis, order, axes, vehicle_id, reserved_a, n_seg, reserved_b, start, dx, dy,
     dz, dpsi, name) = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise TrajectoryFileError("magic", f"not a formflight trajectory file (magic {magic!r})")
    if version != VERSION:
        raise TrajectoryFileError("version", f"version {version} is not supported (this build reads {VERSION})")
    if header_size != HEADER_SIZE:
        raise TrajectoryFileError("size", f"header size {header_size}, expected {HEADER_SIZE}")
    if not 1 <= n_seg <= MAX_SEGMENTS:
        raise TrajectoryFileError("segments", f"{n_seg} segments (allowed 1..{MAX_SEGMENTS})")
    if not 1 <= order <= MAX_ORDER:
        raise TrajectoryFileError("order", f"order {order} (allowed 1..{MAX_ORDER})")
    if axes != 4:
        raise TrajectoryFileError("axes", f"{axes} axes, expected 4 (x, y, z, yaw)")
    expected_len = HEADER_SIZE + 8 * n_seg + 8 * n_seg * axes * (order + 1) + 4
    if len(data) < expected_len:
        raise TrajectoryFileError("truncated", f"{len(data)} bytes, the header announces {expected_len}")
    if len(data) > expected_len:
        raise TrajectoryFileError("size", f"{len(data)} bytes, the header announces {expected_len}")
    (crc,) = struct.unpack_from("<I", data, expected_len - 4)
    actual = zlib.crc32(data[: expected_len - 4]) & 0xFFFFFFFF
    if crc != actual:
        raise TrajectoryFileError("crc", f"CRC-32 mismatch (file says {crc:08x}, content gives {actual:08x})")
    if reserved_a != bytes(3) or reserved_b != 0:
        raise TrajectoryFileError("reserved", f"reserved header bytes 13..15 ({reserved_a.hex()}) and 20..23 "
                                              f"({reserved_b:08x}) must be zero")
    if phase not in PHASES:
        raise TrajectoryFileError("phase", f"unknown phase code {phase}")
    if basis not in BASES:
        raise TrajectoryFileError("basis", f"unknown basis code {basis}")
    if expected_vehicle_id is not None and vehicle_id != expected_vehicle_id:
        raise TrajectoryFileError("vehicle", f"file is for vehicle {vehicle_id}, this is vehicle {expected_vehicle_id}")
    if expected_phase is not None and PHASES[phase] != expected_phase:
        raise TrajectoryFileError("phase", f"file is for the {PHASES[phase]} phase, expected {expected_phase}")
    try:
        mission_name = name.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise TrajectoryFileError("name", "mission name is not UTF-8") from None
    durations = np.frombuffer(data, dtype="<f8", count=n_seg, offset=HEADER_SIZE).astype(float)
    coeffs = np.frombuffer(data, dtype="<f8", count=n_seg * axes * (order + 1),
                           offset=HEADER_SIZE + 8 * n_seg).astype(float).reshape(n_seg, axes, order + 1)
    bad = ~((durations >= MIN_SEGMENT_DURATION_S) & (durations <= MAX_SEGMENT_DURATION_S))  # NaN is bad too
    if bad.any():
        k = int(np.argmax(bad))
        raise TrajectoryFileError("durations", f"segment {k} lasts {durations[k]:.6g} s; segment durations must be "
                                               f"in [{MIN_SEGMENT_DURATION_S:g}, {MAX_SEGMENT_DURATION_S:g}] s")
    if not np.all(np.isfinite(coeffs)) or np.any(np.abs(coeffs) > MAX_ABS_COEFFICIENT):
        raise TrajectoryFileError("coefficients", f"coefficients must be finite and within ±{MAX_ABS_COEFFICIENT:g}")
    offset = np.array([dx, dy, dz, dpsi])
    if not np.all(np.isfinite(offset)) or not np.isfinite(start) or not 0.0 <= start <= 3600.0:
        raise TrajectoryFileError("header", "start offset or formation offset is not finite / out of range")
    poly = PiecewisePolynomial(start, durations, coeffs, BASES[basis])  # type: ignore[arg-type]
    return TrajectoryFile(vehicle_id=vehicle_id, phase=PHASES[phase], mission_name=mission_name,
                          polynomial=poly, formation_offset=offset)
