"""``gcs report`` on a synthetic run folder (no flight): every figure is written, 3-D axes have one scale,
labels carry the mission's ids (the leader is vehicle 7), the metrics table has units, no label overlaps another."""

from __future__ import annotations

import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from click.testing import CliRunner  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.transforms import Bbox  # noqa: E402

from ffcommon.mission import Mission, load_mission  # noqa: E402
from groundstation.cli import main  # noqa: E402
from groundstation.metrics import compute_metrics  # noqa: E402
from groundstation.mission_control import FlightTimes  # noqa: E402
from groundstation.report import ReportFigure, build_figures, human_number, load_report_data  # noqa: E402
from groundstation.sitl import SitlLayout  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
IDS = {1: 7, 2: 12, 3: 3, 4: 4, 5: 5}
"""Case-study ids → the ids of the test mission: the leader is 7, and 12 would match a careless "vehicle 1"."""
FIGURES = {"paths_3d.png", "fig5_formation.png", "formation_topview.png", "fig6_mission.png", "altitude_yaw.png",
           "reconstruction_error.png", "formation_and_clearance.png"}
TIMES = FlightTimes(formation_start_s=7.0, mission_start_s=12.0, mission_end_s=36.0, landed_s=44.0)


def _mission_file(folder: Path) -> Path:
    """The case study with the team renumbered by :data:`IDS`."""
    text = (ROOT / "missions" / "case_study.toml").read_text(encoding="utf-8")
    for old, new in IDS.items():
        text = text.replace(f"\nid = {old}\n", f"\nid = __{new}__\n")
    text = text.replace("__", "")
    text = text.replace("leader = 1\n", "leader = 7\n")
    text = re.sub(r"^edges = .*$", "edges = [[7, 12], [7, 3], [12, 4], [3, 5], [4, 5]]", text, flags=re.M)
    path = folder / "mission.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _smooth(s: np.ndarray) -> np.ndarray:
    """0 → 1 with zero slope at both ends, for s in [0, 1] (clipped outside)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _leader_mission_path(mission: Mission, tau: np.ndarray) -> np.ndarray:
    """The leader's position (NED) ``tau`` seconds into the mission phase, smooth between the waypoints."""
    wps = mission.mission_phase.waypoints
    out = np.repeat(wps[0].position_m[None, :], len(tau), axis=0)
    for a, b in zip(wps[:-1], wps[1:]):
        s = _smooth((tau - a.time_s) / (b.time_s - a.time_s))[:, None]
        out = out + s * (b.position_m - a.position_m)
    return out


