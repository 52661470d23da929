"""Enforcement over real zenoh sessions: topology, access control, authentication.

Config generation is checked as data; the enforcement tests open real
sessions (TLS over loopback sockets, ports 21400–21599) and count what a
subscriber actually receives, always next to a positive control so a test
cannot pass because nothing flows at all.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from ffcommon.credentials import generate_zenoh_credentials, load_agent_credentials
from ffcommon.mission import load_mission
from ffcommon.reference import ReferenceSample
from onboard.consensus_wire import Kind, decode_sample, encode_sample
from onboard.zenoh_security import (PUT_BLOCK_LIMIT_US, access_control, agent_keys, agent_zid, dialled_agents,
                                    session_config)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def mission():
    return load_mission(ROOT / "missions" / "case_study.toml")


def _team(mission, base):
    return dataclasses.replace(mission.team, members=tuple(dataclasses.replace(m, zenoh_port=base + m.id)
                                                           for m in mission.team.members))


@pytest.fixture(scope="module")
def keystores(tmp_path_factory):
    good = tmp_path_factory.mktemp("good")
    rogue = tmp_path_factory.mktemp("rogue")
    generate_zenoh_credentials(good, (1, 2, 3, 4, 5))
    # same names, another CA: an outsider who copied the layout but not the keys
    generate_zenoh_credentials(rogue, (1, 2, 3, 4, 5), ca_name="not the mission CA")
    return good, rogue


# ---------------------------------------------------------------- pure config
def test_one_dial_per_edge_and_none_elsewhere(mission):
    g = mission.graph
    dials = {(i, j) for i in mission.team.ids for j in dialled_agents(g, i)}
    edges = {frozenset(e) for e in g.edges}
    assert {frozenset(d) for d in dials} == edges
    assert len(dials) == len(edges)
    assert dialled_agents(g, 1) == ()  # the leader dials no one


def test_session_config_shape(mission, keystores):
    team = _team(mission, 21400)
    cfg = session_config(mission.name, team, mission.graph, 4, load_agent_credentials(keystores[0], 4))
    assert cfg["mode"] == "peer"
    assert cfg["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    assert cfg["listen"]["endpoints"] == ["tls/127.0.0.1:21404"]
    assert cfg["connect"]["endpoints"] == ["tls/127.0.0.1:21405"]  # 4 dials 5; 2 dials 4
    tls = cfg["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["verify_name_on_connect"] and cfg["transport"]["link"]["protocols"] == ["tls"]
    parsed = zenoh.Config.from_json5(json.dumps(cfg))  # zenoh 1.10 accepts every key
    # a put on a dead link gives up after the cap, not zenoh's 5 s (tests/e2e/test_netns_deadlink.py)
    assert json.loads(parsed.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")) \
        == PUT_BLOCK_LIMIT_US == 250_000


def test_access_control_follows_the_graph(mission):
    acl = access_control(mission.name, mission.graph, 4, "mtls")
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    k = {i: agent_keys(mission.name, i) for i in mission.team.ids}
    assert rules["own-put-out"]["key_exprs"] == [k[4].est, k[4].health]
    assert rules["own-put-out"]["flows"] == ["egress"] and rules["own-put-out"]["messages"] == ["put"]
    assert rules["hear-2-put-in"]["key_exprs"] == [k[2].est, k[2].health]
    assert rules["hear-5-put-in"]["key_exprs"] == [k[5].est, k[5].health]
    assert not any(i in r["id"] for r in acl["rules"] for i in ("hear-1", "hear-3"))
    assert all("*" not in key for r in acl["rules"] for key in r["key_exprs"])
    policies = {p["id"]: p for p in acl["policies"]}
    assert policies["hear-2"]["subjects"] == ["agent-2"]
    assert sorted(policies["listeners"]["subjects"]) == ["agent-2", "agent-5"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["agent-5"] == {"id": "agent-5", "cert_common_names": ["agent-5"]}
    leader = access_control(mission.name, mission.graph, 1, "usrpwd")
    assert {r["id"] for r in leader["rules"]} == {"own-put-out", "own-sub-in"}
    assert leader["rules"][0]["key_exprs"] == [k[1].ref, k[1].health]
    assert {s["id"]: s for s in leader["subjects"]}["agent-2"] == {"id": "agent-2",
                                                                   "zids": [agent_zid(mission.name, 2)]}


# ------------------------------------------------------------- real sessions
class _Inbox:
    """Decoded samples one subscriber received, by claimed sender and sequence."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.raw: list[bytes] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.raw.append(bytes(sample.payload.to_bytes()))

    def sequences(self) -> set[int]:
        with self.lock:
            return {int.from_bytes(r[4:8], "little") for r in self.raw}


