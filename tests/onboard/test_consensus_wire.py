"""The consensus payloads: layout, round trip, and every rejection reason."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from ffcommon.reference import ReferenceSample
from onboard.consensus_wire import (FLAG_CONVERGED, HEADER, HEALTH_SIZE, SAMPLE_SIZE, WIRE_VERSION, DropCounts,
                                    Kind, decode_health, decode_sample, encode_health, encode_sample)
from onboard.errors import WireError


def _sample(t: float = 10.0) -> ReferenceSample:
    return ReferenceSample.from_vector(t, np.arange(18, dtype=float) * 0.5 - 3.0)


def test_sizes_and_header_layout():
    assert HEADER.size == 28 and SAMPLE_SIZE == 172 and HEALTH_SIZE == 52
    raw = encode_sample(Kind.EST, 4, 77, _sample(), 123456789, FLAG_CONVERGED)
    assert len(raw) == SAMPLE_SIZE
    assert raw[0] == WIRE_VERSION and raw[1] == 2
    assert struct.unpack_from("<H", raw, 2)[0] == 4
    assert struct.unpack_from("<I", raw, 4)[0] == 77
    assert struct.unpack_from("<d", raw, 8)[0] == 10.0
    assert struct.unpack_from("<d", raw, 28)[0] == -3.0  # x position first
    assert struct.unpack_from("<d", raw, 28 + 8 * 17)[0] == 17 * 0.5 - 3.0  # ψ̈ last


def test_round_trip():
    s = _sample()
    msg = decode_sample(encode_sample(Kind.REF, 1, 5, s, 42, 2), expected_sender=1, now_s=10.001, max_age_s=0.1)
    assert msg.kind is Kind.REF and msg.sender == 1 and msg.sequence == 5 and msg.sent_unix_ns == 42
    assert not msg.converged
    np.testing.assert_array_equal(msg.sample.to_vector(), s.to_vector())
    assert msg.sample.time_s == 10.0
    h = decode_health(encode_health(3, 9, 10.0, 7, True, 0.25, 0.004, 2), 3, 10.0, 0.1)
    assert h.converged and h.disagreement_m == 0.25 and h.live_neighbours == 2 and h.newest_age_s == 0.004


@pytest.mark.parametrize("mutate, reason", [
    (lambda b: b[:-1], "size"),
    (lambda b: b + b"\0", "size"),
    (lambda b: bytes([9]) + b[1:], "version"),
    (lambda b: b[:1] + bytes([3]) + b[2:], "kind"),
    (lambda b: b[:2] + struct.pack("<H", 5) + b[4:], "sender"),
    (lambda b: b[:28] + struct.pack("<d", float("nan")) + b[36:], "nan"),
    (lambda b: b[:100] + struct.pack("<d", float("inf")) + b[108:], "nan"),
    (lambda b: b[:8] + struct.pack("<d", float("nan")) + b[16:], "nan"),
    (lambda b: b[:28] + struct.pack("<2d", float("inf"), float("-inf")) + b[44:], "nan"),
    (lambda b: b[:28] + struct.pack("<d", 1.0e6) + b[36:], "range"),  # a position 1000 km away
    (lambda b: b[:100] + struct.pack("<d", -2.0e4) + b[108:], "range"),
    (lambda b: b[:8] + struct.pack("<d", 9.5) + b[16:], "stale"),
    (lambda b: b[:8] + struct.pack("<d", 10.5) + b[16:], "future"),
])
def test_rejections(mutate, reason):
    good = encode_sample(Kind.EST, 4, 1, _sample(10.0), 0)
    decode_sample(good, 4, 10.0, 0.1)
    with pytest.raises(WireError) as info:
        decode_sample(mutate(good), 4, 10.0, 0.1)
    assert info.value.reason == reason


def test_huge_finite_values_are_out_of_range_not_taken_for_infinities():
    values = np.full(18, 1e308)
    values[1::2] = -1e308
    raw = encode_sample(Kind.EST, 4, 1, ReferenceSample.from_vector(10.0, values), 0)
    with pytest.raises(WireError) as info:
        decode_sample(raw, 4, 10.0, 0.1)
    assert info.value.reason == "range"
    values = np.full(18, 9.9e3)
    values[1::2] = -9.9e3
    got = decode_sample(encode_sample(Kind.EST, 4, 1, ReferenceSample.from_vector(10.0, values), 0), 4, 10.0, 0.1)
    np.testing.assert_array_equal(got.sample.to_vector(), values)
    assert got.sample.position.shape == (5, 3) and got.sample.yaw.shape == (3,)


def test_kind_filter_and_health_checks():
    est = encode_sample(Kind.EST, 2, 1, _sample(), 0)
    with pytest.raises(WireError, match="kind"):
        decode_sample(est, 2, 10.0, 0.1, kind=Kind.REF)
    with pytest.raises(WireError) as info:
        decode_health(est, 2, 10.0, 0.1)
    assert info.value.reason == "size"
    with pytest.raises(ValueError):
        encode_sample(Kind.HEALTH, 2, 1, _sample(), 0)


def test_drop_counts():
    counts = DropCounts()
    for r in ("stale", "stale", "nan"):
        counts.add(r)
    assert counts.by_reason == {"stale": 2, "nan": 1} and counts.total == 3
