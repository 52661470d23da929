"""Each agent's zenoh session configuration, generated from the communication graph.

Pure: builds a JSON-able dict (zenoh 1.x config schema, checked against
eclipse-zenoh 1.10.2) and touches no socket. What it enforces:

Topology
    Peer mode; multicast *and* gossip scouting off (gossip would let a peer
    learn and dial its neighbours' neighbours); agent i listens on
    ``<proto>/<host>:<zenoh_port of i>`` and dials exactly one side of every
    edge it is on: a follower dials the leader it hears, and of two
    neighbouring followers the lower id dials the higher. So one transport
    exists per graph edge and none elsewhere. Peers in ``peer_to_peer``
    routing do not forward between sessions, so nothing is relayed over two
    hops either.

Access control (``access_control``, default deny)
    * put, egress: only agent i's own keys, and only to the agents that
      listen to i;
    * declare_subscriber, ingress: only on agent i's own keys, only from
      those listeners (so i routes its samples to nobody else);
    * put, ingress and declare_subscriber, egress: only the exact keys of
      the agents i hears, each only from/to that agent.
    A subject is the peer's certificate common name (mutual TLS) or its user
    name (user/password); an outsider without credentials cannot open a
    transport at all, a legitimate agent cannot put or be heard under another
    agent's key. Subscribers must use the exact keys: a wider key expression
    is not covered by the rules and silently receives nothing.

Authentication
    ``mtls`` (default): ``tls/`` endpoints only (``transport/link/protocols``),
    the mission CA as root, the agent's own certificate on both the listening
    and the connecting side, ``enable_mtls`` and server name verification on.
    ``usrpwd``: ``tcp/`` endpoints with ``transport/auth/usrpwd``. Weaker: in
    peer mode every agent holds the dictionary of all passwords, and only the
    accepting side learns the dialler's user name, so the access-control
    subjects are the agents' zenoh ids (fixed per agent by :func:`agent_zid`),
    which a password holder could claim. Membership is authenticated, the
    per-agent identity is not: use ``mtls``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Literal

from ffcommon.credentials import AgentCredentials, agent_common_name
from ffcommon.mission import CommunicationGraph, Team

Auth = Literal["mtls", "usrpwd"]


@dataclass(frozen=True)
class AgentKeys:
    """Key expressions of one agent: ``ff/<mission>/agent/<i>/{ref,est,health}``."""

    ref: str
    """The leader's reference sample (published by the leader only)."""
    est: str
    """The agent's estimate of the leader reference (followers)."""
    health: str
    """The agent's health verdict."""

    def published(self, is_leader: bool) -> tuple[str, ...]:
        """Keys the agent puts under: the leader its ``ref`` and ``health``, a follower ``est`` and ``health``."""
        return (self.ref, self.health) if is_leader else (self.est, self.health)


def agent_keys(mission_name: str, vehicle_id: int) -> AgentKeys:
    """The keys of agent ``vehicle_id`` in mission ``mission_name``."""
    base = f"ff/{mission_name}/agent/{vehicle_id}"
    return AgentKeys(f"{base}/ref", f"{base}/est", f"{base}/health")


def agent_zid(mission_name: str, vehicle_id: int) -> str:
    """The fixed zenoh id of agent ``vehicle_id`` (hex, no leading zero, unique per mission and agent)."""
    return "1" + hashlib.sha256(mission_name.encode()).hexdigest()[:12] + f"{vehicle_id:04x}"


def endpoint(team: Team, vehicle_id: int, auth: Auth, host: str | None = None) -> str:
    """The listening endpoint of agent ``vehicle_id`` (``tls/host:port`` or ``tcp/host:port``)."""
    proto = "tls" if auth == "mtls" else "tcp"
    member = team.member(vehicle_id)
    return f"{proto}/{host or member.host}:{member.zenoh_port}"


def dialled_agents(graph: CommunicationGraph, vehicle_id: int) -> tuple[int, ...]:
    """The agents ``vehicle_id`` connects to: one side of every edge it is on (see module docs)."""
    out = []
    for j in graph.neighbours_heard_by(vehicle_id):
        if j == graph.leader or j > vehicle_id:
            out.append(j)
    return tuple(sorted(out))


