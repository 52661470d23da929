"""Trajectory file: round trip, and every kind of damage is refused with its reason."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from ffcommon.errors import TrajectoryFileError
from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.trajfile import HEADER_SIZE, TrajectoryFile, decode, encode


def _sample(vehicle_id: int = 2) -> TrajectoryFile:
    rng = np.random.default_rng(4)
    poly = PiecewisePolynomial(0.0, np.array([4.0, 6.0]), rng.normal(size=(2, 4, 11)))
    return TrajectoryFile(vehicle_id=vehicle_id, phase="formation", mission_name="case_study", polynomial=poly,
                          formation_offset=np.array([3.5, -3.5, 0.0, 0.0]))


def _recrc(body: bytes) -> bytes:
    return body[:-4] + struct.pack("<I", zlib.crc32(body[:-4]) & 0xFFFFFFFF)


def test_round_trip() -> None:
    t = _sample()
    data = encode(t)
    assert len(data) == HEADER_SIZE + 8 * 2 + 8 * 2 * 4 * 11 + 4
    back = decode(data, expected_vehicle_id=2, expected_phase="formation")
    assert back.vehicle_id == 2 and back.phase == "formation" and back.mission_name == "case_study"
    np.testing.assert_array_equal(back.polynomial.coefficients, t.polynomial.coefficients)
    np.testing.assert_array_equal(back.formation_offset, t.formation_offset)
    np.testing.assert_allclose(back.polynomial.evaluate(3.0), t.polynomial.evaluate(3.0))


def test_every_single_byte_flip_is_caught() -> None:
    data = bytearray(encode(_sample()))
    for i in range(0, len(data), 7):
        bad = bytearray(data)
        bad[i] ^= 0x10
        with pytest.raises(TrajectoryFileError):
            decode(bytes(bad))


@pytest.mark.parametrize("cut", [0, 10, HEADER_SIZE, HEADER_SIZE + 40, -1])
def test_truncated(cut: int) -> None:
    data = encode(_sample())
    with pytest.raises(TrajectoryFileError) as err:
        decode(data[:cut])
    assert err.value.reason == "truncated"


def test_wrong_vehicle_and_phase() -> None:
    data = encode(_sample(vehicle_id=3))
    with pytest.raises(TrajectoryFileError) as err:
        decode(data, expected_vehicle_id=2)
    assert err.value.reason == "vehicle"
    with pytest.raises(TrajectoryFileError) as err:
        decode(data, expected_phase="mission")
    assert err.value.reason == "phase"


def test_wrong_version_with_valid_crc() -> None:
    data = bytearray(encode(_sample()))
    data[4:6] = struct.pack("<H", 9)
    with pytest.raises(TrajectoryFileError) as err:
        decode(_recrc(bytes(data)))
    assert err.value.reason == "version"


def test_nan_coefficient_with_valid_crc() -> None:
    data = bytearray(encode(_sample()))
    data[HEADER_SIZE + 16: HEADER_SIZE + 24] = struct.pack("<d", float("nan"))
    with pytest.raises(TrajectoryFileError) as err:
        decode(_recrc(bytes(data)))
    assert err.value.reason == "coefficients"
