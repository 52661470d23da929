"""A plan directory: the trajectory files the GCS uploads, and a summary.

Layout::

    DIR/plan.json                     summary (per phase: cost, times, clearances, certificate)
    DIR/formation/vehicle_<i>.fftj    formation-phase file of every vehicle
    DIR/mission/vehicle_<leader>.fftj mission-phase file of the leader

File format: ``docs/trajectory-file.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffcommon import trajfile
from ffcommon.errors import TrajectoryFileError
from ffcommon.mission import Mission
from ffcommon.trajfile import TrajectoryFile
from groundstation.errors import GroundStationError


class PlanDirectoryError(GroundStationError, ValueError):
    """A plan directory is missing, incomplete or does not match the mission."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True)
class PlanFiles:
    """The encoded files of a plan, ready to upload."""

    formation: dict[int, bytes]
    """Formation-phase file per vehicle id."""
    mission: dict[int, bytes]
    """Mission-phase file per vehicle id (the leader only)."""
    summary: dict
    """The ``plan.json`` contents."""

    def mission_duration_s(self) -> float:
        """Length of the leader's mission-phase trajectory (s)."""
        (data,) = self.mission.values()
        return trajfile.decode(data).polynomial.end_time_s

    def formation_duration_s(self) -> float:
        """Length of the formation phase (s)."""
        return max(trajfile.decode(d).polynomial.end_time_s for d in self.formation.values())


def file_path(directory: Path, phase: str, vehicle_id: int) -> Path:
    """Where the ``phase`` file of ``vehicle_id`` lives."""
    return Path(directory) / phase / f"vehicle_{vehicle_id}{trajfile_suffix()}"


def trajfile_suffix() -> str:
    """File name suffix of trajectory files."""
    return ".fftj"


def encode_plan(mission: Mission, phase: str, trajectories: dict) -> dict[int, bytes]:
    """Trajectory files for ``phase`` from planned polynomials (phase-relative time)."""
    out: dict[int, bytes] = {}
    for vid, poly in trajectories.items():
        m = mission.team.member(vid)
        offset = np.concatenate((m.formation_offset_m, [m.formation_offset_yaw_rad]))
        out[vid] = trajfile.encode(TrajectoryFile(vehicle_id=vid, phase=phase, mission_name=mission.name,
                                                  polynomial=poly, formation_offset=offset))
    return out


def write_plan(directory: Path, files: PlanFiles) -> list[Path]:
    """Write every file and ``plan.json``; returns the paths written."""
    directory = Path(directory)
    written: list[Path] = []
    for phase, table in (("formation", files.formation), ("mission", files.mission)):
        for vid, data in table.items():
            p = file_path(directory, phase, vid)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
            written.append(p)
    summary = directory / "plan.json"
    summary.write_text(json.dumps(files.summary, indent=2, sort_keys=True), encoding="utf-8")
    written.append(summary)
    return written


def read_plan(directory: Path, mission: Mission) -> PlanFiles:
    """Read and check a plan directory against ``mission``.

    Raises
    ------
    PlanDirectoryError
        Missing directory or file, a file that fails its checks, or one planned for another mission.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise PlanDirectoryError(directory, "no such plan directory (make one with 'gcs plan MISSION --out DIR')")
    formation: dict[int, bytes] = {}
    mission_files: dict[int, bytes] = {}
    wanted = [("formation", vid) for vid in mission.team.ids] + [("mission", mission.team.leader)]
    for phase, vid in wanted:
        p = file_path(directory, phase, vid)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise PlanDirectoryError(p, f"missing ({phase} phase of vehicle {vid})") from None
        try:
            t = trajfile.decode(data, expected_vehicle_id=vid, expected_phase=phase)
        except TrajectoryFileError as exc:
            raise PlanDirectoryError(p, str(exc)) from None
        if t.mission_name != mission.name:
            raise PlanDirectoryError(p, f"planned for mission {t.mission_name!r}, not {mission.name!r}")
        (formation if phase == "formation" else mission_files)[vid] = data
    try:
        summary = json.loads((directory / "plan.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        summary = {}
    return PlanFiles(formation=formation, mission=mission_files, summary=summary)