def access_control(mission_name: str, graph: CommunicationGraph, vehicle_id: int, auth: Auth) -> dict[str, Any]:
    """The ``access_control`` section of agent ``vehicle_id``'s session (default deny)."""
    is_leader = vehicle_id == graph.leader
    own = list(agent_keys(mission_name, vehicle_id).published(is_leader))
    listeners = graph.listeners_of(vehicle_id)
    heard = graph.neighbours_heard_by(vehicle_id)
    def subject(j: int) -> dict[str, Any]:
        if auth == "mtls":
            return {"id": agent_common_name(j), "cert_common_names": [agent_common_name(j)]}
        return {"id": agent_common_name(j), "zids": [agent_zid(mission_name, j)]}

    subjects = [subject(j) for j in sorted(set(listeners) | set(heard))]
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    if listeners:
        rules.append({"id": "own-put-out", "permission": "allow", "flows": ["egress"], "messages": ["put"],
                      "key_exprs": own})
        rules.append({"id": "own-sub-in", "permission": "allow", "flows": ["ingress"],
                      "messages": ["declare_subscriber"], "key_exprs": own})
        policies.append({"id": "listeners", "rules": ["own-put-out", "own-sub-in"],
                         "subjects": [agent_common_name(j) for j in listeners]})
    for j in heard:
        keys = list(agent_keys(mission_name, j).published(j == graph.leader))
        rules.append({"id": f"hear-{j}-put-in", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": keys})
        rules.append({"id": f"hear-{j}-sub-out", "permission": "allow", "flows": ["egress"],
                      "messages": ["declare_subscriber"], "key_exprs": keys})
        policies.append({"id": f"hear-{j}", "rules": [f"hear-{j}-put-in", f"hear-{j}-sub-out"],
                         "subjects": [agent_common_name(j)]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


PUT_BLOCK_LIMIT_US = 250_000
"""Longest a blocking (lockstep) put waits for room in one link's queue before zenoh closes that
transport (µs; zenoh's ``wait_before_close``, 5 s by default).

The queue only fills when the link is dead: in lockstep every listener waits for each step's
sample before the world advances, so a live link has at most one sample in flight. With the
default, an agent whose neighbour link was cut stalled 5 s in its put, inside the control loop;
simlink declared it lost after ``lost_timeout_s`` (2 s) and the vehicle fell (the netns link-cut
test, tests/e2e/test_netns.py). A quarter second stays well inside the neighbours' wait for this
agent's sample (``lost_timeout_s / 2``). DROP instead of BLOCK is no way out: measured on these
machines it loses samples on live links now and then, each a 1 s neighbour wait and a
nondeterministic step."""


def session_config(mission_name: str, team: Team, graph: CommunicationGraph, vehicle_id: int,
                   credentials: AgentCredentials | None, auth: Auth = "mtls", host: str | None = None,
                   lease_ms: int = 2000) -> dict[str, Any]:
    """The whole zenoh configuration of agent ``vehicle_id``.

    Parameters
    ----------
    mission_name, team, graph
        From the mission.
    vehicle_id
        The agent.
    credentials
        Its credentials (:func:`ffcommon.credentials.load_agent_credentials`);
        ``None`` builds an unauthenticated config (tests of outsiders only).
    auth
        ``"mtls"`` or ``"usrpwd"``.
    host
        Override of ``team.host`` for every endpoint.
    lease_ms
        Transport lease: a silent peer's session is closed after this (ms).
    """
    cfg: dict[str, Any] = {
        "id": agent_zid(mission_name, vehicle_id),
        "mode": "peer",
        "listen": {"endpoints": [endpoint(team, vehicle_id, auth, host)]},
        "connect": {"endpoints": [endpoint(team, j, auth, host) for j in dialled_agents(graph, vehicle_id)],
                    # agents start in any order: retry a refused dial quickly
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "routing": {"peer": {"mode": "peer_to_peer"}},
        "access_control": access_control(mission_name, graph, vehicle_id, auth),
        # Not the low-latency unicast transport, although it saves ~25 us of CPU per put: it writes to the
        # link in the caller's thread, and a link cut mid-flight (tests/e2e/test_netns.py) then froze the
        # agents at both ends in their put, i.e. in the control loop: the dead-link block that
        # PUT_BLOCK_LIMIT_US caps for the queued transport; whether the cap holds there is untested.
        "transport": {"link": {"tx": {
            "lease": lease_ms,
            "queue": {"congestion_control": {"block": {"wait_before_close": PUT_BLOCK_LIMIT_US}}},
        }}},
    }
    link = cfg["transport"]["link"]
    if credentials is not None:
        if auth == "mtls":
            link["protocols"] = ["tls"]
            link["tls"] = {
                "root_ca_certificate": str(credentials.ca_certificate),
                "listen_private_key": str(credentials.private_key),
                "listen_certificate": str(credentials.certificate),
                "connect_private_key": str(credentials.private_key),
                "connect_certificate": str(credentials.certificate),
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
        else:
            link["protocols"] = ["tcp"]
            cfg["transport"]["auth"] = {"usrpwd": {"user": credentials.common_name,
                                                   "password": credentials.password,
                                                   "dictionary_file": str(credentials.users_file)}}
    return cfg
