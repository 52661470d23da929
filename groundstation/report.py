"""Figures and one HTML page for a run folder (``gcs report``).

Figures: the paper's Fig. 5 (3-D formation phase: trajectories and
references, starts and ends marked), Fig. 6 (top view of the mission phase
with the obstacles, and positions against time), the followers'
reconstruction error of the leader reference (log scale), the formation
error, and inter-vehicle separation and obstacle clearance against time.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

from ffcommon.mission import Mission  # noqa: E402
from groundstation.errors import GroundStationError  # noqa: E402
from groundstation.metrics import MetricsError, load_run  # noqa: E402
from groundstation.sitl import SitlLayout  # noqa: E402


class ReportError(GroundStationError, ValueError):
    """A run folder cannot be reported on."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


def _obstacle_clearance(mission: Mission, p: np.ndarray) -> np.ndarray:
    """Per-sample distance (m) from the vehicle box to the nearest obstacle (face-wise lower bound)."""
    h = np.asarray(mission.vehicle.body_half_extent_m)
    best = np.full(p.shape[0], np.inf)
    for o in mission.obstacles:
        support = np.abs(o.normals) @ h
        gap = (p @ o.normals.T) - o.offsets - support  # >0 outside that face
        best = np.minimum(best, gap.max(axis=1))
    return best


