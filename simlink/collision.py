"""Continuous-time contact tests: vehicle box against convex polytopes, and vehicle pairs.

Pure geometry, no state. Between two physics instants a vehicle's centre is
taken to move on the straight segment joining them (at 1 kHz the true path
departs from it by ½ a h² ≈ 15 µm at 30 m/s²), and each test finds the exact
sub-interval of that segment during which the two shapes overlap, so a
vehicle that passes through a thin obstacle between two samples is still
caught.

Vehicle–obstacle. The vehicle is the world-aligned box ``c ± h`` (its
``body_half_extent_m``), the obstacle a convex polytope. The separation is
measured on the complete set of separating axes of a box and a convex
polyhedron (:func:`separating_axes`): the obstacle's face normals, the world
axes (the box's faces) and the cross products of the world axes with the
obstacle's edges, so the overlap test is exact for any convex obstacle::

    gap(c) = max over axes a of the distance between the two projections on a

``gap > 0`` is a clearance (a lower bound of the Euclidean distance between
box and polytope), ``gap ≤ 0`` an overlap whose penetration depth is
``−gap``: the shortest translation along the tested axes that separates
them (a vehicle centred in a wall of thickness w has depth h + w/2).

Vehicle–vehicle. With per-axis separations ``d`` (``planner.vehicle_separation_m``),
vehicles i and j are in contact when ``|Δx| < d_x`` and ``|Δy| < d_y`` and
``|Δz| < d_z`` (``Δ = p_i − p_j``); the depth is ``min_k (d_k − |Δ_k|)``,
again the shortest per-axis move that restores the separation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ffcommon.mission import Obstacle

_DEPTH_SAMPLES: int = 7
"""Points at which the gap is evaluated inside an overlap interval to find its depth."""


@dataclass(frozen=True)
class ObstacleSet:
    """All obstacles of a world packed for the kernels; separating axes first per obstacle."""

    names: tuple[str, ...]
    """Obstacle names, in mission order."""
    axes: np.ndarray
    """``(A, 3)`` unit separating axes (:func:`separating_axes`) of all obstacles, NED."""
    axis_max: np.ndarray
    """``(A,)`` largest projection of the obstacle's vertices on each axis (m)."""
    axis_min: np.ndarray
    """``(A,)`` smallest projection of the obstacle's vertices on each axis (m)."""
    start: np.ndarray
    """``(O + 1,)`` int64: the axes of obstacle o are rows ``start[o]:start[o + 1]``."""


def separating_axes(obstacle: Obstacle) -> np.ndarray:
    """Every axis a world-aligned box and ``obstacle`` can be separated along, without repeats.

    The face normals of the obstacle, the world axes, and world axis × edge
    for every edge of the obstacle (an edge joins two faces that share at
    least two vertices). A box and a convex polyhedron are disjoint iff their
    projections are disjoint on one of these.

    Returns
    -------
    numpy.ndarray
        ``(A, 3)`` unit axes, face normals first, then the world axes.
    """
    normals = np.asarray(obstacle.normals, dtype=float)
    verts = np.asarray(obstacle.vertices, dtype=float)
    tol = 1e-9 * max(1.0, float(np.abs(verts).max()))
    on_face = [set(np.flatnonzero(np.abs(verts @ n - off) <= tol)) for n, off in zip(normals, obstacle.offsets)]
    candidates = [*normals, *np.eye(3)]
    for i in range(len(normals)):
        for j in range(i + 1, len(normals)):
            if len(on_face[i] & on_face[j]) >= 2:
                edge = np.cross(normals[i], normals[j])
                candidates.extend(np.cross(e, edge) for e in np.eye(3))
    axes: list[np.ndarray] = []
    for c in candidates:
        n = float(np.linalg.norm(c))
        if n < 1e-9:
            continue
        u = c / n
        if all(abs(float(u @ a)) < 1.0 - 1e-9 for a in axes):
            axes.append(u)
    return np.array(axes)


