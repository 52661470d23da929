"""Figures and one HTML page for a run folder (``gcs report``).

Everything is read from the run folder: ``metrics.json``, the simulator's
ground truth (``groundtruth/``), the agents' logs (``agents/``) and, when
present, the planner's summary (``plan/plan.json``). Figures, in
``RUN/report/``:

``paths_3d.png``
    The whole flight in 3-D, obstacles as solids, the target area.
``fig5_formation.png``
    The formation phase in 3-D (paper Fig. 5): flown paths, references,
    start, end and slot of every vehicle.
``formation_topview.png``
    The formation phase from above: every vehicle from where it starts the
    phase to its slot in the formation, the obstacles (the issue's "Fig. 4
    counterpart").
``fig6_mission.png``
    The mission phase from above with the obstacles, the leader's waypoints
    and the target, and the positions against time (paper Fig. 6).
``altitude_yaw.png``
    Altitude and yaw against time, one row per vehicle.
``reconstruction_error.png``
    The followers' error in reconstructing the leader's reference.
``formation_and_clearance.png``
    Formation error, inter-vehicle separation and obstacle clearance.

Conventions. 3-D views are east-north-up (x = east = y_NED, y = north =
x_NED, z = altitude = −z_NED): a right-handed frame, and the same map
orientation as the top views (east to the right, north up). Every 3-D axes
has one scale: the box's sides are proportional to the spans of its axis
limits, so a metre is as long along the altitude axis as along the others.
Times are the simulation clock (s), with the formation and mission phases
shaded. Vehicles carry their mission ids ("vehicle 7 (leader)").
"""

from __future__ import annotations

import html
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402
from scipy.optimize import linprog  # noqa: E402
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError  # noqa: E402

from ffcommon.mission import Mission, Obstacle  # noqa: E402
from groundstation.errors import GroundStationError  # noqa: E402
from groundstation.metrics import RECONSTRUCTION_THRESHOLD_M, MetricsError, load_run  # noqa: E402
from groundstation.sitl import SitlLayout  # noqa: E402

FORMATION_SHADE = "#d6e6f5"
"""Background colour of the formation phase in time plots."""
MISSION_SHADE = "#dcefd6"
"""Background colour of the mission phase in time plots."""
OBSTACLE_FACE = (0.45, 0.45, 0.45)
"""Obstacle fill colour."""
DPI = 110
"""Resolution of the PNG files (dots per inch)."""
MAX_POINTS = 4000
"""Most samples drawn per line (longer series are thinned evenly)."""


class ReportError(GroundStationError, ValueError):
    """A run folder cannot be reported on."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True)
class ReportFigure:
    """One figure of the report, drawn but not yet written."""

    name: str
    """File name in ``RUN/report``."""
    title: str
    """Heading on the page."""
    caption: str
    """What the figure shows, one or two sentences."""
    figure: Figure
    """The matplotlib figure (close it when done)."""


@dataclass(frozen=True)
class RunData:
    """What the figures draw from: the mission, the metrics and the logs of one run."""

    mission: Mission
    """The mission flown."""
    metrics: dict
    """``metrics.json``."""
    plan: dict | None
    """``plan/plan.json`` (per phase: status, times, clearances), None when absent."""
    time_s: np.ndarray
    """Ground-truth sample times (s), shape (K,)."""
    ids: tuple[int, ...]
    """Vehicle ids in the ground truth's column order."""
    position_ned: np.ndarray
    """True positions (m, NED), shape (K, N, 3)."""
    quaternion: np.ndarray
    """True attitudes [w, x, y, z], shape (K, N, 4)."""
    agents: dict[int, dict[str, np.ndarray]]
    """Every agent's own log, by vehicle id."""

    @property
    def leader(self) -> int:
        """The leader's id."""
        return self.mission.team.leader

    def column(self, vehicle_id: int) -> int:
        """Column of ``vehicle_id`` in the ground-truth arrays."""
        return self.ids.index(vehicle_id)

    def phase_time(self, key: str) -> float:
        """A time from the metrics (s, simulation clock), NaN when absent or not a number."""
        v = self.metrics.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan

    @property
    def formation_window(self) -> tuple[float, float]:
        """Start and end of the formation phase (s)."""
        return self.phase_time("formation_start_s"), self.phase_time("mission_start_s")

    @property
    def mission_window(self) -> tuple[float, float]:
        """Start and end of the leader's mission trajectory (s)."""
        return self.phase_time("mission_start_s"), self.phase_time("mission_end_s")

    def colour(self, vehicle_id: int) -> tuple[float, float, float, float]:
        """The colour of ``vehicle_id`` in every figure."""
        ids = self.mission.team.ids
        k = ids.index(vehicle_id) if vehicle_id in ids else self.column(vehicle_id)
        cmap = plt.get_cmap("tab10" if len(ids) <= 10 else "tab20")
        return cmap(k % cmap.N)

    def label(self, vehicle_id: int) -> str:
        """``"vehicle 7 (leader)"`` or ``"vehicle 3"``."""
        return vehicle_label(vehicle_id, self.leader)

    def slot(self, vehicle_id: int) -> np.ndarray | None:
        """Where ``vehicle_id`` ends the formation phase in the plan (m, NED), None without a formation phase."""
        if self.mission.formation is None:
            return None
        return self.mission.formation.leader_position_m + self.mission.team.member(vehicle_id).formation_offset_m


def vehicle_label(vehicle_id: int, leader: int) -> str:
    """The label of a vehicle in figures and tables.

    Parameters
    ----------
    vehicle_id
        The vehicle's id in the mission (its MAVLink system id).
    leader
        The mission's leader id.

    Returns
    -------
    str
        ``"vehicle 7 (leader)"`` for the leader, ``"vehicle 3"`` otherwise.
    """
    return f"vehicle {vehicle_id} (leader)" if vehicle_id == leader else f"vehicle {vehicle_id}"


