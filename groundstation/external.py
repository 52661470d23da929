"""``gcs run --external-team``: fly a SITL run whose simulator and agents someone else started.

Containers (``docker/compose.yaml``) or another host start ``simlink`` and
the agents; they share the run folder with the GCS. The agents wait for the
simulator's first frame and the simulator waits for a *release file*, so the
GCS can still schedule the whole timeline in vehicle time before the
simulator starts (what makes lockstep runs repeat exactly). After landing the
GCS writes a *stop file*; whoever runs the simulator stops it, the agents see
the link end and write their logs, and the GCS computes the metrics from the
shared folder.

The two files (plain text, in the run folder):

``simulator.go``
    The simulated duration in seconds (``simlink --duration``).
``simulator.stop``
    Empty: the flight is over, stop the simulator.
"""

from __future__ import annotations

import os
import time
import zipfile
from pathlib import Path

from ffcommon.credentials import zenoh_folder
from ffcommon.mavsign import signing_key_path
from ffcommon.mission import Mission
from groundstation.errors import GroundStationError
from groundstation.sitl import SitlLayout

RELEASE_FILE = "simulator.go"
"""Name of the release file in the run folder (contains the duration in s)."""
STOP_FILE = "simulator.stop"
"""Name of the stop file in the run folder."""


class ExternalTeamError(GroundStationError):
    """The externally started team cannot be flown as asked."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def missing_keys(mission: Mission) -> list[Path]:
    """Key files the agents need that do not exist (the GCS must not make them: the agents run already)."""
    store = mission.security.keystore
    ids = mission.team.ids
    missing: list[Path] = []
    if mission.security.signing:
        missing += [p for p in (signing_key_path(store, v) for v in ids) if not p.exists()]
    if len(ids) > 1:
        folder = zenoh_folder(store)
        missing += [p for p in (folder / f"agent_{v}" / "cert.pem" for v in ids) if not p.exists()]
    return missing


def check_fresh(layout: SitlLayout) -> None:
    """Refuse a run folder that still holds the release or stop file of an earlier run.

    Raises
    ------
    ExternalTeamError
        If one of the files exists.
    """
    for name in (RELEASE_FILE, STOP_FILE):
        path = layout.run_dir / name
        if path.exists():
            raise ExternalTeamError(path, "left from an earlier run; use a fresh run folder")


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def release_simulator(layout: SitlLayout, duration_s: float) -> Path:
    """Write the release file: the simulator may start and run ``duration_s`` simulated seconds."""
    path = layout.run_dir / RELEASE_FILE
    _write_atomically(path, f"{duration_s:g}\n")
    return path


def stop_simulator(layout: SitlLayout) -> Path:
    """Write the stop file: the flight is over."""
    path = layout.run_dir / STOP_FILE
    _write_atomically(path, "")
    return path


def await_metrics(mission: Mission, layout: SitlLayout, flight, timeout_s: float = 120.0,
                  poll_s: float = 0.5) -> dict:
    """Metrics of the run once the simulator's and every agent's log are complete.

    The logs are written by other processes when they exit, so an incomplete
    or missing file is retried until ``timeout_s``.

    Parameters
    ----------
    mission
        The mission.
    layout
        The shared run folder.
    flight
        :class:`groundstation.mission_control.FlightTimes` of the flight.
    timeout_s
        Wall-clock seconds to wait for the logs.
    poll_s
        Wall-clock seconds between attempts.

    Returns
    -------
    dict
        :func:`groundstation.metrics.compute_metrics` of the run.

    Raises
    ------
    ExternalTeamError
        With the last failure if the logs are still incomplete after ``timeout_s``.
    """
    from groundstation.metrics import MetricsError, compute_metrics

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return compute_metrics(mission, layout, flight)
        except (MetricsError, zipfile.BadZipFile, EOFError) as exc:
            # a log still being written reads as a truncated zip
            if time.monotonic() >= deadline:
                raise ExternalTeamError(layout.run_dir, f"logs incomplete after {timeout_s:g} s: {exc}") from None
            time.sleep(poll_s)
