"""Scale benchmark of the whole closed loop: ``gcs run``'s flow as processes, and the same team in-process.

Usage::

    python benchmarks/e2e.py --agents 5 --json OUT.json      # missions/case_study.toml
    python benchmarks/e2e.py --agents 25 --json OUT.json     # missions/scale_25.toml

Process run: plan (timed), start one ``onboard`` agent per vehicle, connect
the GCS over signed MAVLink, upload by FTP, schedule the timeline in vehicle
time, start ``simlink`` in lockstep, watch until every vehicle hovers at the
target, hover, land, metrics (:func:`groundstation.metrics.compute_metrics`)
— the calls ``gcs run`` makes. While the loop runs the CPU time
(``/proc/<pid>/stat``) and memory (``VmRSS``, ``VmHWM``) of every child are
sampled. The real-time factor is simulated seconds over wall seconds between
the first and the last vehicle time the GCS saw in telemetry.

In-process run: :func:`benchmarks.inprocess_team.run_team` on the same
mission and plan, the same :class:`onboard.flight.FlightCore` per vehicle.
``sitl_cost_ratio`` is in-process over process real-time factor (how much
the real processes, sockets, zenoh and MAVLink cost).

Ports: the mission's are replaced with ``--base-port`` (+0 HIL, +100 GCS,
+200 zenoh); defaults inside 30000–30999.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ffcommon.mission import Mission, load_mission  # noqa: E402
from ffcommon.errors import FormflightError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = {5: "case_study.toml"}
"""Team size → shipped mission; other sizes use ``missions/scale_<N>.toml`` (see ``benchmarks/scale_missions.py``)."""
CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def mission_for(agents: int) -> Path:
    """The mission file of a team size."""
    return ROOT / "missions" / MISSIONS.get(agents, f"scale_{agents}.toml")


def mission_copy(source: Path, folder: Path, base_port: int, lost_timeout_s: float | None = None) -> Path:
    """``source`` with ports ``base_port`` + {0, 100, 200} + id, a keystore inside ``folder`` and
    optionally another ``sim.lost_timeout_s`` (wall s)."""
    lines = []
    for line in source.read_text(encoding="utf-8").splitlines():
        key = line.split("=")[0].strip()
        if key in ("hil_base_port", "gcs_base_port", "zenoh_base_port", "keystore"):
            continue
        if key == "lost_timeout_s" and lost_timeout_s is not None:
            line = f"lost_timeout_s = {lost_timeout_s:g}"
        lines.append(line)
        if line.strip() == "[team]":
            lines += [f"hil_base_port = {base_port}", f"gcs_base_port = {base_port + 100}",
                      f"zenoh_base_port = {base_port + 200}"]
        elif line.strip() == "[security]":
            lines.append(f"keystore = \"{folder / 'keys'}\"")
    path = folder / source.name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@dataclass
class ProcessUsage:
    """Last CPU and memory readings of one child process."""

    cpu_s: float = 0.0
    """User + system CPU time (s)."""
    rss_kib: int = 0
    """Resident set size (KiB) at the last reading."""
    hwm_kib: int = 0
    """Peak resident set size (KiB)."""


@dataclass
class UsageSampler:
    """Reads ``/proc`` for a set of pids, at most every ``interval_s``."""

    pids: dict[str, int]
    interval_s: float = 0.5
    usage: dict[str, ProcessUsage] = field(default_factory=dict)
    _next: float = 0.0

    def sample(self, force: bool = False) -> None:
        """Refresh the readings (children that exited keep their last one)."""
        now = time.monotonic()
        if not force and now < self._next:
            return
        self._next = now + self.interval_s
        for name, pid in self.pids.items():
            try:
                stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                status = Path(f"/proc/{pid}/status").read_text().splitlines()
            except OSError:
                continue
            u = self.usage.setdefault(name, ProcessUsage())
            u.cpu_s = (int(stat[11]) + int(stat[12])) * CLOCK_TICK_S  # utime, stime (fields 14, 15)
            for row in status:
                if row.startswith("VmRSS:"):
                    u.rss_kib = int(row.split()[1])
                elif row.startswith("VmHWM:"):
                    u.hwm_kib = int(row.split()[1])


def plan(mission: Mission, mode: str | None):
    """Plan both phases; (PlanFiles, formation wall s, mission wall s)."""
    from groundstation.cli import plan_mission

    files = plan_mission(mission, "all", mode, say=lambda text: None)
    return files, float(files.summary["formation"]["wall_s"]), float(files.summary["mission"]["wall_s"])


def run_processes(mission: Mission, mission_path: Path, files, run_dir: Path, timeout_s: float,
                  startup_timeout_s: float, pin: bool = True) -> dict:
    """The ``gcs run`` flow with processes; figures of the loop and the run's metrics."""
    from groundstation.metrics import compute_metrics
    from groundstation.mission_control import MissionControl
    from groundstation.sitl import SitlLayout, ensure_keys, host_cpu_plan, start_agents, start_simulator
    from groundstation.supervisor import ProcessSupervisor

    layout = SitlLayout(run_dir)
    ensure_keys(mission)
    duration = files.formation_duration_s() + files.mission_duration_s() + 120.0
    cpu0 = time.process_time()
    first: list[float] = []  # (wall, vehicle time) of the first telemetry with time > 0
    last: list[float] = []
    cpu_at_first: dict[str, float] = {}  # CPU s per child when the loop began (start-up excluded)
    cpus = host_cpu_plan(mission) if pin else None
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        extra = ("--startup-timeout", f"{startup_timeout_s:g}")
        start_agents(sup, mission_path, mission, layout, agent_extra={v: extra for v in mission.team.ids},
                     cpu_plan=cpus)
        sampler = UsageSampler({c.name: c.process.pid for c in sup.children})
        mc_box: list[MissionControl] = []

        def check() -> None:
            sup.check()
            sampler.sample()
            if mc_box:
                t_vehicle = mc_box[0].vehicle_time_s()
                if t_vehicle > 0.0:
                    if not first:
                        first[:] = [time.monotonic(), t_vehicle]
                        sampler.sample(force=True)
                        cpu_at_first.update({name: u.cpu_s for name, u in sampler.usage.items()})
                    last[:] = [time.monotonic(), t_vehicle]

        mc = MissionControl.connect(mission, run_dir / "tlogs", lambda text: None, check=check,
                                    require_sensors=False, timeout_s=startup_timeout_s)
        mc_box.append(mc)
        try:
            mc.upload(files)
            mc.schedule(files, takeoff_time_s=1.0)
            start_simulator(sup, mission_path, mission, layout, duration_s=duration, cpu_plan=cpus)
            sampler.pids["simlink"] = sup.children[-1].process.pid
            mc.watch(timeout_s)
            if mission.mission_phase is not None:
                mc.hover(mission.mission_phase.hover_time_s)
            mc.land()
            check()
            sampler.sample(force=True)
            times = mc.times
        finally:
            mc.close()
            _stop_and_wait(sup, 120.0)
            sup.stop_all()
    metrics = compute_metrics(mission, layout, times)
    loop_wall = last[0] - first[0]
    loop_sim = last[1] - first[1]
    agents = [u for name, u in sampler.usage.items() if name.startswith("agent-")]
    sim = sampler.usage.get("simlink", ProcessUsage())
    gcs_cpu = time.process_time() - cpu0
    n = max(len(agents), 1)
    periods = loop_sim / (1.0 / mission.sim.control_rate_hz)
    loop_cpu = {name: u.cpu_s - cpu_at_first.get(name, 0.0) for name, u in sampler.usage.items()}
    agent_loop_cpu = [c for name, c in loop_cpu.items() if name.startswith("agent-")]
    return {
        "metrics": metrics,
        "loop_wall_s": loop_wall,
        "loop_sim_s": loop_sim,
        "realtime_factor": loop_sim / loop_wall if loop_wall > 0 else math.nan,
        "cpu_per_agent_s": sum(u.cpu_s for u in agents) / n,
        "cpu_per_agent_max_s": max((u.cpu_s for u in agents), default=0.0),
        "rss_per_agent_mib": sum(u.rss_kib for u in agents) / n / 1024.0,
        "peak_rss_per_agent_mib": max((u.hwm_kib for u in agents), default=0) / 1024.0,
        "simlink_cpu_s": sim.cpu_s,
        "simlink_rss_mib": sim.hwm_kib / 1024.0,
        "gcs_cpu_s": gcs_cpu,
        "sitl_cpu_total_s": sum(u.cpu_s for u in agents) + sim.cpu_s + gcs_cpu,
        "cpu_plan": cpus.describe() if cpus is not None else "scheduler",
        # CPU during the closed loop only (first to last telemetry; start-up excluded), per control period
        "agent_cpu_per_period_us": sum(agent_loop_cpu) / n / periods * 1e6 if periods > 0 else math.nan,
        "agent_cpu_per_period_max_us": max(agent_loop_cpu, default=0.0) / periods * 1e6 if periods > 0 else math.nan,
        "simlink_cpu_per_period_us": loop_cpu.get("simlink", 0.0) / periods * 1e6 if periods > 0 else math.nan,
    }


