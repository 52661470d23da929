"""Exact growth of a convex obstacle by an axis-aligned box (pure math, no I/O).

One implementation for every role: the mission loader's point checks
(:mod:`ffcommon.mission`), the planner's fast and exact modes, its guide,
its pre-solve point checks and its certificate (``groundstation.planner``)
all grow obstacles here.

A vehicle (or a whole formation) whose box occupies ``p + [lo, hi]`` touches
the convex polytope ``P`` exactly when ``p`` lies in the Minkowski sum
``C = P ⊕ [−hi, −lo]`` (the configuration-space obstacle). ``C`` is again a
convex polytope. Its facets are

* the obstacle's own faces, each pushed out by the box's support
  ``h_B(n) = Σ_a max(−n_a hi_a, −n_a lo_a)`` (``Σ_a |n_a| h_a`` for a box
  centred on ``p``),
* the box's faces ``±e_a`` (the planes that bevel the obstacle's corners and
  edges), and
* one plane per obstacle edge ``d`` and box axis ``e_a``, normal to
  ``d × e_a`` (the planes that bevel an edge against an edge of the box),

each where it is a facet. Pushing only the obstacle's faces (what the
planner and the mission loader did before) gives the polytope bounded by the
first family alone: at a sharp corner those planes meet far beyond the true
sum (a spike; at the case study's hexagon corner, 2.4 m for the formation
box). With the bevel planes the growth is exact: a point is outside ``C``
iff it is beyond at least one facet, and by no more than the box support at
every corner.

The safety margin is then imposed as a distance beyond each facet of ``C``
(the facet normals are unit vectors): exact on the facets, and at an edge
or vertex of ``C`` at most ``(√2 − 1)`` or ``(√3 − 1)`` times the margin
beyond the Euclidean distance (adjacent facet normals of ``C`` lie in one
octant, because the box's facets are among them). :func:`point_intrusion`
is the one test of a fixed point against the grown obstacle and the margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_AXES = np.eye(3)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``[min_m, max_m]`` relative to a reference point (NED, m)."""

    min_m: np.ndarray
    """Lower corner relative to the reference point (m), shape (3,); ≤ ``max_m`` on every axis."""
    max_m: np.ndarray
    """Upper corner relative to the reference point (m), shape (3,)."""

    def __post_init__(self) -> None:
        lo = np.array(self.min_m, dtype=float).reshape(3)
        hi = np.array(self.max_m, dtype=float).reshape(3)
        if np.any(hi < lo) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
            raise ValueError(f"box corners must be finite with min ≤ max on every axis, got {lo} and {hi}")
        for a in (lo, hi):
            a.setflags(write=False)
        object.__setattr__(self, "min_m", lo)
        object.__setattr__(self, "max_m", hi)

    @classmethod
    def centred(cls, half_extent_m: np.ndarray | list[float] | float) -> "Box":
        """The box ``±half_extent_m`` around the reference point."""
        h = np.broadcast_to(np.asarray(half_extent_m, dtype=float), (3,))
        return cls(-h, h)

    @property
    def half_extent_m(self) -> np.ndarray:
        """Half of the box's size per axis (m)."""
        return 0.5 * (self.max_m - self.min_m)

    @property
    def center_m(self) -> np.ndarray:
        """Centre of the box relative to the reference point (m)."""
        return 0.5 * (self.max_m + self.min_m)

    def support(self, directions: np.ndarray) -> np.ndarray:
        """Support function ``max_{b ∈ box} u·b`` for each row ``u`` of ``directions`` (shape (k, 3) → (k,))."""
        u = np.atleast_2d(np.asarray(directions, dtype=float))
        return np.sum(np.maximum(u * self.min_m, u * self.max_m), axis=1)

    def reflected(self) -> "Box":
        """The box ``[−max, −min]`` (the set ``−B``)."""
        return Box(-self.max_m, -self.min_m)


@dataclass(frozen=True)
class GrownPolytope:
    """``{p : normals @ p ≤ offsets_m}``, the exact Minkowski sum of a polytope and a box."""

    normals: np.ndarray
    """Outward unit facet normals, shape (F, 3): the obstacle's own faces first (in its order), then the bevels."""
    offsets_m: np.ndarray
    """Facet offsets (m), shape (F,)."""
    n_faces: int
    """How many leading facets are the obstacle's own faces; rows ``n_faces:`` are bevel planes."""


def facet_tolerance(vertices: np.ndarray) -> float:
    """Absolute tolerance (m) for 'on a face' tests on polytopes of this size."""
    return 1e-9 * max(1.0, float(np.max(np.abs(vertices))) if len(vertices) else 1.0)


def _edge_directions(vertices: np.ndarray, normals: np.ndarray, offsets: np.ndarray, tol: float) -> list[np.ndarray]:
    """Unit directions of the polytope's edges: two faces sharing two vertices meet in an edge along n_i × n_j."""
    on_face = [set(np.flatnonzero(np.abs(vertices @ n - s) <= tol).tolist()) for n, s in zip(normals, offsets)]
    out: list[np.ndarray] = []
    for i in range(len(normals)):
        for j in range(i + 1, len(normals)):
            if len(on_face[i] & on_face[j]) >= 2:
                d = np.cross(normals[i], normals[j])
                nd = float(np.linalg.norm(d))
                if nd > 1e-9:
                    out.append(d / nd)
    return out


