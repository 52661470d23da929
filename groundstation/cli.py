"""``gcs``: plan, dispatch, fly, watch and report formflight missions.

Exit codes: 0 success, 1 the mission failed (a vehicle refused, went
silent, a step timed out), 2 bad input (mission file, plan directory, keys,
an infeasible plan).
"""

from __future__ import annotations

import json
import math
import re
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

import click

from ffcommon.errors import FormflightError
from ffcommon.mission import Mission, load_mission

if TYPE_CHECKING:
    from groundstation.mission_control import FlightTimes
    from groundstation.planfiles import PlanFiles
    from groundstation.sitl import SitlLayout

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def _fail(message: str, code: int, hint: str = "") -> NoReturn:
    click.secho(f"gcs: error: {message}", fg="red", err=True)
    if hint:
        click.echo(f"gcs: {hint}", err=True)
    sys.exit(code)


def _load(path: str) -> Mission:
    try:
        return load_mission(path)
    except FormflightError as exc:
        _fail(str(exc), EXIT_BAD_INPUT, "fix the mission file; its format is described in docs/mission-files.md")


def _say(text: str) -> None:
    click.echo(f"{click.style('gcs', fg='cyan')}: {text}")


class StatusLine:
    """A progress line: rewritten in place on a terminal; elsewhere (a log, CI) printed when it says
    something new, and every :data:`STATUS_REPEAT_S` seconds while it does not."""

    def __init__(self) -> None:
        self._tty = sys.stderr.isatty()
        self._shown = False
        self._last_words = ""
        self._last_print = -math.inf

    def __call__(self, text: str) -> None:
        """Show ``text`` (one line, no newline)."""
        line = f"{click.style('gcs', fg='cyan')}: {text}"
        if self._tty:
            click.echo("\r\x1b[K" + line, nl=False, err=True)
            self._shown = True
            return
        words = re.sub(r"\d+ s\b", "", text)  # the ticking seconds alone are not news
        now = time.monotonic()
        if words != self._last_words or now - self._last_print >= STATUS_REPEAT_S:
            click.echo(line, err=True)
            self._last_words, self._last_print = words, now

    def end(self) -> None:
        """End the line (a terminal gets its newline)."""
        if self._tty and self._shown:
            click.echo("", err=True)
        self._shown = False


STATUS_REPEAT_S = 15.0
"""Seconds between repeats of an unchanged progress line outside a terminal."""


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="formflight")
def main() -> None:
    """formflight ground station: plan, dispatch, fly, watch and report missions."""


# --------------------------------------------------------------------------------------------
# plan
# --------------------------------------------------------------------------------------------
def plan_mission(mission: Mission, phase: str, mode: str | None, say=_say):
    """Plan the phases of ``mission``; returns (PlanFiles, summary dict).

    Raises PlannerError, MissionError when the mission lacks the table of a phase it is asked to plan, and
    TrajectoryFileError when a plan does not fit a trajectory file."""
    from groundstation.planfiles import PlanFiles, encode_plan
    from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner

    from ffcommon.errors import MissionError

    for needed, table, present in (("formation", "formation_phase", mission.formation is not None),
                                   ("mission", "mission_phase", mission.mission_phase is not None)):
        if phase in (needed, "all") and not present:
            raise MissionError(str(mission.path), table, f"missing table: --phase {phase} plans the {needed} "
                                                         f"phase from it")
    summary: dict = {"mission": mission.name}
    formation: dict[int, bytes] = {}
    mission_files: dict[int, bytes] = {}
    jobs = []
    if phase in ("formation", "all"):
        jobs.append(("formation", FormationPhasePlanner(mission)))
    if phase in ("mission", "all"):
        jobs.append(("mission", MissionPhasePlanner(mission)))
    for name, planner in jobs:
        say(f"planning the {name} phase ({mode or mission.planner.mode} mode)…")
        plan = planner.plan(mode=mode)
        cert = plan.certificate
        summary[name] = {
            "mode": plan.mode, "solver": plan.solver, "status": plan.status, "cost": plan.cost, "gap": plan.gap,
            "build_s": plan.build_s, "solve_s": plan.solve_s, "certify_s": plan.certify_s, "wall_s": plan.wall_s,
            "binaries": plan.n_binaries, "duration_s": plan.duration_s, "certified": cert.passed,
            "min_obstacle_clearance_m": cert.min_obstacle_clearance_m,
            "min_pair_separation_m": cert.min_pair_separation_m if math.isfinite(cert.min_pair_separation_m) else None,
            "max_thrust_n": cert.max_thrust_n, "max_tilt_rad": cert.max_tilt_rad,
            "max_body_rate_rad_s": cert.max_body_rate_rad_s,
        }
        say(f"  {name}: cost {plan.cost:.4g}, {plan.wall_s:.2f} s wall, gap {plan.gap:.2%}, certificate "
            f"{click.style('PASS', fg='green')}: {cert.summary()}")
        files = encode_plan(mission, name, plan.trajectories)
        (formation if name == "formation" else mission_files).update(files)
    return PlanFiles(formation=formation, mission=mission_files, summary=summary)


