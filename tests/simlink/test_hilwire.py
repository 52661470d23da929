"""The HIL wire codec is byte-exact with pymavlink and survives garbage."""

from __future__ import annotations

import importlib.util
import math
import struct
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator import mavcrc, mavgen

from ffcommon import hilwire
from ffcommon.measurement import Measurement

# ESC_STATUS (291) is still marked work-in-progress upstream, so pymavlink's
# generated dialects leave it out. The definition below is the one from
# mavlink/mavlink common.xml; the test generates a pymavlink dialect from it.
ESC_STATUS_XML = """<?xml version="1.0"?>
<mavlink>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="291" name="ESC_STATUS">
      <description>ESC information for higher rate streaming.</description>
      <field type="uint8_t" name="index">Index of the first ESC in this message.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp.</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Reported motor RPM from each ESC.</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured from each ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured from each ESC.</field>
    </message>
  </messages>
</mavlink>
"""


@pytest.fixture(scope="module")
def esc_dialect(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("escdialect")
    xml = d / "esc.xml"
    xml.write_text(ESC_STATUS_XML)
    out = d / "escdialect.py"
    assert mavgen.mavgen(mavgen.Opts(str(out), wire_protocol="2.0", validate=False), [str(xml)])
    spec = importlib.util.spec_from_file_location("escdialect", out)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["escdialect"] = mod
    spec.loader.exec_module(mod)
    yield mod
    del sys.modules["escdialect"]


def _measurement(rng: np.random.Generator) -> Measurement:
    q = rng.normal(size=4)
    return Measurement(
        time_s=1.0,
        accel_frd=rng.normal(0.0, 2.0, 3) + np.array([0.0, 0.0, -9.8]),
        gyro_frd=rng.normal(0.0, 0.5, 3),
        position_ned=rng.uniform(-40.0, 40.0, 3),
        velocity_ned=rng.normal(0.0, 3.0, 3),
        quaternion=q / np.linalg.norm(q),
        rotor_speeds_rad_s=rng.uniform(100.0, 825.0, 4),
    )


def _pack(msg, mav) -> bytes:
    """pymavlink's frame; its ``send`` (not ``pack``) advances the sequence number."""
    out = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(out)


def _split(datagram: bytes) -> list[bytes]:
    """Unsigned MAVLink 2 frames of a datagram, by their length bytes."""
    out, pos = [], 0
    while pos < len(datagram):
        end = pos + 12 + datagram[pos + 1]
        out.append(datagram[pos:end])
        pos = end
    return out


def _f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(float)


def test_crc_matches_pymavlink_x25() -> None:
    rng = np.random.default_rng(1)
    for n in (0, 1, 7, 64, 255, 300):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        ref = mavcrc.x25crc(data)
        assert hilwire.x25_crc(data) == ref.crc
        ref.accumulate(bytes([108]))
        assert hilwire.x25_crc(data, 108) == ref.crc


def test_message_layouts_match_pymavlink() -> None:
    pairs = [(hilwire.HEARTBEAT, mavlink2.MAVLink_heartbeat_message),
             (hilwire.HIL_ACTUATOR_CONTROLS, mavlink2.MAVLink_hil_actuator_controls_message),
             (hilwire.HIL_SENSOR, mavlink2.MAVLink_hil_sensor_message),
             (hilwire.HIL_STATE_QUATERNION, mavlink2.MAVLink_hil_state_quaternion_message),
             (hilwire.ODOMETRY, mavlink2.MAVLink_odometry_message)]
    for spec, cls in pairs:
        assert (spec.msg_id, spec.crc_extra, spec.length) == (cls.id, cls.crc_extra, cls.unpacker.size), spec.name


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sensor_datagram_is_byte_exact_with_pymavlink(seed: int, esc_dialect) -> None:
    rng = np.random.default_rng(seed)
    m = _measurement(rng)
    t_us = 123_456_000 + seed
    enc = hilwire.SensorFrameEncoder(system_id=4)
    ours = enc.encode(t_us, m, heartbeat=True, state_quaternion=True, armed=True)

    ref = mavlink2.MAVLink(None, srcSystem=4, srcComponent=hilwire.MAV_COMP_ID_AUTOPILOT1)
    esc = esc_dialect.MAVLink(None, srcSystem=4, srcComponent=hilwire.MAV_COMP_ID_AUTOPILOT1)
    acc, gyro, pos, vel, q = (m.accel_frd.tolist(), m.gyro_frd.tolist(), m.position_ned.tolist(),
                              m.velocity_ned.tolist(), m.quaternion.tolist())
    parts = [_pack(ref.heartbeat_encode(2, 0, 32 | 128, 0, 4, 3), ref)]
    # HIL_STATE_QUATERNION from the same flat-earth conversion the encoder documents
    o = hilwire.GeodeticOrigin()
    dlat = 180.0 / (math.pi * 6378137.0)
    lat = int(round((o.latitude_deg + pos[0] * dlat) * 1e7))
    lon = int(round((o.longitude_deg + pos[1] * dlat / math.cos(math.radians(o.latitude_deg))) * 1e7))
    alt = int(round((o.altitude_m - pos[2]) * 1000.0))
    sp = int(round(100.0 * math.sqrt(sum(v * v for v in vel))))
    mg = 1000.0 / 9.80665
    vel_cm = [int(round(100 * v)) for v in vel]
    parts.append(_pack(ref.hil_state_quaternion_encode(t_us, q, *gyro, lat, lon, alt, *vel_cm, sp, sp,
                                                       *[int(round(a * mg)) for a in acc]), ref))
    esc.seq = ref.seq
    rpm = [int(round(w * 60.0 / (2.0 * math.pi))) for w in m.rotor_speeds_rad_s]
    parts.append(_pack(esc.esc_status_encode(0, t_us, rpm, [0.0] * 4, [0.0] * 4), esc))
    ref.seq = esc.seq
    cov = [math.nan] + [0.0] * 20
    parts.append(_pack(ref.odometry_encode(t_us, 1, 1, *pos, q, *vel, *gyro, cov, cov, 0, 6, 100), ref))
    parts.append(_pack(ref.hil_sensor_encode(t_us, *acc, *gyro, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0), ref))
    assert _split(ours) == parts


def test_sensor_datagram_decodes_with_pymavlink_and_our_decoder() -> None:
    rng = np.random.default_rng(5)
    m = _measurement(rng)
    data = hilwire.SensorFrameEncoder(system_id=2).encode(4_000, m)
    parser = mavlink2.MAVLink(None)
    msgs = [x for x in parser.parse_buffer(data) if x.get_type() != "UNKNOWN_291"]
    assert [x.get_type() for x in msgs] == ["ODOMETRY", "HIL_SENSOR"]
    odo, sen = msgs
    assert odo.get_srcSystem() == 2 and odo.frame_id == 1 and odo.estimator_type == 6
    np.testing.assert_allclose([odo.x, odo.y, odo.z], _f32(m.position_ned))
    np.testing.assert_allclose([sen.xacc, sen.yacc, sen.zacc], _f32(m.accel_frd))
    assert sen.time_usec == 4_000

    got = hilwire.SensorFrameDecoder().decode(data)
    assert got is not None and got.time_s == pytest.approx(0.004)
    np.testing.assert_array_equal(got.position_ned, _f32(m.position_ned))
    np.testing.assert_array_equal(got.velocity_ned, _f32(m.velocity_ned))
    np.testing.assert_array_equal(got.quaternion, _f32(m.quaternion))
    np.testing.assert_array_equal(got.accel_frd, _f32(m.accel_frd))
    np.testing.assert_array_equal(got.gyro_frd, _f32(m.gyro_frd))
    # ESC_STATUS carries whole rpm: 1 rpm = 0.105 rad/s
    np.testing.assert_allclose(got.rotor_speeds_rad_s, m.rotor_speeds_rad_s, atol=0.06)


def test_actuator_frame_is_byte_exact_and_decodes_from_pymavlink() -> None:
    u = [0.1, 0.55, 0.999, 0.0]
    ours = hilwire.ActuatorEncoder(system_id=3).encode(8_000, u, armed=True)
    ref = mavlink2.MAVLink(None, srcSystem=3, srcComponent=191)
    theirs = _pack(ref.hil_actuator_controls_encode(8_000, u + [0.0] * 12, 128, 1), ref)
    assert ours == theirs
    # a frame built by pymavlink with other ids and without lockstep
    ref2 = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)
    other = _pack(ref2.hil_actuator_controls_encode(12_000, [0.25] * 16, 0, 0), ref2)
    cmds, frames = hilwire.ActuatorDecoder().decode(other)
    assert frames == 1
    (c,) = cmds
    assert (c.time_us, c.armed, c.lockstep, c.system_id) == (12_000, False, False, 9)
    assert c.controls == (0.25, 0.25, 0.25, 0.25)


