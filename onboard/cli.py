"""``onboard``: run the agent of one vehicle.

Exit codes: 0 when the simulator link ends or on SIGTERM/SIGINT, 1 when the
agent cannot run (no simulator), 2 for bad input (mission, keys, ports).
"""

from __future__ import annotations

import gc
import signal
import sys
import tempfile
import time
from pathlib import Path

import click

from ffcommon.affinity import parse_cpu_list, pin_process
from ffcommon.errors import FormflightError
from ffcommon.mission import load_mission
from onboard.errors import AgentError


def _host_port(value: str | None, default_host: str, default_port: int) -> tuple[str, int]:
    if not value:
        return default_host, default_port
    host, _, port = value.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise click.BadParameter(f"expected HOST:PORT, got {value!r}")
    return host, int(port)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--mission", "mission_path", required=True, type=click.Path(dir_okay=False),
              help="Mission file (TOML).")
@click.option("--id", "vehicle_id", required=True, type=click.IntRange(1, 250), help="This vehicle's system id.")
@click.option("--sim", "sim", default=None, metavar="HOST:PORT",
              help="Simulator HIL endpoint (default: the mission's team host and this vehicle's hil_port).")
@click.option("--gcs-port", type=click.IntRange(1, 65535), default=None,
              help="UDP port of the MAVLink server toward the GCS (default: the mission's gcs_port).")
@click.option("--gcs-host", default=None, help="Address the MAVLink server binds (default: this vehicle's host, else the team host).")
@click.option("--no-signing", is_flag=True, help="Serve an unsigned GCS link whatever the mission says.")
@click.option("--controller", type=click.Choice(["indi", "smc"]), default=None,
              help="Tracking controller (default: the mission's controller.kind).")
@click.option("--no-zenoh", is_flag=True, help="Do not join the consensus (single-vehicle runs).")
@click.option("--zenoh-auth", type=click.Choice(["mtls", "usrpwd"]), default="mtls", show_default=True,
              help="Authentication of the zenoh session.")
@click.option("--staging", type=click.Path(file_okay=False), default=None, help="FTP staging folder.")
@click.option("--log", "log_dir", type=click.Path(file_okay=False), default=None,
              help="Write agent_<id>.npz (references, estimates, phases) here at exit.")
@click.option("--cpu", "cpu_list", default=None, metavar="LIST",
              help="Run this process (all its threads) on these CPUs, e.g. 1 or 0-1 (SITL on one host).")
@click.option("--startup-timeout", type=float, default=60.0, show_default=True,
              help="Seconds to wait for the simulator's first sensor frame.")
@click.option("--prepare-only", is_flag=True,
              help="Compile the flight code into the kernel cache and exit (gcs run does it once before it "
                   "starts the agents).")
@click.option("--sim-timeout", type=float, default=None,
              help="Seconds without sensor frames before the simulator link is lost (default: 10, or the mission's lost_timeout_s + 1 if longer).")
def main(mission_path: str, vehicle_id: int, sim: str | None, gcs_port: int | None, gcs_host: str | None,
         no_signing: bool, controller: str | None, no_zenoh: bool, zenoh_auth: str, staging: str | None,
         log_dir: str | None, cpu_list: str | None, startup_timeout: float, prepare_only: bool,
         sim_timeout: float | None) -> None:
    """Run the agent of vehicle ID: flight-hardware link, GCS server, consensus, control."""
    cpus = None
    if cpu_list is not None:
        try:
            cpus = parse_cpu_list(cpu_list)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--cpu") from None
    from onboard.agent import Agent, AgentOptions, prepare_flight_code  # heavy imports after argument checks

    try:
        mission = load_mission(mission_path)
        try:
            member = mission.team.member(vehicle_id)
        except KeyError:
            raise click.UsageError(f"{mission_path}: no vehicle {vehicle_id} in team.vehicle "
                                   f"(ids {list(mission.team.ids)})") from None
        if prepare_only:
            started = time.monotonic()
            prepare_flight_code(mission, vehicle_id, controller or mission.controller.kind)
            print(f"onboard: flight code ready in {time.monotonic() - started:.1f} s", flush=True)
            return
        sim_host, sim_port = _host_port(sim, mission.team.host, member.hil_port)
        staging_dir = Path(staging) if staging else Path(tempfile.gettempdir()) / f"formflight-{mission.name}-v{vehicle_id}"
        options = AgentOptions(
            sim_host=sim_host, sim_port=sim_port, gcs_host=gcs_host or member.host,
            gcs_port=gcs_port or member.gcs_port, signing=mission.security.signing and not no_signing,
            staging_dir=staging_dir, log_dir=Path(log_dir) if log_dir else None,
            controller=controller or mission.controller.kind, zenoh=not no_zenoh, zenoh_auth=zenoh_auth,
            startup_timeout_s=startup_timeout,
            sim_timeout_s=sim_timeout if sim_timeout is not None else max(10.0, mission.sim.lost_timeout_s + 1.0))
        agent = Agent(mission, vehicle_id, options)
    except click.ClickException:
        raise
    except FormflightError as exc:
        click.echo(f"onboard: error: {exc}", err=True)
        sys.exit(2)

    def stop(signum: int, frame: object) -> None:
        agent.stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"onboard: vehicle {vehicle_id} ({'leader' if agent.is_leader else 'follower'}), "
          f"sim {options.sim_host}:{options.sim_port}, GCS udp {options.gcs_host}:{options.gcs_port} "
          f"({'signed' if options.signing else 'unsigned'}), controller {options.controller}; "
          "preparing the flight code", flush=True)
    try:
        took = agent.prepare()
    except FormflightError as exc:
        click.echo(f"onboard: error: {exc}", err=True)
        agent.close()
        sys.exit(2)
    if took is None:
        agent.close()
        sys.exit(0)
    print(f"onboard: vehicle {vehicle_id}: flight code ready in {took:.1f} s", flush=True)
    if cpus is not None:
        # after the zenoh session and the compiled kernels are up, so their threads move too
        try:
            pin_process(cpus)
        except OSError as exc:
            click.echo(f"onboard: error: --cpu {cpu_list}: {exc}", err=True)
            agent.close()
            sys.exit(2)
    # everything built so far lives for the whole flight: keep it out of the collector's scans
    gc.collect()
    gc.freeze()
    code = 0
    try:
        code = agent.run()
    except AgentError as exc:
        click.echo(f"onboard: error: {exc}", err=True)
        code = 1
    finally:
        agent.close()
    sys.exit(code)


if __name__ == "__main__":
    main()