@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--phase", type=click.Choice(["formation", "mission", "all"]), default="all", show_default=True)
@click.option("--mode", type=click.Choice(["fast", "exact"]), default=None, help="Default: the mission's planner.mode.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Plan directory to write.")
def plan(mission_path: str, phase: str, mode: str | None, out_dir: str) -> None:
    """Plan, certify and write one trajectory file per vehicle per phase."""
    from groundstation.planfiles import write_plan

    mission = _load(mission_path)
    try:
        files = plan_mission(mission, phase, mode)
    except FormflightError as exc:  # planner errors, a missing phase table, a plan no trajectory file holds
        _fail(str(exc), EXIT_BAD_INPUT)
    written = write_plan(Path(out_dir), files)
    _say(f"wrote {len(written)} files to {out_dir}")


# --------------------------------------------------------------------------------------------
# keys
# --------------------------------------------------------------------------------------------
@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Keystore folder (default: the mission's security.keystore).")
@click.option("--force", is_flag=True, help="Overwrite existing keys.")
def keys(mission_path: str, out_dir: str | None, force: bool) -> None:
    """Generate MAVLink signing keys and zenoh credentials (CA, per-agent certificates)."""
    from ffcommon.credentials import CredentialsError, generate_zenoh_credentials, zenoh_folder
    from groundstation.errors import KeystoreError
    from groundstation.keys import generate_signing_keys

    mission = _load(mission_path)
    store = Path(out_dir) if out_dir else mission.security.keystore
    if not force and zenoh_folder(store).exists():
        _fail(f"{zenoh_folder(store)} exists already", EXIT_BAD_INPUT, "use --force to replace the keys")
    try:
        paths = generate_signing_keys(store, mission.team.ids, force=force)
        generate_zenoh_credentials(store, mission.team.ids, hosts=(mission.team.host,), force=force)
    except (KeystoreError, CredentialsError) as exc:
        _fail(str(exc), EXIT_BAD_INPUT, "use --force to replace existing keys")
    _say(f"wrote {len(paths)} MAVLink signing keys and the zenoh CA + {len(mission.team.ids)} agent certificates "
         f"to {store} (private permissions)")


# --------------------------------------------------------------------------------------------
# dispatch / run
# --------------------------------------------------------------------------------------------
def fly(mission: Mission, files, tlog_dir: Path | None, check=lambda: None, timeout_s: float = 600.0,
        start_simulator=None, connect_timeout_s: float = 60.0):
    """Connect, upload, take off, fly both phases, hover at the target, land. Returns FlightTimes.

    With ``start_simulator`` (a SITL run) the whole timeline is scheduled in
    vehicle time before the simulator is started, so lockstep runs repeat
    exactly; without it (vehicles already running) the GCS takes off, then
    schedules the phases a moment ahead.
    """
    from groundstation.mission_control import MissionControl

    line = StatusLine()
    try:
        mc = MissionControl.connect(mission, tlog_dir, _say, check=check, require_sensors=start_simulator is None,
                                    timeout_s=connect_timeout_s, progress=line)
    finally:
        line.end()
    try:
        n_files = len(files.formation) + len(files.mission)
        with click.progressbar(length=n_files, label="gcs: uploading trajectories", file=sys.stderr) as bar:
            mc.upload(files, bar.update)
        _say(f"uploaded {n_files} trajectory files (CRC verified by every agent)")
        if start_simulator is not None:
            mc.schedule(files, takeoff_time_s=1.0)
            start_simulator()
        else:
            mc.take_off(mission.takeoff.altitude_m)
            mc.start_phases(files)
        mc.watch(timeout_s)
        if mission.mission_phase is not None:
            mc.hover(mission.mission_phase.hover_time_s)
        mc.land()
        return mc.times
    finally:
        mc.close()


@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--plan", "plan_dir", required=True, type=click.Path(file_okay=False), help="Plan directory from 'gcs plan'.")
@click.option("--tlogs", "tlog_dir", type=click.Path(file_okay=False), default="tlogs", show_default=True)
@click.option("--connect-timeout", type=click.FloatRange(min=0.1), default=30.0, show_default=True,
              help="Seconds a vehicle may stay silent (one that reports booting may take up to 300 s) and "
                   "to wait for its telemetry.")
def dispatch(mission_path: str, plan_dir: str, tlog_dir: str, connect_timeout: float) -> None:
    """Upload a plan to running agents and fly it (formation, mission, land)."""
    from groundstation.errors import GroundStationError
    from groundstation.mission_control import MissionFailed
    from groundstation.planfiles import PlanDirectoryError, read_plan

    mission = _load(mission_path)
    try:
        files = read_plan(Path(plan_dir), mission)
    except PlanDirectoryError as exc:
        _fail(str(exc), EXIT_BAD_INPUT)
    try:
        fly(mission, files, Path(tlog_dir), connect_timeout_s=connect_timeout)
    except MissionFailed as exc:
        _fail(str(exc), EXIT_FAILED, "" if exc.step == "connect" else
              "check the agents' output; 'gcs land MISSION --all' brings everyone down")
    except GroundStationError as exc:
        _fail(str(exc), EXIT_BAD_INPUT)
    _say("mission complete")


@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--out", "run_dir", type=click.Path(file_okay=False), default=None,
              help="Run folder (default: runs/<mission>-<time>).")
