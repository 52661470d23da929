"""Distributed finite-time observer of the leader reference (paper §V), pure math.

Every follower i runs one :class:`LeaderObserver`. Per position axis (x shown)
and derivative order k = 0..3

    x̂̇_k = x̂_{k+1} − k1 sig^{m/n}(e_k) − k2 sig^{n/m}(e_k)
    x̂̇_4 =         − k1 sig^{m/n}(e_4) − k2 sig^{n/m}(e_4) − ρ Δ̂ sign(e_4)
    e_k  = Σ_j a_ij (x̂_k^i − x̂_k^j) + a_i1 (x̂_k^i − x_k^leader)

with sig^α(s) = |s|^α sign(s); yaw uses the same chain with orders 0..2 and
the sign term on ψ̂̈. All a_ij are 0/1 from the mission's communication graph
(a neighbour that has not been heard recently gets a_ij = 0 for that step).

Gain choice
-----------
k1 = k2 = 20 (mission ``[observer]`` defaults). For the scalar error dynamics
ė = −d(k1 sig^α(e) + k2 sig^β(e)) (d ≥ 1 the in-degree) the settling time is
bounded independently of e(0) by 1/(k1(1−α)) + 1/(k2(β−1)) = 0.175 + 0.125 s
for α = 5/7, β = 7/5; the five orders converge in cascade (snap first), so the
position estimate settles within 5 × 0.3 = 1.5 s plus the hops of the graph,
inside the 2 s the acceptance asks for. The paper leaves k1, k2 to [12]; the
values above are the smallest round ones that keep the cascade bound under
1.5 s. Larger gains cost nothing in stability with the scheme below.

Adaptation law (the garbled term)
---------------------------------
The paper's Δ̂̇ = ρ|e_4| + (a term printed as "arccos|e_4|") inside the band
0 < |e_4| < ν, ρ|e_4| outside. As printed the term is dimensionally and
logically odd (arccos of a snap error, and arccos(·) > 0 would only make Δ̂
grow faster exactly when the error is already small). The intent of such a
band in adaptive sliding-mode laws (Plestan et al. 2010; the σ-modification of
Ioannou) is to stop the gain from drifting upwards for ever once the sliding
set is reached. We therefore use a leakage inside the band:

    Δ̂̇ = ρ|e_4| − σ_Δ (Δ̂ − Δ̂(0))   if |e_4| < ν,        ρ|e_4| otherwise,

with σ_Δ = ``leak_per_s`` (2 /s) and Δ̂ ≤ ``delta_max``. Inside the band Δ̂
relaxes to Δ̂(0) + ρ|e_4|/σ_Δ, outside it grows as in the paper. The band is
applied for |e_4| = 0 too: the implicit scheme below reaches e_4 = 0 exactly,
and a law that freezes there would keep a gain inflated by the transient.

Discretisation at the control rate
----------------------------------
Explicit Euler fails twice: the n/m > 1 power gives an effective gain
k2 β |e|^{β−1} that grows with the error, so dt · gain > 2 and the iteration
diverges for large initial errors; near zero the m/n < 1 power and the sign
term chatter at the step rate. We use a semi-implicit (backward) Euler step
on the *local* error, with the neighbours' samples extrapolated to the new
time t+h and held for the step (they are what the messages carry):

    z    = d x̃_k(t+h) − c_k,              c_k = Σ_j a_ij x_k^j(t+h)
    e⁺ + h d (k1 sig^α(e⁺) + k2 sig^β(e⁺) + ρΔ̂ ∂|e⁺|) ∋ z
    x̂_k⁺ = (e⁺ + c_k) / d

Here x̃(t+h) is the drift-only prediction: the linear chain x̂̇_k = x̂_{k+1}
is nilpotent and is integrated exactly (Taylor), and the neighbours' samples
are extrapolated to t+h with the same rule, so a team that agrees stays in
agreement to O(h⁶) instead of O(h²) (with plain Euler drift the case study
kept a 1e-5 m bias and the 10-follower line did not settle below 1e-3 m).
The order above the highest one carried (crackle, ψ⃛) is estimated by
differencing the last two samples — each neighbour's, and our own last
step — clipped to ρ·``delta_max`` and used only over horizons up to
``max_sample_age_s``; without it the one-step exchange delay accumulates
along multi-hop paths (line of 10: 0.057 m steady error instead of 1e-4 m).

The left-hand side is strictly increasing in e⁺, so the root is unique and
has the sign of z with |e⁺| ≤ |z|; the sign term makes it a set-valued
inclusion whose solution is e⁺ = 0 when |z| ≤ h d ρ Δ̂ (the chattering-free
implicit sliding mode of Acary & Brogliato). Consequently x̂_k⁺ lies between
the drift prediction x̃_k(t+h) and the neighbours' mean c_k/d: one step
never overshoots, whatever the error or the gains (unconditionally stable;
shown in ``tests/onboard/test_observer.py`` against explicit Euler). The
scalar root is found by safeguarded Newton (bracketing, ≤ 60 iterations,
usually < 8). ``scheme = "explicit"`` keeps plain Euler for comparison only.

What the controller gets
------------------------
:meth:`LeaderObserver.feedforward` returns the estimate with position orders
0..3 and ψ, ψ̇ as estimated, and the two orders the sign term integrates
into directly — snap x̂_4 and ψ̂̈ — passed through a critically damped
second-order low-pass (two exact first-order sections, ``feedforward_cutoff_hz``).
Snap and ψ̈ only enter the angular-acceleration feed-forward, where ~10 ms
of lag costs little and a step-rate square wave would go straight to the
motors. The follower flies ``feedforward() + δσ_i``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numba import njit

from ffcommon.observer_config import ObserverConfig
from ffcommon.reference import ReferenceSample

POSITION_ORDERS: int = 5
"""Position derivatives estimated: 0..4."""
YAW_ORDERS: int = 3
"""Yaw derivatives estimated: 0..2."""


def sig(x: np.ndarray | float, power: float) -> np.ndarray:
    """sig^α(x) = |x|^α sign(x), elementwise."""
    a = np.asarray(x, dtype=float)
    return np.sign(a) * np.abs(a) ** power


def extrapolate(sample: ReferenceSample, time_s: float, top_rate: np.ndarray | None = None) -> ReferenceSample:
    """Taylor-extrapolate a reference sample to ``time_s`` with the derivatives it carries.

    Parameters
    ----------
    sample
        Position orders 0..4 and yaw 0..2 at ``sample.time_s``.
    time_s
        Target time (s, same clock).
    top_rate
        Optional rate of the highest orders [crackle x, y, z, ψ⃛] (m/s⁵, rad/s³);
        ``None`` holds the highest order.

    Returns
    -------
    ReferenceSample
        Order k becomes Σ_{j ≥ k} value_j τ^{j−k}/(j−k)!, τ = time_s − sample.time_s.
    """
    tau = float(time_s) - sample.time_s
    if tau == 0.0:
        return sample
    p = np.ascontiguousarray(sample.position, dtype=float)
    y = np.ascontiguousarray(sample.yaw, dtype=float).reshape(-1)
    out_p = np.empty_like(p)
    out_y = np.empty_like(y)
    if top_rate is None:
        _extrapolate_into(p, y, _NO_TOP, False, tau, out_p, out_y)
    else:
        _extrapolate_into(p, y, np.ascontiguousarray(top_rate[:4], dtype=float), True, tau, out_p, out_y)
    return ReferenceSample(float(time_s), out_p, out_y)


_NO_TOP = np.zeros(4)
"""Placeholder top rate for the compiled extrapolation (read-only use)."""
_NO_TOP.flags.writeable = False


@njit(cache=True)
def _extrapolate_into(pos: np.ndarray, yaw: np.ndarray, top: np.ndarray, has_top: bool, tau: float,
                      out_pos: np.ndarray, out_yaw: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`_taylor` on the position chain (orders, 3) and the yaw chain, each optionally topped by
    ``top`` ([x, y, z] and ψ rates of the highest order), written into ``out_pos``/``out_yaw``.

    The same Horner recurrence as :func:`_taylor` on the stacked chains, so the numbers are identical,
    without building the stacked arrays (the observer and the health check call this per neighbour
    and per control period).
    """
    n_p, n_a = pos.shape
    extra = 1 if has_top else 0
    for k in range(n_p):
        for a in range(n_a):
            acc = 0.0
            for j in range(n_p - 1 + extra, k - 1, -1):
                c = top[a] if j == n_p else pos[j, a]
                acc = c + acc * tau / (j - k + 1)
            out_pos[k, a] = acc
    n_y = yaw.shape[0]
    for k in range(n_y):
        acc = 0.0
        for j in range(n_y - 1 + extra, k - 1, -1):
            c = top[3] if j == n_y else yaw[j]
            acc = c + acc * tau / (j - k + 1)
        out_yaw[k] = acc