def _stop_and_wait(sup, timeout_s: float) -> None:
    """SIGTERM every child and give each time to write its log (the supervisor's 3 s grace is too short
    for a large compressed ground truth on a loaded machine)."""
    for c in sup.children:
        if c.process.poll() is None:
            c.process.terminate()
    deadline = time.monotonic() + timeout_s
    for c in sup.children:
        try:
            c.process.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            pass


def run_inprocess(mission: Mission, files, run_dir: Path) -> dict:
    """The same team and plan in one process."""
    from benchmarks.inprocess_team import run_team
    from groundstation.metrics import compute_metrics
    from groundstation.sitl import SitlLayout

    layout = SitlLayout(run_dir)
    cpu0 = time.process_time()
    result = run_team(mission, files, layout)
    cpu = time.process_time() - cpu0
    metrics = compute_metrics(mission, layout, result.times)
    return {"metrics": metrics, "realtime_factor": result.realtime_factor, "wall_s": result.wall_seconds,
            "sim_s": result.sim_seconds, "core_s": result.core_seconds, "world_s": result.world_seconds,
            "steps": result.steps, "cpu_s": cpu}


METRIC_KEYS = ("formation_error_m", "reconstruction_error_m", "reconstruction_time_s", "min_separation_m",
               "min_obstacle_clearance_m", "min_vehicle_separation_m", "collisions", "leader_e_p_rms",
               "all_in_target", "lost_vehicles")