def _face_dimension(vertices: np.ndarray, box: Box, u: np.ndarray, tol: float) -> int:
    """Affine dimension of the face of ``P ⊕ box`` in direction ``u``: the face of P plus the face of the box."""
    proj = vertices @ u
    face = vertices[proj >= np.max(proj) - tol]
    spans = [face[1:] - face[0]] if len(face) > 1 else []
    extent = box.max_m - box.min_m
    free = (np.abs(u) <= 1e-9) & (extent > tol)
    if np.any(free):
        spans.append(_AXES[free] * extent[free, None])
    if not spans:
        return 0
    m = np.vstack(spans)
    return int(np.linalg.matrix_rank(m, tol=tol))


def minkowski_box(vertices: np.ndarray, normals: np.ndarray, offsets: np.ndarray, box: Box) -> GrownPolytope:
    """The exact Minkowski sum ``P ⊕ box`` of a convex polytope and an axis-aligned box.

    Parameters
    ----------
    vertices
        Vertices of ``P`` (m), shape (n, 3).
    normals
        Outward unit face normals of ``P``, shape (F, 3); every face of ``P`` once.
    offsets
        Face offsets of ``P`` (m), shape (F,): inside is ``normals @ p ≤ offsets``.
    box
        The box added to ``P`` (any corners; it need not contain the origin).

    Returns
    -------
    GrownPolytope
        Facets of the sum: ``P``'s faces (offset ``s_f + h_box(n_f)``), then the bevel planes
        (box faces and edge × axis planes) that are facets, each with offset ``h_P(u) + h_box(u)``.
    """
    verts = np.asarray(vertices, dtype=float)
    own_n = np.asarray(normals, dtype=float)
    own_s = np.asarray(offsets, dtype=float)
    tol = facet_tolerance(verts + box.center_m) + 1e-9 * float(np.max(np.abs(box.max_m - box.min_m)))
    candidates = [s * e for e in _AXES for s in (1.0, -1.0)]
    for d in _edge_directions(verts, own_n, own_s, facet_tolerance(verts)):
        for e in _AXES:
            c = np.cross(d, e)
            nc = float(np.linalg.norm(c))
            if nc > 1e-9:
                candidates.extend((c / nc, -c / nc))
    kept: list[np.ndarray] = [n for n in own_n]
    bevels: list[np.ndarray] = []
    for u in candidates:
        if any(float(u @ k) > 1.0 - 1e-9 for k in kept):
            continue
        if _face_dimension(verts, box, u, tol) >= 2:
            kept.append(u)
            bevels.append(u)
    out_n = np.vstack([own_n, *bevels]) if bevels else own_n.copy()
    out_s = np.concatenate([own_s + box.support(own_n),
                            (np.max(verts @ np.array(bevels).T, axis=0) + box.support(np.array(bevels)))
                            if bevels else np.zeros(0)])
    return GrownPolytope(out_n, out_s, len(own_n))


def configuration_obstacle(vertices: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
                           occupied: Box) -> GrownPolytope:
    """Reference points ``p`` at which the box ``p + occupied`` touches the polytope: ``P ⊕ (−occupied)``.

    Parameters
    ----------
    vertices, normals, offsets
        The obstacle polytope, as in :func:`minkowski_box`.
    occupied
        The space the checked body takes around its reference point (vehicle box, or the whole formation's
        box around the leader); need not be centred.
    """
    return minkowski_box(vertices, normals, offsets, occupied.reflected())


def facet_gaps(polytope: GrownPolytope, points: np.ndarray) -> np.ndarray:
    """Per point, ``max_f (n_f·p − s_f)`` (m): > 0 outside, the Euclidean distance wherever a facet is nearest.

    Points shape (k, 3) → (k,). It is a lower bound of the Euclidean distance to the polytope everywhere.
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    return np.max(p @ polytope.normals.T - polytope.offsets_m, axis=1)


POINT_TOLERANCE_M = 1e-9
"""A fixed point this close beyond the margin (m) still counts as inside: the point check is closed, so a point
exactly on the margin is refused, and round-off never lets a point through that the certificate would refuse."""


@dataclass(frozen=True)
class Intrusion:
    """A fixed point inside an obstacle grown by a box and a margin, and the shortest way out along a facet."""

    facet: int
    """Row of the nearest facet (the one the point is least far inside)."""
    move_m: float
    """How far (m, ≥ 0) the point must move along that facet's normal to reach the margin beyond it."""
    direction: np.ndarray
    """Outward unit normal of that facet, shape (3,): the direction of the move."""


def point_intrusion(normals: np.ndarray, limits_m: np.ndarray, point: np.ndarray) -> Intrusion | None:
    """Whether ``point`` lies within the margin of a grown obstacle, and if so its nearest way out.

    The rule of every fixed-point check (mission loader and planner alike): the point is clear when it is
    beyond at least one facet limit by more than :data:`POINT_TOLERANCE_M`.

    Parameters
    ----------
    normals
        Outward unit facet normals of the grown obstacle, shape (F, 3) (e.g. :attr:`GrownPolytope.normals`).
    limits_m
        Facet offsets plus the margin (m), shape (F,): clear of facet ``f`` means ``normals[f] @ p > limits_m[f]``.
    point
        The fixed point (m), shape (3,).

    Returns
    -------
    Intrusion or None
        ``None`` when the point is clear; otherwise the nearest facet and the move that reaches it.
    """
    short = limits_m - normals @ np.asarray(point, dtype=float)
    if not np.all(short >= -POINT_TOLERANCE_M):
        return None
    f = int(np.argmin(short))
    return Intrusion(f, float(max(short[f], 0.0)), normals[f].copy())