def pack_obstacles(obstacles: tuple[Obstacle, ...] | list[Obstacle]) -> ObstacleSet:
    """Pack obstacles into an :class:`ObstacleSet`.

    Parameters
    ----------
    obstacles
        Convex polytopes (their outward face normals and vertices are used).

    Returns
    -------
    ObstacleSet
        Contiguous arrays for :func:`sweep_contacts`.
    """
    axes: list[np.ndarray] = []
    start = [0]
    for o in obstacles:
        a = separating_axes(o)
        axes.append(a)
        start.append(start[-1] + a.shape[0])
    if axes:
        ax = np.ascontiguousarray(np.vstack(axes))
        proj = [np.asarray(o.vertices, dtype=float) @ a.T for o, a in zip(obstacles, axes)]
        hi = np.concatenate([p.max(axis=0) for p in proj])
        lo = np.concatenate([p.min(axis=0) for p in proj])
    else:
        ax, hi, lo = np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    return ObstacleSet(names=tuple(o.name for o in obstacles), axes=ax, axis_max=hi, axis_min=lo,
                       start=np.asarray(start, dtype=np.int64))


def box_gap_reference(center: np.ndarray, half_extent: np.ndarray, obstacle: Obstacle) -> float:
    """Separating-axis gap (m) between the world-aligned box ``center ± half_extent`` and ``obstacle``.

    Plain NumPy statement of the measure the kernel uses: positive is a
    clearance, negative a penetration depth.
    """
    axes = separating_axes(obstacle)
    proj = obstacle.vertices @ axes.T
    c = axes @ np.asarray(center, dtype=float)
    r = np.abs(axes) @ np.asarray(half_extent, dtype=float)
    return float(np.max(np.maximum(c - r - proj.max(axis=0), proj.min(axis=0) - c - r)))


@numba.njit(cache=True)
def _obstacle_gap(cx: float, cy: float, cz: float, hx: float, hy: float, hz: float, axes: np.ndarray,
                  amax: np.ndarray, amin: np.ndarray, a0: int, a1: int) -> float:  # pragma: no cover
    gap = -np.inf
    for a in range(a0, a1):
        nx, ny, nz = axes[a, 0], axes[a, 1], axes[a, 2]
        c = nx * cx + ny * cy + nz * cz
        r = abs(nx) * hx + abs(ny) * hy + abs(nz) * hz
        g = max(c - r - amax[a], amin[a] - c - r)
        if g > gap:
            gap = g
    return gap


@numba.njit(cache=True)
def _clip(alpha: float, beta: float, t_in: float, t_out: float) -> tuple[float, float]:  # pragma: no cover
    """Restrict [t_in, t_out] to where alpha + beta t < 0."""
    if beta == 0.0:
        if alpha >= 0.0:
            return 1.0, 0.0
        return t_in, t_out
    t = -alpha / beta
    if beta > 0.0:
        return t_in, min(t_out, t)
    return max(t_in, t), t_out


