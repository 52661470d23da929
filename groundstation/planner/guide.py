"""Guide paths for the fast mode, and proofs that no path exists (pure math).

The fast mode must decide, for every piece of time, which face of each
obstacle the vehicle stays beyond. The unconstrained minimum-snap curve
cannot tell (it runs straight through walls), so it asks this module for a
collision-free polyline through the same waypoints, timed like the
unconstrained curve, and reads the faces off it.

When that grid search finds no path, :func:`find_blockage` decides whether
none exists at all: it marks the cells of a grid over the workspace that lie
*wholly* inside one grown obstacle and checks whether the remaining cells
still connect the two points (26-neighbour). Any continuous path inside the
workspace and outside the grown obstacles runs through a chain of unmarked
cells that touch, so a disconnection is a proof: no choice of faces, in any
mode, gives a plan.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from groundstation.planner.model import PlanningProblem

MAX_NODES = 80_000
"""Largest grid; the resolution grows until the workspace fits."""
PROOF_CELLS = 400_000
"""Largest grid of :func:`find_blockage` (cells are only labelled, so it can be finer than the guide's)."""


def _clearance(problem: PlanningProblem, pts: np.ndarray) -> np.ndarray:
    """Per point, the smallest over obstacles of the best face distance to the grown polytope (m, > 0 outside)."""
    out = np.full(len(pts), np.inf)
    for obs in problem.obstacles:
        out = np.minimum(out, np.max(pts @ obs.normals.T - obs.grown_offsets_m, axis=1))
    return out


def _segment_free(problem: PlanningProblem, a: np.ndarray, b: np.ndarray, pad: float, step: float) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return bool(np.all(_clearance(problem, pts) > pad))


def _fit_grid(lo: np.ndarray, hi: np.ndarray, resolution_m: float, max_points: int,
              rounding: Callable[[float], float]) -> tuple[float, tuple[int, int, int]]:
    """The spacing (``resolution_m``, grown by 1.25× steps) and points per axis (``rounding(span / spacing) + 1``)
    of a grid over ``[lo, hi]`` with at most ``max_points`` points."""
    res = resolution_m
    while True:
        shape = tuple(int(rounding((hi[a] - lo[a]) / res)) + 1 for a in range(3))
        if np.prod(shape) <= max_points:
            return res, shape  # type: ignore[return-value]
        res *= 1.25


class GridGuide:
    """A 26-connected grid over the workspace with obstacle-free nodes.

    Parameters
    ----------
    problem
        Gives the workspace and the grown obstacles.
    resolution_m
        Requested spacing (m); enlarged so the grid has at most :data:`MAX_NODES` nodes.
    """

    def __init__(self, problem: PlanningProblem, resolution_m: float = 1.0) -> None:
        lo, hi = problem.workspace_min_m, problem.workspace_max_m
        res, shape = _fit_grid(lo, hi, resolution_m, MAX_NODES, np.floor)
        self.problem = problem
        self.resolution_m = res
        self.axes = [lo[a] + (hi[a] - lo[a] - (shape[a] - 1) * res) / 2 + res * np.arange(shape[a]) for a in range(3)]
        self.shape = shape
        grid = np.stack(np.meshgrid(*self.axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.points = grid
        self.pad = 0.5 * res * np.sqrt(3.0) * 0.5
        free = _clearance(problem, grid) > self.pad
        self.free = free
        idx = np.arange(grid.shape[0]).reshape(shape)
        rows, cols, vals = [], [], []
        for off in itertools.product((-1, 0, 1), repeat=3):
            if off == (0, 0, 0):
                continue
            src = idx[tuple(slice(max(0, -o), s - max(0, o)) for o, s in zip(off, shape))]
            dst = idx[tuple(slice(max(0, o), s - max(0, -o)) for o, s in zip(off, shape))]
            src, dst = src.reshape(-1), dst.reshape(-1)
            ok = free[src] & free[dst]
            rows.append(src[ok])
            cols.append(dst[ok])
            vals.append(np.full(int(ok.sum()), res * np.sqrt(sum(o * o for o in off))))
        n = grid.shape[0]
        self.graph = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        self.missing: list[tuple[tuple[float, ...], tuple[float, ...]]] = []
        """Point pairs between which no grid path was found (reported in the fast mode's error)."""

    def _nearest_free(self, p: np.ndarray) -> int:
        d = np.linalg.norm(self.points - p, axis=1)
        d[~self.free] = np.inf
        order = np.argsort(d)[:50]
        for i in order:
            if np.isfinite(d[i]) and _segment_free(self.problem, p, self.points[i], 0.0, self.resolution_m / 4):
                return int(i)
        return int(order[0])

    def path(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """A shortcut polyline from ``a`` to ``b`` around the obstacles, shape (k, 3); the straight line if none is found."""
        if _segment_free(self.problem, a, b, 0.0, self.resolution_m / 4):
            return np.stack([a, b])
        s, t = self._nearest_free(a), self._nearest_free(b)
        dist, pred = dijkstra(self.graph, indices=s, return_predecessors=True)
        if not np.isfinite(dist[t]):
            self.missing.append((tuple(map(float, a)), tuple(map(float, b))))
            return np.stack([a, b])
        nodes = [t]
        while nodes[-1] != s:
            nodes.append(int(pred[nodes[-1]]))
        poly = np.vstack([a, self.points[nodes[::-1]], b])
        out = [poly[0]]
        i = 0
        while i < len(poly) - 1:
            j = len(poly) - 1
            while j > i + 1 and not _segment_free(self.problem, poly[i], poly[j], self.pad * 0.5, self.resolution_m / 4):
                j -= 1
            out.append(poly[j])
            i = j
        return np.array(out)


def timed_guide(guide: GridGuide, breaks_s: np.ndarray, fixed: np.ndarray, ref_positions: np.ndarray,
                times: np.ndarray) -> np.ndarray:
    """Positions of a guide path at ``times``, through the fixed break points, timed like the reference.

    Parameters
    ----------
    guide
        Grid of the problem.
    breaks_s
        Segment breaks (s).
    fixed
        Position at every break, NaN rows free, shape (len(breaks), 3).
    ref_positions
        Reference (unconstrained) positions at ``times``, shape (len(times), 3).
    times
        Sample times (s), sorted.
    """
    out = ref_positions.copy()
    known = [i for i in range(len(breaks_s)) if not np.any(np.isnan(fixed[i]))]
    for i, j in zip(known[:-1], known[1:]):
        sel = (times >= breaks_s[i]) & (times <= breaks_s[j])
        if not np.any(sel):
            continue
        poly = guide.path(fixed[i], fixed[j])
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        ref = ref_positions[sel]
        rcum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
        frac = rcum / rcum[-1] if rcum[-1] > 0 else np.linspace(0.0, 1.0, len(rcum))
        target = frac * cum[-1]
        out[sel] = np.stack([np.interp(target, cum, poly[:, a]) for a in range(3)], axis=1)
    return out


@dataclass(frozen=True)
class Blockage:
    """Proof that no path joins two points outside the grown obstacles inside the workspace."""

    start_m: np.ndarray
    """Start point (m, NED)."""
    goal_m: np.ndarray
    """Goal point (m, NED)."""
    obstacles: tuple[str, ...]
    """Names of the grown obstacles whose cells wall the start in (problem order)."""
    resolution_m: float
    """Cell size (m)."""


def find_blockage(problem: PlanningProblem, a: np.ndarray, b: np.ndarray,
                  resolution_m: float = 0.25) -> Blockage | None:
    """A :class:`Blockage` when no path from ``a`` to ``b`` avoids the grown obstacles, else None.

    Parameters
    ----------
    problem
        Gives the workspace and the grown obstacles (with the margin).
    a, b
        Two points outside every grown obstacle and inside the workspace.
    resolution_m
        Requested cell size (m); enlarged until the grid has at most :data:`PROOF_CELLS` cells.

    Returns
    -------
    Blockage or None
        None means only that this grid proves nothing (a path may or may not exist).
    """
    lo, hi = problem.workspace_min_m, problem.workspace_max_m
    res, shape = _fit_grid(lo, hi, resolution_m, PROOF_CELLS, np.ceil)
    # cell centres lo + res·i cover [lo − res/2, lo + res·(n − 1) + res/2] ⊇ the workspace
    axes = [lo[k] + res * np.arange(shape[k]) for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    owner = np.full(centres.shape[0], -1)
    for o, obs in enumerate(problem.obstacles):
        # a cell lies wholly inside the polytope iff its centre is at least its half-size support inside every facet
        inside = np.all(centres @ obs.normals.T + 0.5 * res * np.sum(np.abs(obs.normals), axis=1)
                        <= obs.grown_offsets_m, axis=1)
        owner[(owner < 0) & inside] = o
    owner = owner.reshape(shape)
    free = owner < 0
    labels, _ = ndimage.label(free, structure=np.ones((3, 3, 3), dtype=bool))

    def cell(p: np.ndarray) -> tuple[int, ...]:
        return tuple(int(np.clip(np.rint((p[k] - lo[k]) / res), 0, shape[k] - 1)) for k in range(3))

    la, lb = labels[cell(a)], labels[cell(b)]
    if la == 0 or lb == 0 or la == lb:
        return None  # 0: the point's cell is marked (only when it touches an obstacle): no proof
    ring = ndimage.binary_dilation(labels == la, structure=np.ones((3, 3, 3), dtype=bool)) & ~free
    walls = sorted(set(np.unique(owner[ring]).tolist()) - {-1})
    return Blockage(np.array(a, dtype=float), np.array(b, dtype=float),
                    tuple(problem.obstacles[o].name for o in walls), res)