@click.option("--realtime", is_flag=True, help="Pace the simulator to the wall clock instead of lockstep.")
@click.option("--mode", type=click.Choice(["fast", "exact"]), default=None, help="Planner mode.")
@click.option("--no-report", is_flag=True, help="Skip the figures and the HTML page.")
@click.option("--external-team", "external", is_flag=True,
              help="Start neither simlink nor the agents: they run already, share the run folder and the "
                   "simulator waits for RUN/simulator.go (see docker/compose.yaml, docs/docker.md).")
@click.option("--connect-timeout", type=click.FloatRange(min=0.1), default=60.0, show_default=True,
              help="Seconds an agent may stay silent (one that reports booting may take up to 300 s).")
@click.option("--plan", "plan_dir", type=click.Path(file_okay=False), default=None,
              help="Fly this plan directory (from 'gcs plan') instead of planning; with it a lockstep run repeats exactly.")
@click.option("--no-pin", is_flag=True,
              help="Let the scheduler place simlink and the agents instead of giving each a CPU by load and graph.")
def run(mission_path: str, run_dir: str | None, realtime: bool, mode: str | None, no_report: bool,
        external: bool, connect_timeout: float, plan_dir: str | None, no_pin: bool) -> None:
    """The main job: plan, start simlink and the agents, fly the mission in SITL, report."""
    from groundstation.errors import GroundStationError
    from groundstation.metrics import compute_metrics
    from groundstation.planfiles import write_plan
    from groundstation.sitl import SitlLayout, ensure_keys

    mission = _load(mission_path)
    out = Path(run_dir) if run_dir else Path("runs") / f"{mission.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    layout = SitlLayout(out)
    if external:
        _check_external(mission, layout, realtime)
    # plan first: a mission that cannot be flown leaves no run folder and no keys behind
    if plan_dir is not None:
        from groundstation.planfiles import PlanDirectoryError, read_plan

        try:
            files = read_plan(Path(plan_dir), mission)
        except PlanDirectoryError as exc:
            _fail(str(exc), EXIT_BAD_INPUT)
        _say(f"flying the plan in {plan_dir}")
    else:
        try:
            files = plan_mission(mission, "all", mode)
        except FormflightError as exc:
            _fail(str(exc), EXIT_BAD_INPUT)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(mission_path, out / "mission.toml")
    for made in [] if external else ensure_keys(mission):
        _say(f"created {made}")
    write_plan(out / "plan", files)
    duration = files.formation_duration_s() + files.mission_duration_s() + 120.0

    def interrupted(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupted)
    code = 0
    times = None
    if external:
        times, code = _fly_external(mission, files, layout, duration, connect_timeout)
    else:
        times, code = _fly_supervised(mission_path, mission, files, layout, duration, realtime, connect_timeout,
                                      pin=not no_pin)
    if times is None:
        sys.exit(code)
    if external:
        from groundstation.external import await_metrics

        try:
            metrics = await_metrics(mission, layout, times)
        except GroundStationError as exc:
            _fail(str(exc), EXIT_FAILED, "the simulator or an agent did not write its log; see their output")
    else:
        metrics = compute_metrics(mission, layout, times)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True), encoding="utf-8")
    _say(f"metrics: {out / 'metrics.json'}")
    for key in ("formation_error_m", "reconstruction_error_m", "reconstruction_time_s", "min_separation_m",
                "min_obstacle_clearance_m", "collisions", "leader_e_p_rms", "all_in_target"):
        if key in metrics:
            value = metrics[key]
            _say(f"  {key} = {value:.3g}" if isinstance(value, float) else f"  {key} = {value}")
    if not no_report:
        from groundstation.report import write_report

        page = write_report(out, mission)
        _say(f"report: {page}")
    sys.exit(code)