def benchmark(agents: int, *, mode: str | None, base_port: int, keep: Path | None, timeout_s: float,
              inprocess: bool = True, processes: bool = True, lost_timeout_s: float | None = None,
              startup_timeout_s: float = 900.0, pin: bool = True) -> dict:
    """Run the benchmark; the flat result object."""
    source = mission_for(agents)
    if not source.exists():
        raise FileNotFoundError(f"{source}: no mission for {agents} agents "
                                f"(write one with: python -m benchmarks.scale_missions {agents})")
    work = Path(tempfile.mkdtemp(prefix=f"e2e{agents}-")) if keep is None else keep
    work.mkdir(parents=True, exist_ok=True)
    try:
        mission_path = mission_copy(source, work, base_port, lost_timeout_s)
        mission = load_mission(mission_path)
        if len(mission.team.ids) != agents:
            raise ValueError(f"{source} has {len(mission.team.ids)} vehicles, not {agents}")
        t0 = time.perf_counter()
        files, formation_s, mission_s = plan(mission, mode)
        out: dict = {"agents": agents, "mission": mission.name, "planning_s": time.perf_counter() - t0,
                     "planning_formation_s": formation_s, "planning_mission_s": mission_s,
                     "planner_mode": files.summary["formation"]["mode"]}
        load_before = os.getloadavg()[0]
        if processes:
            proc = run_processes(mission, mission_path, files, work / "sitl", timeout_s, startup_timeout_s, pin)
            m = proc.pop("metrics")
            out.update(proc)
            out.update({k: _json_value(m.get(k)) for k in METRIC_KEYS})
        if inprocess:
            ip = run_inprocess(mission, files, work / "inprocess")
            m = ip.pop("metrics")
            out["inprocess_realtime_factor"] = ip["realtime_factor"]
            out["inprocess_wall_s"] = ip["wall_s"]
            out["inprocess_cpu_s"] = ip["cpu_s"]
            out["inprocess_sim_s"] = ip["sim_s"]
            out["inprocess_agent_step_us"] = ip["core_s"] / max(ip["steps"] * agents, 1) * 1e6
            out["inprocess_world_step_us"] = ip["world_s"] / max(ip["steps"], 1) * 1e6
            out.update({f"inprocess_{k}": _json_value(m.get(k)) for k in METRIC_KEYS})
            if not processes:
                out.update({k: _json_value(m.get(k)) for k in METRIC_KEYS})
        if processes and inprocess:
            out["sitl_cost_ratio"] = out["inprocess_realtime_factor"] / out["realtime_factor"]
            # CPU seconds per simulated second, processes over in-process (parallelism left out)
            out["sitl_cpu_ratio"] = ((out["sitl_cpu_total_s"] / out["loop_sim_s"])
                                     / (out["inprocess_cpu_s"] / out["inprocess_sim_s"]))
        out["load_average_1min_before"] = load_before
        out["load_average_1min_after"] = os.getloadavg()[0]
        out["cpus"] = os.cpu_count()
        out["python"] = platform.python_version()
        return out
    finally:
        if keep is None:
            shutil.rmtree(work, ignore_errors=True)


