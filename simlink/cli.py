"""``simlink``: the SITL simulator as a process.

::

    simlink --mission FILE [--lockstep | --realtime] [--duration S] [--log DIR]
            [--demo-hover] [--vehicles 1,2] [--seed N] [--host H] [--hil-base-port P]
            [--monitor HOST:PORT ...] [--start-timeout S] [--lost-timeout S] [--json OUT]
    simlink --mission FILE --prepare-only

It opens one HIL port per vehicle (``docs/hil-wire.md``), waits until every
agent has said hello (lockstep), runs the world for the duration and prints
a one-line summary. ``--demo-hover`` starts one hover-responder process per
vehicle itself (test tooling that climbs to the take-off altitude and holds
it). Exit codes: 0 done, 2 bad mission or arguments, 3 start-up failed
(port in use, agents silent), 4 a child process died, 130 interrupted
(Ctrl-C), 143 terminated (SIGTERM); on every exit the ground-truth log is
closed and the children are stopped.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ffcommon.affinity import parse_cpu_list, pin_process
from ffcommon.errors import FormflightError, MissionError
from ffcommon.mission import Mission, Team, load_mission
from simlink.errors import SimError
from simlink.groundtruth import GroundTruthLog
from simlink.hil import EndpointError, HilEndpoint, parse_endpoint
from simlink.hover_responder import warm_up
from simlink.lockstep import LOCKSTEP, REALTIME, LinkEvent, LoopSettings, RunAborted, RunResult, StartTimeoutError, run
from simlink.prepare import prepare
from simlink.world import World

EXIT_OK = 0
"""Run completed."""
EXIT_USAGE = 2
"""Bad mission file or command line."""
EXIT_STARTUP = 3
"""Ports could not be opened or agents never said hello."""
EXIT_CHILD_DIED = 4
"""A hover-responder child exited during the run."""
EXIT_INTERRUPTED = 130
"""Ctrl-C."""
EXIT_TERMINATED = 143
"""SIGTERM (the log is still closed and the children stopped)."""

_PR_SET_PDEATHSIG = 1
_START_TIMEOUT_S = 60.0
_DEMO_START_TIMEOUT_S = 600.0


class UsageError(SimError, ValueError):
    """A command-line value is wrong (names the option)."""


class _Terminated(BaseException):
    """SIGTERM arrived (raised from the signal handler so that ``finally`` blocks run)."""


@dataclass
class _StopSignals:
    """SIGINT / SIGTERM, raised where they land and also remembered.

    Python runs a signal handler at the next bytecode, which may be inside a
    finalizer that ``gc.collect()`` is running; an exception raised there is
    printed and dropped, and the run would go on. The run loop therefore also
    calls :meth:`check` (with its abort check), which raises again.
    """

    received: int | None = None
    """The first stop signal received, or None."""

    def handler(self, signum: int, frame: object) -> None:
        if self.received is None:
            self.received = signum
        self.check()

    def check(self) -> None:
        """Raise the stop exception of a received signal (KeyboardInterrupt or _Terminated)."""
        if self.received == signal.SIGINT:
            raise KeyboardInterrupt
        if self.received == signal.SIGTERM:
            raise _Terminated()


def _child_setup() -> None:  # between fork and exec in the child
    # Ctrl-C reaches the whole process group: the parent alone handles it and stops the children
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


@dataclass
class Children:
    """Hover-responder processes started by ``--demo-hover``; stops all of them on close."""

    processes: dict[int, subprocess.Popen] = field(default_factory=dict)
    """Vehicle id → process."""

    def start(self, mission_path: Path, vehicle_id: int, host: str, port: int) -> None:
        """Start the hover responder of one vehicle."""
        argv = [sys.executable, "-m", "simlink.hover_responder", "--mission", str(mission_path),
                "--vehicle", str(vehicle_id), "--host", host, "--port", str(port)]
        self.processes[vehicle_id] = subprocess.Popen(argv, stdin=subprocess.DEVNULL, preexec_fn=_child_setup)

    def cpu_seconds(self) -> float | None:
        """User + system CPU time used so far by all children (s), from ``/proc``; None where unavailable."""
        total = 0.0
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        for p in self.processes.values():
            try:
                stat = Path(f"/proc/{p.pid}/stat").read_text()
            except OSError:
                return None
            fields = stat[stat.rfind(")") + 2:].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        return total

    def died(self) -> str | None:
        """A message if a child has exited, else None."""
        for vid, p in self.processes.items():
            rc = p.poll()
            if rc is not None:
                return f"the hover responder of vehicle {vid} exited with code {rc}"
        return None

    def close(self) -> None:
        """Terminate every child, kill those that do not stop within 2 s, reap all."""
        for p in self.processes.values():
            if p.poll() is None:
                p.terminate()
        for p in self.processes.values():
            try:
                p.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class _HoverMeter:
    """Ground-truth distance of every vehicle to its hover point, after the climb and settle time."""

    def __init__(self, world: World, mission: Mission, altitude_m: float, from_s: float) -> None:
        self._world = world
        self._from_s = from_s
        self._target = np.array([[*mission.team.member(v).initial_position_m[:2], -altitude_m]
                                 for v in world.vehicle_ids])
        self._max = 0.0
        self._sq = 0.0
        self._n = 0

    def record(self) -> None:
        if self._world.time_s < self._from_s:
            return
        e = np.linalg.norm(self._world.state_array()[:, 0:3] - self._target, axis=1)
        self._max = max(self._max, float(e.max()))
        self._sq += float(np.dot(e, e))
        self._n += e.size

    def event(self, event: dict) -> None:
        pass

    def summary(self) -> tuple[float, float] | None:
        """(max, rms) error in m, or None if nothing was measured."""
        if not self._n:
            return None
        return self._max, math.sqrt(self._sq / self._n)


class _Tee:
    def __init__(self, *sinks: object) -> None:
        self._sinks = [s for s in sinks if s is not None]
        if len(self._sinks) == 1:
            self.record = self._sinks[0].record  # called every period: skip the loop for the usual lone log

    def record(self) -> None:
        for s in self._sinks:
            s.record()

    def event(self, event: dict) -> None:
        for s in self._sinks:
            s.event(event)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="simlink", description="formflight SITL simulator (MAVLink HIL, lockstep).")
    ap.add_argument("--mission", required=True, type=Path, help="mission file (TOML)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const=LOCKSTEP,
                      help="step only when every live vehicle answered (default)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const=REALTIME,
                      help="step at the wall-clock rate, never wait for agents")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: sim.duration_s)")
    ap.add_argument("--log", type=Path, help="write the ground-truth log to this directory")
    ap.add_argument("--demo-hover", action="store_true",
                    help="start one hover-responder process per vehicle (take off, hover, report errors)")
    ap.add_argument("--vehicles", help="comma-separated vehicle ids to simulate (default: the whole team)")
    ap.add_argument("--seed", type=int, help="override sim.seed")
    ap.add_argument("--host", help="address to bind the HIL ports on (default: team.host)")
    ap.add_argument("--hil-base-port", type=int, help="vehicle i's HIL port becomes BASE + i")
    ap.add_argument("--monitor", action="append", default=[], metavar="HOST:PORT",
                    help="also send heartbeats and 10 Hz HIL_STATE_QUATERNION here (e.g. MAVSDK udpin); repeatable")
    ap.add_argument("--start-timeout", type=float,
                    help="wall s to wait for every agent's hello (default 60, with --demo-hover 600)")
    ap.add_argument("--lost-timeout", type=float,
                    help="wall s before a silent vehicle is lost (default: sim.lost_timeout_s)")
    ap.add_argument("--json", type=Path, help="write the run summary as one flat JSON object")
    ap.add_argument("--cpu", metavar="LIST", help="run this process (all its threads) on these CPUs, e.g. 0 or 0-1")
    ap.add_argument("--quiet", action="store_true", help="no event lines, only the summary")
    ap.add_argument("--prepare-only", action="store_true",
                    help="compile the simulator's kernels into the kernel cache and exit (gcs run does it once "
                         "before it starts a team)")
    ap.set_defaults(mode=LOCKSTEP)
    return ap


def _vehicle_ids(text: str | None, team: Team, mission_path: Path) -> tuple[int, ...]:
    if text is None:
        return team.ids
    try:
        ids = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--vehicles: expected comma-separated ids, got {text!r}") from None
    unknown = [v for v in ids if v not in team.ids]
    if unknown or not ids or len(set(ids)) != len(ids):
        raise UsageError(f"--vehicles: {text!r} must name distinct vehicles of {mission_path} "
                         f"(team.vehicle ids {list(team.ids)})")
    return ids


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise UsageError(f"{name}: must be a positive number of seconds, got {value}")


def _summary(res: RunResult, ids: Sequence[int], endpoint: HilEndpoint, hover: tuple[float, float] | None,
             collisions: int, seed: int) -> dict:
    garbage = sum(endpoint.stats[v].wire.garbage_datagrams for v in ids)
    bad_crc = sum(endpoint.stats[v].wire.bad_crc for v in ids)
    refused = sum(endpoint.stats[v].refused for v in ids)
    out = {
        "mode": res.mode,
        "vehicles": len(ids),
        "seed": seed,
        "control_period_s": res.control_period_s,
        "steps": res.steps,
        "sim_seconds": res.sim_seconds,
        "wall_seconds": res.wall_seconds,
        "realtime_factor": res.realtime_factor,
        "sim_cpu_us_per_step": 1e6 * res.cpu_seconds / res.steps if res.steps else 0.0,
        "send_us_per_step": 1e6 * res.send_seconds / res.steps if res.steps else 0.0,
        "wait_us_per_step": 1e6 * res.wait_seconds / res.steps if res.steps else 0.0,
        "world_us_per_step": 1e6 * res.step_seconds / res.steps if res.steps else 0.0,
        "start_wall_seconds": res.start_wall_seconds,
        "lost": ",".join(str(v) for v in res.lost),
        "link_events": len(res.events),
        "stale_commands": res.stale_commands,
        "invalid_commands": res.invalid_commands,
        "overruns": res.overruns,
        "garbage_datagrams": garbage,
        "bad_crc_frames": bad_crc,
        "refused_datagrams": refused,
        "collisions": collisions,
    }
    if hover is not None:
        out["hover_error_max_m"], out["hover_error_rms_m"] = hover
    return out


def _line(s: dict) -> str:
    text = (f"simlink: {s['mode']}, {s['vehicles']} vehicle(s), {s['sim_seconds']:.2f} sim s in "
            f"{s['wall_seconds']:.2f} wall s ({s['realtime_factor']:.1f}x real time)")
    if "hover_error_max_m" in s:
        text += f", hover error max {s['hover_error_max_m']:.3f} m rms {s['hover_error_rms_m']:.3f} m"
    elif "hover_error_from_s" in s:
        text += f", hover error not measured (it starts after climb + settle, {s['hover_error_from_s']:g} s)"
    text += (f", lost: {s['lost'] or 'none'}, garbage datagrams: {s['garbage_datagrams']}, "
             f"refused datagrams: {s['refused_datagrams']}, collisions: {s['collisions']}")
    return text


def execute(args: argparse.Namespace, signals: _StopSignals | None = None) -> int:
    """Run the simulator for parsed arguments (see :func:`main`); returns the exit code.

    ``signals``, when given, is checked with the run's abort check (see :class:`_StopSignals`).
    """
    mission = load_mission(args.mission)
    if args.prepare_only:
        started = time.monotonic()
        prepare(mission)
        print(f"simlink: kernels ready in {time.monotonic() - started:.1f} s")
        return EXIT_OK
    _positive("--duration", args.duration)
    _positive("--start-timeout", args.start_timeout)
    _positive("--lost-timeout", args.lost_timeout)
    ids = _vehicle_ids(args.vehicles, mission.team, args.mission)
    host = args.host or mission.team.host
    if args.hil_base_port is not None and not 1024 <= args.hil_base_port <= 65000:
        raise UsageError(f"--hil-base-port: must be 1024..65000, got {args.hil_base_port}")
    ports = {v: (args.hil_base_port + v if args.hil_base_port is not None else mission.team.member(v).hil_port)
             for v in ids}
    try:
        monitors = [parse_endpoint(m) for m in args.monitor]
    except ValueError as exc:
        raise UsageError(f"--monitor: {exc}") from None
    cpus = None
    if args.cpu is not None:
        try:
            cpus = parse_cpu_list(args.cpu)
        except ValueError as exc:
            raise UsageError(f"--cpu: {exc}") from None
    # our own children are watched (a dead one stops the run), so they may take long to start
    # (a fresh clone compiles its numba kernels first)
    start_timeout = args.start_timeout or (_DEMO_START_TIMEOUT_S if args.demo_hover else _START_TIMEOUT_S)
    settings = LoopSettings(duration_s=args.duration or mission.sim.duration_s, mode=args.mode,
                            lost_timeout_s=args.lost_timeout or mission.sim.lost_timeout_s,
                            start_timeout_s=start_timeout)
    world = World(mission, ids, seed=args.seed)
    children = Children()
    log = None
    endpoint = HilEndpoint(host, ports, monitors)
    try:
        meter = None
        if args.demo_hover:
            alt = mission.takeoff.altitude_m
            meter = _HoverMeter(world, mission, alt, mission.takeoff.climb_time_s + mission.takeoff.settle_time_s)
            warm_up(mission.vehicle)
            for v in ids:
                children.start(args.mission, v, host, ports[v])
        if args.log is not None:
            log = GroundTruthLog(args.log, world)

        def on_event(ev: LinkEvent) -> None:
            if not args.quiet:
                print(f"simlink: vehicle {ev.vehicle_id} {ev.kind} at sim t = {ev.time_s:.3f} s", file=sys.stderr)

        died = children.died if args.demo_hover else None

        def abort() -> str | None:
            if signals is not None:
                signals.check()
            return died() if died is not None else None
        cpu_children: list[float | None] = [None]

        def on_start() -> None:
            # after the hellos: the children's start-up stays out of their CPU count
            cpu_children[0] = children.cpu_seconds() if args.demo_hover else None

        if cpus is not None:
            try:
                pin_process(cpus)
            except OSError as exc:
                raise UsageError(f"--cpu {args.cpu}: {exc}") from None
        gc.collect()
        gc.freeze()  # the world, sockets and codecs live for the whole run: keep them out of the collector's scans
        res = run(world, endpoint, settings, log=_Tee(log, meter), abort=abort, on_event=on_event,
                  on_start=on_start)
        summary = _summary(res, ids, endpoint, meter.summary() if meter else None, len(world.collisions), world.seed)
        if meter is not None:
            summary["hover_error_from_s"] = mission.takeoff.climb_time_s + mission.takeoff.settle_time_s
        if cpu_children[0] is not None:
            cpu_after = children.cpu_seconds()
            if cpu_after is not None and res.steps:
                summary["responder_cpu_us_per_step"] = 1e6 * (cpu_after - cpu_children[0]) / res.steps / len(ids)
        if args.log is not None:
            summary["log"] = str(args.log)
        print(_line(summary))
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(summary, indent=1) + "\n")
        return EXIT_OK
    finally:
        if log is not None:
            log.close()
        endpoint.close()
        children.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``simlink``; returns (and exits with) the exit code."""
    args = _parser().parse_args(argv)
    in_main_thread = threading.current_thread() is threading.main_thread()
    signals = _StopSignals() if in_main_thread else None
    previous = {}
    if signals is not None:
        previous = {sig: signal.signal(sig, signals.handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return execute(args, signals)
    except MissionError as exc:
        print(f"simlink: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except UsageError as exc:
        print(f"simlink: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (EndpointError, StartTimeoutError) as exc:
        print(f"simlink: {exc}", file=sys.stderr)
        return EXIT_STARTUP
    except RunAborted as exc:
        print(f"simlink: stopped: {exc}", file=sys.stderr)
        return EXIT_CHILD_DIED
    except KeyboardInterrupt:
        print("simlink: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except _Terminated:
        print("simlink: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except FormflightError as exc:
        print(f"simlink: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"simlink: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