def _fly_supervised(mission_path: str, mission: Mission, files: "PlanFiles", layout: "SitlLayout", duration: float,
                    realtime: bool, connect_timeout: float, pin: bool = True) -> tuple["FlightTimes | None", int]:
    """``gcs run``: start the agents and the simulator as children and fly; returns (FlightTimes | None, code)."""
    from groundstation.mission_control import MissionFailed
    from groundstation.sitl import host_cpu_plan, prepare_team, start_agents, start_simulator
    from groundstation.supervisor import ChildDied, ProcessSupervisor

    out = layout.run_dir
    line = StatusLine()
    try:
        try:
            took = prepare_team(Path(mission_path), mission, layout,
                                lambda waited: line(f"preparing flight code (compiled once for the whole team): "
                                                    f"{waited:.0f} s"))
        finally:
            line.end()
    except (ChildDied, MissionFailed) as exc:
        click.secho(f"gcs: preparing the flight code failed: {exc}", fg="red", err=True)
        return None, EXIT_FAILED
    except KeyboardInterrupt:
        click.secho("gcs: interrupted while preparing the flight code", fg="yellow", err=True)
        return None, EXIT_FAILED
    _say(f"flight code ready in {took:.0f} s")
    cpus = host_cpu_plan(mission) if pin else None
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        start_agents(sup, Path(mission_path), mission, layout, cpu_plan=cpus)
        _say(f"started {len(mission.team.ids)} agents; logs in {layout.process_logs_dir}"
             + (f"; {cpus.describe()}" if cpus is not None else ""))

        def simulator() -> None:
            start_simulator(sup, Path(mission_path), mission, layout, realtime=realtime, duration_s=duration,
                            cpu_plan=cpus)
            _say(f"started simlink ({'real time' if realtime else 'lockstep'})")

        times, code = _fly_reporting(mission, files, out / "tlogs", simulator, connect_timeout,
                                     "stopping every process", check=sup.check)
        # the simulator and the agents write their compressed logs on SIGTERM: on a loaded host that
        # takes longer than the supervisor's default 3 s, and a SIGKILL leaves a truncated ground truth
        sup.stop_all(grace_s=STOP_GRACE_S)
    return times, code


