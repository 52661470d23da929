"""Bernstein-basis algebra on the unit interval (pure math, no I/O).

A degree-``n`` polynomial on ``s ∈ [0, 1]`` is ``Σ_i c_i B_i^n(s)`` with
``B_i^n(s) = C(n, i) s^i (1 − s)^(n − i)``. Two facts carry the planner:

* the curve lies in the convex hull of its coefficients (control points), so
  linear constraints on the control points hold in continuous time;
* the control points of a sub-interval are a linear map of the original ones
  (de Casteljau), and they converge to the curve as the sub-interval shrinks,
  which makes hull bounds as tight as wanted.
"""

from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np


@lru_cache(maxsize=64)
def _derivative_matrix(order: int, derivative: int) -> np.ndarray:
    d = np.eye(order + 1)
    for k in range(derivative):
        m = order - k
        step = np.zeros((m, m + 1))
        idx = np.arange(m)
        step[idx, idx] = -m
        step[idx, idx + 1] = m
        d = step @ d
    d.setflags(write=False)
    return d


def derivative_matrix(order: int, derivative: int) -> np.ndarray:
    """Matrix ``D`` with ``D @ c`` = Bernstein coefficients (degree ``order − derivative``) of ``d^k p / ds^k``.

    Parameters
    ----------
    order
        Degree ``n`` of ``p``.
    derivative
        ``k ≥ 0``.

    Returns
    -------
    numpy.ndarray
        Shape ``(order − derivative + 1, order + 1)``, read-only.
    """
    return _derivative_matrix(order, derivative)


@lru_cache(maxsize=64)
def _gram(order: int) -> np.ndarray:
    m = order
    g = np.empty((m + 1, m + 1))
    for i in range(m + 1):
        for j in range(m + 1):
            g[i, j] = comb(m, i) * comb(m, j) / ((2 * m + 1) * comb(2 * m, i + j))
    g.setflags(write=False)
    return g


def gram_matrix(order: int) -> np.ndarray:
    """``G[i, j] = ∫_0^1 B_i^n B_j^n ds`` for degree ``n = order`` (symmetric positive definite)."""
    return _gram(order)


def endpoint_rows(order: int, derivative: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``r0, r1`` with ``r0 @ c = p^(k)(0)`` and ``r1 @ c = p^(k)(1)`` (derivatives in ``s``)."""
    d = derivative_matrix(order, derivative)
    return d[0].copy(), d[-1].copy()


def _de_casteljau_split(c: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Split coefficients ``c`` (shape ``(n + 1, ...)``) at ``t``: (left on [0, t], right on [t, 1])."""
    work = np.array(c, dtype=float, copy=True)
    n = work.shape[0] - 1
    left = [work[0].copy()]
    right = [work[n].copy()]
    for r in range(1, n + 1):
        work = (1.0 - t) * work[:-1] + t * work[1:]
        left.append(work[0].copy())
        right.append(work[-1].copy())
    return np.stack(left), np.stack(right[::-1])


@lru_cache(maxsize=256)
def _subdivision(order: int, a: float, b: float) -> np.ndarray:
    eye = np.eye(order + 1)
    if b < 1.0:
        eye, _ = _de_casteljau_split(eye, b)
    if a > 0.0:
        _, eye = _de_casteljau_split(eye, a / b)
    eye.setflags(write=False)
    return eye


def subdivision_matrix(order: int, a: float, b: float) -> np.ndarray:
    """Matrix ``S`` with ``S @ c`` = control points of the same polynomial on ``s ∈ [a, b]`` re-parametrised to [0, 1].

    Parameters
    ----------
    order
        Degree.
    a, b
        ``0 ≤ a < b ≤ 1``.
    """
    if not 0.0 <= a < b <= 1.0:
        raise ValueError(f"need 0 <= a < b <= 1, got a={a}, b={b}")
    return _subdivision(order, float(a), float(b))


def uniform_pieces(order: int, pieces: int) -> np.ndarray:
    """Stacked subdivision matrices of ``pieces`` equal sub-intervals: shape ``(pieces, order + 1, order + 1)``."""
    return np.stack([subdivision_matrix(order, j / pieces, (j + 1) / pieces) for j in range(pieces)])


def product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bernstein coefficients of the product of two polynomials (last axis = coefficients, broadcast on the rest)."""
    m = a.shape[-1] - 1
    n = b.shape[-1] - 1
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    out = np.zeros(shape + (m + n + 1,))
    for i in range(m + 1):
        for j in range(n + 1):
            out[..., i + j] += comb(m, i) * comb(n, j) * a[..., i] * b[..., j]
    for k in range(m + n + 1):
        out[..., k] /= comb(m + n, k)
    return out


def elevate(c: np.ndarray, order: int) -> np.ndarray:
    """Degree-elevate coefficients (last axis) to ``order``."""
    n = c.shape[-1] - 1
    out = np.asarray(c, dtype=float)
    while n < order:
        new = np.zeros(out.shape[:-1] + (n + 2,))
        new[..., 0] = out[..., 0]
        new[..., -1] = out[..., -1]
        for i in range(1, n + 1):
            new[..., i] = (i / (n + 1)) * out[..., i - 1] + (1.0 - i / (n + 1)) * out[..., i]
        out = new
        n += 1
    return out


def evaluate(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Evaluate coefficients ``c`` (last axis) at points ``s`` by de Casteljau; result shape ``c.shape[:-1] + s.shape``."""
    s = np.asarray(s, dtype=float)
    c = np.asarray(c, dtype=float)
    work = np.moveaxis(np.broadcast_to(c[..., :, None], c.shape + (s.size,)), -2, 0).copy()
    flat = s.reshape(-1)
    while work.shape[0] > 1:
        work = (1.0 - flat) * work[:-1] + flat * work[1:]
    return work[0].reshape(c.shape[:-1] + s.shape)
