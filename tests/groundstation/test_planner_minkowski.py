"""Exact obstacle growth: the grown polytope is the true Minkowski sum, also at sharp corners.

Checked independently of the construction: by linear programs (support
function in every direction, and membership of random points), by the
simulator's separating-axis test, and through the planner's three users of
the growth (the pre-solve point check, the fast/exact MIQP rows, the
certificate).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from ffcommon.minkowski import Box, configuration_obstacle, facet_gaps
from ffcommon.errors import MissionError
from ffcommon.mission import Obstacle, load_mission, parse_mission
from ffcommon.polynomial import PiecewisePolynomial
from groundstation.planner.certificate import certify
from groundstation.planner.checks import check_points_clear, grow_obstacles
from groundstation.planner.errors import WaypointInObstacleError
from groundstation.planner.fast import solve_fast
from groundstation.planner.mission import mission_problem
from groundstation.planner.model import PlanningProblem, VehicleTask
from tests.groundstation.planner_dense_check import box_clearance

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
Z_LO, Z_HI = -10.0, 0.0


def prism(name: str, xy: list[tuple[float, float]], z_lo: float = Z_LO, z_hi: float = Z_HI) -> Obstacle:
    """A vertical prism over a convex polygon, built the way the mission parser builds ``vertices_m`` obstacles."""
    return polytope(name, np.array([[x, y, z] for z in (z_lo, z_hi) for x, y in xy]))


def polytope(name: str, verts: np.ndarray) -> Obstacle:
    hull = ConvexHull(verts)
    normals: list[np.ndarray] = []
    offsets: list[float] = []
    for n, d in zip(hull.equations[:, :3], hull.equations[:, 3]):
        if not any(np.allclose(n, m, atol=1e-9) and abs(-d - o) < 1e-9 for m, o in zip(normals, offsets)):
            normals.append(n)
            offsets.append(-d)
    return Obstacle(name, verts, np.array(normals), np.array(offsets))


def rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


DIAMOND = prism("diamond", [(3.0, 0.0), (0.0, 3.0), (-3.0, 0.0), (0.0, -3.0)])  # a square turned 45°
WEDGE = prism("wedge", [(0.0, 0.0), (8.0, -8.0 * np.tan(np.radians(5.0))), (8.0, 8.0 * np.tan(np.radians(5.0)))])
ACUTE = prism("acute", [(0.0, 0.0), (6.0, 1.0), (1.5, 4.0)])  # angles about 40°, 64°, 76°
TILTED = polytope("tilted", np.array([[0.0, 0.0, 0.0], [3.0, 0.4, 0.3], [0.5, 2.5, 0.6], [0.7, 0.6, 2.8]])
                  @ rotation(np.random.default_rng(3)).T + np.array([1.0, -2.0, -5.0]))  # skew edges
SHAPES = [DIAMOND, WEDGE, ACUTE, TILTED]
BOXES = [Box.centred([0.4, 0.4, 0.4]), Box.centred([4.1, 2.0, 0.6]), Box(np.array([-6.6, -2.1, -0.6]),
                                                                          np.array([0.6, 2.1, 0.6]))]


def _true_support(obstacle: Obstacle, occupied: Box, u: np.ndarray) -> float:
    """Support of P ⊕ (−occupied) in direction u: the sum of the two supports."""
    return float(np.max(obstacle.vertices @ u) + occupied.reflected().support(u[None, :])[0])


def _lp_depth(obstacle: Obstacle, occupied: Box, p: np.ndarray) -> float:
    """min over box positions b of max_f (n_f·(p + b) − s_f): < 0 iff the box p + occupied overlaps the obstacle."""
    f = len(obstacle.offsets)
    c = np.zeros(4)
    c[3] = 1.0
    a = np.hstack([obstacle.normals, -np.ones((f, 1))])
    bounds = [(lo, hi) for lo, hi in zip(occupied.min_m, occupied.max_m)] + [(None, None)]
    res = linprog(c, A_ub=a, b_ub=obstacle.offsets - obstacle.normals @ p, bounds=bounds, method="highs")
    assert res.status == 0
    return float(res.fun)


@pytest.mark.parametrize("obstacle", SHAPES, ids=[s.name for s in SHAPES])
@pytest.mark.parametrize("occupied", BOXES, ids=["vehicle", "wide", "asymmetric"])
def test_growth_has_the_minkowski_sum_support_in_every_direction(obstacle: Obstacle, occupied: Box) -> None:
    # A convex body is its support function: equal supports in every direction = the same set.
    grown = configuration_obstacle(obstacle.vertices, obstacle.normals, obstacle.offsets, occupied)
    np.testing.assert_allclose(np.linalg.norm(grown.normals, axis=1), 1.0, atol=1e-12)
    rng = np.random.default_rng(5)
    dirs = np.vstack([np.eye(3), -np.eye(3), rng.normal(size=(150, 3))])
    for u in dirs / np.linalg.norm(dirs, axis=1)[:, None]:
        res = linprog(-u, A_ub=grown.normals, b_ub=grown.offsets_m, bounds=[(None, None)] * 3, method="highs")
        assert res.status == 0
        assert -res.fun == pytest.approx(_true_support(obstacle, occupied, u), abs=1e-7)


@pytest.mark.parametrize("obstacle", SHAPES, ids=[s.name for s in SHAPES])
def test_membership_matches_a_linear_program_and_the_simulators_test(obstacle: Obstacle) -> None:
    occupied = BOXES[2]
    grown = configuration_obstacle(obstacle.vertices, obstacle.normals, obstacle.offsets, occupied)
    rng = np.random.default_rng(8)
    lo, hi = obstacle.bounds
    pts = rng.uniform(lo - 8.0, hi + 8.0, size=(300, 3))
    gaps = facet_gaps(grown, pts)
    sat = box_clearance(obstacle, pts + occupied.center_m, occupied.half_extent_m)
    for p, g, s in zip(pts, gaps, sat):
        depth = _lp_depth(obstacle, occupied, p)
        if abs(depth) > 1e-6:
            assert (g > 0.0) == (depth > 0.0), (p, g, depth)
            assert (s > 0.0) == (depth > 0.0), (p, s, depth)
    # both are lower bounds of the Euclidean distance; the simulator also tests axes that are not facets of
    # the sum (their gaps can only be larger), so it never finds less room than the planner keeps
    assert np.all(sat >= gaps - 1e-9)


def test_diamond_corner_grows_by_the_box_support_only() -> None:
    h = np.array([4.1, 2.0, 0.6])
    grown = configuration_obstacle(DIAMOND.vertices, DIAMOND.normals, DIAMOND.offsets, Box.centred(h))
    # the four slanted faces, the top and bottom, and two bevels per tip axis: x = ±(3 + 4.1), y = ±(3 + 2)
    assert grown.n_faces == 6 and len(grown.normals) == 10
    reach = linprog([-1.0, 0.0, 0.0], A_ub=grown.normals, b_ub=grown.offsets_m, bounds=[(None, None)] * 3).x[0]
    assert reach == pytest.approx(3.0 + 4.1, abs=1e-9)
    # pushing the faces alone puts the tip at 3 + 4.1 + 2.0: a 2 m spike
    faces_only = DIAMOND.offsets + np.abs(DIAMOND.normals) @ h
    spike = linprog([-1.0, 0.0, 0.0], A_ub=DIAMOND.normals, b_ub=faces_only, bounds=[(None, None)] * 3).x[0]
    assert spike == pytest.approx(3.0 + 4.1 + 2.0, abs=1e-9)


def test_box_corners_centre_and_reflection() -> None:
    box = Box(np.array([-6.6, -2.1, -0.6]), np.array([0.6, 2.1, 0.6]))
    np.testing.assert_allclose(box.center_m, [-3.0, 0.0, 0.0])
    np.testing.assert_allclose(box.half_extent_m, [3.6, 2.1, 0.6])
    np.testing.assert_allclose(box.reflected().min_m, [-0.6, -2.1, -0.6])
    np.testing.assert_allclose(box.support(np.array([[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0]])), [0.6, 6.6 + 2.1])
    with pytest.raises(ValueError, match="min ≤ max"):
        Box(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 1.0]))


def test_box_obstacles_are_grown_as_before() -> None:
    lo, hi = np.array([1.0, 2.0, -10.0]), np.array([3.0, 5.0, 0.0])
    verts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    box = Obstacle("crate", verts, np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -lo]))
    h = np.array([0.4, 0.5, 0.6])
    (spec,) = grow_obstacles((box,), Box.centred(h), 0.1)
    assert spec.n_faces == 6 and len(spec.normals) == 6  # a box plus a box has no bevels
    np.testing.assert_array_equal(spec.grown_offsets_m, box.offsets + np.abs(box.normals) @ h + 0.1)


@pytest.fixture(scope="module")
def vehicle():  # noqa: ANN201
    return load_mission(MISSIONS / "case_study.toml").vehicle


def _problem(vehicle, obstacles: tuple[Obstacle, ...], a: list[float], b: list[float], h: float = 0.4,  # noqa: ANN001
             margin: float = 0.1) -> PlanningProblem:
    box = Box.centred(h)
    task = VehicleTask(1, 1.0, np.array([a, b], dtype=float), np.array([0.0, 0.0]))
    return PlanningProblem("formation", np.array([6.0]), 10, 11, (task,), grow_obstacles(obstacles, box, margin), box,
                           margin, np.full(3, 1.2), np.array([-30.0, -30.0, -9.0]), np.array([30.0, 30.0, -1.0]),
                           1.0, 1.0, vehicle)


def _hover(p: list[float]) -> PiecewisePolynomial:
    coeffs = np.concatenate([np.repeat(np.array(p, dtype=float)[:, None], 11, axis=1), np.zeros((1, 11))])[None]
    return PiecewisePolynomial(0.0, np.array([6.0]), coeffs)


@pytest.mark.parametrize("obstacle,tip,axis,old_spike", [
    (DIAMOND, [3.0, 0.0], [1.0, 0.0], 0.4 + 0.1 * (np.sqrt(2.0) - 1.0)),
    (WEDGE, [0.0, 0.0], [-1.0, 0.0], 0.4 / np.tan(np.radians(5.0)) + 0.1 / np.sin(np.radians(5.0)) - 0.1),
    (ACUTE, [0.0, 0.0], [-1.0, 0.0], None),
], ids=["diamond", "wedge", "acute"])
def test_beyond_a_sharp_tip_the_clearance_is_exact(vehicle, obstacle: Obstacle, tip: list[float],  # noqa: ANN001
                                                   axis: list[float], old_spike: float | None) -> None:
    # Straight out from the tip along a world axis, the vehicle box (half extent 0.4) touches the tip when its
    # centre is 0.4 from it, and keeps the margin 0.1 from 0.5 on: the growth beyond the tip is the box's
    # support (0.4), not more. Points 0.1 mm beyond that are accepted, 0.1 mm short are refused, by the
    # pre-solve check and by the certificate alike, and the simulator's separating-axis test agrees.
    u = np.array([*axis, 0.0])
    prob = _problem(vehicle, (obstacle,), [-20.0, -20.0, -4.0], [-20.0, 20.0, -4.0])
    corner = np.array([*tip, -4.0])
    for eps, clear in ((1e-4, True), (-1e-4, False)):
        p = corner + (0.4 + 0.1 + eps) * u
        assert (box_clearance(obstacle, p[None, :], np.full(3, 0.4))[0] >= 0.1) == clear
        cert = certify(prob, [_hover(list(p))])
        assert cert.min_obstacle_clearance_m == pytest.approx(0.1 + eps, abs=1e-9)
        assert cert.passed == clear
        if clear:
            check_points_clear(prob, [("p", p)])
        else:
            assert cert.violations[0].proven_violation
            with pytest.raises(WaypointInObstacleError):
                check_points_clear(prob, [("p", p)])
    if old_spike is not None:
        # pushing the faces alone (the former growth) reached this much further out along the axis
        old = obstacle.offsets + np.abs(obstacle.normals) @ np.full(3, 0.4) + 0.1
        far = linprog(-u, A_ub=obstacle.normals, b_ub=old, bounds=[(None, None)] * 3).x
        assert float(u @ (far - corner)) - 0.5 == pytest.approx(old_spike, abs=1e-6)


def test_a_path_grazing_a_wedge_tip_is_the_unconstrained_optimum(vehicle) -> None:  # noqa: ANN001
    # The straight line x = -1 passes the 10° wedge's tip (the origin) 1 m ahead of it: the box (0.4) keeps
    # 0.6 m > margin 0.1. Pushing the faces alone grew the tip out to 0.4 + 0.4·cot 5° + 0.1/sin 5° ≈ 6.1 m
    # (test above), so the former growth put this line inside the obstacle and deflected the path around it.
    prob = _problem(vehicle, (WEDGE,), [-1.0, -6.0, -4.0], [-1.0, 6.0, -4.0])
    res = solve_fast(prob)
    assert res.detail == "unconstrained optimum satisfies every disjunction"
    old = WEDGE.offsets + np.abs(WEDGE.normals) @ np.full(3, 0.4) + 0.1
    assert np.all(WEDGE.normals @ np.array([-1.0, 0.0, -4.0]) <= old)  # inside the old, spiked growth


def _case_data(lone: bool) -> dict:
    with (MISSIONS / "case_study.toml").open("rb") as f:
        data = tomllib.load(f)
    if lone:  # only the leader: the formation's box is 0.4 + 0.2 = ±0.6 m
        data["team"]["vehicle"] = data["team"]["vehicle"][:1]
        del data["graph"]
    return data


@pytest.mark.parametrize("lone", [False, True], ids=["case-study", "lone-leader"])
@pytest.mark.parametrize("obstacle", SHAPES, ids=[s.name for s in SHAPES])
def test_the_mission_loader_refuses_exactly_the_waypoints_the_planner_refuses(tmp_path: Path, obstacle: Obstacle,
                                                                               lone: bool) -> None:
    # One point rule for both (ffcommon.minkowski.point_intrusion on the same exact growth, box and margin):
    # a waypoint loads iff the mission-phase planner's pre-solve check lets it through, at random points around
    # the sharp shapes and 0.1 mm either side of the boundary straight out from their tips.
    shift = np.array([25.0, -12.0, 0.0])  # away from the case study's fixed points
    data = _case_data(lone)
    data["obstacles"] = [{"name": obstacle.name, "vertices_m": (obstacle.vertices + shift).tolist()}]
    base = parse_mission(data, tmp_path / "base.toml")
    problem = mission_problem(base)
    box, margin = problem.box, problem.margin_m
    rng = np.random.default_rng(11)
    lo, hi = obstacle.bounds
    points = list(rng.uniform(lo + shift + box.min_m - 1.0, hi + shift + box.max_m + 1.0, size=(24, 3)))
    # the -x-most vertex: beyond it along -x the box touches the shape when its +x face reaches the vertex
    tip = obstacle.vertices[np.argmin(obstacle.vertices[:, 0])] + shift
    expected: list[bool | None] = [None] * len(points)
    for eps in (1e-4, -1e-4):
        points.append(tip - np.array([box.max_m[0] + margin + eps, 0.0, 0.0]))
        expected.append(eps > 0.0)
    verdicts = set()
    for p, want in zip(points, expected):
        try:
            check_points_clear(problem, [("mission_phase.waypoint[1]", p)])
            planner_ok = True
        except WaypointInObstacleError:
            planner_ok = False
        data["mission_phase"]["waypoint"][1]["position_m"] = p.tolist()
        try:
            parse_mission(data, tmp_path / "moved.toml")
            loader_ok = True
        except MissionError as exc:
            assert exc.field == "mission_phase.waypoint[1].position_m", exc
            loader_ok = False
        assert loader_ok == planner_ok, (p, loader_ok, planner_ok)
        assert want is None or planner_ok == want, (p, want)
        verdicts.add(planner_ok)
    assert verdicts == {True, False}