STOP_GRACE_S = 60.0
"""Wall time the processes of a SITL run get, after SIGTERM, to write their logs and exit (s)."""


def _check_external(mission: Mission, layout: "SitlLayout", realtime: bool) -> None:
    from groundstation.external import ExternalTeamError, check_fresh, missing_keys

    if realtime:
        _fail("--realtime and --external-team together", EXIT_BAD_INPUT,
              "the external simulator runs in lockstep (docker/simlink-gate.sh)")
    missing = missing_keys(mission)
    if missing:
        _fail(f"{missing[0]}: missing ({len(missing)} key file(s) in all)", EXIT_BAD_INPUT,
              "run 'gcs keys MISSION' before starting the agents")
    try:
        check_fresh(layout)
    except ExternalTeamError as exc:
        _fail(str(exc), EXIT_BAD_INPUT)


def _fly_external(mission: Mission, files: "PlanFiles", layout: "SitlLayout", duration: float,
                 connect_timeout: float) -> tuple["FlightTimes | None", int]:
    """``gcs run --external-team``: fly agents and a simulator someone else started; returns (FlightTimes | None, code)."""
    from groundstation.external import release_simulator, stop_simulator

    def simulator() -> None:
        release_simulator(layout, duration)
        _say(f"released the simulator ({duration:g} s simulated, lockstep)")

    try:
        return _fly_reporting(mission, files, layout.run_dir / "tlogs", simulator, connect_timeout,
                              "stopping the simulator")
    finally:
        stop_simulator(layout)


def _fly_reporting(mission: Mission, files: "PlanFiles", tlog_dir: Path, start_simulator, connect_timeout: float,
                   on_interrupt: str, check=lambda: None) -> tuple["FlightTimes | None", int]:
    """:func:`fly`, with its failures told in one line each; returns (FlightTimes | None, exit code)."""
    from groundstation.errors import GroundStationError
    from groundstation.mission_control import MissionFailed
    from groundstation.supervisor import ChildDied

    try:
        return fly(mission, files, tlog_dir, check=check, start_simulator=start_simulator,
                   connect_timeout_s=connect_timeout), 0
    except MissionFailed as exc:
        click.secho(f"gcs: mission failed: {exc}", fg="red", err=True)
        return None, EXIT_FAILED
    except ChildDied as exc:
        click.secho(f"gcs: {exc}", fg="red", err=True)
        return None, EXIT_FAILED
    except KeyboardInterrupt:
        click.secho(f"gcs: interrupted; {on_interrupt}", fg="yellow", err=True)
        return None, EXIT_FAILED
    except GroundStationError as exc:
        click.secho(f"gcs: error: {exc}", fg="red", err=True)
        return None, EXIT_BAD_INPUT


# --------------------------------------------------------------------------------------------
# status / land / hold
# --------------------------------------------------------------------------------------------
def _links(mission: Mission, vehicle: int | None):
    from groundstation.keys import gcs_signing_key
    from groundstation.mavclient import VehicleLink

    ids = [vehicle] if vehicle is not None else list(mission.team.ids)
    for v in ids:
        if v not in mission.team.ids:
            _fail(f"no vehicle {v} in the mission (ids {list(mission.team.ids)})", EXIT_BAD_INPUT)
    return {v: VehicleLink(v, mission.team.host, mission.team.member(v).gcs_port, key=gcs_signing_key(mission, v))
            for v in ids}


