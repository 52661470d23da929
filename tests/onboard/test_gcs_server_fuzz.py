"""Fuzz the agent's GCS port: random and mutated MAVLink frames while a legitimate GCS keeps working.

Duration per case: ``FF_FUZZ_SECONDS`` (default 10 s; the issue's figure is 30 s). Ports: 23600–23699.
"""

from __future__ import annotations

import os
import random
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ffcommon import mavftp
from ffcommon.mission import load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from tests.gcslink_support import ServerProcess, make_mission

FUZZ_SECONDS = float(os.environ.get("FF_FUZZ_SECONDS", "10"))
MAX_ROUND_TRIP_S = 1.0
"""Bound on a legitimate request's round trip during the fuzz (generous: the CI machine is shared)."""


def _valid_frames(rng: random.Random, key: bytes | None) -> list[bytes]:
    """Well-formed frames of the message types the server handles, with random contents."""
    mav = mavlink.MAVLink(None, srcSystem=rng.choice([255, 1, 2, 0, 77]), srcComponent=rng.choice([190, 1, 0]))
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = rng.randrange(1 << 47)

    def f() -> float:
        return rng.choice([0.0, 1.0, -1.0, 21196.0, 1e30, float("nan"), float("inf"), rng.uniform(-1e6, 1e6)])

    def i32() -> int:
        return rng.randrange(-(1 << 31), 1 << 31)

    target = rng.choice([0, 1, 2])
    cmd = rng.choice([400, 22, 21, 17, 193, 176, 511, 512, 520, 31010, 31011, 31012, rng.randrange(65536)])
    ftp = mavftp.FtpMessage(rng.randrange(65536), rng.randrange(6), rng.choice(list(range(16)) + [128, 129, 200]),
                            rng.randrange(256), rng.randrange(256), rng.randrange(2), rng.randrange(1 << 32),
                            bytes(rng.randrange(256) for _ in range(rng.randrange(mavftp.MAX_DATA + 1))))
    names = [b"SYSID_THISMAV", b"FS_GCS_ACTION", b"MIS_TAKEOFF_ALT", b"NOPE", bytes(rng.randrange(1, 128) for _ in range(16))]
    msgs = [
        mav.command_long_encode(target, rng.choice([0, 1]), cmd, rng.randrange(256), f(), f(), f(), f(), f(), f(), f()),
        mav.command_int_encode(target, rng.choice([0, 1]), rng.randrange(20), cmd, 0, 0, f(), f(), f(), f(),
                               i32(), i32(), f()),
        mav.param_set_encode(target, 1, rng.choice(names), f(), rng.choice([6, 9, 0, 255])),
        mav.param_request_read_encode(target, 1, rng.choice(names), rng.randrange(-1, 40)),
        mav.param_request_list_encode(target, 1),
        mav.file_transfer_protocol_encode(0, target, 1, list(ftp.encode())),
        mav.timesync_encode(rng.randrange(2), rng.randrange(1 << 63)),
        mav.heartbeat_encode(rng.randrange(40), rng.randrange(20), rng.randrange(256), rng.randrange(1 << 32), 4, 3),
        mav.statustext_encode(4, b"fuzz", 0, 0),
    ]
    return [bytes(m.pack(mav)) for m in rng.sample(msgs, 3)]


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    kind = rng.randrange(6)
    if kind == 0:
        for _ in range(rng.randrange(1, 4)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == 1:
        b = b[:rng.randrange(len(b))]
    elif kind == 2:
        b[1] = rng.randrange(256)  # lie about the payload length
    elif kind == 3:
        b[2] = rng.randrange(256)  # unknown incompat flags (or the signed flag on an unsigned frame)
    elif kind == 4:
        b[7:10] = bytes(rng.randrange(256) for _ in range(3))  # unknown message id
    else:
        b = bytearray(rng.randrange(256) for _ in range(rng.randrange(3))) + b
    return bytes(b)


def _datagram(rng: random.Random, key: bytes | None) -> bytes:
    roll = rng.random()
    if roll < 0.2:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 600)))
    frames = _valid_frames(rng, key)
    if roll < 0.5:
        return frames[0]  # well formed: exercises the handlers (unsigned link) or the verifier (signed)
    if roll < 0.8:
        return _mutate(rng, frames[0])
    return b"".join(_mutate(rng, fr) if rng.random() < 0.5 else fr for fr in frames)


@pytest.mark.slow
@pytest.mark.parametrize("signed, base_port", [(False, 23600), (True, 23610)])
def test_fuzzed_gcs_port_never_crashes_or_stalls(tmp_path: Path, signed: bool, base_port: int) -> None:
    mission_path = make_mission(tmp_path, base_port, signing=signed)
    key = gcs_signing_key(load_mission(mission_path), 1)
    rng = random.Random(base_port)
    wrong_key = bytes(rng.randrange(256) for _ in range(32))
    port = base_port + 1
    fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    round_trips: list[float] = []
    with ServerProcess(mission_path, 1, tmp_path / "stg") as server, \
            VehicleLink(1, "127.0.0.1", port, key=key, request_timeout_s=0.5, retries=3) as gcs:
        gcs.wait_heartbeat(10.0)
        deadline = time.monotonic() + FUZZ_SECONDS
        while time.monotonic() < deadline:
            for _ in range(40):
                fuzzer.sendto(_datagram(rng, wrong_key if signed else None), ("127.0.0.1", port))
                sent += 1
            t0 = time.monotonic()
            assert gcs.get_param("SYSID_THISMAV") == 1.0  # the server keeps answering
            round_trips.append(time.monotonic() - t0)
            gcs.pump(0.01)
            assert server.alive()
        gcs.sync_time(samples=2)
        assert server.alive()
        internal = [t for (_, _, t) in gcs.statustexts if "internal error" in t]
        assert not internal, internal[:5]  # every input is handled on purpose, none by the safety net
    fuzzer.close()
    assert sent > 1000
    assert max(round_trips) < MAX_ROUND_TRIP_S, f"slowest round trip {max(round_trips):.3f} s"
    print(f"fuzz signed={signed}: {sent} datagrams in {FUZZ_SECONDS:g} s, {len(round_trips)} legit round trips, "
          f"max {max(round_trips) * 1e3:.1f} ms, median {sorted(round_trips)[len(round_trips) // 2] * 1e3:.1f} ms")
