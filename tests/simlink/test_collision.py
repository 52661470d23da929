"""Continuous-time contacts: gap measure, entry times, tunnelling, vehicle pairs, debounce."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scipy.optimize import linprog

from ffcommon import quaternion as quat
from ffcommon.mission import Mission, Obstacle
from simlink import collision as col
from simlink.world import World
from tests.simlink.simhelpers import box_obstacle, case_study, quiet


def _with(obstacles: list, half_extent: float | None = None, separation: list[float] | None = None) -> Mission:
    m = quiet() if half_extent is None else quiet(body_half_extent_m=np.full(3, half_extent))
    m = dataclasses.replace(m, obstacles=tuple(obstacles))
    if separation is not None:
        m = dataclasses.replace(m, planner=dataclasses.replace(m.planner, vehicle_separation_m=np.array(separation)))
    return m


def _static_gaps(points: np.ndarray, half_extent: np.ndarray, obstacles: tuple) -> np.ndarray:
    """Gaps from the kernel for vehicles standing at ``points`` (one segment of zero length each)."""
    o = col.pack_obstacles(obstacles)
    n = points.shape[0]
    traj = np.repeat(points[:, None, :], 2, axis=1).copy()
    entry = np.full((n, len(obstacles)), np.nan)
    depth = np.zeros((n, len(obstacles)))
    pe, pd = np.full((n, n), np.nan), np.zeros((n, n))
    out = np.zeros(n)
    for i in range(n):
        minima = np.array([np.inf, np.inf])
        col.sweep_contacts(traj[i:i + 1], 0.0, 1e-3, half_extent, o.axes, o.axis_max, o.axis_min, o.start,
                           np.ones(3), entry[i:i + 1], depth[i:i + 1], pe[:1, :1], pd[:1, :1], minima)
        out[i] = minima[0]
    return out


def test_gap_measure_on_a_box_and_on_the_case_study_pillar() -> None:
    box = box_obstacle("b", [0, 0, 0], [1, 1, 1])
    h = np.full(3, 0.1)
    assert col.box_gap_reference([1.5, 0.5, 0.5], h, box) == pytest.approx(0.4)
    assert col.box_gap_reference([1.05, 0.5, 0.5], h, box) == pytest.approx(-0.05)
    assert col.box_gap_reference([0.5, 0.5, 0.5], h, box) == pytest.approx(-0.6)  # centre: least overlap 0.6
    pillar = case_study().obstacles[2]
    rng = np.random.default_rng(3)
    pts = np.column_stack((rng.uniform(18, 28, 200), rng.uniform(7, 15, 200), rng.uniform(-12, 2, 200)))
    he = np.array([0.4, 0.4, 0.4])
    got = _static_gaps(pts, he, (pillar,))
    want = np.array([col.box_gap_reference(p, he, pillar) for p in pts])
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert (want < 0).any() and (want > 0).any()
    # A positive gap never overstates the clearance: the box corners are outside the polytope grown by it.
    for p, g in zip(pts, want):
        if g > 0:
            corners = p + he * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            assert not any(pillar.contains(c) for c in corners)


def test_vehicle_driven_into_a_box_gives_one_event_at_the_right_time() -> None:
    m = _with([box_obstacle("wall", [5.0, -3.0, -8.0], [6.0, 3.0, 0.0])])
    world = World(m, [1])
    world.set_initial_state(1, [0.0, 0.0, -4.0], velocity_ned=[2.0, 0.0, 0.0], hover=True)
    h = m.vehicle.body_half_extent_m[0]
    for _ in range(int(round(2.5 / world.control_period_s))):  # half-way into the wall, not through
        world.step({}, {})
    assert len(world.collisions) == 1
    c = world.collisions[0]
    assert (c.kind, c.a, c.b) == ("obstacle", 1, "wall")
    # x(t) = 2 t reaches the face at 5 − h.
    assert c.time_s == pytest.approx((5.0 - h) / 2.0, abs=world.physics_step_s)
    assert c.speed_m_s == pytest.approx(2.0, rel=1e-6)
    assert c.depth_m == pytest.approx(2.0 * (world.time_s - c.time_s), abs=5e-3)
    assert c.end_time_s == pytest.approx(world.time_s)
    assert world.open_collisions == (0,)
    clear_obs, _ = world.min_clearances()
    assert clear_obs == pytest.approx(-c.depth_m, abs=1e-9)


def test_vehicle_passing_through_a_thin_plate_between_samples_is_caught() -> None:
    plate = box_obstacle("plate", [5.0, -3.0, -8.0], [5.02, 3.0, 0.0])
    m = _with([plate], half_extent=0.01)
    world = World(m, [1])
    x0, speed = 0.0499, 100.0  # 0.1 m per physics step: no sample falls inside [4.99, 5.03]
    world.set_initial_state(1, [x0, 0.0, -4.0], velocity_ned=[speed, 0.0, 0.0], hover=True)
    for _ in range(20):
        world.step({}, {})
    assert world.state(1).position_ned[0] == pytest.approx(x0 + speed * world.time_s, abs=1e-9)
    xs = x0 + speed * world.physics_step_s * np.arange(20 * world.substeps + 1)  # every physics instant
    pts = np.column_stack((xs, np.zeros_like(xs), np.full_like(xs, -4.0)))
    he = m.vehicle.body_half_extent_m
    assert all(col.box_gap_reference(p, he, plate) > 0 for p in pts)  # every sample is clear
    assert len(world.collisions) == 1
    c = world.collisions[0]
    assert (c.kind, c.b) == ("obstacle", "plate")
    assert c.time_s == pytest.approx((4.99 - x0) / speed, abs=world.physics_step_s)
    assert c.speed_m_s == pytest.approx(speed, rel=1e-6)
    # Deepest with the box centred in the plate: a 0.01 + 0.01 m shift separates them.
    assert c.depth_m == pytest.approx(0.02, abs=1e-3)


def test_vehicles_crossing_give_one_vehicle_event_with_depth_and_separation_minimum() -> None:
    m = _with([], separation=[1.2, 1.2, 1.2])
    world = World(m, [1, 2])
    world.set_initial_state(1, [0.0, -3.0, -4.0], velocity_ned=[0.0, 1.0, 0.0], hover=True)
    world.set_initial_state(2, [0.05, 3.0, -4.0], velocity_ned=[0.0, -1.0, 0.0], hover=True)
    for _ in range(int(round(4.0 / world.control_period_s))):
        world.step({}, {})
    assert len(world.collisions) == 1
    c = world.collisions[0]
    assert (c.kind, c.a, c.b) == ("vehicle", 1, 2)
    assert c.time_s == pytest.approx((6.0 - 1.2) / 2.0, abs=world.physics_step_s)
    assert c.speed_m_s == pytest.approx(2.0, rel=1e-6)  # closing speed
    # Deepest at the crossing: min(1.2 − 0.05 in x, 1.2 − 0 in y, 1.2 in z).
    assert c.depth_m == pytest.approx(1.15, abs=1e-6)
    _, sep = world.min_clearances()
    assert sep == pytest.approx(0.05, abs=1e-9)


def test_debounce_merges_flicker_but_separates_distinct_contacts() -> None:
    # Two thin plates 0.4 m apart (0.2 s at 2 m/s) and 1.0 m apart (0.5 s): with a 0.3 s debounce
    # the first gap merges into one contact, the second makes a new event.
    plates = [box_obstacle("p1", [3.0, -3, -8], [3.02, 3, 0]), box_obstacle("p2", [4.0, -3, -8], [4.02, 3, 0])]
    m = _with(plates, half_extent=0.01)
    world = World(m, [1], collision_debounce_s=0.3)
    world.set_initial_state(1, [0.0, 0.0, -4.0], velocity_ned=[2.0, 0.0, 0.0], hover=True)
    for _ in range(int(round(2.5 / world.control_period_s))):
        world.step({}, {})
    assert [c.b for c in world.collisions] == ["p1", "p2"]
    # Same plate twice with a short gap: a vehicle that bounces back and forth through p1.
    m2 = _with([plates[0]], half_extent=0.01)
    world = World(m2, [1], collision_debounce_s=0.3)
    world.set_initial_state(1, [2.95, 0.0, -4.0], velocity_ned=[1.0, 0.0, 0.0], hover=True)
    for _ in range(25):
        world.step({}, {})
    world.set_external_wrench(1, [-40.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # push it back through the plate
    for _ in range(50):
        world.step({}, {})
    assert len(world.collisions) == 1
    assert world.collisions[0].depth_m == pytest.approx(0.02, abs=1e-3)


def test_five_vehicles_standing_on_the_ground_make_no_events() -> None:
    world = World(case_study())
    for _ in range(500):
        world.step({}, {})
    assert world.collisions == []
    obs, sep = world.min_clearances()
    assert sep == pytest.approx(3.0)
    assert obs > 10.0


def _dense_first_overlap(p0: np.ndarray, p1: np.ndarray, he: np.ndarray, obstacle, samples: int = 4001) -> float | None:
    """First of ``samples`` evenly spaced points of the segment where the box overlaps (vectorised gap)."""
    ts = np.linspace(0.0, 1.0, samples)
    pts = p0 + ts[:, None] * (p1 - p0)
    axes = np.vstack((obstacle.normals, np.eye(3)))
    proj = obstacle.vertices @ axes.T
    c = pts @ axes.T
    r = np.abs(axes) @ he
    gaps = np.max(np.maximum(c - r - proj.max(axis=0), proj.min(axis=0) - c - r), axis=1)
    assert gaps[0] == pytest.approx(col.box_gap_reference(p0, he, obstacle))
    inside = np.flatnonzero(gaps < 0.0)
    return float(ts[inside[0]]) if inside.size else None


def test_swept_test_agrees_with_dense_sampling_of_random_segments() -> None:
    """Cyrus–Beck on the segment finds an overlap exactly when dense sampling does, at the same time."""
    pillar = case_study().obstacles[2]
    he = np.array([0.4, 0.3, 0.2])
    o = col.pack_obstacles((pillar,))
    rng = np.random.default_rng(17)
    h = 1e-3
    found = 0
    for _ in range(150):
        p0 = np.array([rng.uniform(18, 28), rng.uniform(6, 16), rng.uniform(-11, 1)])
        p1 = p0 + rng.normal(size=3) * 3.0
        traj = np.stack((p0, p1))[None].copy()
        entry, depth = np.full((1, 1), np.nan), np.zeros((1, 1))
        pe, pd = np.full((1, 1), np.nan), np.zeros((1, 1))
        col.sweep_contacts(traj, 0.0, h, he, o.axes, o.axis_max, o.axis_min, o.start, np.ones(3),
                           entry, depth, pe, pd, np.array([np.inf, np.inf]))
        dense = _dense_first_overlap(p0, p1, he, pillar)
        if dense is None:
            # Grazing segments may overlap for less than one dense sample; then the overlap is tiny.
            assert np.isnan(entry[0, 0]) or depth[0, 0] < 3.0 * np.linalg.norm(p1 - p0) / 4000
        else:
            found += 1
            assert entry[0, 0] / h == pytest.approx(dense, abs=1.0 / 4000)
            assert depth[0, 0] > 0.0
    assert found > 20  # the draw does exercise contacts


def test_vehicle_pairs_crossing_between_samples_are_caught() -> None:
    """Two vehicles swapping places within one physics step still touch (relative segment through the box)."""
    traj = np.array([[[0.0, -5.0, -4.0], [0.0, 5.0, -4.0]], [[0.3, 5.0, -4.0], [0.3, -5.0, -4.0]]])
    o = col.pack_obstacles(())
    entry, depth = np.full((2, 0), np.nan), np.zeros((2, 0))
    pe, pd = np.full((2, 2), np.nan), np.zeros((2, 2))
    minima = np.array([np.inf, np.inf])
    hits = col.sweep_contacts(traj, 2.0, 1e-3, np.full(3, 0.1), o.axes, o.axis_max, o.axis_min, o.start,
                              np.array([1.0, 1.0, 1.0]), entry, depth, pe, pd, minima)
    assert hits == 1
    # Δy = −10 + 20 t reaches −1 at t = 0.45 of the step; deepest at the crossing: min(1 − 0.3, 1, 1).
    assert pe[0, 1] == pytest.approx(2.0 + 0.45e-3)
    assert pd[0, 1] == pytest.approx(0.7)
    assert minima[1] == pytest.approx(0.3)
    assert minima[0] == np.inf  # no obstacles


def test_a_fall_is_a_ground_collision_and_a_gentle_landing_is_not() -> None:
    from ffcommon.frames import GRAVITY_M_S2 as g

    world = World(quiet(), [1, 2])
    world.set_initial_state(1, [0.0, 0.0, -5.0])  # rotors stopped: free fall from 5 m
    world.set_initial_state(2, [0.0, 5.0, -0.5], velocity_ned=[0.0, 0.0, 0.5], hover=True)  # sinks at 0.5 m/s
    for _ in range(int(round(1.5 / world.control_period_s))):
        world.step({}, {})
    assert world.state(1).landed and world.state(2).landed
    assert len(world.collisions) == 1
    c = world.collisions[0]
    assert (c.kind, c.a, c.b, c.depth_m) == ("ground", 1, "ground", 0.0)
    t_hit = np.sqrt(2 * 5.0 / g)
    assert c.time_s == pytest.approx(t_hit, abs=world.physics_step_s)
    assert c.speed_m_s == pytest.approx(g * t_hit, abs=g * world.physics_step_s)


def _rotated_cube(seed: int) -> Obstacle:
    rng = np.random.default_rng(seed)
    r = quat.to_rotation_matrix(quat.normalize(rng.normal(size=4)))
    centre = np.array([10.0, 0.0, -5.0])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    normals = np.vstack((np.eye(3), -np.eye(3))) @ r.T
    return Obstacle(name="cube", vertices=corners @ r.T + centre, normals=normals, offsets=normals @ centre + 1.0)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_overlap_test_is_exact_for_a_tilted_polytope(seed: int) -> None:
    """SAT with edge axes says 'overlap' exactly when a common point exists (checked by a linear program)."""
    cube = _rotated_cube(seed)
    assert col.separating_axes(cube).shape[0] > 6  # edge × world-axis directions are in play
    he = np.array([0.5, 0.3, 0.4])
    rng = np.random.default_rng(seed + 100)
    centres = np.array([10.0, 0.0, -5.0]) + rng.uniform(-2.6, 2.6, size=(200, 3))
    gaps = _static_gaps(centres, he, (cube,))
    disagreements = 0
    for c, g in zip(centres, gaps):
        bounds = list(zip(c - he, c + he))
        lp = linprog(np.zeros(3), A_ub=cube.normals, b_ub=cube.offsets, bounds=bounds, method="highs")
        if abs(g) > 1e-7 and (lp.status == 0) != (g < 0):
            disagreements += 1
    assert disagreements == 0
    assert (gaps < 0).sum() > 20 and (gaps > 0).sum() > 20