@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--once", is_flag=True, help="Print one table and exit.")
@click.option("--interval", type=float, default=1.0, show_default=True, help="Seconds between tables.")
def status(mission_path: str, once: bool, interval: float) -> None:
    """Live table of the vehicles: phase, position, link state."""
    from groundstation.mission_control import PHASE_NAMES

    mission = _load(mission_path)
    links = _links(mission, None)
    try:
        while True:
            t_end = time.monotonic() + interval
            while time.monotonic() < t_end:
                for link in links.values():
                    link.pump(0.02)
            rows = [f"{'id':>3} {'phase':<10} {'t (s)':>8} {'x':>8} {'y':>8} {'z':>8} {'link':<6}"]
            for v, link in links.items():
                tel = link.telemetry
                age = time.monotonic() - tel.heartbeat_at_s
                state = click.style("up", fg="green") if age < 3 else click.style("lost", fg="red")
                p = tel.position_m
                rows.append(f"{v:>3} {PHASE_NAMES.get(tel.phase, '?'):<10} {tel.time_boot_s:>8.2f} "
                            f"{p[0]:>8.2f} {p[1]:>8.2f} {p[2]:>8.2f} {state:<6}")
            click.echo("\n".join(rows) + "\n")
            if once:
                return
    except KeyboardInterrupt:
        pass
    finally:
        for link in links.values():
            link.close()


def _broadcast(mission_path: str, vehicle: int | None, every: bool, action: str) -> None:
    from groundstation.errors import LinkError

    if vehicle is None and not every:
        _fail("name a vehicle with --vehicle I or use --all", EXIT_BAD_INPUT)
    mission = _load(mission_path)
    links = _links(mission, vehicle)
    failed = []
    for v, link in links.items():
        try:
            getattr(link, action)()
            _say(f"vehicle {v}: {action} accepted")
        except LinkError as exc:
            failed.append(v)
            click.secho(f"gcs: vehicle {v}: {exc}", fg="red", err=True)
        finally:
            link.close()
    if failed:
        sys.exit(EXIT_FAILED)


@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--vehicle", type=int, default=None, help="One vehicle's system id.")
@click.option("--all", "every", is_flag=True, help="Every vehicle of the mission.")
def land(mission_path: str, vehicle: int | None, every: bool) -> None:
    """Land one vehicle or all of them."""
    _broadcast(mission_path, vehicle, every, "land")


@main.command()
@click.argument("mission_path", metavar="MISSION", type=click.Path(dir_okay=False))
@click.option("--vehicle", type=int, default=None, help="One vehicle's system id.")
@click.option("--all", "every", is_flag=True, help="Every vehicle of the mission.")
def hold(mission_path: str, vehicle: int | None, every: bool) -> None:
    """Hold position: one vehicle or all of them."""
    _broadcast(mission_path, vehicle, every, "hold")


@main.command()
@click.argument("run_dir", metavar="RUN_DIR", type=click.Path(file_okay=False))
@click.option("--mission", "mission_path", type=click.Path(dir_okay=False), default=None,
              help="Mission file (default: the one recorded in the run folder).")
def report(run_dir: str, mission_path: str | None) -> None:
    """Figures and an HTML page from a run folder."""
    from groundstation.report import ReportError, write_report

    run = Path(run_dir)
    if not run.is_dir():
        _fail(f"{run}: no such run folder", EXIT_BAD_INPUT, "give the folder that 'gcs run' wrote")
    if mission_path is None:
        recorded = run / "mission.toml"
        if not recorded.exists():
            _fail(f"{recorded}: missing", EXIT_BAD_INPUT, "pass --mission FILE")
        mission_path = str(recorded)
    mission = _load(mission_path)
    try:
        page = write_report(run, mission)
    except ReportError as exc:
        _fail(str(exc), EXIT_BAD_INPUT)
    _say(f"report: {page}")


if __name__ == "__main__":
    main()