def _write_run(folder: Path, mission: Mission) -> None:
    """A run folder as ``gcs run`` leaves it, with made-up but plausible flight logs."""
    dt = 0.02
    t = np.arange(0.0, 44.0 + dt / 2, dt)
    ids = list(mission.team.ids)
    leader = mission.team.leader
    rng = np.random.default_rng(3)
    alt = mission.takeoff.altitude_m
    tf, tm, te = TIMES.formation_start_s, TIMES.mission_start_s, TIMES.mission_end_s
    hover_end = te + mission.mission_phase.hover_time_s
    lead_mission = _leader_mission_path(mission, t - tm)
    ref = np.full((len(t), len(ids), 3), np.nan)
    pos = np.zeros((len(t), len(ids), 3))
    yaw = np.zeros((len(t), len(ids)))
    for k, v in enumerate(ids):
        m = mission.team.member(v)
        ground = m.initial_position_m.copy()
        hover = ground + np.array([0.0, 0.0, -alt])
        slot = mission.formation.leader_position_m + m.formation_offset_m
        climb = _smooth((t - 1.0) / mission.takeoff.climb_time_s)[:, None]
        p = ground + climb * (hover - ground)
        form = _smooth((t - tf) / (tm - tf))[:, None]
        p = np.where((t >= tf)[:, None], hover + form * (slot - hover), p)
        p = np.where((t >= tm)[:, None], lead_mission + m.formation_offset_m, p)
        end = p[np.searchsorted(t, hover_end)]
        land = _smooth((t - hover_end) / 4.0)[:, None]
        p = np.where((t >= hover_end)[:, None], end + land * (end * np.array([1.0, 1.0, 0.0]) - end), p)
        ref[:, k] = np.where(((t >= tf) & (t <= hover_end))[:, None], p, np.nan)
        pos[:, k] = p
        pos[:, k, 2] += np.where(t > 1.0, rng.normal(0.0, 5e-4, len(t)), 0.0)  # the noise the old axis drew
        yaw[:, k] = np.radians(25.0) * _smooth((t - 20.0) / 4.0) * (1.0 if v == leader else 0.8)
    quat = np.zeros((len(t), len(ids), 4))
    quat[..., 0], quat[..., 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    gt = folder / "groundtruth"
    gt.mkdir(parents=True)
    np.savez_compressed(gt / "groundtruth.npz", time_s=t, vehicle_ids=np.array(ids, dtype=np.int64),
                        position_ned=pos, velocity_ned=np.gradient(pos, dt, axis=0), quaternion=quat,
                        armed=np.ones((len(t), len(ids)), dtype=bool), landed=pos[..., 2] > -0.01)
    summary = {"format": "formflight-groundtruth", "version": 1, "mission": mission.name, "vehicle_ids": ids,
               "collision_count": 0, "collisions": [], "min_obstacle_clearance_m": 0.3,
               "min_vehicle_separation_m": 2.76, "lost_vehicles": []}
    (gt / "summary.json").write_text(json.dumps(summary), encoding="utf-8")
    agents = folder / "agents"
    agents.mkdir()
    li = ids.index(leader)
    for k, v in enumerate(ids):
        reference = np.full((len(t), 18), np.nan)
        reference[:, :3] = ref[:, k]
        reference[:, 15] = np.where(np.isfinite(ref[:, k, 0]), yaw[:, k], np.nan)
        estimate = np.full((len(t), 18), np.nan)
        if v != leader:
            estimate[:, :3] = ref[:, li] + 1e-9 * np.exp(-(t - tf)).clip(max=1.0)[:, None]
        np.savez_compressed(agents / f"agent_{v}.npz", time_s=t, phase=np.zeros(len(t), dtype=np.int8),
                            reference=reference, estimate=estimate, position_ned=pos[:, k],
                            converged=np.ones(len(t), dtype=bool))
    metrics = compute_metrics(mission, SitlLayout(folder), TIMES)
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True), encoding="utf-8")
    (folder / "plan").mkdir()
    plan = {"formation": {"status": "optimal", "mode": "fast", "solver": "Clarabel", "certified": True,
                          "duration_s": 5.0, "wall_s": 0.029265543999940746, "min_obstacle_clearance_m": 4.1,
                          "min_pair_separation_m": 2.099993161258451, "max_tilt_rad": 0.2837309148582739},
            "mission": {"status": "feasible", "mode": "fast", "solver": "Clarabel", "certified": True,
                        "duration_s": 24.0, "wall_s": 0.5995788760000096,
                        "min_obstacle_clearance_m": 0.10001000000250959, "min_pair_separation_m": 3.5,
                        "max_tilt_rad": 0.15029008869575652}}
    (folder / "plan" / "plan.json").write_text(json.dumps(plan), encoding="utf-8")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Mission]:
    folder = tmp_path_factory.mktemp("report_run")
    mission = load_mission(_mission_file(folder))
    assert mission.team.leader == 7 and sorted(mission.team.ids) == [3, 4, 5, 7, 12]
    _write_run(folder, mission)
    return folder, mission


@pytest.fixture(scope="module")
def figures(run_folder: tuple[Path, Mission]) -> list[ReportFigure]:
    folder, mission = run_folder
    figs = build_figures(load_report_data(folder, mission))
    yield figs
    for f in figs:
        plt.close(f.figure)


@pytest.fixture(scope="module")
def page(run_folder: tuple[Path, Mission]) -> str:
    folder, _ = run_folder
    result = CliRunner().invoke(main, ["report", str(folder)])  # the mission recorded in the folder
    assert result.exit_code == 0, result.output
    return (folder / "report" / "index.html").read_text(encoding="utf-8")


