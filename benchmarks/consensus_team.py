"""Teams for the consensus harness and a launcher of one OS process per agent."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffcommon.mission import CommunicationGraph, Mission, Team, TeamMember

ROOT = Path(__file__).resolve().parents[1]


def circulant_graph(n_agents: int) -> CommunicationGraph:
    """Leader 1 → 2, 3; followers 2..n on a ring with chords (i, i+5) (few hops at any size)."""
    followers = list(range(2, n_agents + 1))
    f = len(followers)
    edges: set[tuple[int, int]] = set()
    for idx, a in enumerate(followers):
        for step in (1, 5):
            if f > step:
                b = followers[(idx + step) % f]
                if a != b:
                    edges.add((min(a, b), max(a, b)))
    leader_edges = [(1, 2)] + ([(1, 3)] if n_agents > 2 else [])
    return CommunicationGraph(leader=1, edges=tuple(leader_edges) + tuple(sorted(edges)))


def synthetic_team(mission: Mission, n_agents: int, port_base: int) -> tuple[Team, CommunicationGraph]:
    """The mission's team and graph (``n_agents`` 0 or the team size), else a circulant team of ``n_agents``.

    ``port_base`` > 0 moves agent i's zenoh listener to ``port_base + i``.
    """
    if n_agents in (0, len(mission.team.members)):
        team, graph = mission.team, mission.graph
    else:
        proto = mission.team.members[0]
        members = tuple(dataclasses.replace(proto, id=i, hil_port=proto.hil_port + i, gcs_port=proto.gcs_port + i,
                                            zenoh_port=proto.zenoh_port + i) for i in range(1, n_agents + 1))
        team, graph = Team(leader=1, members=members, host=mission.team.host), circulant_graph(n_agents)
    if port_base:
        team = dataclasses.replace(team, members=tuple(dataclasses.replace(m, zenoh_port=port_base + m.id)
                                                       for m in team.members))
    return team, graph


@dataclass(frozen=True)
class AgentLog:
    """What one agent process wrote."""

    vehicle_id: int
    """The agent."""
    times_s: np.ndarray
    """Vehicle time of each step (s)."""
    values: np.ndarray
    """Published sample per step, (K, 18) in ReferenceSample.to_vector order."""
    converged: np.ndarray
    """Health verdict per step."""
    reason: np.ndarray
    """Index into ``benchmarks.consensus_agent.REASONS`` per step."""
    latencies_ms: np.ndarray
    """Put-to-receive latency of every valid sample it received (ms)."""
    meta: dict
    """Counters: received, drops, published, wall_s, late_ticks."""
    returncode: int
    """Exit status of the process."""


def run_team(mission_path: Path, ids: tuple[int, ...], keystore: Path, out_dir: Path, *, agents: int = 0,
             port_base: int, clock: str, duration_s: float, start_time_s: float = 0.0, period_s: float = 0.004,
             lead_s: float = 0.3, drops: dict[int, list[str]] | None = None, kill: dict[int, float] | None = None,
             timeout_s: float = 120.0, extra: list[str] | None = None) -> dict[int, AgentLog]:
    """Start one ``benchmarks.consensus_agent`` process per id and collect their logs.

    Parameters
    ----------
    mission_path, ids, keystore, out_dir
        Mission file, agents to start, credentials, where logs go.
    agents
        Team size passed to the agents (0: the mission's team).
    port_base, clock, duration_s, start_time_s, period_s
        Passed through.
    lead_s
        Wall time between the start barrier (every agent connected) and the common epoch.
    drops
        Per agent, ``--drop`` arguments (``"J@T"``).
    kill
        Per agent, vehicle time at which the launcher SIGKILLs it (a crash).
    timeout_s
        Wall-time bound; agents still alive then are killed by pid.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    procs: dict[int, subprocess.Popen] = {}
    for i in ids:
        cmd = [sys.executable, "-m", "benchmarks.consensus_agent", "--mission", str(mission_path),
               "--agents", str(agents), "--id", str(i), "--keystore", str(keystore), "--port-base", str(port_base),
               "--clock", clock, "--start-time", repr(start_time_s),
               "--duration", repr(duration_s), "--period", repr(period_s), "--out", str(out_dir / f"agent{i}.npz")]
        for d in (drops or {}).get(i, []):
            cmd += ["--drop", d]
        cmd += extra or []
        procs[i] = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE)
    # start barrier: every agent prints READY once its graph edges are up, then all get one epoch
    for i, p in procs.items():
        line = p.stdout.readline()
        if line.strip() != b"READY":
            for q in procs.values():
                q.kill()
            raise RuntimeError(f"agent {i} did not get ready: {line!r} {p.stderr.read().decode(errors='replace')[-2000:]}")
    epoch = time.time() + lead_s
    for p in procs.values():
        p.stdin.write(f"{epoch!r}\n".encode())
        p.stdin.close()
    deadline = time.time() + lead_s + timeout_s
    pending_kills = sorted((epoch + (t - start_time_s), i) for i, t in (kill or {}).items())
    try:
        while any(p.poll() is None for p in procs.values()) and time.time() < deadline:
            while pending_kills and time.time() >= pending_kills[0][0]:
                _, i = pending_kills.pop(0)
                procs[i].kill()
            time.sleep(0.01)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        for p in procs.values():
            p.wait(timeout=10)
    logs: dict[int, AgentLog] = {}
    for i, p in procs.items():
        path = out_dir / f"agent{i}.npz"
        err = p.stderr.read().decode(errors="replace") if p.stderr else ""
        p.stdout.close()
        p.stderr.close()
        if not path.exists():
            if i in (kill or {}):
                continue
            raise RuntimeError(f"agent {i} wrote no log (exit {p.returncode}): {err[-2000:]}")
        with np.load(path) as z:
            logs[i] = AgentLog(i, z["times"], z["values"], z["converged"], z["reason"],
                               z["latencies_ns"].astype(float) / 1e6, json.loads(str(z["meta"])), p.returncode)
    return logs


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM one process we started, then SIGKILL it if it lingers."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
