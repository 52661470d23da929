"""Bring up a SITL team: ``simlink`` and one ``onboard`` agent per vehicle, as OS processes.

Used by ``gcs run`` and by the process-level tests, so both exercise the
same command lines. Nothing here talks to the processes: the GCS does that
over MAVLink like with real vehicles.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ffcommon.credentials import generate_zenoh_credentials, zenoh_folder
from ffcommon.mavsign import signing_key_path
from ffcommon.mission import Mission
from groundstation.cpu_plan import CpuPlan, plan_cpus
from groundstation.keys import generate_signing_keys
from groundstation.mission_control import MissionFailed
from groundstation.supervisor import ChildDied, ProcessSupervisor

PREPARE_TIMEOUT_S = 600.0
"""Longest wall time :func:`prepare_team` waits for the kernels to compile (s); far above what two cores take
(``benchmarks/results/first_run.json``, ``cold_prepare_s``)."""


@dataclass(frozen=True)
class SitlLayout:
    """Where a SITL run keeps its files."""

    run_dir: Path
    """The run folder."""

    @property
    def groundtruth_dir(self) -> Path:
        """The simulator's ground-truth log."""
        return self.run_dir / "groundtruth"

    @property
    def agents_dir(self) -> Path:
        """The agents' own logs (``agent_<id>.npz``)."""
        return self.run_dir / "agents"

    @property
    def process_logs_dir(self) -> Path:
        """stdout/stderr of every process."""
        return self.run_dir / "processes"

    @property
    def simlink_summary(self) -> Path:
        """The simulator's run summary (JSON)."""
        return self.run_dir / "simlink.json"

    def staging_dir(self, vehicle_id: int) -> Path:
        """FTP staging folder of one agent."""
        return self.run_dir / "staging" / f"vehicle_{vehicle_id}"


def ensure_keys(mission: Mission) -> list[str]:
    """Create the mission's signing keys and zenoh credentials where they are missing.

    Returns
    -------
    list of str
        What was created (for the user), empty when everything existed.
    """
    made: list[str] = []
    store = mission.security.keystore
    ids = mission.team.ids
    if mission.security.signing and not all(signing_key_path(store, v).exists() for v in ids):
        generate_signing_keys(store, ids, force=True)
        made.append(f"MAVLink signing keys in {store}")
    folder = zenoh_folder(store)
    if len(ids) > 1 and not all((folder / f"agent_{v}" / "cert.pem").exists() for v in ids):
        generate_zenoh_credentials(store, ids, hosts=mission.team.hosts, force=True)
        made.append(f"zenoh CA and agent certificates in {folder}")
    return made


def simlink_argv(mission_path: Path, layout: SitlLayout, *, realtime: bool, duration_s: float,
                 extra: tuple[str, ...] = ()) -> list[str]:
    """Command line of the simulator process."""
    return [sys.executable, "-m", "simlink.cli", "--mission", str(mission_path),
            "--realtime" if realtime else "--lockstep", "--duration", f"{duration_s:g}",
            "--log", str(layout.groundtruth_dir), "--json", str(layout.simlink_summary), "--quiet", *extra]


def agent_argv(mission_path: Path, layout: SitlLayout, vehicle_id: int, extra: tuple[str, ...] = ()) -> list[str]:
    """Command line of one agent process."""
    return [sys.executable, "-m", "onboard.cli", "--mission", str(mission_path), "--id", str(vehicle_id),
            "--log", str(layout.agents_dir), "--staging", str(layout.staging_dir(vehicle_id)), *extra]


def prepare_argvs(mission_path: Path, mission: Mission) -> dict[str, list[str]]:
    """Command lines that compile the agents' and the simulator's kernels into the kernel cache (one process
    each; every agent of the team then loads them from there)."""
    return {"prepare-onboard": [sys.executable, "-m", "onboard.cli", "--mission", str(mission_path),
                                "--id", str(mission.team.leader), "--prepare-only"],
            "prepare-simlink": [sys.executable, "-m", "simlink.cli", "--mission", str(mission_path),
                                "--prepare-only"]}


def prepare_team(mission_path: Path, mission: Mission, layout: SitlLayout, progress: Callable[[float], None],
                 timeout_s: float = PREPARE_TIMEOUT_S) -> float:
    """Compile the team's kernels once, before the team starts (see :func:`prepare_argvs`).

    Parameters
    ----------
    progress
        Called about twice a second with the wall seconds waited so far.
    timeout_s
        Longest wall time the compilation may take (s).

    Returns
    -------
    float
        Wall seconds it took (a second or two when the kernel cache is warm).

    Raises
    ------
    ChildDied
        A preparing process failed.
    MissionFailed
        One outlived ``timeout_s`` (it is stopped).
    """
    start = time.monotonic()
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        for name, argv in prepare_argvs(mission_path, mission).items():
            sup.start(name, argv)
        running = list(sup.children)
        while running:
            time.sleep(0.5)
            for child in list(running):
                rc = child.process.poll()
                if rc is None:
                    continue
                if rc != 0:
                    raise ChildDied(child.name, rc, child.log_path, sup.tail(child))
                running.remove(child)
            waited = time.monotonic() - start
            if running and waited > timeout_s:
                raise MissionFailed("prepare", f"{running[0].name} still compiling after {timeout_s:g} s "
                                               f"(log: {running[0].log_path})")
            progress(waited)
    return time.monotonic() - start


def host_cpu_plan(mission: Mission) -> CpuPlan:
    """The CPU plan of a run with every process on this host, over the CPUs this process may use."""
    return plan_cpus(mission, sorted(os.sched_getaffinity(0)))


def start_agents(supervisor: ProcessSupervisor, mission_path: Path, mission: Mission, layout: SitlLayout, *,
                 agent_extra: dict[int, tuple[str, ...]] | None = None, cpu_plan: CpuPlan | None = None) -> None:
    """Start every agent under ``supervisor`` (they wait for the simulator's first frame); with ``cpu_plan``
    each moves to its CPU once set up (``--cpu``: after zenoh's threads exist, which are sized by the CPUs
    the process may use at start)."""
    for vid in mission.team.ids:
        extra = (agent_extra or {}).get(vid, ())
        if cpu_plan is not None:
            extra = (*extra, "--cpu", str(cpu_plan.agents[vid]))
        supervisor.start(f"agent-{vid}", agent_argv(mission_path, layout, vid, extra))


def start_simulator(supervisor: ProcessSupervisor, mission_path: Path, mission: Mission, layout: SitlLayout, *,
                    realtime: bool = False, duration_s: float | None = None, cpu_plan: CpuPlan | None = None) -> None:
    """Start ``simlink`` under ``supervisor`` (with ``cpu_plan``, on its CPU)."""
    extra = ("--cpu", str(cpu_plan.simulator)) if cpu_plan is not None else ()
    supervisor.start("simlink", simlink_argv(mission_path, layout, realtime=realtime,
                                             duration_s=duration_s or mission.sim.duration_s, extra=extra))


def start_team(supervisor: ProcessSupervisor, mission_path: Path, mission: Mission, layout: SitlLayout, *,
               realtime: bool = False, duration_s: float | None = None,
               agent_extra: dict[int, tuple[str, ...]] | None = None, cpu_plan: CpuPlan | None = None) -> None:
    """Start the simulator and every agent under ``supervisor``."""
    start_simulator(supervisor, mission_path, mission, layout, realtime=realtime, duration_s=duration_s,
                    cpu_plan=cpu_plan)
    start_agents(supervisor, mission_path, mission, layout, agent_extra=agent_extra, cpu_plan=cpu_plan)
