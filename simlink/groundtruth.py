"""Ground-truth log of a simulation run: ``groundtruth.npz``, ``events.jsonl``, ``summary.json``.

The format is documented in ``docs/groundtruth.md``. :class:`GroundTruthLog`
writes it (one :meth:`GroundTruthLog.record` per control period, cheap: rows
copied into preallocated arrays that double when full), and
:func:`load_groundtruth` reads it back.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from simlink.errors import GroundTruthError
from simlink.world import Collision, World

FORMAT_NAME: str = "formflight-groundtruth"
"""Value of ``summary.json``'s ``format`` field."""
FORMAT_VERSION: int = 1
"""Value of ``summary.json``'s ``version`` field."""

ARRAYS: dict[str, str] = {
    "time_s": "(K,) simulation time of each sample (s)",
    "vehicle_ids": "(N,) MAVLink system ids, the column order of every per-vehicle array",
    "position_ned": "(K, N, 3) position (m), NED",
    "velocity_ned": "(K, N, 3) velocity (m/s), NED",
    "quaternion": "(K, N, 4) attitude [w, x, y, z], body FRD to NED",
    "body_rates_frd": "(K, N, 3) body rates (rad/s), FRD",
    "rotor_speeds_rad_s": "(K, N, 4) rotor speeds (rad/s), rotors 1..4 (PX4 quad_x)",
    "acceleration_ned": "(K, N, 3) acceleration v̇ (m/s²), NED",
    "commands": "(K, N, 4) normalised motor commands u in force during the period that starts at the sample",
    "armed": "(K, N) bool, motors armed",
    "landed": "(K, N) bool, held by the ground",
}
"""Arrays of ``groundtruth.npz``: name → shape, units, frame."""


def _jsonable(x: Any) -> Any:
    """Plain JSON types; non-finite floats become ``None`` (strict JSON has no Infinity/NaN)."""
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x if x is None or isinstance(x, str) else str(x)


def collision_record(c: Collision) -> dict[str, Any]:
    """A :class:`~simlink.world.Collision` as a JSON-ready dict."""
    return _jsonable(asdict(c))