def test_trailing_zeros_are_cut_and_restored() -> None:
    # all-zero controls: the payload shrinks to time and flags; the decoder pads it back
    frame = hilwire.ActuatorEncoder(system_id=1).encode(0, [0.0] * 4, armed=False, lockstep=True)
    assert frame[1] == 9  # time_usec (8 bytes, zero) + flags (first byte 1)
    (c,), _ = hilwire.ActuatorDecoder().decode(frame)
    assert c.controls == (0.0, 0.0, 0.0, 0.0) and c.lockstep and not c.armed
    msgs = mavlink2.MAVLink(None).parse_buffer(frame)
    assert msgs[0].get_type() == "HIL_ACTUATOR_CONTROLS" and msgs[0].flags == 1


def test_sequence_numbers_wrap() -> None:
    enc = hilwire.ActuatorEncoder(system_id=1)
    seqs = [enc.encode(i, [0.5] * 4, True)[4] for i in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[255] == 255 and seqs[256] == 0


def test_signed_frames_are_accepted_and_unknown_flags_rejected() -> None:
    frame = bytearray(hilwire.ActuatorEncoder(system_id=1).encode(4_000, [0.5] * 4, True))
    signed = bytearray(frame)
    signed[2] = hilwire.MAVLINK_IFLAG_SIGNED
    # the checksum covers the flags: recompute it, then append a 13-byte signature
    body = bytes(signed[1:-2])
    signed[-2:] = hilwire.x25_crc(body, 47).to_bytes(2, "little")
    signed += bytes(13)
    cmds, _ = hilwire.ActuatorDecoder().decode(bytes(signed))
    assert len(cmds) == 1
    weird = bytearray(frame)
    weird[2] = 0x02
    weird[-2:] = hilwire.x25_crc(bytes(weird[1:-2]), 47).to_bytes(2, "little")
    dec = hilwire.ActuatorDecoder()
    assert dec.decode(bytes(weird)) == ([], 0)
    assert dec.stats.garbage_datagrams == 1


def test_garbage_is_counted_never_raised() -> None:
    rng = np.random.default_rng(11)
    good = hilwire.ActuatorEncoder(system_id=1).encode(4_000, [0.5] * 4, True)
    dec = hilwire.ActuatorDecoder()
    n_random = 500
    for _ in range(n_random):
        blob = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        assert dec.decode(blob)[0] == []
    for cut in range(len(good)):
        assert dec.decode(good[:cut])[0] == []
    flipped = 0
    for bit in range(8, 8 * len(good)):  # every bit after the start byte
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        cmds, _ = dec.decode(bytes(bad))
        flipped += 1
        # a flipped length/flag/id byte may turn the frame into "not a frame"; never into a command
        assert cmds == []
    s = dec.stats
    assert s.datagrams == n_random + len(good) + flipped
    assert s.frames == 0 and s.bad_crc > 0 and s.garbage_datagrams == s.datagrams
    # a good frame buried in junk is still found
    cmds, _ = dec.decode(b"\xfd\x00junk" + good + b"\xfdtail")
    assert len(cmds) == 1 and dec.stats.frames == 1


def test_decoder_keeps_last_pose_when_a_datagram_has_only_hil_sensor() -> None:
    rng = np.random.default_rng(3)
    m = _measurement(rng)
    enc = hilwire.SensorFrameEncoder(system_id=1)
    dec = hilwire.SensorFrameDecoder()
    full = enc.encode(4_000, m)
    dec.decode(full)
    # only the HIL_SENSOR frame (the last one) of the next datagram
    nxt = enc.encode(8_000, m)
    last = _split(nxt)[-1]
    assert last[7] == 107
    got = dec.decode(last)
    assert got is not None and got.time_s == pytest.approx(0.008)
    np.testing.assert_array_equal(got.position_ned, _f32(m.position_ned))
    assert dec.decode(b"") is None


def test_state_quaternion_alone_equals_the_one_in_the_datagram() -> None:
    m = _measurement(np.random.default_rng(8))
    a = hilwire.SensorFrameEncoder(system_id=2).encode(4_000, m, state_quaternion=True)
    b = hilwire.SensorFrameEncoder(system_id=2).state_quaternion(4_000, m)
    assert _split(a)[0] == b


def test_wrong_number_of_controls_is_rejected() -> None:
    with pytest.raises(hilwire.HilWireError, match="4 rotor commands"):
        hilwire.ActuatorEncoder(system_id=1).encode(0, [0.5] * 3, True)


# --------------------------------------------------------------------------
# the compiled batch encoder and decoder of simlink.hilpack
# --------------------------------------------------------------------------
def _rows(rng: np.random.Generator, n: int) -> np.ndarray:
    r = rng.normal(size=(n, 20))
    r[:, 6:9] *= 40.0
    r[:, 9:12] *= 3.0
    r[:, 12:16] /= np.linalg.norm(r[:, 12:16], axis=1, keepdims=True)
    r[:, 16:20] = rng.uniform(100.0, 825.0, (n, 4))
    return r


def _as_measurement(r: np.ndarray) -> Measurement:
    return Measurement(0.0, r[0:3], r[3:6], r[6:9], r[9:12], r[12:16], r[16:20])


def test_batch_encoder_is_byte_identical_to_the_struct_encoder() -> None:
    from simlink.hilpack import SensorBatchEncoder

    rng = np.random.default_rng(21)
    ids = (1, 2, 7, 250)
    batch = SensorBatchEncoder(ids)
    refs = [hilwire.SensorFrameEncoder(v) for v in ids]
    for k in range(400):  # enough periods to wrap the sequence numbers
        rows = _rows(rng, len(ids))
        rows[0, 9:12] = [400.0, -400.0, 0.0]  # saturates HIL_STATE_QUATERNION's int16 cm/s
        armed = rng.random(len(ids)) > 0.5
        hb, sq = k % 7 == 0, k % 3 == 0
        got = batch.encode(4000 * k, rows, armed, heartbeat=hb, state_quaternion=sq)
        for i, ref in enumerate(refs):
            assert bytes(got[i]) == ref.encode(4000 * k, _as_measurement(rows[i]), heartbeat=hb,
                                               state_quaternion=sq, armed=bool(armed[i])), (k, i)


def test_compiled_decoder_matches_the_struct_decoder_and_drops_garbage() -> None:
    from simlink.hilpack import SensorDatagramDecoder

    rng = np.random.default_rng(22)
    enc = hilwire.SensorFrameEncoder(3)
    ref = hilwire.SensorFrameDecoder()
    dec = SensorDatagramDecoder()
    for k in range(100):
        data = enc.encode(4000 * k, _as_measurement(_rows(rng, 1)[0]), heartbeat=k % 5 == 0,
                          state_quaternion=k % 2 == 0)
        t, acc, gyro, od, rpm = ref.decode_raw(data)
        got = dec.decode(data)
        assert got is not None
        assert list(got) == [t, *acc, *gyro, *od[1:4], *od[8:11], *od[4:8], *rpm]
    assert dec.dropped_bytes == 0
    good = data
    sensor_start = len(good) - len(_split(good)[-1])  # HIL_SENSOR is the last frame
    for cut in range(sensor_start + 1, len(good)):
        assert dec.decode(good[:cut]) is None
    for bit in range(8 * sensor_start + 8, 8 * len(good)):  # every bit of HIL_SENSOR after its start byte
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert dec.decode(bytes(bad)) is None
    for _ in range(300):
        assert dec.decode(rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()) is None
    assert dec.dropped_bytes > 0


def test_compiled_actuator_decoder_matches_the_struct_decoder_frame_for_frame() -> None:
    from simlink.hilpack import ActuatorDatagramDecoder

    rng = np.random.default_rng(23)
    enc = hilwire.ActuatorEncoder(system_id=4)
    good = [enc.encode(4000 * k, rng.uniform(0.0, 1.0, 4), armed=bool(k % 2), lockstep=bool(k % 3))
            for k in range(50)]
    compiled, reference = ActuatorDatagramDecoder(), hilwire.ActuatorDecoder()
    for k in range(2000):
        g = good[k % 50]
        kind = k % 5
        if kind == 0:
            data = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        elif kind == 1:
            data = g[: int(rng.integers(0, len(g)))]
        elif kind == 2:
            b = bytearray(g)
            bit = int(rng.integers(0, 8 * len(b)))
            b[bit // 8] ^= 1 << (bit % 8)
            data = bytes(b)
        elif kind == 3:
            data = g + b"xx" + good[(k + 1) % 50]
        else:
            data = hilwire.SensorFrameEncoder(1).encode(0, _measurement(rng), heartbeat=True)
        n, valid = compiled.decode(data)
        cmds, valid_ref = reference.decode(data)
        assert (n, valid) == (len(cmds), valid_ref)
        for row, c in zip(compiled.commands[:n].tolist(), cmds):
            assert (int(row[0]), tuple(row[1:5]), row[5] > 0, row[6] > 0, int(row[7])) == tuple(c)
    assert compiled.stats() == reference.stats
    assert reference.stats.bad_crc > 0 and reference.stats.garbage_datagrams > 0


# --------------------------------------------------------------------------
# the agent's compiled paths (ffcommon.hilkernels) against the struct codec
# --------------------------------------------------------------------------
class _StructSensorDecoder:
    """The agent's decoder written with parse_frames and struct: the reference of the compiled one."""

    def __init__(self) -> None:
        self.stats = hilwire.WireStats()
        self.heartbeats = 0
        self._odometry: tuple = (0.0,) * 14
        self._rpm: tuple = (0, 0, 0, 0)

    def decode_raw(self, data: bytes) -> tuple | None:
        sample = None
        for fr in hilwire.parse_frames(data, self.stats):
            if fr.msg_id == 107:
                v = hilwire.HIL_SENSOR.layout.unpack(fr.payload)
                sample = (v[0], v[1:4], v[4:7])
            elif fr.msg_id == 331:
                self._odometry = hilwire.ODOMETRY.layout.unpack_from(fr.payload)[:14]
            elif fr.msg_id == 291:
                self._rpm = hilwire.ESC_STATUS.layout.unpack_from(fr.payload)[1:5]
            elif fr.msg_id == 0:
                self.heartbeats += 1
        return None if sample is None else (sample[0], sample[1], sample[2], self._odometry, self._rpm)

    def decode(self, data: bytes) -> Measurement | None:
        raw = self.decode_raw(data)
        if raw is None:
            return None
        time_us, acc, gyro, od, rpm = raw
        return Measurement(time_us * 1e-6, np.array(acc), np.array(gyro), np.array(od[1:4]), np.array(od[8:11]),
                           np.array(od[4:8]), np.array(rpm, dtype=float) / (60.0 / (2.0 * math.pi)))


def _frame_bytes(msg_id: int, payload: bytes, crc_extra: int, iflags: int = 0) -> bytes:
    body = bytes([len(payload), iflags, 0, 9, 3, 1, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16]) + payload
    return b"\xfd" + body + hilwire.x25_crc(body, crc_extra).to_bytes(2, "little")


def _fuzz_datagrams(rng: np.random.Generator, n: int) -> list[bytes]:
    enc = hilwire.SensorFrameEncoder(3)
    act = hilwire.ActuatorEncoder(3)
    out: list[bytes] = []
    prev = b""
    for k in range(n):
        t = int(rng.integers(0, 2**63)) if k % 13 == 0 else 4000 * k
        g = enc.encode(t, _measurement(rng), heartbeat=k % 5 == 0, state_quaternion=k % 3 == 0, armed=bool(k % 2))
        kind = k % 9
        if kind == 0:
            d = g
        elif kind == 1:
            d = g[: int(rng.integers(0, len(g)))]
        elif kind == 2:
            b = bytearray(g)
            for _ in range(int(rng.integers(1, 4))):
                bit = int(rng.integers(0, 8 * len(b)))
                b[bit // 8] ^= 1 << (bit % 8)
            d = bytes(b)
        elif kind == 3:
            d = rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
        elif kind == 4:
            d = prev + b"\xfd\x01junk" + g
        elif kind == 5:
            d = _split(g)[-1]  # HIL_SENSOR alone
        elif kind == 6:
            d = act.encode(t, rng.uniform(0, 1, 4), True) + g + _frame_bytes(77, b"\x01\x02", 0)
        elif kind == 7:  # signed frames, each with a 13-byte signature
            parts = []
            for f in _split(g):
                spec = hilwire.SPECS[f[7] | (f[8] << 8) | (f[9] << 16)]
                parts.append(_frame_bytes(spec.msg_id, f[10:-2], spec.crc_extra, hilwire.MAVLINK_IFLAG_SIGNED)
                             + rng.integers(0, 256, 13, dtype=np.uint8).tobytes())
            d = b"".join(parts)
        else:  # payloads longer and shorter than the message
            d = (_frame_bytes(291, rng.integers(0, 256, 250, dtype=np.uint8).tobytes(), 10)
                 + _frame_bytes(331, b"\x07", 91)
                 + _frame_bytes(107, rng.integers(0, 256, 70, dtype=np.uint8).tobytes(), 108))
        out.append(d)
        prev = g
    return out


_MEASUREMENT_FIELDS = ("accel_frd", "gyro_frd", "position_ned", "velocity_ned", "quaternion", "rotor_speeds_rad_s")


def test_compiled_sensor_decoder_is_the_struct_decoder_bit_for_bit() -> None:
    rng = np.random.default_rng(31)
    data = _fuzz_datagrams(rng, 1800)
    dec, ref = hilwire.SensorFrameDecoder(), _StructSensorDecoder()
    raw, raw_ref = hilwire.SensorFrameDecoder(), _StructSensorDecoder()
    kept: list[tuple[Measurement, Measurement]] = []
    for d in data:
        got, want = dec.decode(d), ref.decode(d)
        assert (got is None) == (want is None)
        if got is not None:
            assert type(got.time_s) is float and got.time_s == want.time_s
            for f in _MEASUREMENT_FIELDS:
                a, b = getattr(got, f), getattr(want, f)
                assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), f
            kept.append((got, want))
        r, r_ref = raw.decode_raw(d), raw_ref.decode_raw(d)
        assert repr(r) == repr(r_ref)  # repr: NaN payloads and int/float types too
        assert dec.stats == ref.stats and dec.heartbeats == ref.heartbeats
    assert raw.stats == raw_ref.stats
    s = ref.stats
    assert s.bad_crc > 0 and s.unknown > 0 and s.garbage_datagrams > 0 and ref.heartbeats > 0
    # every measurement owns its values: later datagrams did not overwrite earlier ones
    for got, want in kept:
        for f in _MEASUREMENT_FIELDS:
            assert getattr(got, f).tobytes() == getattr(want, f).tobytes()


def test_compiled_sensor_decoder_before_any_odometry() -> None:
    m = _measurement(np.random.default_rng(4))
    sensor_only = _split(hilwire.SensorFrameEncoder(1).encode(8_000, m))[-1]
    got = hilwire.SensorFrameDecoder().decode_raw(sensor_only)
    assert got == _StructSensorDecoder().decode_raw(sensor_only)
    assert got[3] == (0.0,) * 14 and type(got[3][0]) is float and got[4] == (0, 0, 0, 0)
    meas = hilwire.SensorFrameDecoder().decode(bytearray(sensor_only))  # any bytes-like datagram
    assert meas is not None and not meas.quaternion.any() and not meas.rotor_speeds_rad_s.any()


def test_message_layouts_of_the_kernels_are_the_specs() -> None:
    from ffcommon.hilkernels import message_layout

    for msg_id in [*range(400), 2**16 + 107, 2**24 - 1]:
        spec = hilwire.SPECS.get(msg_id)
        assert message_layout(msg_id) == ((spec.length, spec.crc_extra) if spec else (-1, -1)), msg_id


def test_compiled_actuator_encoder_is_the_struct_encoder() -> None:
    rng = np.random.default_rng(32)
    fast = hilwire.ActuatorEncoder(system_id=6)
    ref = hilwire.FrameEncoder(6, hilwire.MAV_COMP_ID_ONBOARD_COMPUTER)
    inputs = [rng.uniform(0.0, 1.0, 4), [0.0] * 4, (0, 1, 0, 0), np.array([np.nan, np.inf, -0.0, 1e-40]),
              rng.uniform(-1e3, 1e3, 4).astype(np.float32), rng.uniform(0.0, 1.0, 8)[::2], [np.float32(0.3)] * 4]
    for k in range(600):
        u = inputs[k % len(inputs)]
        t = int(rng.integers(0, 2**63)) if k % 5 == 0 else 4000 * k
        if k % 17 == 0:
            t = 2**63 + k  # beyond int64: the struct path
        armed, lockstep = bool(k % 2), bool(k % 3)
        want = ref.frame(hilwire.HIL_ACTUATOR_CONTROLS, t, int(lockstep), *[float(c) for c in u], *[0.0] * 12,
                         128 if armed else 0)
        assert fast.encode(t, u, armed, lockstep) == want, k
    for bad, err in (((-1, [0.5] * 4), struct.error), ((1.5, [0.5] * 4), struct.error),
                     ((0, [1e40, 0.0, 0.0, 0.0]), OverflowError)):
        with pytest.raises(err):
            fast.encode(*bad, True)
    # failed frames use no sequence number
    assert fast.encode(0, [0.5] * 4, True)[4] == ref.frame(hilwire.HEARTBEAT, 0, 0, 0, 0, 0, 0)[4]