@njit(cache=True)
def _position_offset_into(own: np.ndarray, pos: np.ndarray, tau: float,
                          out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``own[0] − extrapolate(sample, t + τ).position[0]`` (no top rate) into ``out`` (3,).

    ``own`` and ``pos`` are position chains (orders, 3); the same Horner recurrence as
    :func:`_extrapolate_into`, so the numbers are identical to extrapolating the whole sample. The
    health check calls this per live neighbour and per control period.
    """
    n_p = pos.shape[0]
    for a in range(3):
        if tau == 0.0:
            acc = pos[0, a]
        else:
            acc = 0.0
            for j in range(n_p - 1, -1, -1):
                acc = pos[j, a] + acc * tau / (j + 1)
        out[a] = own[0, a] - acc


@njit(cache=True)
def _taylor(chain: np.ndarray, tau: float) -> np.ndarray:  # pragma: no cover - compiled
    """Order k of the result is Σ_{j ≥ k} chain_j τ^{j−k}/(j−k)! (Horner), chain (orders, axes)."""
    n, m = chain.shape
    out = np.empty((n, m))
    for k in range(n):
        for a in range(m):
            acc = 0.0
            for j in range(n - 1, k - 1, -1):
                acc = chain[j, a] + acc * tau / (j - k + 1)
            out[k, a] = acc
    return out


@njit(cache=True)
def _implicit_error(z: float, hd: float, k1: float, k2: float, alpha: float, beta: float,
                    sign_gain: float) -> float:  # pragma: no cover - compiled
    """Root e of e + hd (k1 sig^α(e) + k2 sig^β(e) + sign_gain ∂|e|) ∋ z."""
    r = abs(z)
    if r <= hd * sign_gain:
        return 0.0
    r -= hd * sign_gain
    a = hd * k1
    b = hd * k2
    hi = r
    if a > 0.0:
        hi = min(hi, (r / a) ** (1.0 / alpha))
    if b > 0.0:
        hi = min(hi, (r / b) ** (1.0 / beta))
    lo = 0.0
    u = hi
    for _ in range(60):
        f = u + a * u ** alpha + b * u ** beta - r
        if f > 0.0:
            hi = u
        else:
            lo = u
        if abs(f) <= 1e-14 * r or hi - lo <= 1e-15 * hi:
            break
        fp = 1.0 + a * alpha * u ** (alpha - 1.0) + b * beta * u ** (beta - 1.0)
        un = u - f / fp
        if not (lo < un < hi):
            un = 0.5 * (lo + hi)
        u = un
    return u if z > 0.0 else -u


@njit(cache=True)
def _chain_step(xhat: np.ndarray, pred: np.ndarray, target: np.ndarray, d: float, h: float,
                k1: float, k2: float, alpha: float, beta: float, sign_gain: np.ndarray,
                implicit: bool, err: np.ndarray) -> None:  # pragma: no cover - compiled
    """One step of the observer chains in place.

    ``xhat``, ``pred`` and ``target`` are (orders, axes): the state at t, the
    drift-only prediction of the state at t+h (the chain integrated exactly),
    and c = Σ_j a_ij x^j(t+h) (a sum, not a mean). ``err`` receives the local
    errors after the step (implicit) or before it (explicit).
    """
    n_orders, n_axes = xhat.shape
    for a in range(n_axes):
        for k in range(n_orders):
            sg = sign_gain[a] if k == n_orders - 1 else 0.0
            if implicit:
                z = d * pred[k, a] - target[k, a]
                e = _implicit_error(z, h * d, k1, k2, alpha, beta, sg)
                xhat[k, a] = (e + target[k, a]) / d
            else:
                e = d * xhat[k, a] - target[k, a]
                s = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
                ae = abs(e)
                f = s * (k1 * ae ** alpha + k2 * ae ** beta + sg)
                xhat[k, a] = pred[k, a] - h * f
            err[k, a] = e


@njit(cache=True)
def _adapt_gains(delta: np.ndarray, e_top: np.ndarray, h: float, rho: float, nu: float, leak: float,
                 delta0: float, delta_max: float) -> None:  # pragma: no cover - compiled
    """The adaptation law of the module notes on Δ̂ in place, channel by channel.

    Outside the band Δ̂ grows by h ρ|e_4|; inside it the leaked (implicit) update. A non-finite
    error grows the gain as if by ``delta_max``. Clipped to [``delta0``, ``delta_max``].
    """
    for c in range(delta.shape[0]):
        e = e_top[c]
        growth = rho * abs(e)
        if not math.isfinite(growth):
            growth = delta_max
        if abs(e) < nu:
            new = (delta[c] + h * growth + h * leak * delta0) / (1.0 + h * leak)
        else:
            new = delta[c] + h * growth
        delta[c] = min(max(new, delta0), delta_max)


# Layout of the observer's workspace vector: its state, the parameters and the scratch of the compiled
# step, in one array so that the step takes few arguments and allocates nothing.
_W_POS = 0
"""x̂ position orders 0..4 × [x, y, z], row-major (15)."""
_W_YAW = 15
"""ψ̂ orders 0..2 (3)."""
_W_DELTA = 18
"""Δ̂ per channel [x, y, z, ψ] (4)."""
_W_ERR_POS = 22
"""Local errors of the last step, position (15)."""
_W_ERR_YAW = 37
"""Local errors of the last step, yaw (3)."""
_W_LP1 = 40
"""First low-pass section on [snap x, y, z, ψ̈] (4)."""
_W_LP2 = 44
"""Second low-pass section (4)."""
_W_OWN_RATE = 48
"""Rate of our own highest orders from the last step (4)."""
_W_HAS_OWN_RATE = 52
"""1.0 when the own rate is valid (``None`` in the numpy formulation otherwise)."""
_W_PARAMS = 53
"""Parameters, in the order of :data:`_PARAMS` (12)."""
_PARAMS = ("k1", "k2", "alpha", "beta", "rho", "nu", "leak", "delta0", "delta_max", "max_age", "implicit",
           "limit")
_W_TARGET = 65
"""Scratch: c = Σ_j a_ij x^j(t+h), position (15) then yaw (3)."""
_W_EXT = 83
"""Scratch: one neighbour's sample extrapolated, position (15) then yaw (3)."""
_W_PRED = 101
"""Scratch: the drift-only prediction of our state, position (15) then yaw (3)."""
_W_TOP = 119
"""Scratch: highest orders (4)."""
_W_TOP_BEFORE = 123
"""Scratch: our highest orders before the step (4)."""
_W_SIGN_GAIN = 127
"""Scratch: ρ Δ̂ (4)."""
_W_SIZE = 131

# Columns of the per-neighbour table (one row per neighbour in ``weights``).
_N_ORDER = 0
"""Row i: the row of the i-th neighbour used this step (the caller's order)."""
_N_TIME = 1
"""Time of this step's sample (s)."""
_N_POS = 2
"""This step's sample, position orders × axes (15)."""
_N_YAW = 17
"""This step's sample, yaw (3)."""
_N_HAS_LAST = 20
"""1.0 once a sample of this neighbour was seen."""
_N_LAST_TIME = 21
"""Time of the last sample seen (s)."""
_N_HAS_RATE = 22
"""1.0 when the rate below is valid."""
_N_LAST_TOP = 23
"""Highest orders [snap x, y, z, ψ̈] of the last sample (4)."""
_N_RATE = 27
"""Their rate by differencing (4)."""
_N_WEIGHT = 31
"""a_ij."""
_N_SIZE = 32


@njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:  # pragma: no cover - compiled
    """``np.clip`` on one number, signed zeros and NaN included (a value equal to a bound is kept)."""
    if x != x or lo != lo or hi != hi:
        return x + lo + hi
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(cache=True)
def _observer_step(time_s: float, h: float, g: float, n_used: int, nb: np.ndarray, ws: np.ndarray,
                   out_pos: np.ndarray, out_yaw: np.ndarray, ff_pos: np.ndarray,
                   ff_yaw: np.ndarray) -> None:  # pragma: no cover - compiled
    """One :meth:`LeaderObserver.step` (h > 0) on the workspace ``ws``, in place.

    The neighbours used are the rows ``nb[:n_used, _N_ORDER]`` of the per-neighbour table ``nb``, in
    the caller's order. The arithmetic is that of the per-neighbour numpy formulation, operation by
    operation in the same order, so the results are bit-identical to it. The new estimate is written
    to ``out_pos``/``out_yaw``, the feed-forward (snap and ψ̈ low-passed) to ``ff_pos``/``ff_yaw``.
    """
    params = ws[_W_PARAMS:_W_PARAMS + 12]
    k1, k2, alpha, beta, rho = params[0], params[1], params[2], params[3], params[4]
    max_age = params[9]
    implicit = params[10] != 0.0
    limit = params[11]
    pos = ws[_W_POS:_W_POS + 15].reshape((POSITION_ORDERS, 3))
    yaw = ws[_W_YAW:_W_YAW + 3]
    delta = ws[_W_DELTA:_W_DELTA + 4]
    err_pos = ws[_W_ERR_POS:_W_ERR_POS + 15].reshape((POSITION_ORDERS, 3))
    err_yaw = ws[_W_ERR_YAW:_W_ERR_YAW + 3].reshape((YAW_ORDERS, 1))
    lp1 = ws[_W_LP1:_W_LP1 + 4]
    lp2 = ws[_W_LP2:_W_LP2 + 4]
    own_rate = ws[_W_OWN_RATE:_W_OWN_RATE + 4]
    target_p = ws[_W_TARGET:_W_TARGET + 15].reshape((POSITION_ORDERS, 3))
    target_y = ws[_W_TARGET + 15:_W_TARGET + 18].reshape((YAW_ORDERS, 1))
    ext_p = ws[_W_EXT:_W_EXT + 15].reshape((POSITION_ORDERS, 3))
    ext_y = ws[_W_EXT + 15:_W_EXT + 18]
    pred_p = ws[_W_PRED:_W_PRED + 15].reshape((POSITION_ORDERS, 3))
    pred_y = ws[_W_PRED + 15:_W_PRED + 18]
    top = ws[_W_TOP:_W_TOP + 4]
    top_before = ws[_W_TOP_BEFORE:_W_TOP_BEFORE + 4]
    sign_gain = ws[_W_SIGN_GAIN:_W_SIGN_GAIN + 4]
    target_p[:, :] = 0.0
    target_y[:, :] = 0.0
    d = 0.0
    for i in range(n_used):
        row = nb[int(nb[i, _N_ORDER])]
        t_s = row[_N_TIME]
        p = row[_N_POS:_N_POS + 15].reshape((POSITION_ORDERS, 3))
        y = row[_N_YAW:_N_YAW + 3]
        for a in range(3):
            top[a] = p[POSITION_ORDERS - 1, a]
        top[3] = y[YAW_ORDERS - 1]
        # rate of the neighbour's highest orders by differencing its last two samples
        has_rate = False
        if row[_N_HAS_LAST] == 0.0 or t_s < row[_N_LAST_TIME]:
            row[_N_HAS_LAST] = 1.0
            row[_N_LAST_TIME] = t_s
            row[_N_HAS_RATE] = 0.0
            row[_N_LAST_TOP:_N_LAST_TOP + 4] = top
        elif t_s == row[_N_LAST_TIME]:
            has_rate = row[_N_HAS_RATE] != 0.0
        else:
            dt = t_s - row[_N_LAST_TIME]
            if dt <= max_age:
                has_rate = True
                for c in range(4):
                    row[_N_RATE + c] = _clip((top[c] - row[_N_LAST_TOP + c]) / dt, -limit, limit)
            row[_N_LAST_TIME] = t_s
            row[_N_HAS_RATE] = 1.0 if has_rate else 0.0
            row[_N_LAST_TOP:_N_LAST_TOP + 4] = top
        w = row[_N_WEIGHT]
        tau = time_s - t_s
        if tau == 0.0:
            src_p, src_y = p, y
        else:
            _extrapolate_into(p, y, row[_N_RATE:_N_RATE + 4], has_rate, tau, ext_p, ext_y)
            src_p, src_y = ext_p, ext_y
        for k in range(POSITION_ORDERS):
            for a in range(3):
                target_p[k, a] += w * src_p[k, a]
        for k in range(YAW_ORDERS):
            target_y[k, 0] += w * src_y[k]
        d += w
    for a in range(3):
        top_before[a] = pos[POSITION_ORDERS - 1, a]
    top_before[3] = yaw[YAW_ORDERS - 1]
    # the linear (nilpotent) chain integrated exactly, with the neighbours' Taylor rule
    has_own = ws[_W_HAS_OWN_RATE] != 0.0 and h <= max_age
    _extrapolate_into(pos, yaw, own_rate, has_own, h, pred_p, pred_y)
    if n_used == 0:
        # no information: dead-reckon along the estimated chain, adaptation frozen
        pos[:, :] = pred_p
        yaw[:] = pred_y
        err_pos[:, :] = 0.0
        err_yaw[:, :] = 0.0
    else:
        for c in range(4):
            sign_gain[c] = rho * delta[c]
        _chain_step(pos, pred_p, target_p, d, h, k1, k2, alpha, beta, sign_gain[0:3], implicit, err_pos)
        _chain_step(yaw.reshape((YAW_ORDERS, 1)), pred_y.reshape((YAW_ORDERS, 1)), target_y, d, h, k1, k2,
                    alpha, beta, sign_gain[3:4], implicit, err_yaw)
        for a in range(3):
            top[a] = err_pos[POSITION_ORDERS - 1, a]
        top[3] = err_yaw[YAW_ORDERS - 1, 0]
        _adapt_gains(delta, top, h, rho, params[5], params[6], params[7], params[8])
    for a in range(3):
        top[a] = pos[POSITION_ORDERS - 1, a]
    top[3] = yaw[YAW_ORDERS - 1]
    if n_used > 0 and h <= max_age:
        for c in range(4):
            own_rate[c] = _clip((top[c] - top_before[c]) / h, -limit, limit)
        ws[_W_HAS_OWN_RATE] = 1.0
    else:
        ws[_W_HAS_OWN_RATE] = 0.0
    for c in range(4):
        lp1[c] += g * (top[c] - lp1[c])
    for c in range(4):
        lp2[c] += g * (lp1[c] - lp2[c])
    out_pos[:, :] = pos
    out_yaw[:] = yaw
    ff_pos[:, :] = pos
    ff_yaw[:] = yaw
    for a in range(3):
        ff_pos[POSITION_ORDERS - 1, a] = lp2[a]
    ff_yaw[YAW_ORDERS - 1] = lp2[3]


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels now, not inside the first control step."""
    xhat = np.zeros((2, 1))
    _chain_step(xhat, xhat.copy(), xhat.copy(), 1.0, 0.004, 1.0, 1.0, 5 / 7, 7 / 5, np.zeros(1), True, xhat.copy())
    _chain_step(xhat, xhat.copy(), xhat.copy(), 1.0, 0.004, 1.0, 1.0, 5 / 7, 7 / 5, np.zeros(1), False, xhat.copy())
    _taylor(xhat, 0.004)
    _adapt_gains(np.ones(4), np.zeros(4), 0.004, 1.0, 1.0, 1.0, 1.0, 2.0)
    p, y = np.zeros((5, 3)), np.zeros(3)
    _extrapolate_into(p, y, _NO_TOP, False, 0.004, p.copy(), y.copy())
    _extrapolate_into(p, y, np.zeros(4), True, 0.004, p.copy(), y.copy())
    _position_offset_into(p, p, 0.004, y.copy())
    nb = np.zeros((1, _N_SIZE))
    nb[:, _N_WEIGHT] = 1.0
    _observer_step(0.004, 0.004, 0.1, 1, nb, np.zeros(_W_SIZE), p.copy(), y.copy(), p.copy(), y.copy())


class LeaderObserver:
    """The observer of one follower.

    Parameters
    ----------
    config
        Gains and discretisation (``mission.observer``).
    initial
        Initial estimate x̂(0) (any value; e.g. zeros, or the formation point at rest).
    weights
        a_ij for every agent j this follower hears (leader included), normally 1; fixed for the
        observer's life.
    """

    def __init__(self, config: ObserverConfig, initial: ReferenceSample,
                 weights: Mapping[int, float]) -> None:
        if not weights:
            raise ValueError("a follower's observer needs at least one neighbour weight")
        for j, w in weights.items():
            if not (math.isfinite(w) and w > 0.0):
                raise ValueError(f"weight a_ij of neighbour {j} must be finite and > 0, got {w}")
        self.config = config
        self.weights = dict(weights)
        self.time_s = float(initial.time_s)
        # the per-period state lives in two preallocated arrays the compiled step updates in place;
        # the named attributes are views into them
        ws = np.zeros(_W_SIZE)
        self._ws = ws
        self._pos = ws[_W_POS:_W_POS + 15].reshape(POSITION_ORDERS, 3)
        self._yaw = ws[_W_YAW:_W_YAW + 3]
        self._delta = ws[_W_DELTA:_W_DELTA + 4]
        self._err_pos = ws[_W_ERR_POS:_W_ERR_POS + 15].reshape(POSITION_ORDERS, 3)
        self._err_yaw = ws[_W_ERR_YAW:_W_ERR_YAW + 3]
        self._lp2 = ws[_W_LP2:_W_LP2 + 4]
        self._pos[:] = np.array(initial.position, dtype=float).reshape(POSITION_ORDERS, 3)
        self._yaw[:] = np.array(initial.yaw, dtype=float).reshape(YAW_ORDERS)
        self._delta[:] = config.delta0
        # feed-forward low-pass: two first-order sections on [snap x, y, z, ψ̈]
        ws[_W_LP1:_W_LP1 + 3] = self._pos[-1]
        ws[_W_LP1 + 3] = self._yaw[-1]
        self._lp2[:] = ws[_W_LP1:_W_LP1 + 4]
        params = {"k1": config.k1, "k2": config.k2, "alpha": config.m / config.n, "beta": config.n / config.m,
                  "rho": config.rho, "nu": config.nu, "leak": config.leak_per_s, "delta0": config.delta0,
                  "delta_max": config.delta_max, "max_age": config.max_sample_age_s,
                  "implicit": 1.0 if config.scheme == "implicit" else 0.0, "limit": config.rho * config.delta_max}
        ws[_W_PARAMS:_W_PARAMS + len(_PARAMS)] = [params[name] for name in _PARAMS]
        self._max_age = float(config.max_sample_age_s)
        self._row = {j: s for s, j in enumerate(self.weights)}
        nb = np.zeros((len(self._row), _N_SIZE))
        nb[:, _N_WEIGHT] = list(self.weights.values())
        self._nb = nb
        self._nb_order = nb[:, _N_ORDER]
        self._nb_time = nb[:, _N_TIME]
        self._nb_pos = nb[:, _N_POS:_N_POS + 15].reshape(-1, POSITION_ORDERS, 3)
        self._nb_yaw = nb[:, _N_YAW:_N_YAW + 3]
        self._gain_h = math.nan
        self._gain = 0.0
        self._ff: tuple[np.ndarray, np.ndarray] | None = None
        self.neighbours_used: int = 0
        """Neighbours that contributed to the last step."""

    # -- outputs -----------------------------------------------------------
    @property
    def estimate(self) -> ReferenceSample:
        """The raw estimate x̂ of the leader reference at :attr:`time_s`."""
        return ReferenceSample(self.time_s, self._pos.copy(), self._yaw.copy())

    def feedforward(self) -> ReferenceSample:
        """What the follower's controller gets: the estimate with snap and ψ̈ low-passed."""
        ff = self._ff
        if ff is not None:
            # the step computed it into arrays nobody else holds: hand them over once
            self._ff = None
            return ReferenceSample(self.time_s, ff[0], ff[1])
        p = self._pos.copy()
        y = self._yaw.copy()
        p[-1] = self._lp2[:3]
        y[-1] = self._lp2[3]
        return ReferenceSample(self.time_s, p, y)

    @property
    def adaptive_gain(self) -> np.ndarray:
        """Δ̂ per channel [x, y, z, ψ] (copy)."""
        return self._delta.copy()

    @property
    def local_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Local consensus errors e_k of the last step: position (5, 3) and yaw (3,)."""
        return self._err_pos.copy(), self._err_yaw.copy()

    # -- step --------------------------------------------------------------
    def step(self, time_s: float, neighbours: Mapping[int, ReferenceSample]) -> ReferenceSample:
        """Advance the estimate to ``time_s``.

        Parameters
        ----------
        time_s
            New time (s); a non-increasing time leaves the state unchanged.
        neighbours
            Latest sample from each heard agent (leader: its reference; follower:
            its estimate), any timestamps: each is extrapolated to ``time_s``.
            Ids not in :attr:`weights` and samples more than
            ``config.max_sample_age_s`` away from ``time_s`` are ignored.

        Returns
        -------
        ReferenceSample
            The new raw estimate.
        """
        t = float(time_s)
        h = t - self.time_s
        if not h > 0.0:
            return self.estimate
        rows = self._row
        max_age = self._max_age
        nb_order, nb_time, nb_pos, nb_yaw = self._nb_order, self._nb_time, self._nb_pos, self._nb_yaw
        used = 0
        for j, sample in neighbours.items():
            s = rows.get(j)
            if s is None or abs(time_s - sample.time_s) > max_age:
                continue
            nb_time[s] = sample.time_s
            nb_pos[s] = sample.position
            nb_yaw[s] = sample.yaw
            nb_order[used] = s
            used += 1
        self.neighbours_used = used
        if h != self._gain_h:
            self._gain_h = h
            self._gain = 1.0 - math.exp(-h * 2.0 * math.pi * self.config.feedforward_cutoff_hz)
        out_p = np.empty((POSITION_ORDERS, 3))
        out_y = np.empty(YAW_ORDERS)
        ff_p = np.empty((POSITION_ORDERS, 3))
        ff_y = np.empty(YAW_ORDERS)
        _observer_step(t, h, self._gain, used, self._nb, self._ws, out_p, out_y, ff_p, ff_y)
        self.time_s = t
        self._ff = (ff_p, ff_y)
        return ReferenceSample(t, out_p, out_y)