class GroundTruthLog:
    """Writes the ground truth of one :class:`~simlink.world.World` run into ``directory``.

    Parameters
    ----------
    directory
        Output folder (created); ``events.jsonl`` is opened at once.
    world
        The world to log.
    capacity
        Initial number of samples preallocated (grows by doubling).

    Notes
    -----
    Call :meth:`record` once after setting the initial states and once after
    every :meth:`World.step`. New contacts of ``world.collisions`` are written
    to ``events.jsonl`` by :meth:`record` as they appear (``"collision"``) and
    when they end (``"collision_end"``, with the contact's largest depth).
    """

    def __init__(self, directory: str | Path, world: World, *, capacity: int = 4096) -> None:
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._events: IO[str] | None = open(self.directory / "events.jsonl", "w", encoding="utf-8")
        except OSError as exc:
            raise GroundTruthError(str(directory), f"cannot write the log: {exc}") from None
        self.world = world
        n = len(world.vehicle_ids)
        cap = max(16, int(capacity))
        self._k = 0
        self._time = np.zeros(cap)
        self._state = np.zeros((cap, n, 17))
        self._accel = np.zeros((cap, n, 3))
        self._cmd = np.zeros((cap, n, 4))
        self._armed = np.zeros((cap, n), dtype=bool)
        self._landed = np.zeros((cap, n), dtype=bool)
        self._collisions_seen = 0
        self._open_logged: set[int] = set()
        self._event_count = 0
        self._lost: list[int] = []
        self._closed = False
        # The world updates these arrays in place, so views taken once stay current.
        self._src_state = world.state_array()
        self._src_accel = world.acceleration_array()[:, :3]
        self._src_cmd = world.commands_array()
        self._src_armed = world.armed_array()
        self._src_landed = world.landed_array()

    def __enter__(self) -> GroundTruthLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def samples(self) -> int:
        """Samples recorded so far."""
        return self._k

    def record(self) -> None:
        """Append the world's current state, commands and flags; log new and ended contacts."""
        k = self._k
        if k == self._time.shape[0]:
            self._grow()
        w = self.world
        self._time[k] = w.time_s
        self._state[k] = self._src_state
        self._accel[k] = self._src_accel
        self._cmd[k] = self._src_cmd
        self._armed[k] = self._src_armed
        self._landed[k] = self._src_landed
        self._k = k + 1
        if len(w.collisions) != self._collisions_seen or self._open_logged:
            self._log_contacts()

    def _grow(self) -> None:
        for name in ("_time", "_state", "_accel", "_cmd", "_armed", "_landed"):
            a = getattr(self, name)
            b = np.zeros((2 * a.shape[0],) + a.shape[1:], dtype=a.dtype)
            b[: a.shape[0]] = a
            setattr(self, name, b)

    def _log_contacts(self) -> None:
        w = self.world
        still_open = set(w.open_collisions)
        for idx in range(self._collisions_seen, len(w.collisions)):
            self.event({"type": "collision", **collision_record(w.collisions[idx])})
            if idx in still_open:
                self._open_logged.add(idx)
            elif w.collisions[idx].kind != "ground":
                # Opened and already closed within one period (a graze): still close it in the log.
                self.event({"type": "collision_end", **collision_record(w.collisions[idx])})
        self._collisions_seen = len(w.collisions)
        for idx in sorted(self._open_logged - still_open):
            self.event({"type": "collision_end", **collision_record(w.collisions[idx])})
            self._open_logged.discard(idx)

    def event(self, event: Mapping[str, Any]) -> None:
        """Append one event to ``events.jsonl`` now (flushed).

        Parameters
        ----------
        event
            JSON-able mapping with at least ``"type"`` (``"lost"``, ``"collision"``,
            ...); ``"time_s"`` defaults to the world's current time. A ``"lost"``
            event names the vehicle in ``"vehicle_id"``.
        """
        if self._events is None:
            raise GroundTruthError(str(self.directory), "the log is closed")
        if "type" not in event:
            raise GroundTruthError(str(self.directory / "events.jsonl"), f"event without a 'type': {dict(event)!r}")
        rec = {"time_s": self.world.time_s, **_jsonable(event)}
        if rec["type"] == "lost" and "vehicle_id" in rec:
            self._lost.append(int(rec["vehicle_id"]))
        self._events.write(json.dumps(rec, allow_nan=False) + "\n")
        self._events.flush()
        self._event_count += 1

    def close(self) -> Path:
        """Write ``groundtruth.npz`` and ``summary.json``; idempotent. Returns the directory."""
        if self._closed:
            return self.directory
        if self._collisions_seen != len(self.world.collisions):
            self._log_contacts()
        k = self._k
        w = self.world
        s = self._state[:k]
        arrays = {
            "time_s": self._time[:k].copy(),
            "vehicle_ids": np.asarray(w.vehicle_ids, dtype=np.int64),
            "position_ned": s[:, :, 0:3].copy(),
            "velocity_ned": s[:, :, 3:6].copy(),
            "quaternion": s[:, :, 6:10].copy(),
            "body_rates_frd": s[:, :, 10:13].copy(),
            "rotor_speeds_rad_s": s[:, :, 13:17].copy(),
            "acceleration_ned": self._accel[:k].copy(),
            "commands": self._cmd[:k].copy(),
            "armed": self._armed[:k].copy(),
            "landed": self._landed[:k].copy(),
        }
        clear_obs, clear_veh = w.min_clearances()
        mission = w.mission
        summary = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "mission": mission.name,
            "mission_path": str(mission.path),
            "seed": w.seed,
            "vehicle_ids": list(w.vehicle_ids),
            "control_period_s": w.control_period_s,
            "physics_step_s": w.physics_step_s,
            "samples": k,
            "start_time_s": float(self._time[0]) if k else 0.0,
            "duration_s": float(self._time[k - 1] - self._time[0]) if k else 0.0,
            "collision_count": len(w.collisions),
            "collisions": [collision_record(c) for c in w.collisions],
            "min_obstacle_clearance_m": clear_obs,
            "min_vehicle_separation_m": clear_veh,
            "lost_vehicles": sorted(set(self._lost)),
            "events": self._event_count,
        }
        try:
            np.savez_compressed(self.directory / "groundtruth.npz", **arrays)
            (self.directory / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2, allow_nan=False)
                                                         + "\n", encoding="utf-8")
        except OSError as exc:
            raise GroundTruthError(str(self.directory), f"cannot write the log: {exc}") from None
        finally:
            if self._events is not None:
                self._events.close()
                self._events = None
            self._closed = True
        return self.directory


