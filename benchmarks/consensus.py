"""Benchmark of the distributed observer over real zenoh, one OS process per agent.

    python benchmarks/consensus.py --agents 5 --json out.json
    python benchmarks/consensus.py --agents 25 --clock lockstep --speed 0.2 --json out25.json

N = 5 is the case-study team and graph; other N a circulant team (leader →
2, 3; followers on a ring with chords i–i+5). Every agent is a
``benchmarks.consensus_agent`` process with mTLS and the access control of
the graph; the leader flies the stand-in plan of ``missions/case_study.toml``
and the followers start cold (estimates at the origin, yaw 0.5 rad off).
The same graph is also run in-process (ideal links) for comparison.

Writes one flat JSON object and prints a one-line summary. Keys:
``agents``, ``clock``, ``period_s``, ``duration_s``, ``convergence_time_s``
(position error of every follower below 1e-3 m for good, over zenoh),
``steady_error_m`` (largest position error over the last 2 s of the run), ``latency_p50_ms``,
``latency_p99_ms``, ``latency_max_ms`` (put → subscriber callback between
processes on loopback, same host clock), ``message_rate_hz`` (samples put per
second per agent), ``received_rate_hz`` (valid samples received per second
per agent), ``drops``, ``skipped_ticks`` (wall clock: ticks an overloaded
agent skipped), ``missed_steps`` (lockstep: steps a follower went without a
neighbour), ``inprocess_convergence_time_s``, ``inprocess_order{d}_time_s``
(orders 0..4 below 1e-3, 1e-3, 1e-3, 1e-2, 1e-1 for good, cold start at
t = 5 s while the leader moves), ``inprocess_yaw_time_s``,
``line10_convergence_time_s`` (in-process, 10 followers in a line),
``load_before``/``load_after`` (1-min load average) and ``cpus``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from benchmarks.consensus_sim import cold_start, convergence_time, line_graph, simulate  # noqa: E402
from benchmarks.consensus_team import run_team, synthetic_team  # noqa: E402
from benchmarks.standin_reference import standin_source  # noqa: E402
from ffcommon.credentials import generate_zenoh_credentials  # noqa: E402
from ffcommon.errors import FormflightError  # noqa: E402
from ffcommon.mission import load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ORDER_THRESHOLDS = (1e-3, 1e-3, 1e-3, 1e-2, 1e-1)


def measure(mission_path: Path, agents: int, clock: str, duration_s: float, period_s: float, speed: float,
            port_base: int, line_graph_too: bool = True) -> dict:
    """Run the benchmark and return the flat result dictionary."""
    mission = load_mission(mission_path)
    team, graph = synthetic_team(mission, agents, 0)
    source = standin_source(mission)
    out: dict = {"agents": len(team.members), "clock": clock, "period_s": period_s, "duration_s": duration_s,
                 "cpus": os.cpu_count(), "load_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        keystore = Path(tmp) / "keys"
        generate_zenoh_credentials(keystore, team.ids)
        extra = ["--speed", repr(speed)] if clock == "lockstep" else []
        logs = run_team(mission_path, team.ids, keystore, Path(tmp) / "logs", agents=agents if agents else 0,
                        port_base=port_base, clock=clock, duration_s=duration_s, period_s=period_s,
                        timeout_s=max(120.0, 5 * duration_s / (speed if clock == "lockstep" else 1.0)),
                        extra=extra)
    out["load_after"] = os.getloadavg()[0]
    conv, steady = [], []
    for i in team.followers:
        lg = logs[i]
        ok = np.isfinite(lg.times_s)
        t = lg.times_s[ok]
        err = np.array([np.linalg.norm(v[:3] - source(tt).position[0]) for tt, v in zip(t, lg.values[ok])])
        tc = convergence_time(t, err, 1e-3)
        conv.append(tc)
        steady.append(float(err[t >= duration_s - 2.0].max()))
    lat = np.concatenate([logs[i].latencies_ms for i in team.ids if logs[i].latencies_ms.size])
    wall = max(logs[i].meta["wall_s"] for i in team.ids)
    drops: dict[str, int] = {}
    for lg in logs.values():
        for r, c in lg.meta["drops"].items():
            drops[r] = drops.get(r, 0) + c
    out.update({
        "convergence_time_s": float(max(conv)),
        "steady_error_m": float(max(steady)),
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p99_ms": float(np.percentile(lat, 99)),
        "latency_max_ms": float(lat.max()),
        "latency_samples": int(lat.size),
        "message_rate_hz": float(np.mean([logs[i].meta["published"] for i in team.ids]) / wall),
        "received_rate_hz": float(np.mean([sum(logs[i].meta["received"].values()) for i in team.followers]) / wall),
        "drops": int(sum(drops.values())),
        "skipped_ticks": int(sum(lg.meta["late_ticks"] for lg in logs.values())),
        "missed_steps": int(sum(lg.meta.get("missed_steps", 0) for lg in logs.values())),
        "wall_run_s": float(wall),
    })
    ref = simulate(graph, mission.observer, source, 0.0, duration_s, period_s, cold_start())
    out["inprocess_convergence_time_s"] = convergence_time(ref.times_s, ref.position_error[:, :, 0], 1e-3)
    out["inprocess_yaw_time_s"] = convergence_time(ref.times_s, ref.yaw_error[:, :, 0], 1e-3)
    out["inprocess_steady_error_m"] = float(ref.position_error[ref.times_s >= duration_s - 2.0, :, 0].max())
    # per derivative order: a cold start while the leader moves (t0 = 5 s), so every order starts wrong
    moving = simulate(graph, mission.observer, source, 5.0, duration_s, period_s, cold_start())
    for d in range(5):
        out[f"inprocess_order{d}_time_s"] = convergence_time(moving.times_s, moving.position_error[:, :, d],
                                                             ORDER_THRESHOLDS[d]) - 5.0
    if line_graph_too:
        line = simulate(line_graph(10), mission.observer, source, 0.0, 24.0, period_s, cold_start())
        out["line10_convergence_time_s"] = convergence_time(line.times_s, line.position_error[:, :, 0], 1e-3)
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=5)
    ap.add_argument("--mission", type=Path, default=ROOT / "missions" / "case_study.toml")
    ap.add_argument("--clock", choices=("wall", "lockstep"), default="wall")
    ap.add_argument("--duration", type=float, default=6.0, help="vehicle seconds")
    ap.add_argument("--period", type=float, default=0.004, help="control period (s)")
    ap.add_argument("--speed", type=float, default=1.0, help="lockstep: leader pace relative to real time")
    ap.add_argument("--port-base", type=int, default=22000)
    ap.add_argument("--no-line", action="store_true", help="skip the in-process 10-follower line graph")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.agents < 2:
        print("consensus benchmark: --agents must be at least 2", file=sys.stderr)
        return 2
    try:
        out = measure(args.mission, args.agents, args.clock, args.duration, args.period, args.speed,
                      args.port_base, not args.no_line)
    except (FormflightError, RuntimeError) as exc:
        print(f"consensus benchmark: {exc}", file=sys.stderr)
        return 1
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"consensus N={out['agents']} {out['clock']}: converged {out['convergence_time_s']:.3f} s "
          f"(in-process {out['inprocess_convergence_time_s']:.3f} s), steady {out['steady_error_m']:.2e} m, "
          f"latency p50 {out['latency_p50_ms']:.2f} ms p99 {out['latency_p99_ms']:.2f} ms, "
          f"{out['message_rate_hz']:.0f} msg/s/agent, skipped {out['skipped_ticks']}, "
          f"load {out['load_before']:.1f}->{out['load_after']:.1f} on {out['cpus']} cpus")
    return 0


if __name__ == "__main__":
    sys.exit(main())