def write_report(run_dir: Path, mission: Mission) -> Path:
    """Draw every figure into ``run_dir/report`` and write ``run_dir/report/index.html``."""
    run_dir = Path(run_dir)
    layout = SitlLayout(run_dir)
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        gt, _summary, agents = load_run(layout, mission)
    except FileNotFoundError as exc:
        raise ReportError(Path(exc.filename or run_dir), "missing: run 'gcs run' first") from None
    except (ValueError, MetricsError) as exc:
        raise ReportError(run_dir, str(exc)) from None
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    t = gt["time_s"]
    ids = [int(v) for v in gt["vehicle_ids"]]
    pos = gt["position_ned"]
    tf, tm, te = metrics["formation_start_s"], metrics["mission_start_s"], metrics["mission_end_s"]
    leader = mission.team.leader
    colours = plt.cm.tab10(np.arange(len(ids)) % 10)
    figures: list[tuple[str, str]] = []

    # Fig. 5: formation phase in 3-D (up is -z)
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    sel = (t >= tf) & (t <= tm)
    for k, v in enumerate(ids):
        p = pos[sel, k]
        ax.plot(p[:, 0], p[:, 1], -p[:, 2], color=colours[k], label=f"vehicle {v}")
        a = agents[v]
        rs = (a["time_s"] >= tf) & (a["time_s"] <= tm)
        r = a["reference"][rs, :3]
        ax.plot(r[:, 0], r[:, 1], -r[:, 2], "--", color=colours[k], linewidth=0.8)
        if len(p):
            ax.scatter(*p[0, :2], -p[0, 2], marker="o", color=colours[k])
            ax.scatter(*p[-1, :2], -p[-1, 2], marker="*", s=80, color=colours[k])
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("altitude (m)")
    ax.set_title("Formation phase: trajectories (solid), references (dashed); o start, * end")
    ax.legend(fontsize=7)
    figures.append(("fig5_formation.png", "Formation phase in 3-D (paper Fig. 5)"))
    fig.savefig(out / figures[-1][0], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # Fig. 6: top view of the mission phase with obstacles, positions vs time
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.3, 1]})
    for o in mission.obstacles:
        xy = o.vertices[:, :2]
        hull = ConvexHull(xy)
        poly = xy[hull.vertices]
        ax1.fill(poly[:, 1], poly[:, 0], color="0.6", alpha=0.7)
        ax1.text(poly[:, 1].mean(), poly[:, 0].mean(), o.name, fontsize=7, ha="center")
    if mission.mission_phase is not None:
        tg = mission.mission_phase.target
        c, hx = tg.center_m, tg.half_extent_m
        ax1.add_patch(plt.Rectangle((c[1] - hx[1], c[0] - hx[0]), 2 * hx[1], 2 * hx[0], fill=False,
                                    edgecolor="green", linestyle="--", label="target"))
    sel = (t >= tm) & (t <= te + 5.0)
    for k, v in enumerate(ids):
        p = pos[sel, k]
        ax1.plot(p[:, 1], p[:, 0], color=colours[k], label=f"vehicle {v}")
        ax2.plot(t[sel] - tm, p[:, 0], color=colours[k])
        ax2.plot(t[sel] - tm, p[:, 1], color=colours[k], linestyle=":")
    ax1.set_xlabel("y east (m)")
    ax1.set_ylabel("x north (m)")
    ax1.set_aspect("equal")
    ax1.set_title("Mission phase, top view")
    ax1.legend(fontsize=7)
    ax2.set_xlabel("time since mission start (s)")
    ax2.set_ylabel("x (solid), y (dotted) (m)")
    ax2.set_title("Positions")
    ax2.grid(True, alpha=0.3)
    figures.append(("fig6_mission.png", "Mission phase: top view and positions (paper Fig. 6)"))
    fig.savefig(out / figures[-1][0], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # reconstruction error (log)
    fig, ax = plt.subplots(figsize=(8, 4))
    lead = agents[leader]
    for k, v in enumerate(ids):
        if v == leader:
            continue
        a = agents[v]
        common, ia, il = np.intersect1d(np.round(a["time_s"], 6), np.round(lead["time_s"], 6), return_indices=True)
        e = np.linalg.norm(a["estimate"][ia, :3] - lead["reference"][il, :3], axis=1)
        ok = np.isfinite(e)
        ax.semilogy(common[ok] - tm, np.maximum(e[ok], 1e-13), color=colours[k], label=f"vehicle {v}")
    ax.axhline(1e-3, color="k", linestyle="--", linewidth=0.8, label="1 mm")
    ax.axvline(0.0, color="0.5", linewidth=0.8)
    ax.set_xlabel("time since mission start (s)")
    ax.set_ylabel("‖p̂₁ − p₁‖ (m)")
    ax.set_title("Followers' reconstruction error of the leader reference")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    figures.append(("reconstruction_error.png", "Reconstruction error of the leader reference"))
    fig.savefig(out / figures[-1][0], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # formation error and clearances vs time
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    sel = (t >= tf) & (t <= te + 5.0)
    li = ids.index(leader)
    for k, v in enumerate(ids):
        if v == leader:
            continue
        off = mission.team.member(v).formation_offset_m
        e = np.linalg.norm(pos[sel, k] - pos[sel, li] - off, axis=1)
        ax1.semilogy(t[sel] - tm, np.maximum(e, 1e-6), color=colours[k], label=f"vehicle {v}")
    ax1.axvline(0.0, color="0.5", linewidth=0.8)
    ax1.set_ylabel("‖pᵢ − p₁ − δpᵢ‖ (m)")
    ax1.set_title("Formation error (true positions)")
    ax1.legend(fontsize=7)
    ax1.grid(True, which="both", alpha=0.3)
    sep = np.full(np.count_nonzero(sel), np.inf)
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            sep = np.minimum(sep, np.linalg.norm(pos[sel, i] - pos[sel, j], axis=1))
    ax2.plot(t[sel] - tm, sep, label="min inter-vehicle distance")
    if mission.obstacles:
        clear = np.min([_obstacle_clearance(mission, pos[sel, k]) for k in range(len(ids))], axis=0)
        ax2.plot(t[sel] - tm, clear, label="min obstacle clearance (vehicle box)")
    ax2.axhline(0.0, color="r", linewidth=0.8)
    ax2.set_xlabel("time since mission start (s)")
    ax2.set_ylabel("m")
    ax2.set_title("Clearances")
    ax2.legend(fontsize=7)
    ax2.grid(True, alpha=0.3)
    figures.append(("formation_and_clearance.png", "Formation error, separation and obstacle clearance"))
    fig.savefig(out / figures[-1][0], dpi=110, bbox_inches="tight")
    plt.close(fig)

    rows = "\n".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(_fmt(v))}</td></tr>"
                     for k, v in sorted(metrics.items()))
    imgs = "\n".join(f"<h2>{html.escape(title)}</h2><img src='{name}' alt='{html.escape(title)}'>"
                     for name, title in figures)
    page = out / "index.html"
    page.write_text(f"""<!doctype html><html><head><meta charset="utf-8"><title>formflight run {html.escape(mission.name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}img{{max-width:100%}}table{{border-collapse:collapse}}
td{{border:1px solid #ccc;padding:2px 8px;font-family:monospace}}</style></head><body>
<h1>formflight run: {html.escape(mission.name)}</h1><p>{html.escape(mission.description)}</p>
<h2>Metrics</h2><table>{rows}</table>
{imgs}
</body></html>
""", encoding="utf-8")
    return page


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)