def _open(cfg: dict) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def _payload(sender: int, seq: int, kind: Kind = Kind.EST) -> bytes:
    return encode_sample(kind, sender, seq, ReferenceSample.hover(0.0, np.zeros(3)), time.time_ns())


def _wait(cond, timeout=8.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _config(mission, team, i, keystore, **kw):
    return session_config(mission.name, team, mission.graph, i, load_agent_credentials(keystore, i), **kw)


@pytest.mark.slow
def test_outsiders_cannot_deliver_anything(mission, keystores):
    good, rogue = keystores
    team = _team(mission, 21410)
    keys1 = agent_keys(mission.name, 1)
    sessions = []
    try:
        agent2 = _open(_config(mission, team, 2, good))
        sessions.append(agent2)
        inbox = _Inbox()
        agent2.declare_subscriber(keys1.ref, inbox, allowed_origin=zenoh.Locality.REMOTE)
        leader = _open(_config(mission, team, 1, good))
        sessions.append(leader)
        # outsider A: no credentials at all, plain TCP toward the agent's TLS listener
        plain = session_config(mission.name, team, mission.graph, 1, None)
        plain["listen"]["endpoints"] = ["tcp/127.0.0.1:21418"]
        plain["connect"]["endpoints"] = ["tcp/127.0.0.1:21412", "tls/127.0.0.1:21412"]
        plain["access_control"] = {"enabled": False}
        plain["id"] = "1bad0"
        # outsider B: a certificate with the leader's name, signed by another CA
        forged = _config(mission, team, 1, rogue)
        forged["listen"]["endpoints"] = ["tls/127.0.0.1:21419"]
        forged["connect"]["endpoints"] = ["tls/127.0.0.1:21412"]
        forged["access_control"] = {"enabled": False}
        forged["id"] = "1bad1"
        outsiders = [_open(plain), _open(forged)]
        sessions += outsiders
        assert _wait(lambda: len(leader.info.peers_zid()) >= 1)
        time.sleep(1.0)
        for seq in range(40):
            leader.put(keys1.ref, _payload(1, seq, Kind.REF))
            for o in outsiders:
                o.put(keys1.ref, _payload(1, 1000 + seq, Kind.REF))
            time.sleep(0.01)
        assert _wait(lambda: len(inbox.sequences()) >= 40)
        time.sleep(0.5)
        assert inbox.sequences() == set(range(40))  # all of the leader's, none of the outsiders'
        assert [len(o.info.peers_zid()) for o in outsiders] == [0, 0]  # the handshake itself failed
    finally:
        for s in sessions:
            s.close()


@pytest.mark.slow
def test_agent_cannot_put_under_a_neighbours_key(mission, keystores):
    good, _ = keystores
    team = _team(mission, 21430)
    k3, k4 = agent_keys(mission.name, 3), agent_keys(mission.name, 4)
    sessions = []
    try:
        agent5 = _open(_config(mission, team, 5, good))
        sessions.append(agent5)
        from3, from4 = _Inbox(), _Inbox()
        agent5.declare_subscriber(k3.est, from3, allowed_origin=zenoh.Locality.REMOTE)
        agent5.declare_subscriber(k4.est, from4, allowed_origin=zenoh.Locality.REMOTE)
        agent3 = _open(_config(mission, team, 3, good))
        agent4 = _open(_config(mission, team, 4, good))
        # the same agent 4 with its own access control switched off (a compromised process)
        rogue4_cfg = _config(mission, team, 4, good)
        rogue4_cfg["access_control"] = {"enabled": False}
        rogue4_cfg["id"] = "1bad4"  # a second process of agent 4 (zids must be unique)
        rogue4_cfg["listen"]["endpoints"] = ["tls/127.0.0.1:21449"]
        rogue4 = _open(rogue4_cfg)
        sessions += [agent3, agent4, rogue4]
        assert _wait(lambda: len(agent5.info.peers_zid()) >= 3)
        time.sleep(1.0)
        for seq in range(30):
            agent3.put(k3.est, _payload(3, seq))            # legitimate
            agent4.put(k4.est, _payload(4, seq))            # legitimate
            agent4.put(k3.est, _payload(3, 1000 + seq))     # 4 impersonating 3: denied by 4's egress rule
            rogue4.put(k3.est, _payload(3, 2000 + seq))     # ... and by 5's ingress rule (subject agent-3 only)
            time.sleep(0.01)
        assert _wait(lambda: len(from3.sequences()) >= 30 and len(from4.sequences()) >= 30)
        time.sleep(0.5)
        assert from3.sequences() == set(range(30))
        assert from4.sequences() == set(range(30))
    finally:
        for s in sessions:
            s.close()


@pytest.mark.slow
def test_no_data_from_a_non_neighbour(mission, keystores):
    """Agents 2 and 5 are not neighbours (2–4–5 is a path): 2 never sees 5's samples,
    neither relayed by 4 nor when 5 dials 2 directly with its genuine certificate."""
    good, _ = keystores
    team = _team(mission, 21450)
    k4, k5 = agent_keys(mission.name, 4), agent_keys(mission.name, 5)
    sessions = []
    try:
        agent2 = _open(_config(mission, team, 2, good))
        sessions.append(agent2)
        from4, from5, wide = _Inbox(), _Inbox(), _Inbox()
        agent2.declare_subscriber(k4.est, from4, allowed_origin=zenoh.Locality.REMOTE)
        agent2.declare_subscriber(k5.est, from5, allowed_origin=zenoh.Locality.REMOTE)
        agent2.declare_subscriber(f"ff/{mission.name}/**", wide, allowed_origin=zenoh.Locality.REMOTE)
        agent4 = _open(_config(mission, team, 4, good))
        agent5 = _open(_config(mission, team, 5, good))
        pushy5_cfg = _config(mission, team, 5, good)
        pushy5_cfg["listen"]["endpoints"] = ["tls/127.0.0.1:21469"]
        pushy5_cfg["connect"]["endpoints"] = ["tls/127.0.0.1:21452"]  # dials agent 2
        pushy5_cfg["access_control"] = {"enabled": False}
        pushy5_cfg["id"] = "1bad5"
        pushy5 = _open(pushy5_cfg)
        sessions += [agent4, agent5, pushy5]
        assert _wait(lambda: len(agent4.info.peers_zid()) >= 2)
        time.sleep(1.0)
        for seq in range(30):
            agent4.put(k4.est, _payload(4, seq))
            agent5.put(k5.est, _payload(5, seq))
            pushy5.put(k5.est, _payload(5, 1000 + seq))
            time.sleep(0.01)
        assert _wait(lambda: len(from4.sequences()) >= 30)
        time.sleep(0.5)
        assert from4.sequences() == set(range(30))
        assert from5.sequences() == set()
        # a wide subscriber sees what arrives for the exact one (4's samples) and nothing else
        assert {int.from_bytes(r[2:4], "little") for r in wide.raw} == {4}
        assert wide.sequences() == set(range(30))
        assert {decode_sample(r, 4, 0.0, 1e9).sender for r in from4.raw} == {4}
        # 5's genuine certificate does open a transport with 2 (TLS checks the CA, not the graph):
        # the access control is what keeps its samples out
        assert len(agent2.info.peers_zid()) == 2
    finally:
        for s in sessions:
            s.close()


@pytest.mark.slow
def test_user_password_mode_rejects_a_wrong_password(mission, keystores):
    good, _ = keystores
    team = _team(mission, 21470)
    keys1 = agent_keys(mission.name, 1)
    sessions = []
    try:
        agent2 = _open(_config(mission, team, 2, good, auth="usrpwd"))
        sessions.append(agent2)
        inbox = _Inbox()
        agent2.declare_subscriber(keys1.ref, inbox, allowed_origin=zenoh.Locality.REMOTE)
        leader = _open(_config(mission, team, 1, good, auth="usrpwd"))
        liar = copy.deepcopy(_config(mission, team, 1, good, auth="usrpwd"))
        liar["transport"]["auth"]["usrpwd"]["password"] = "guessed"
        liar["listen"]["endpoints"] = ["tcp/127.0.0.1:21489"]
        liar["connect"]["endpoints"] = ["tcp/127.0.0.1:21472"]  # dials agent 2
        liar["id"] = "1abcdef"
        liar["access_control"] = {"enabled": False}
        liar_s = _open(liar)
        sessions += [leader, liar_s]
        assert _wait(lambda: len(leader.info.peers_zid()) >= 1)
        time.sleep(1.0)
        for seq in range(20):
            leader.put(keys1.ref, _payload(1, seq, Kind.REF))
            liar_s.put(keys1.ref, _payload(1, 1000 + seq, Kind.REF))
            time.sleep(0.01)
        assert _wait(lambda: len(inbox.sequences()) >= 20)
        time.sleep(0.5)
        assert inbox.sequences() == set(range(20))
        assert len(liar_s.info.peers_zid()) == 0
    finally:
        for s in sessions:
            s.close()
