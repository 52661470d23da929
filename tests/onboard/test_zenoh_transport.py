"""The transport over a real mTLS zenoh link: valid samples delivered, bad ones dropped and counted
(ports 21700–21799)."""

from __future__ import annotations

import dataclasses
import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from ffcommon.credentials import generate_zenoh_credentials, load_agent_credentials
from ffcommon.mission import load_mission
from ffcommon.reference import ReferenceSample
from onboard.consensus_wire import Kind, encode_sample
from onboard.zenoh_security import agent_keys, session_config
from onboard.zenoh_transport import ConsensusTransport

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bad_payloads_are_dropped_and_counted(tmp_path):
    mission = load_mission(ROOT / "missions" / "case_study.toml")
    team = dataclasses.replace(mission.team, members=tuple(dataclasses.replace(m, zenoh_port=21700 + m.id)
                                                           for m in mission.team.members))
    generate_zenoh_credentials(tmp_path, mission.team.ids)
    now = {"t": 10.0}
    receiver = ConsensusTransport(mission.name, team, mission.graph, 2, load_agent_credentials(tmp_path, 2),
                                  lambda: now["t"], 0.1)
    leader = ConsensusTransport(mission.name, team, mission.graph, 1, load_agent_credentials(tmp_path, 1),
                                lambda: now["t"], 0.1)
    with receiver, leader:
        assert receiver.wait_connected(1, 10.0) and leader.wait_connected(1, 10.0)
        time.sleep(0.3)
        raw = zenoh.Session.put  # the same session, bypassing the encoder: what a buggy leader could send
        key = agent_keys(mission.name, 1).ref
        ses = leader._session
        moving = ReferenceSample(10.0, np.array([[1, 2, 3], [1, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], float),
                                 np.zeros(3))
        good = encode_sample(Kind.REF, 1, 7, moving, time.time_ns())
        bad = {
            "size": good[:-8],
            "sender": good[:2] + struct.pack("<H", 3) + good[4:],
            "nan": good[:36] + struct.pack("<d", float("nan")) + good[44:],
            "stale": good[:8] + struct.pack("<d", 9.5) + good[16:],
            "kind": good[:1] + bytes([2]) + good[2:],
            "version": bytes([2]) + good[1:],
        }
        for payload in bad.values():
            raw(ses, key, payload)
        leader.publish(7, moving, True)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and (receiver.stats.drops.total < len(bad) or not receiver.latest()):
            time.sleep(0.02)
        assert receiver.stats.drops.by_reason == {r: 1 for r in bad}
        assert receiver.stats.received == {1: 1, 4: 0}
        got = receiver.latest()[1]
        np.testing.assert_array_equal(got.to_vector(), moving.to_vector())
        # a receiver may extrapolate the neighbour's sample to its own time with its derivatives
        ahead = receiver.extrapolated(10.05)[1]
        np.testing.assert_allclose(ahead.position[0], [1.05, 2.0, 3.0])
        assert receiver.samples_at(7)[1].time_s == 10.0 and receiver.latest_sequence(1) == 7
        assert receiver.stats.latencies_ns and 0 < receiver.stats.latencies_ns[0] < 5e9
        assert json.loads(json.dumps(receiver.config))["mode"] == "peer"
