"""Metrics of a SITL run, from the simulator's ground truth and the agents' own logs.

All figures are one flat JSON object (``metrics.json`` of a run folder):

- ``formation_error_m``: at the end of the formation phase, the largest
  ‖p_i − (p_1 + δp_i)‖ over followers, true positions (m);
  ``formation_reference_error_m``: the same on the references flown.
- ``reconstruction_error_m``: largest ‖p̂_1^i − p_1^ref‖ over followers and
  over the mission phase from ``reconstruction_window_s`` after its start
  (m); ``reconstruction_time_s``: time after the mission start from which
  every follower's error stays below 1e-3 m.
- ``min_separation_m`` (true centres, every control instant) and
  ``min_obstacle_clearance_m`` / ``min_vehicle_separation_m`` (continuous
  time, from the simulator), ``collisions``.
- ``leader_e_p_rms``, ``leader_e_p_max`` (m): leader tracking error over the
  formation and mission phases; ``e_p_rms_<id>`` for every vehicle.
- ``all_in_target``: every vehicle inside the target area at the end of the
  hover at the target (mission end + ``hover_time_s``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ffcommon.mission import Mission
from groundstation.errors import GroundStationError
from groundstation.sitl import SitlLayout

RECONSTRUCTION_THRESHOLD_M = 1e-3


class MetricsError(GroundStationError, ValueError):
    """A run folder lacks what the metrics need."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise MetricsError(path, "missing") from None
    except (OSError, ValueError) as exc:
        raise MetricsError(path, f"unreadable: {exc}") from None


def load_run(layout: SitlLayout, mission: Mission) -> tuple[dict[str, np.ndarray], dict, dict[int, dict[str, np.ndarray]]]:
    """Ground-truth arrays, the simulator summary and every agent's log."""
    import json

    gt = _load_npz(layout.groundtruth_dir / "groundtruth.npz")
    try:
        summary = json.loads((layout.groundtruth_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise MetricsError(layout.groundtruth_dir / "summary.json", f"unreadable: {exc}") from None
    agents = {v: _load_npz(layout.agents_dir / f"agent_{v}.npz") for v in mission.team.ids}
    return gt, summary, agents


def _at(times: np.ndarray, t: float) -> int:
    return int(np.clip(np.searchsorted(times, t - 1e-9), 0, len(times) - 1))


def compute_metrics(mission: Mission, layout: SitlLayout, flight) -> dict:
    """The metrics of a finished run (``flight``: :class:`groundstation.mission_control.FlightTimes`)."""
    gt, summary, agents = load_run(layout, mission)
    t = gt["time_s"]
    ids = [int(v) for v in gt["vehicle_ids"]]
    col = {v: k for k, v in enumerate(ids)}
    pos = gt["position_ned"]
    leader = mission.team.leader
    out: dict = {"mission": mission.name, "vehicles": len(ids),
                 "formation_start_s": flight.formation_start_s, "mission_start_s": flight.mission_start_s,
                 "mission_end_s": flight.mission_end_s, "landed_s": flight.landed_s,
                 "sim_seconds": float(t[-1] - t[0]) if len(t) else 0.0}
    t_fe = flight.mission_start_s
    k_fe = _at(t, t_fe)
    errs, ref_errs = [], []
    lead_log = agents[leader]
    for v in mission.team.followers:
        off = mission.team.member(v).formation_offset_m
        errs.append(float(np.linalg.norm(pos[k_fe, col[v]] - (pos[k_fe, col[leader]] + off))))
        a = agents[v]
        ka, kl = _at(a["time_s"], t_fe), _at(lead_log["time_s"], t_fe)
        ref_errs.append(float(np.linalg.norm(a["reference"][ka, :3] - (lead_log["reference"][kl, :3] + off))))
    out["formation_error_m"] = max(errs) if errs else 0.0
    out["formation_reference_error_m"] = max(ref_errs) if ref_errs else 0.0

    # reconstruction: followers' estimate of the leader's reference position, matched on the step times
    lt = lead_log["time_s"]
    window = (flight.mission_start_s, flight.mission_end_s)
    worst_after, conv_times = 0.0, []
    for v in mission.team.followers:
        a = agents[v]
        common, ia, il = np.intersect1d(np.round(a["time_s"], 6), np.round(lt, 6), return_indices=True)
        err = np.linalg.norm(a["estimate"][ia, :3] - lead_log["reference"][il, :3], axis=1)
        in_mission = (common >= window[0]) & (common <= window[1])
        if not np.any(in_mission):
            continue
        tm, em = common[in_mission], err[in_mission]
        bad = np.nonzero(~(em < RECONSTRUCTION_THRESHOLD_M))[0]
        conv = 0.0 if len(bad) == 0 else float(tm[bad[-1]] - window[0]) + mission.sim.control_period_s
        conv_times.append(conv)
        after = em[tm >= window[0] + 2.0]
        if len(after):
            worst_after = max(worst_after, float(np.max(after)))
        out[f"reconstruction_error_max_{v}"] = float(np.max(em))
    out["reconstruction_error_m"] = worst_after
    out["reconstruction_time_s"] = max(conv_times) if conv_times else math.nan

    # separation on the samples; continuous-time figures from the simulator
    flying = (t >= flight.formation_start_s) & (t <= flight.mission_end_s)
    seps = []
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            d = np.linalg.norm(pos[flying, i] - pos[flying, j], axis=1)
            if len(d):
                seps.append(float(d.min()))
    out["min_separation_m"] = min(seps) if seps else math.inf
    out["min_obstacle_clearance_m"] = summary.get("min_obstacle_clearance_m")
    out["min_vehicle_separation_m"] = summary.get("min_vehicle_separation_m")
    out["collisions"] = int(summary.get("collision_count", 0))
    out["lost_vehicles"] = summary.get("lost_vehicles", [])

    # tracking: true position against the reference each agent flew
    for v in ids:
        a = agents[v]
        common, ia, ig = np.intersect1d(np.round(a["time_s"], 6), np.round(t, 6), return_indices=True)
        sel = (common >= flight.formation_start_s) & (common <= flight.mission_end_s)
        e = np.linalg.norm(pos[ig[sel], col[v]] - a["reference"][ia[sel], :3], axis=1)
        if len(e):
            out[f"e_p_rms_{v}"] = float(np.sqrt(np.mean(e ** 2)))
            out[f"e_p_max_{v}"] = float(np.max(e))
    out["leader_e_p_rms"] = out.get(f"e_p_rms_{leader}", math.nan)
    out["leader_e_p_max"] = out.get(f"e_p_max_{leader}", math.nan)

    if mission.mission_phase is not None:
        k_end = _at(t, flight.mission_end_s + mission.mission_phase.hover_time_s)
        target = mission.mission_phase.target
        out["all_in_target"] = bool(all(target.contains(pos[k_end, col[v]]) for v in ids))
    return out