def human_number(x: float, significant: int = 3) -> str:
    """``x`` rounded as a person writes it.

    Parameters
    ----------
    x
        The number.
    significant
        Significant digits kept.

    Returns
    -------
    str
        Trailing zeros dropped (``47.019`` → ``"47"``, ``0.6000000000000001``
        → ``"0.6"``); very small or large magnitudes as ``"1.5 × 10⁻¹¹"``;
        ``10⁻¹³`` for a mantissa of 1; ``"n/a"`` for NaN, ``"∞"`` for infinity.
    """
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "∞" if x > 0 else "−∞"
    if x == 0.0:
        return "0"
    exponent = math.floor(math.log10(abs(float(f"{x:.{significant - 1}e}"))))
    if -3 <= exponent < 6:
        decimals = max(0, significant - 1 - exponent)
        text = f"{x:.{decimals}f}"
        if "." in text:
            text = text.rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text.replace("-", "−")
    mantissa, _, power = f"{x:.{significant - 1}e}".partition("e")
    if "." in mantissa:
        mantissa = mantissa.rstrip("0").rstrip(".")
    superscript = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
    power_text = "10" + str(int(power)).translate(superscript)
    if mantissa in ("1", "-1"):
        return power_text if mantissa == "1" else "−" + power_text
    return f"{mantissa.replace('-', '−')} × {power_text}"