@numba.njit(cache=True)
def sweep_contacts(positions: np.ndarray, t0: float, h: float, half_extent: np.ndarray,
                   axes: np.ndarray, amax: np.ndarray, amin: np.ndarray, start: np.ndarray,
                   separation: np.ndarray, obs_entry: np.ndarray, obs_depth: np.ndarray,
                   pair_entry: np.ndarray, pair_depth: np.ndarray, minima: np.ndarray) -> int:  # pragma: no cover
    """Contacts of one control period from the positions at its physics instants.

    Parameters
    ----------
    positions
        ``(N, S + 1, 3)`` vehicle centres (m, NED) at ``t0 + k h``, k = 0..S.
    t0, h
        Time of the first instant (s) and physics step (s).
    half_extent
        ``(3,)`` vehicle box half extents (m).
    axes, amax, amin, start
        From :func:`pack_obstacles`.
    separation
        ``(3,)`` per-axis vehicle separations d (m).
    obs_entry, obs_depth
        ``(N, O)`` outputs: first time (s) the vehicle–obstacle pair overlaps in the
        period (NaN if it does not) and the largest depth (m) in the period.
    pair_entry, pair_depth
        ``(N, N)`` outputs, upper triangle (i < j): the same for vehicle pairs.
    minima
        ``(2,)`` in/out: running minimum obstacle gap (m) and minimum centre-to-centre
        distance between vehicles (m); lowered by this period's values.

    Returns
    -------
    int
        Number of pairs in contact during the period.
    """
    n, s1 = positions.shape[0], positions.shape[1]
    n_obs = start.shape[0] - 1
    hx, hy, hz = half_extent[0], half_extent[1], half_extent[2]
    hits = 0
    gaps = np.empty(s1)
    for i in range(n):
        for o in range(n_obs):
            a0, a1 = start[o], start[o + 1]
            entry = np.nan
            depth = 0.0
            for k in range(s1):
                g = _obstacle_gap(positions[i, k, 0], positions[i, k, 1], positions[i, k, 2], hx, hy, hz,
                                  axes, amax, amin, a0, a1)
                gaps[k] = g
                if g < minima[0]:
                    minima[0] = g
            for k in range(s1 - 1):
                c0x, c0y, c0z = positions[i, k, 0], positions[i, k, 1], positions[i, k, 2]
                dx = positions[i, k + 1, 0] - c0x
                dy = positions[i, k + 1, 1] - c0y
                dz = positions[i, k + 1, 2] - c0z
                # Every axis gap changes by at most the segment length along the segment.
                if gaps[k] > np.sqrt(dx * dx + dy * dy + dz * dz):
                    continue
                t_in, t_out = 0.0, 1.0
                for a in range(a0, a1):
                    nx, ny, nz = axes[a, 0], axes[a, 1], axes[a, 2]
                    c = nx * c0x + ny * c0y + nz * c0z
                    r = abs(nx) * hx + abs(ny) * hy + abs(nz) * hz
                    dc = nx * dx + ny * dy + nz * dz
                    t_in, t_out = _clip(c - r - amax[a], dc, t_in, t_out)
                    t_in, t_out = _clip(amin[a] - c - r, -dc, t_in, t_out)
                    if t_in >= t_out:
                        break
                if t_in >= t_out:
                    continue
                if np.isnan(entry):
                    entry = t0 + (k + t_in) * h
                for m in range(_DEPTH_SAMPLES):
                    tt = t_in + (t_out - t_in) * m / (_DEPTH_SAMPLES - 1)
                    g = _obstacle_gap(c0x + tt * dx, c0y + tt * dy, c0z + tt * dz, hx, hy, hz,
                                      axes, amax, amin, a0, a1)
                    if -g > depth:
                        depth = -g
                    if g < minima[0]:
                        minima[0] = g
            obs_entry[i, o] = entry
            obs_depth[i, o] = depth
            if not np.isnan(entry):
                hits += 1
    for i in range(n):
        for j in range(i + 1, n):
            entry = np.nan
            depth = 0.0
            for k in range(s1 - 1):
                e0x = positions[i, k, 0] - positions[j, k, 0]
                e0y = positions[i, k, 1] - positions[j, k, 1]
                e0z = positions[i, k, 2] - positions[j, k, 2]
                dx = positions[i, k + 1, 0] - positions[j, k + 1, 0] - e0x
                dy = positions[i, k + 1, 1] - positions[j, k + 1, 1] - e0y
                dz = positions[i, k + 1, 2] - positions[j, k + 1, 2] - e0z
                # Closest approach of the straight relative segment.
                dd = dx * dx + dy * dy + dz * dz
                tc = 0.0
                if dd > 0.0:
                    tc = min(1.0, max(0.0, -(e0x * dx + e0y * dy + e0z * dz) / dd))
                dist = np.sqrt((e0x + tc * dx) ** 2 + (e0y + tc * dy) ** 2 + (e0z + tc * dz) ** 2)
                if dist < minima[1]:
                    minima[1] = dist
                t_in, t_out = 0.0, 1.0
                t_in, t_out = _clip(e0x - separation[0], dx, t_in, t_out)
                t_in, t_out = _clip(-e0x - separation[0], -dx, t_in, t_out)
                t_in, t_out = _clip(e0y - separation[1], dy, t_in, t_out)
                t_in, t_out = _clip(-e0y - separation[1], -dy, t_in, t_out)
                t_in, t_out = _clip(e0z - separation[2], dz, t_in, t_out)
                t_in, t_out = _clip(-e0z - separation[2], -dz, t_in, t_out)
                if t_in >= t_out:
                    continue
                if np.isnan(entry):
                    entry = t0 + (k + t_in) * h
                for m in range(_DEPTH_SAMPLES):
                    tt = t_in + (t_out - t_in) * m / (_DEPTH_SAMPLES - 1)
                    pen = min(separation[0] - abs(e0x + tt * dx),
                              min(separation[1] - abs(e0y + tt * dy), separation[2] - abs(e0z + tt * dz)))
                    if pen > depth:
                        depth = pen
            pair_entry[i, j] = entry
            pair_depth[i, j] = depth
            if not np.isnan(entry):
                hits += 1
    return hits