def _json_value(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return ",".join(str(x) for x in v)
    return v


def summary_line(r: dict) -> str:
    """One line for the terminal."""
    parts = [f"e2e: {r['agents']} agents"]
    if "realtime_factor" in r:
        parts.append(f"SITL {r['realtime_factor']:.2f}x real time")
    if "inprocess_realtime_factor" in r:
        parts.append(f"in-process {r['inprocess_realtime_factor']:.2f}x")
    if "sitl_cost_ratio" in r:
        parts.append(f"cost ratio {r['sitl_cost_ratio']:.2f} (wall), {r['sitl_cpu_ratio']:.2f} (CPU)")
    if "cpu_per_agent_s" in r:
        parts.append(f"CPU/agent {r['cpu_per_agent_s']:.1f} s ({r['agent_cpu_per_period_us']:.0f} us/period in the loop, "
                     f"simlink {r['simlink_cpu_per_period_us']:.0f} us/period), RSS/agent {r['rss_per_agent_mib']:.0f} MiB")
    parts.append(f"planning {r['planning_s']:.1f} s")
    fe = r.get("formation_error_m")
    parts.append(f"formation error {fe:.2e} m" if isinstance(fe, float) else "formation error n/a")
    re_ = r.get("reconstruction_error_m")
    parts.append(f"reconstruction {re_:.2e} m" if isinstance(re_, float) else "reconstruction n/a")
    parts.append(f"collisions {r.get('collisions')}")
    parts.append(f"load {r['load_average_1min_before']:.1f}")
    return ", ".join(parts)


def main(argv: list[str] | None = None) -> int:
    """Command line; the exit code (2 on bad input)."""
    ap = argparse.ArgumentParser(description="Closed-loop speed at scale: SITL processes and in-process, side by side.")
    ap.add_argument("--agents", type=int, required=True, help="team size (5: the case study; else missions/scale_N.toml)")
    ap.add_argument("--json", type=Path, default=None, help="write the flat result object here")
    ap.add_argument("--mode", choices=("fast", "exact"), default=None, help="planner mode (default: the mission's)")
    ap.add_argument("--base-port", type=int, default=None, help="first port (default 30000 + 30 × agents, capped)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run folders here")
    ap.add_argument("--timeout", type=float, default=1800.0, help="wall s allowed for the mission to reach its target")
    ap.add_argument("--startup-timeout", type=float, default=900.0,
                    help="wall s for the agents to start and answer (N processes importing at once on a loaded host)")
    ap.add_argument("--lost-timeout", type=float, default=None,
                    help="override sim.lost_timeout_s (wall s); default: the mission's, 10 s for more than 5 agents")
    ap.add_argument("--no-pin", action="store_true",
                    help="let the scheduler place the processes (default: one CPU each, as gcs run does)")
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--no-inprocess", action="store_true", help="only the process run")
    which.add_argument("--inprocess-only", action="store_true", help="only the in-process run")
    args = ap.parse_args(argv)
    if args.agents < 1:
        print(f"e2e: --agents must be at least 1, got {args.agents}", file=sys.stderr)
        return 2
    base = args.base_port if args.base_port is not None else 30000 + min(30 * args.agents, 690)
    try:
        r = benchmark(args.agents, mode=args.mode, base_port=base, keep=args.keep, timeout_s=args.timeout,
                      inprocess=not args.no_inprocess, processes=not args.inprocess_only,
                      lost_timeout_s=args.lost_timeout if args.lost_timeout is not None else (
                          10.0 if args.agents > 5 else None),
                      startup_timeout_s=args.startup_timeout, pin=not args.no_pin)
    except (FileNotFoundError, ValueError, FormflightError) as exc:
        print(f"e2e: {exc}", file=sys.stderr)
        return 2
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    print(summary_line(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