def _texts(fig: Figure) -> list[str]:
    """Every string a reader sees in ``fig``: titles, axis labels, legend entries, annotations."""
    out: list[str] = []
    legends = list(fig.legends)
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        if hasattr(ax, "get_zlabel"):
            out.append(ax.get_zlabel())
        out += [t.get_text() for t in ax.texts]
        if ax.get_legend() is not None:
            legends.append(ax.get_legend())
    for leg in legends:
        out += [t.get_text() for t in leg.get_texts()]
    return [s for s in out if s]


def test_every_figure_is_written_and_on_the_page(run_folder: tuple[Path, Mission], page: str) -> None:
    folder, _ = run_folder
    report = folder / "report"
    written = {p.name for p in report.glob("*.png")}
    assert written == FIGURES
    for name in FIGURES:
        data = (report / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
        assert f"src='{name}'" in page, name


def test_3d_axes_have_one_scale_and_a_real_altitude_axis(figures: list[ReportFigure]) -> None:
    axes3d = [(f.name, ax) for f in figures for ax in f.figure.axes if ax.name == "3d"]
    assert {name for name, _ in axes3d} == {"paths_3d.png", "fig5_formation.png"}
    for name, ax in axes3d:
        spans = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
        box = np.asarray(ax.get_box_aspect(), dtype=float)
        per_unit = spans / box  # metres per unit of box length, along east, north, altitude
        assert np.allclose(per_unit, per_unit[0], rtol=1e-9), (name, spans, box)
        z0, z1 = ax.get_zlim()
        # the synthetic altitude carries 0.5 mm noise: the old report's ±1 mm axis drew it as climbs
        assert z0 <= 0.0 and z1 >= 4.0, (name, z0, z1)
        assert "altitude" in ax.get_zlabel() and "north" in ax.get_ylabel() and "east" in ax.get_xlabel()


def test_top_views_have_equal_aspect_and_the_formation_view_shows_the_nearby_obstacle(
        figures: list[ReportFigure]) -> None:
    by_name = {f.name: f for f in figures}
    top = by_name["formation_topview.png"].figure.axes[0]
    mission_top = by_name["fig6_mission.png"].figure.axes[0]
    for ax in (top, mission_top):
        assert ax.get_aspect() == 1.0
    assert "wall_west" in [t.get_text() for t in top.texts]  # 2 m north of the view of the slots alone
    assert {"7", "12", "3", "4", "5"} <= {t.get_text() for t in top.texts}  # every slot named by its id


def test_labels_use_the_mission_ids(figures: list[ReportFigure]) -> None:
    for f in figures:
        texts = _texts(f.figure)
        joined = "\n".join(texts)
        assert not re.search(r"vehicle 1\b", joined), (f.name, texts)
        assert not re.search(r"p_1\b|p₁", joined), (f.name, texts)
        if f.name != "reconstruction_error.png" and f.name != "formation_and_clearance.png":
            assert "vehicle 7 (leader)" in texts, (f.name, texts)
        assert "vehicle 12" in texts, (f.name, texts)
    by_name = {f.name: f for f in figures}
    rows = by_name["altitude_yaw.png"].figure.axes
    assert [ax.get_ylabel() for ax in rows[::2]] == ["vehicle 7 (leader)", "vehicle 12", "vehicle 3",
                                                     "vehicle 4", "vehicle 5"]
    assert "7" in by_name["reconstruction_error.png"].figure.axes[0].get_ylabel()
    assert "p_7" in by_name["formation_and_clearance.png"].figure.axes[0].get_ylabel()


def test_altitude_and_yaw_axes_do_not_magnify_noise(figures: list[ReportFigure]) -> None:
    fig = {f.name: f for f in figures}["altitude_yaw.png"].figure
    alt, yaw = fig.axes[0], fig.axes[1]
    assert alt.get_ylim()[0] == 0.0 and alt.get_ylim()[1] >= 4.0
    assert np.ptp(yaw.get_ylim()) >= 20.0
    assert yaw.get_ylim()[1] >= 25.0  # the leader's 25° turn is inside


class _Tables(HTMLParser):
    """The tables of a page: lists of rows of cell texts."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list) -> None:
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def test_the_metrics_table_has_units_and_numbers_as_a_person_writes_them(page: str) -> None:
    parser = _Tables()
    parser.feed(page)
    metrics, per_vehicle, plan = parser.tables[:3]
    assert metrics[0] == ["quantity", "value", "unit", "metric"]
    rows = {r[3]: (r[1], r[2]) for r in metrics[1:]}
    assert rows["collisions"] == ("0", "count")
    assert rows["vehicles"] == ("5", "count")
    assert rows["mission_start_s"] == ("12", "s")
    assert rows["all_in_target"][1] == "" and rows["all_in_target"][0] in ("yes", "no")
    assert rows["lost_vehicles"] == ("none", "")
    assert rows["min_obstacle_clearance_m"] == ("0.3", "m")
    for key in ("formation_error_m", "leader_e_p_rms", "min_separation_m", "reconstruction_error_m"):
        assert rows[key][1] in ("m", "mm"), (key, rows[key])
    for key, (value, unit) in rows.items():
        if unit:
            digits = re.sub(r"[^0-9]", "", value.split("×")[0]).lstrip("0")
            assert len(digits) <= 3, (key, value)  # three significant digits at most
    assert per_vehicle[0][0] == "vehicle" and all(re.search(r"\((m|mm)\)$", h) for h in per_vehicle[0][1:])
    assert [r[0] for r in per_vehicle[1:]] == ["vehicle 7 (leader)", "vehicle 12", "vehicle 3", "vehicle 4",
                                               "vehicle 5"]
    assert plan[0][0] == "phase" and "planning time (s)" in plan[0]
    cells = dict(zip(plan[0], plan[2]))
    assert cells["planning time (s)"] == "0.6" and cells["smallest obstacle clearance (m)"] == "0.1"


def _overlaps(boxes: list[tuple[str, Bbox]]) -> list[tuple[str, str]]:
    """Pairs of boxes that overlap by more than a pixel."""
    out = []
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            a, b = boxes[i][1], boxes[j][1]
            if min(a.x1, b.x1) - max(a.x0, b.x0) > 1.0 and min(a.y1, b.y1) - max(a.y0, b.y0) > 1.0:
                out.append((boxes[i][0], boxes[j][0]))
    return out


def test_no_label_overlaps_another(figures: list[ReportFigure]) -> None:
    for f in figures:
        fig = f.figure
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        texts: list[tuple[str, Bbox]] = []
        legends = [("figure legend", leg.get_window_extent(renderer)) for leg in fig.legends]
        for k, ax in enumerate(fig.axes):
            if ax.get_legend() is not None:
                legends.append((f"legend of axes {k}", ax.get_legend().get_window_extent(renderer)))
            if ax.name == "3d":
                continue  # projected tick labels are placed by mplot3d; the legends are checked against the box
            items = [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
            for axis in (ax.xaxis, ax.yaxis):
                lo, hi = sorted(axis.get_view_interval())
                span = hi - lo
                # ticks past the limits are not drawn (their labels exist all the same)
                items += [t.label1 for t in axis.get_major_ticks()
                          if lo - 1e-9 * span <= t.get_loc() <= hi + 1e-9 * span]
            for item in items:
                if item.get_visible() and item.get_text() and item.get_window_extent(renderer).width > 0:
                    texts.append((f"axes {k}: {item.get_text()!r}", item.get_window_extent(renderer)))
        axes = [(f"axes {k}", ax.get_window_extent(renderer)) for k, ax in enumerate(fig.axes)]
        assert not _overlaps(texts), (f.name, _overlaps(texts))
        for name, box in legends:
            inside = [a for a, b in axes if _overlaps([(name, box), (a, b)])]
            assert not inside, (f.name, name, inside)
            assert not _overlaps([(name, box)] + texts), (f.name, name)
            assert fig.bbox.x0 - 1 <= box.x0 and box.x1 <= fig.bbox.x1 + 1, (f.name, name)  # not cut off


@pytest.mark.parametrize(("x", "text"), [(0.6000000000000001, "0.6"), (47.019, "47"), (12.0, "12"), (0.0, "0"),
                                         (0.301152, "0.301"), (1.51e-11, "1.51 × 10⁻¹¹"), (1e-13, "10⁻¹³"),
                                         (math.nan, "n/a"), (math.inf, "∞"), (999.96, "1000")])
def test_human_number(x: float, text: str) -> None:
    assert human_number(x) == text
