"""One agent of the consensus team as its own OS process (test and benchmark harness).

    python -m benchmarks.consensus_agent --mission missions/case_study.toml --agents 5 \
        --id 3 --keystore KEYS --port-base 21000 --clock lockstep --epoch UNIX_S \
        --duration 6 --out agent3.npz

Runs an :class:`onboard.consensus_node.ConsensusNode` over a real zenoh
session (mTLS, access control from the graph) against the stand-in leader
plan (:mod:`benchmarks.standin_reference`) and writes what it saw to an
``.npz``: step times, its published sample (18 numbers), health flags, the
latencies of the samples it received and its drop counters. The agent
embeds the same node; only the reference source and the logging are the
harness's.

Clocks: ``lockstep`` — vehicle time is the step index × period; the leader
paces its steps at ``--speed`` × real time from ``--epoch``, followers step
when their neighbours' samples of the step arrived. ``wall`` — vehicle time
is the host's wall clock minus ``--epoch`` (all processes share the host
clock), every agent ticks at the period on its own.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.consensus_sim import cold_start
from benchmarks.consensus_team import synthetic_team
from benchmarks.standin_reference import standin_source
from ffcommon.credentials import load_agent_credentials
from ffcommon.errors import FormflightError
from ffcommon.mission import load_mission
from onboard.consensus_node import ConsensusNode
from onboard.zenoh_transport import ConsensusTransport

REASONS = ("ok", "leader", "isolated", "disagreement")


def _parse_drop(text: str) -> tuple[int, float]:
    try:
        who, when = text.split("@")
        return int(who), float(when)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NEIGHBOUR@TIME_S, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", required=True, type=Path)
    ap.add_argument("--agents", type=int, default=0, help="team size; 0: the mission's team and graph")
    ap.add_argument("--id", required=True, type=int)
    ap.add_argument("--keystore", required=True, type=Path)
    ap.add_argument("--port-base", type=int, default=0, help="zenoh port of agent i = base + i (0: mission ports)")
    ap.add_argument("--auth", choices=("mtls", "usrpwd"), default="mtls")
    ap.add_argument("--clock", choices=("lockstep", "wall"), default="lockstep")
    ap.add_argument("--epoch", type=float, default=None,
                    help="wall time (Unix s) of vehicle time --start-time; omitted: print READY once connected "
                         "and read the epoch from stdin (the launcher's start barrier)")
    ap.add_argument("--start-time", type=float, default=0.0)
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--period", type=float, default=0.004)
    ap.add_argument("--speed", type=float, default=1.0, help="lockstep: leader pace relative to real time")
    ap.add_argument("--step-timeout", type=float, default=2.0, help="lockstep: wait for a neighbour's step (s)")
    ap.add_argument("--drop", type=_parse_drop, action="append", default=[],
                    help="NEIGHBOUR@TIME_S: stop listening to NEIGHBOUR from vehicle time TIME_S")
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(3))
    try:
        return _run(args)
    except FormflightError as exc:
        print(f"consensus_agent {args.id}: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    team, graph = synthetic_team(mission, args.agents, args.port_base)
    cfg = mission.observer
    lockstep = args.clock == "lockstep"
    period = args.period
    steps = int(round(args.duration / period))
    now = {"t": args.start_time}

    def clock() -> float:
        if lockstep:
            return now["t"]
        return args.start_time + time.time() - args.epoch

    creds = load_agent_credentials(args.keystore, args.id)
    # lockstep orders samples by step index; a free-running leader may be far ahead of a follower's clock
    max_age = 1e9 if lockstep else cfg.max_sample_age_s
    history = steps + 16 if lockstep else 256
    transport = ConsensusTransport(mission.name, team, graph, args.id, creds, clock, max_age, auth=args.auth,
                                   history=history, reliable=lockstep)
    source = standin_source(mission)
    times = np.full(steps + 1, np.nan)
    values = np.full((steps + 1, 18), np.nan)
    converged = np.zeros(steps + 1, dtype=bool)
    reason = np.zeros(steps + 1, dtype=np.int8)
    drops = sorted(args.drop, key=lambda d: d[1])
    late_ticks = 0
    with transport:
        node = ConsensusNode(cfg, transport, args.start_time, initial=cold_start()(args.id, args.start_time),
                             reference=source)
        connected = transport.wait_connected(transport.edge_peers, 30.0)
        if args.epoch is None:
            print("READY", flush=True)
            args.epoch = float(sys.stdin.readline())
        while time.time() < args.epoch:
            time.sleep(min(0.01, max(0.0, args.epoch - time.time())))
        if lockstep and node.is_leader:
            # declarations propagate a little after the transports are up; the leader (who hears
            # no one and so cannot be waited for) gives them a moment and paces from its own start
            time.sleep(0.3)
        start_wall = time.time()
        wall0 = time.perf_counter()
        k = 0
        while k <= steps:
            t_k = args.start_time + k * period
            while drops and drops[0][1] <= t_k:
                transport.drop_neighbour(drops.pop(0)[0])
            if lockstep:
                if node.is_leader:
                    target = start_wall + k * period / args.speed
                    delay = target - time.time()
                    if delay > 0:
                        time.sleep(delay)
                now["t"] = t_k
                sample = node.current(t_k)
                timeout = max(args.step_timeout, 20.0) if k == 0 else args.step_timeout
                status = node.lockstep_step(k, t_k, t_k + period, timeout)
                record_t = t_k
            else:
                target = args.epoch + k * period
                delay = target - time.time()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -period:
                    late_ticks += 1
                    skip = int(-delay / period)
                    k = min(k + skip, steps)
                record_t = clock()
                status = node.wall_step(k, record_t)
                sample = node.current(record_t)
            times[k] = record_t
            values[k] = sample.to_vector()
            converged[k] = status.converged
            reason[k] = REASONS.index(status.reason)
            k += 1
        wall = time.perf_counter() - wall0
        # keep the session up briefly so the neighbours' last steps still find this agent
        time.sleep(0.5)
        stats = transport.stats
        np.savez(args.out, times=times, values=values, converged=converged, reason=reason,
                 latencies_ns=np.asarray(stats.latencies_ns, dtype=np.int64),
                 meta=json.dumps({"id": args.id, "received": stats.received, "drops": stats.drops.by_reason,
                                  "published": stats.published, "wall_s": wall, "late_ticks": late_ticks,
                                  "clock": args.clock, "steps": steps, "connected": connected,
                                  "missed_steps": node.missed_steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