@dataclass(frozen=True)
class GroundTruth:
    """A ground-truth log read back (``docs/groundtruth.md``)."""

    directory: Path
    """Where it was read from."""
    arrays: dict[str, np.ndarray]
    """The arrays of ``groundtruth.npz`` by name (see :data:`ARRAYS`)."""
    events: tuple[dict[str, Any], ...]
    """The lines of ``events.jsonl``, in order."""
    summary: dict[str, Any]
    """``summary.json``."""

    @property
    def time_s(self) -> np.ndarray:
        """``(K,)`` sample times (s)."""
        return self.arrays["time_s"]

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        """Vehicle ids in column order."""
        return tuple(int(v) for v in self.arrays["vehicle_ids"])

    def column(self, vehicle_id: int) -> int:
        """Column of ``vehicle_id`` in the per-vehicle arrays."""
        try:
            return self.vehicle_ids.index(vehicle_id)
        except ValueError:
            raise GroundTruthError(str(self.directory), f"no vehicle {vehicle_id} in the log "
                                                        f"(has {list(self.vehicle_ids)})") from None


def load_groundtruth(directory: str | Path) -> GroundTruth:
    """Read a ground-truth log directory written by :class:`GroundTruthLog`.

    Raises
    ------
    GroundTruthError
        A file is missing or malformed, naming it.
    """
    d = Path(directory)
    summary_path, npz_path, events_path = d / "summary.json", d / "groundtruth.npz", d / "events.jsonl"
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GroundTruthError(str(summary_path), "missing (was the log closed?)") from None
    except (OSError, ValueError) as exc:
        raise GroundTruthError(str(summary_path), f"unreadable: {exc}") from None
    if not isinstance(summary, dict) or summary.get("format") != FORMAT_NAME:
        raise GroundTruthError(str(summary_path), f"not a {FORMAT_NAME} summary")
    if summary.get("version") != FORMAT_VERSION:
        raise GroundTruthError(str(summary_path), f"version {summary.get('version')!r}, expected {FORMAT_VERSION}")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except FileNotFoundError:
        raise GroundTruthError(str(npz_path), "missing") from None
    except (OSError, ValueError) as exc:
        raise GroundTruthError(str(npz_path), f"unreadable: {exc}") from None
    missing = [a for a in ARRAYS if a not in arrays]
    if missing:
        raise GroundTruthError(str(npz_path), f"missing arrays {missing}")
    k, n = arrays["time_s"].shape[0], arrays["vehicle_ids"].shape[0]
    for name, a in arrays.items():
        if name in ("time_s", "vehicle_ids"):
            continue
        if a.shape[:2] != (k, n):
            raise GroundTruthError(str(npz_path), f"array {name!r} has shape {a.shape}, expected ({k}, {n}, ...)")
    events: list[dict[str, Any]] = []
    try:
        with open(events_path, encoding="utf-8") as f:
            for lineno, line in enumerate(f, 1):
                if line.strip():
                    try:
                        events.append(json.loads(line))
                    except ValueError as exc:
                        raise GroundTruthError(f"{events_path}:{lineno}", f"not JSON: {exc}") from None
    except FileNotFoundError:
        raise GroundTruthError(str(events_path), "missing") from None
    return GroundTruth(directory=d, arrays=arrays, events=tuple(events), summary=summary)