def _length_scale(values: list[float]) -> tuple[float, str]:
    """The unit a person would give these lengths in: (factor from metres, unit name)."""
    finite = [abs(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    biggest = max(finite, default=0.0)
    if 1e-4 <= biggest < 0.1:
        return 1e3, "mm"
    return 1.0, "m"


def _obstacle_clearance(mission: Mission, p: np.ndarray) -> np.ndarray:
    """Per-sample distance (m) from the vehicle box to the nearest obstacle (face-wise lower bound)."""
    h = np.asarray(mission.vehicle.body_half_extent_m)
    best = np.full(p.shape[0], np.inf)
    for o in mission.obstacles:
        support = np.abs(o.normals) @ h
        gap = (p @ o.normals.T) - o.offsets - support  # >0 outside that face
        best = np.minimum(best, gap.max(axis=1))
    return best


def _enu(p: np.ndarray) -> np.ndarray:
    """NED points (..., 3) in the east-north-up display frame."""
    p = np.asarray(p, dtype=float)
    return np.stack([p[..., 1], p[..., 0], -p[..., 2]], axis=-1)


def _thinned(a: np.ndarray) -> np.ndarray:
    """``a`` thinned evenly along its first axis to about :data:`MAX_POINTS` samples, its last sample kept."""
    if len(a) <= MAX_POINTS:
        return a
    step = int(math.ceil(len(a) / MAX_POINTS))
    return np.concatenate([a[::step], a[-1:]])


def _yaw_deg(q: np.ndarray) -> np.ndarray:
    """Yaw (°) of [w, x, y, z] quaternions (K, ...), unwrapped along time, starting in (−180, 180]."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    yaw = np.unwrap(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), axis=0)
    deg = np.degrees(yaw)
    if len(deg):
        deg = deg - 360.0 * np.round(deg[0] / 360.0)
    return deg


def set_equal_3d(ax: Axes, lo: np.ndarray, hi: np.ndarray, zoom: float = 1.0) -> None:
    """Limits ``lo``..``hi`` (display frame) on a 3-D axes, with one scale on all three axes.

    Parameters
    ----------
    ax
        A 3-D axes.
    lo, hi
        Lower and upper limits along the display x, y, z (m).
    zoom
        Size of the box in its axes (matplotlib's ``set_box_aspect`` zoom).
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo), zoom=zoom)


def _box_around(points: list[np.ndarray], pad_m: float, min_span_m: float = 2.0,
                ground: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Display-frame limits around ``points`` (arrays (..., 3), display frame), padded horizontally."""
    flat = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 3) for p in points])
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    if len(flat) == 0:
        flat = np.zeros((1, 3))
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    lo[:2] -= pad_m
    hi[:2] += pad_m
    if ground:
        lo[2] = min(lo[2], 0.0)
    hi[2] += min(1.0, pad_m)
    for k in range(3):
        short = min_span_m - (hi[k] - lo[k])
        if short > 0:
            if k == 2 and ground and lo[2] >= 0.0:
                hi[2] += short
            else:
                lo[k] -= short / 2
                hi[k] += short / 2
    return lo, hi


def _clip_obstacle(o: Obstacle, lo_ned: np.ndarray, hi_ned: np.ndarray) -> np.ndarray | None:
    """Vertices (NED) of obstacle ``o`` cut to the box ``lo_ned``..``hi_ned``; None when they do not meet."""
    a = np.vstack([o.normals, np.eye(3), -np.eye(3)])
    b = np.concatenate([o.offsets, hi_ned, -lo_ned])
    norms = np.linalg.norm(a, axis=1)
    res = linprog(c=[0.0, 0.0, 0.0, -1.0], A_ub=np.hstack([a, norms[:, None]]), b_ub=b,
                  bounds=[(None, None)] * 3 + [(0.0, None)], method="highs")
    if not res.success or res.x[3] < 1e-6:
        return None
    try:
        return HalfspaceIntersection(np.hstack([a, -b[:, None]]), res.x[:3]).intersections
    except QhullError:
        return None


def _faces(vertices: np.ndarray) -> list[np.ndarray]:
    """The polygonal faces of the convex hull of ``vertices`` (n, 3), each an ordered (m, 3) array."""
    hull = ConvexHull(vertices)
    groups: list[tuple[np.ndarray, set[int]]] = []
    for simplex, plane in zip(hull.simplices, hull.equations):
        for g_plane, members in groups:
            if np.max(np.abs(g_plane - plane)) < 1e-6:
                members.update(int(i) for i in simplex)
                break
        else:
            groups.append((plane, {int(i) for i in simplex}))
    faces = []
    for plane, members in groups:
        pts = vertices[sorted(members)]
        n = plane[:3]
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        uv = np.column_stack([pts @ u, pts @ w])
        try:
            order = ConvexHull(uv).vertices
        except QhullError:
            continue
        faces.append(pts[order])
    return faces


def _draw_obstacles_3d(ax: Axes, mission: Mission, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Obstacles cut to the display box ``lo``..``hi``, as translucent solids; whether any was drawn."""
    lo_ned = np.array([lo[1], lo[0], -hi[2]])
    hi_ned = np.array([hi[1], hi[0], -lo[2]])
    drawn = False
    for o in mission.obstacles:
        verts = _clip_obstacle(o, lo_ned, hi_ned)
        if verts is None:
            continue
        polys = [_enu(f) for f in _faces(verts)]
        ax.add_collection3d(Poly3DCollection(polys, facecolor=(*OBSTACLE_FACE, 0.22),
                                             edgecolor=(0.25, 0.25, 0.25, 0.9), linewidths=0.7))
        drawn = True
    return drawn


def _draw_target_3d(ax: Axes, mission: Mission) -> bool:
    """The target area's box edges (dashed green); whether there is one."""
    if mission.mission_phase is None:
        return False
    tg = mission.mission_phase.target
    lo, hi = _enu(tg.center_m - tg.half_extent_m), _enu(tg.center_m + tg.half_extent_m)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) == 1:
                ax.plot(*corners[[i, j]].T, color="green", linestyle="--", linewidth=0.9)
    return True


def _draw_obstacles_top(ax: Axes, mission: Mission, view: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
    """Obstacle footprints (east right, north up), named at the middle of their part inside ``view``
    ((east, north) lower and upper limits, m); whether there is any obstacle."""
    for o in mission.obstacles:
        en = _enu(o.vertices)[:, :2]
        poly = en[ConvexHull(en).vertices]
        ax.fill(poly[:, 0], poly[:, 1], color=OBSTACLE_FACE, alpha=0.55, linewidth=0.8, edgecolor="0.25")
        a, b = poly.min(axis=0), poly.max(axis=0)
        if view is not None:
            a, b = np.maximum(a, view[0]), np.minimum(b, view[1])
        if np.all(a < b):
            ax.text((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, o.name, fontsize=7, ha="center", va="center",
                    clip_on=True, color="black")
    return bool(mission.obstacles)


def _draw_target_top(ax: Axes, mission: Mission) -> bool:
    """The target area's footprint (dashed green); whether there is one."""
    if mission.mission_phase is None:
        return False
    tg = mission.mission_phase.target
    c, hx = tg.center_m, tg.half_extent_m
    ax.add_patch(Rectangle((c[1] - hx[1], c[0] - hx[0]), 2 * hx[1], 2 * hx[0], fill=False,
                           edgecolor="green", linestyle="--", linewidth=1.2))
    return True


def _shade_phases(ax: Axes, run: RunData, shown: tuple[float, float] = (-math.inf, math.inf)) -> list[Patch]:
    """Shade the formation and mission phases on a time axis; legend handles of the spans inside ``shown`` (s)."""
    handles = []
    for label, (a, b), colour in (("formation phase", run.formation_window, FORMATION_SHADE),
                                  ("mission phase", run.mission_window, MISSION_SHADE)):
        if math.isfinite(a) and math.isfinite(b) and b > a and b > shown[0] and a < shown[1]:
            ax.axvspan(a, b, color=colour, linewidth=0, zorder=0)
            handles.append(Patch(color=colour, label=label))
    return handles


def _window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    """Samples of ``t`` in [a, b] (everything when a bound is NaN)."""
    lo = a if math.isfinite(a) else -np.inf
    hi = b if math.isfinite(b) else np.inf
    return (t >= lo) & (t <= hi)


def _vehicle_handles(run: RunData, ids: list[int] | tuple[int, ...] | None = None,
                     dashed: bool = False) -> list[Line2D]:
    """Legend lines, one per vehicle (``dashed``: with the dash patterns of :func:`_dashes`)."""
    return [Line2D([], [], color=run.colour(v), label=run.label(v), linestyle=_dashes(k) if dashed else "-")
            for k, v in enumerate(ids or run.ids)]


def _dashes(k: int) -> str | tuple[int, tuple[int, ...]]:
    """The dash pattern of the ``k``-th curve where curves may coincide (the later ones show the earlier)."""
    return ("-", (0, (6, 3)), (0, (2, 2)), (0, (8, 3, 2, 3)))[k % 4]


def _paths_3d(run: RunData) -> ReportFigure:
    """The whole flight in 3-D."""
    mission = run.mission
    fig = plt.figure(figsize=(11, 6.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    paths = _enu(run.position_ned)
    points = [paths]
    for o in mission.obstacles:
        points.append(_enu(o.vertices))
    if mission.mission_phase is not None:
        tg = mission.mission_phase.target
        points += [_enu(tg.center_m - tg.half_extent_m), _enu(tg.center_m + tg.half_extent_m)]
    lo, hi = _box_around(points, pad_m=1.0)
    for v in run.ids:
        p = _thinned(paths[:, run.column(v)])
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=run.colour(v), linewidth=1.3)
        ax.scatter(*p[0], marker="o", s=25, color=run.colour(v), depthshade=False)
        ax.scatter(*p[-1], marker="X", s=35, color=run.colour(v), depthshade=False)
    has_obstacles = _draw_obstacles_3d(ax, mission, lo, hi)
    has_target = _draw_target_3d(ax, mission)
    set_equal_3d(ax, lo, hi, zoom=1.25)
    ax.view_init(elev=28, azim=-115)
    ax.set_xlabel("east, y (m)")
    ax.set_ylabel("north, x (m)")
    ax.set_zlabel("altitude, −z (m)")
    handles = _vehicle_handles(run)
    handles += [Line2D([], [], color="0.3", marker="o", linestyle="", label="start"),
                Line2D([], [], color="0.3", marker="X", linestyle="", label="end")]
    if has_obstacles:
        handles.append(Patch(facecolor=(*OBSTACLE_FACE, 0.3), edgecolor="0.25", label="obstacle"))
    if has_target:
        handles.append(Line2D([], [], color="green", linestyle="--", label="target area"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    return ReportFigure("paths_3d.png", "Flight paths in 3-D",
                        "Whole flight, take-off to landing, true positions; one scale on all three axes "
                        "(east-north-up view of the NED data).", fig)


def _formation_3d(run: RunData) -> ReportFigure | None:
    """The formation phase in 3-D (paper Fig. 5)."""
    tf, tm = run.formation_window
    sel = _window(run.time_s, tf, tm)
    if not (math.isfinite(tf) and math.isfinite(tm)) or not np.any(sel):
        return None
    mission = run.mission
    fig = plt.figure(figsize=(10, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    paths = _enu(run.position_ned[sel])
    points = [paths]
    slots = {v: run.slot(v) for v in run.ids}
    points += [_enu(s) for s in slots.values() if s is not None]
    lo, hi = _box_around(points, pad_m=1.5)
    for v in run.ids:
        c = run.colour(v)
        p = _thinned(paths[:, run.column(v)])
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=c, linewidth=1.4)
        a = run.agents[v]
        rs = _window(a["time_s"], tf, tm)
        r = _thinned(_enu(a["reference"][rs, :3]))
        if len(r):
            ax.plot(r[:, 0], r[:, 1], r[:, 2], "--", color=c, linewidth=0.8)
        ax.scatter(*p[0], marker="o", s=25, color=c, depthshade=False)
        ax.scatter(*p[-1], marker="*", s=70, color=c, depthshade=False)
        if slots[v] is not None:
            ax.scatter(*_enu(slots[v]), marker="s", s=60, facecolors="none", edgecolors=c, depthshade=False)
    has_obstacles = _draw_obstacles_3d(ax, mission, lo, hi)
    set_equal_3d(ax, lo, hi)
    ax.view_init(elev=25, azim=-120)
    ax.set_xlabel("east, y (m)")
    ax.set_ylabel("north, x (m)")
    ax.set_zlabel("altitude, −z (m)")
    handles = _vehicle_handles(run)
    handles += [Line2D([], [], color="0.3", label="flown"),
                Line2D([], [], color="0.3", linestyle="--", linewidth=0.8, label="reference"),
                Line2D([], [], color="0.3", marker="o", linestyle="", label="start"),
                Line2D([], [], color="0.3", marker="*", markersize=9, linestyle="", label="end"),
                Line2D([], [], color="0.3", marker="s", markerfacecolor="none", linestyle="", label="planned slot")]
    if has_obstacles:
        handles.append(Patch(facecolor=(*OBSTACLE_FACE, 0.3), edgecolor="0.25", label="obstacle"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    return ReportFigure("fig5_formation.png", "Formation phase in 3-D (paper Fig. 5)",
                        f"t = {human_number(tf)}–{human_number(tm)} s. Solid: flown; dashed: reference; "
                        "one scale on all three axes, ground at altitude 0.", fig)


def _formation_top(run: RunData) -> ReportFigure | None:
    """The formation phase from above: every vehicle from its start to its slot."""
    tf, tm = run.formation_window
    sel = _window(run.time_s, tf, tm)
    if not (math.isfinite(tf) and math.isfinite(tm)) or not np.any(sel):
        return None
    mission = run.mission
    paths = _enu(run.position_ned[sel])[..., :2]
    slots = {v: run.slot(v) for v in run.ids}
    pts = [paths.reshape(-1, 2)] + [_enu(s)[None, :2] for s in slots.values() if s is not None]
    flat = np.concatenate(pts)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    pad = max(2.0, 0.15 * float(np.max(hi - lo)))
    lo, hi = lo - pad, hi + pad
    # the obstacles near the formation are part of the picture: widen the view to what lies within reach
    reach = max(3.0, 0.25 * float(np.max(hi - lo)))
    near = []
    for o in mission.obstacles:
        en = _enu(o.vertices)[:, :2]
        a, b = np.maximum(en.min(axis=0), lo - reach), np.minimum(en.max(axis=0), hi + reach)
        if np.all(a < b):
            near.append(o.name)
            lo, hi = np.minimum(lo, a - 1.0), np.maximum(hi, b + 1.0)
    span = hi - lo
    fig, ax = plt.subplots(figsize=(min(13.0, 2.8 + 7.2 * max(0.6, span[0] / span[1])), 8.0),
                           layout="constrained")
    has_obstacles = _draw_obstacles_top(ax, mission, (lo, hi)) and bool(near)
    half = np.asarray(mission.vehicle.body_half_extent_m)
    for v in run.ids:
        c = run.colour(v)
        p = _thinned(paths[:, run.column(v)])
        a = run.agents[v]
        r = _thinned(_enu(a["reference"][_window(a["time_s"], tf, tm), :3]))
        if len(r):
            ax.plot(r[:, 0], r[:, 1], "--", color=c, linewidth=0.8)
        ax.plot(p[:, 0], p[:, 1], color=c, linewidth=1.6)
        ax.plot(*p[0], marker="o", color=c, markersize=6, linestyle="")
        s = slots[v]
        if s is not None:
            e, n = _enu(s)[:2]
            ax.add_patch(Rectangle((e - half[1], n - half[0]), 2 * half[1], 2 * half[0], fill=False,
                                   edgecolor=c, linewidth=1.2))
            ax.annotate(str(v), (e, n + half[0]), xytext=(0, 2), textcoords="offset points",
                        ha="center", va="bottom", fontsize=8, color=c, fontweight="bold")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east, y (m)")
    ax.set_ylabel("north, x (m)")
    ax.grid(True, alpha=0.3)
    if not near:
        ax.set_title("no obstacle within " + human_number(reach) + " m of the formation phase", fontsize=9)
    handles = _vehicle_handles(run)
    handles += [Line2D([], [], color="0.3", label="flown"),
                Line2D([], [], color="0.3", linestyle="--", linewidth=0.8, label="reference"),
                Line2D([], [], color="0.3", marker="o", linestyle="", label="start of the phase"),
                Line2D([], [], color="0.3", marker="s", markerfacecolor="none", markersize=9, linestyle="",
                       label="slot (vehicle box)")]
    if has_obstacles:
        handles.append(Patch(facecolor=OBSTACLE_FACE, alpha=0.55, edgecolor="0.25", label="obstacle"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, fontsize=8)
    return ReportFigure("formation_topview.png", "Formation phase from above: every vehicle to its slot",
                        f"t = {human_number(tf)}–{human_number(tm)} s. Each vehicle from where it starts the "
                        "formation phase to its planned slot (the square is the vehicle's box, labelled with "
                        "its id); east to the right, north up, equal scales.", fig)


def _mission_top(run: RunData) -> ReportFigure | None:
    """The mission phase from above, and positions against time (paper Fig. 6)."""
    tm, te = run.mission_window
    mission = run.mission
    if not (math.isfinite(tm) and math.isfinite(te)):
        return None
    hover = mission.mission_phase.hover_time_s if mission.mission_phase is not None else 0.0
    sel = _window(run.time_s, tm, te + hover)
    if not np.any(sel):
        return None
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 6), layout="constrained",
                                   gridspec_kw={"width_ratios": [1.2, 1]})
    has_obstacles = _draw_obstacles_top(ax1, mission)
    has_target = _draw_target_top(ax1, mission)
    t = run.time_s[sel]
    for v in run.ids:
        c = run.colour(v)
        p = _enu(run.position_ned[sel, run.column(v)])
        pt = _thinned(p)
        ax1.plot(pt[:, 0], pt[:, 1], color=c, linewidth=1.4)
        ax1.plot(*pt[0, :2], marker="o", color=c, markersize=5, linestyle="")
        tt = _thinned(t)
        ax2.plot(tt, pt[:, 1], color=c, linewidth=1.3)
        ax2.plot(tt, pt[:, 0], color=c, linewidth=1.3, linestyle=":")
    if mission.mission_phase is not None:
        wp = np.array([_enu(w.position_m) for w in mission.mission_phase.waypoints])
        ax1.plot(wp[:, 0], wp[:, 1], "D", color="black", markersize=4, linestyle="")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set_xlabel("east, y (m)")
    ax1.set_ylabel("north, x (m)")
    ax1.set_title("Mission phase from above")
    ax1.grid(True, alpha=0.3)
    shades = _shade_phases(ax2, run, (float(t[0]), float(t[-1])))
    ax2.set_xlim(t[0], t[-1])
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("position (m)")
    ax2.set_title("North x (solid) and east y (dotted)")
    ax2.grid(True, alpha=0.3)
    handles = _vehicle_handles(run)
    handles.append(Line2D([], [], color="0.3", marker="o", linestyle="", label="start of the phase"))
    if mission.mission_phase is not None:
        handles.append(Line2D([], [], color="black", marker="D", markersize=4, linestyle="",
                              label="leader waypoints"))
    if has_target:
        handles.append(Line2D([], [], color="green", linestyle="--", label="target area"))
    if has_obstacles:
        handles.append(Patch(facecolor=OBSTACLE_FACE, alpha=0.55, edgecolor="0.25", label="obstacle"))
    handles += [Line2D([], [], color="0.3", label="north x"), Line2D([], [], color="0.3", linestyle=":",
                                                                        label="east y")]
    handles += shades
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    return ReportFigure("fig6_mission.png", "Mission phase: top view and positions (paper Fig. 6)",
                        f"From the mission start (t = {human_number(tm)} s) to the end of the hover at the "
                        f"target (t = {human_number(te + hover)} s); true positions.", fig)


def _altitude_yaw(run: RunData) -> ReportFigure:
    """Altitude and yaw against time, one row per vehicle."""
    n = len(run.ids)
    fig, axes = plt.subplots(n, 2, figsize=(12, 1.25 * n + 1.4), sharex=True, sharey="col",
                             layout="constrained", squeeze=False)
    t = _thinned(run.time_s)
    alt = -run.position_ned[..., 2]
    yaw = _yaw_deg(run.quaternion)
    ref_alt_max, yaw_lo, yaw_hi = float(np.nanmax(alt)) if alt.size else 1.0, np.inf, -np.inf
    shades: list[Patch] = []
    for row, v in enumerate(run.ids):
        c = run.colour(v)
        k = run.column(v)
        a_ax, y_ax = axes[row]
        shades = _shade_phases(a_ax, run)
        _shade_phases(y_ax, run)
        a = run.agents[v]
        ra = _thinned(a["time_s"])
        ref = _thinned(a["reference"])
        # the reference yaw on the same turn as the true yaw (a reference of 350° next to a true −10° is −10°)
        near = np.interp(ra, run.time_s, yaw[:, k]) if len(run.time_s) else np.zeros(len(ra))
        ref_yaw = near + (np.degrees(ref[:, 15]) - near + 180.0) % 360.0 - 180.0
        a_ax.plot(ra, -ref[:, 2], color="black", linewidth=0.8, linestyle="--")
        y_ax.plot(ra, ref_yaw, color="black", linewidth=0.8, linestyle="--")
        a_ax.plot(t, _thinned(alt[:, k]), color=c, linewidth=1.4)
        yv = _thinned(yaw[:, k])
        y_ax.plot(t, yv, color=c, linewidth=1.4)
        finite_ref = -ref[:, 2][np.isfinite(ref[:, 2])]
        if len(finite_ref):
            ref_alt_max = max(ref_alt_max, float(finite_ref.max()))
        both = np.concatenate([yv, ref_yaw])
        both = both[np.isfinite(both)]
        if len(both):
            yaw_lo, yaw_hi = min(yaw_lo, float(both.min())), max(yaw_hi, float(both.max()))
        a_ax.set_ylabel(run.label(v), rotation=0, ha="right", va="center", fontsize=9, color=c)
        for ax in (a_ax, y_ax):
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
    axes[0, 0].set_ylim(0.0, ref_alt_max * 1.15 + 0.2)
    if not math.isfinite(yaw_lo):
        yaw_lo, yaw_hi = 0.0, 0.0
    mid, half = (yaw_lo + yaw_hi) / 2, max(10.0, (yaw_hi - yaw_lo) / 2 * 1.15)
    axes[0, 1].set_ylim(mid - half, mid + half)
    axes[0, 0].set_title("altitude, −z (m)", fontsize=10)
    axes[0, 1].set_title("yaw ψ (°)", fontsize=10)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    axes[0, 0].set_xlim(run.time_s[0] if len(run.time_s) else 0.0, run.time_s[-1] if len(run.time_s) else 1.0)
    handles = [Line2D([], [], color="0.3", linewidth=1.4, label="true"),
               Line2D([], [], color="black", linewidth=0.8, linestyle="--", label="reference")] + shades
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    return ReportFigure("altitude_yaw.png", "Altitude and yaw against time",
                        "True altitude and yaw of every vehicle (colour) and the reference it flew (black "
                        "dashes, under the true line where the two agree); the altitude axis starts at the "
                        "ground, the yaw axis spans at least 20°.", fig)


def _reconstruction(run: RunData) -> ReportFigure | None:
    """The followers' error in reconstructing the leader's reference position (log scale)."""
    followers = [v for v in run.ids if v != run.leader]
    if not followers or run.leader not in run.agents:
        return None
    floor = 1e-13
    fig, ax = plt.subplots(figsize=(11, 4.5), layout="constrained")
    shades = _shade_phases(ax, run)
    lead = run.agents[run.leader]
    for k, v in enumerate(followers):
        a = run.agents[v]
        common, ia, il = np.intersect1d(np.round(a["time_s"], 6), np.round(lead["time_s"], 6),
                                        return_indices=True)
        e = np.linalg.norm(a["estimate"][ia, :3] - lead["reference"][il, :3], axis=1)
        ok = np.isfinite(e)
        # dashed lines: followers with the same error stay visible over each other
        ax.semilogy(_thinned(common[ok]), _thinned(np.maximum(e[ok], floor)), color=run.colour(v),
                    linestyle=_dashes(k), linewidth=1.3)
    ax.axhline(RECONSTRUCTION_THRESHOLD_M, color="k", linestyle="--", linewidth=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"‖p̂ − p_ref‖ of vehicle {run.leader} (m)")
    ax.grid(True, which="both", alpha=0.3)
    if len(run.time_s):
        ax.set_xlim(run.time_s[0], run.time_s[-1])
    handles = _vehicle_handles(run, followers, dashed=True)
    handles.append(Line2D([], [], color="k", linestyle="--", linewidth=0.8,
                          label=f"{human_number(RECONSTRUCTION_THRESHOLD_M * 1e3)} mm"))
    handles += shades
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    return ReportFigure("reconstruction_error.png", "Reconstruction error of the leader's reference",
                        f"Each follower's estimate of the leader's (vehicle {run.leader}) reference position "
                        f"against the reference itself; exact agreement is drawn at {human_number(floor)} m.",
                        fig)


def _formation_and_clearance(run: RunData) -> ReportFigure | None:
    """Formation error, and separation and obstacle clearance, against time."""
    tf, _ = run.formation_window
    _, te = run.mission_window
    mission = run.mission
    hover = mission.mission_phase.hover_time_s if mission.mission_phase is not None else 0.0
    end = te + hover + 2.0 if math.isfinite(te) else math.nan
    sel = _window(run.time_s, tf - 1.0 if math.isfinite(tf) else tf, end)
    if not np.any(sel):
        return None
    t = run.time_s[sel]
    pos = run.position_ned[sel]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True, layout="constrained")
    shades = _shade_phases(ax1, run, (float(t[0]), float(t[-1])))
    _shade_phases(ax2, run)
    li = run.column(run.leader)
    followers = [v for v in run.ids if v != run.leader]
    for k, v in enumerate(followers):
        off = mission.team.member(v).formation_offset_m
        e = np.linalg.norm(pos[:, run.column(v)] - pos[:, li] - off, axis=1)
        ax1.semilogy(_thinned(t), _thinned(np.maximum(e, 1e-6)), color=run.colour(v), linestyle=_dashes(k),
                     linewidth=1.2)
    ax1.set_ylabel(f"‖p_i − p_{run.leader} − δp_i‖ (m)")
    ax1.set_title("Formation error (true positions)", fontsize=10)
    ax1.grid(True, which="both", alpha=0.3)
    sep = np.full(len(t), np.inf)
    for i in range(len(run.ids)):
        for j in range(i + 1, len(run.ids)):
            sep = np.minimum(sep, np.linalg.norm(pos[:, i] - pos[:, j], axis=1))
    lines = []
    if len(run.ids) > 1:
        lines += ax2.plot(_thinned(t), _thinned(sep), color="tab:blue",
                          label="smallest distance between two vehicles (centres)")
    if mission.obstacles:
        clear = np.min([_obstacle_clearance(mission, pos[:, k]) for k in range(len(run.ids))], axis=0)
        lines += ax2.plot(_thinned(t), _thinned(clear), color="tab:orange",
                          label="smallest obstacle clearance (vehicle box, face-wise)")
    lines.append(ax2.axhline(0.0, color="r", linewidth=0.8, label="contact"))
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("distance (m)")
    ax2.set_title("Clearances", fontsize=10)
    ax2.grid(True, alpha=0.3)
    ax2.set_xlim(t[0], t[-1])
    ax2.legend(handles=lines, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    ax1.legend(handles=_vehicle_handles(run, followers, dashed=True) + shades, loc="upper left",
               bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    return ReportFigure("formation_and_clearance.png", "Formation error, separation and obstacle clearance",
                        "Formation error of every follower against its offset from the leader; the smallest "
                        "distances between vehicles and from a vehicle box to an obstacle.", fig)


def load_report_data(run_dir: Path, mission: Mission) -> RunData:
    """Read what the report needs from a run folder.

    Parameters
    ----------
    run_dir
        A folder written by ``gcs run``.
    mission
        The mission flown.

    Returns
    -------
    RunData
        Metrics, ground truth, agents' logs and the plan summary.

    Raises
    ------
    ReportError
        A file is missing or unreadable.
    """
    run_dir = Path(run_dir)
    layout = SitlLayout(run_dir)
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        gt, _summary, agents = load_run(layout, mission)
    except FileNotFoundError as exc:
        raise ReportError(Path(exc.filename or run_dir), "missing: run 'gcs run' first") from None
    except (ValueError, MetricsError) as exc:
        raise ReportError(run_dir, str(exc)) from None
    try:
        plan = json.loads((run_dir / "plan" / "plan.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        plan = None
    return RunData(mission=mission, metrics=metrics, plan=plan if isinstance(plan, dict) else None,
                   time_s=np.asarray(gt["time_s"], dtype=float),
                   ids=tuple(int(v) for v in gt["vehicle_ids"]),
                   position_ned=np.asarray(gt["position_ned"], dtype=float),
                   quaternion=np.asarray(gt["quaternion"], dtype=float), agents=agents)


def build_figures(run: RunData) -> list[ReportFigure]:
    """Every figure of the report, drawn (the caller saves and closes them).

    Parameters
    ----------
    run
        From :func:`load_report_data`.

    Returns
    -------
    list of ReportFigure
        In page order; a figure whose phase did not happen is left out.
    """
    makers = (_paths_3d, _formation_3d, _formation_top, _mission_top, _altitude_yaw, _reconstruction,
              _formation_and_clearance)
    return [f for f in (m(run) for m in makers) if f is not None]


# metrics table ------------------------------------------------------------------------------------------------

_KNOWN_METRICS: tuple[tuple[str, str, str], ...] = (
    ("mission", "mission", "text"),
    ("vehicles", "vehicles", "count"),
    ("formation_error_m", "formation error at the end of the formation phase (largest follower, true positions)",
     "length"),
    ("formation_reference_error_m", "the same on the references flown", "length"),
    ("reconstruction_error_m", "largest reconstruction error of the leader's reference, from 2 s into the "
     "mission phase", "length"),
    ("reconstruction_time_s", "time after the mission start from which every follower's reconstruction error "
     "stays below 1 mm", "time"),
    ("min_separation_m", "smallest distance between two vehicle centres (control instants)", "length"),
    ("min_vehicle_separation_m", "smallest distance between two vehicle centres (continuous time, simulator)",
     "length"),
    ("min_obstacle_clearance_m", "smallest gap between a vehicle box and an obstacle (continuous time, "
     "simulator)", "length"),
    ("collisions", "collisions (simulator contacts)", "count"),
    ("lost_vehicles", "vehicles lost (stopped answering)", "ids"),
    ("all_in_target", "every vehicle inside the target area after the hover", "bool"),
    ("leader_e_p_rms", "leader tracking error, RMS (formation and mission phases)", "length"),
    ("leader_e_p_max", "leader tracking error, largest", "length"),
    ("formation_start_s", "formation phase start (simulation clock)", "time"),
    ("mission_start_s", "mission phase start (simulation clock)", "time"),
    ("mission_end_s", "end of the leader's mission trajectory (simulation clock)", "time"),
    ("at_target_s", "every vehicle reported at the target (simulation clock)", "time"),
    ("landed_s", "every vehicle landed (simulation clock)", "time"),
    ("sim_seconds", "simulated time", "time"),
)

_PER_VEHICLE = re.compile(r"^(e_p_rms|e_p_max|reconstruction_error_max)_(\d+)$")

_PER_VEHICLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("e_p_rms", "tracking error RMS"),
    ("e_p_max", "tracking error max"),
    ("reconstruction_error_max", "reconstruction error max, mission phase"),
)


def _kind_of(key: str, value: object) -> str:
    """The kind of an unknown metric, from its value and its name's suffix."""
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (list, tuple)):
        return "ids"
    if isinstance(value, str):
        return "text"
    if key.endswith("_m"):
        return "length"
    if key.endswith("_s"):
        return "time"
    if key.endswith("_rad"):
        return "angle"
    if key.endswith(("_count", "s")) and isinstance(value, int):
        return "count"
    return "number"


def format_metric(kind: str, value: object) -> tuple[str, str]:
    """A metric's value and unit as the table shows them.

    Parameters
    ----------
    kind
        ``"length"`` (m, or mm for small values), ``"time"`` (s), ``"angle"``
        (rad, shown in °), ``"count"``, ``"bool"``, ``"ids"``, ``"text"`` or
        ``"number"``.
    value
        The value from ``metrics.json``.

    Returns
    -------
    tuple of str
        The value rounded as a person writes it, and its unit (empty when it has none).
    """
    if value is None:
        return "n/a", ""
    if kind == "bool":
        return ("yes" if value else "no"), ""
    if kind == "ids":
        items = list(value) if isinstance(value, (list, tuple)) else [value]
        return (", ".join(str(i) for i in items) if items else "none"), ""
    if kind == "text" or not isinstance(value, (int, float)):
        return str(value), ""
    if kind == "count":
        return str(int(value)) if float(value).is_integer() else human_number(float(value)), "count"
    if kind == "length":
        scale, unit = _length_scale([float(value)])
        return human_number(float(value) * scale), unit
    if kind == "time":
        return human_number(float(value)), "s"
    if kind == "angle":
        return human_number(math.degrees(float(value))), "°"
    return human_number(float(value)), ""


def metric_rows(metrics: dict) -> list[tuple[str, str, str, str]]:
    """The rows of the metrics table (per-vehicle metrics are left to :func:`per_vehicle_rows`).

    Parameters
    ----------
    metrics
        ``metrics.json``.

    Returns
    -------
    list of tuple of str
        (key, meaning, value, unit) in reading order: known metrics first, then any others by name.
    """
    rows = []
    known = set()
    for key, meaning, kind in _KNOWN_METRICS:
        known.add(key)
        if key in metrics:
            rows.append((key, meaning, *format_metric(kind, metrics[key])))
    for key in sorted(metrics):
        if key in known or _PER_VEHICLE.match(key):
            continue
        rows.append((key, key.replace("_", " "), *format_metric(_kind_of(key, metrics[key]), metrics[key])))
    return rows


def per_vehicle_rows(metrics: dict, ids: tuple[int, ...], leader: int) -> tuple[list[str], list[list[str]]]:
    """The per-vehicle table: a header with units, and one row per vehicle.

    Parameters
    ----------
    metrics
        ``metrics.json``.
    ids
        Vehicle ids, in table order.
    leader
        The leader's id.

    Returns
    -------
    tuple
        Header cells, then the rows (first cell: the vehicle's label); only the columns that have a value.
    """
    header = ["vehicle"]
    columns = []
    for prefix, title in _PER_VEHICLE_COLUMNS:
        values = [metrics.get(f"{prefix}_{v}") for v in ids]
        numbers = [float(x) for x in values if isinstance(x, (int, float)) and not isinstance(x, bool)]
        if not numbers:
            continue
        scale, unit = _length_scale(numbers)
        header.append(f"{title} ({unit})")
        columns.append([human_number(float(x) * scale) if isinstance(x, (int, float)) else "—" for x in values])
    rows = [[vehicle_label(v, leader)] + [c[i] for c in columns] for i, v in enumerate(ids)]
    return header, rows


_PLAN_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("status", "status", "text"),
    ("mode", "mode", "text"),
    ("solver", "solver", "text"),
    ("certified", "certified", "bool"),
    ("duration_s", "phase duration (s)", "time"),
    ("wall_s", "planning time (s)", "time"),
    ("min_obstacle_clearance_m", "smallest obstacle clearance (m)", "metres"),
    ("min_pair_separation_m", "smallest pair separation (m)", "metres"),
    ("max_tilt_rad", "largest tilt (°)", "angle"),
    ("max_thrust_n", "largest thrust (N)", "number"),
    ("max_body_rate_rad_s", "largest body rate (rad/s)", "number"),
)


def plan_rows(plan: dict) -> tuple[list[str], list[list[str]]]:
    """The planner-summary table: header with units, one row per planned phase.

    Parameters
    ----------
    plan
        ``plan/plan.json``.

    Returns
    -------
    tuple
        Header cells, then the rows (first cell: the phase).
    """
    phases = [p for p in ("formation", "mission") if isinstance(plan.get(p), dict)]
    cols = [c for c in _PLAN_COLUMNS if any(c[0] in plan[p] for p in phases)]
    header = ["phase"] + [title for _, title, _ in cols]
    rows = []
    for p in phases:
        row = [p]
        for key, _, kind in cols:
            value = plan[p].get(key)
            if value is None:
                row.append("—")
            elif kind == "metres":
                row.append(human_number(float(value)))
            else:
                row.append(format_metric(kind, value)[0])
        rows.append(row)
    return header, rows


def _table(header: list[str], rows: list[list[str]]) -> str:
    """An HTML table."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>"


def _page(run: RunData, figures: list[ReportFigure]) -> str:
    """The HTML page."""
    mission = run.mission
    main = _table(["quantity", "value", "unit", "metric"],
                  [[meaning, value, unit, key] for key, meaning, value, unit in metric_rows(run.metrics)])
    header, rows = per_vehicle_rows(run.metrics, tuple(mission.team.ids), run.leader)
    per_vehicle = _table(header, rows) if len(header) > 1 else ""
    plan = ""
    if run.plan is not None:
        ph, pr = plan_rows(run.plan)
        if pr:
            plan = "<h2>Plan</h2>" + _table(ph, pr)
    imgs = "\n".join(f"<figure><h2>{html.escape(f.title)}</h2><img src='{f.name}' alt='{html.escape(f.title)}'>"
                     f"<figcaption>{html.escape(f.caption)}</figcaption></figure>" for f in figures)
    ids = ", ".join(run.label(v) for v in mission.team.ids)
    title = html.escape(mission.name)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>formflight run {title}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto;padding:0 1em}}img{{max-width:100%}}
table{{border-collapse:collapse;margin-bottom:1em}}th,td{{border:1px solid #ccc;padding:2px 8px;text-align:left}}
th{{background:#f0f0f0}}td:nth-child(2){{font-family:monospace;text-align:right}}figure{{margin:1.5em 0}}
figcaption{{color:#444;font-size:90%}}</style></head><body>
<h1>formflight run: {html.escape(mission.name)}</h1><p>{html.escape(mission.description)}</p>
<p>Team: {html.escape(ids)}. Times are the simulation clock (s); 3-D views are east-north-up (NED data with
altitude = −z), one scale on every axis.</p>
<h2>Metrics</h2>{main}
<h2>Per vehicle</h2>{per_vehicle}
{plan}
{imgs}
</body></html>
"""


def write_report(run_dir: Path, mission: Mission) -> Path:
    """Draw every figure into ``run_dir/report`` and write ``run_dir/report/index.html``.

    Parameters
    ----------
    run_dir
        A folder written by ``gcs run``.
    mission
        The mission flown.

    Returns
    -------
    Path
        The HTML page.

    Raises
    ------
    ReportError
        A file the report needs is missing or unreadable.
    """
    run = load_report_data(run_dir, mission)
    out = Path(run_dir) / "report"
    out.mkdir(parents=True, exist_ok=True)
    figures = build_figures(run)
    try:
        for f in figures:
            f.figure.savefig(out / f.name, dpi=DPI)
    finally:
        for f in figures:
            plt.close(f.figure)
    page = out / "index.html"
    page.write_text(_page(run, figures), encoding="utf-8")
    return page
