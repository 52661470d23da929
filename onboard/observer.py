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


# Layout of the observer's state vector (one array, so the compiled step takes few arguments).
_S_POS = 0
"""x̂ position orders 0..4 × [x, y, z], row-major (15)."""
_S_YAW = 15
"""ψ̂ orders 0..2 (3)."""
_S_DELTA = 18
"""Δ̂ per channel [x, y, z, ψ] (4)."""
_S_ERR_POS = 22
"""Local errors of the last step, position (15)."""
_S_ERR_YAW = 37
"""Local errors of the last step, yaw (3)."""
_S_LP1 = 40
"""First low-pass section on [snap x, y, z, ψ̈] (4)."""
_S_LP2 = 44
"""Second low-pass section (4)."""
_S_OWN_RATE = 48
"""Rate of our own highest orders from the last step (4)."""
_S_HAS_OWN_RATE = 52
"""1.0 when the own rate is valid (the original ``None`` otherwise)."""
_S_SIZE = 53

# Columns of the per-neighbour bookkeeping (one row per neighbour in ``weights``).
_N_HAS_LAST = 0
"""1.0 once a sample of this neighbour was seen."""
_N_LAST_TIME = 1
"""Time of the last sample seen (s)."""
_N_HAS_RATE = 2
"""1.0 when the rate below is valid."""
_N_LAST_TOP = 3
"""Highest orders [snap x, y, z, ψ̈] of the last sample (4)."""
_N_RATE = 7
"""Their rate by differencing (4)."""
_N_WEIGHT = 11
"""a_ij."""
_N_SIZE = 12

# Entries of the parameter vector of the compiled step.
_P_K1, _P_K2, _P_ALPHA, _P_BETA, _P_RHO, _P_NU, _P_LEAK, _P_DELTA0, _P_DELTA_MAX, _P_MAX_AGE, _P_IMPLICIT, \
    _P_LIMIT = range(12)
_P_SIZE = 12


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
def _observer_step(time_s: float, h: float, g: float, n_used: int, order: np.ndarray, nb_time: np.ndarray,
                   nb_pos: np.ndarray, nb_yaw: np.ndarray, nbs: np.ndarray, state: np.ndarray,
                   params: np.ndarray, out_pos: np.ndarray, out_yaw: np.ndarray, ff_pos: np.ndarray,
                   ff_yaw: np.ndarray) -> None:  # pragma: no cover - compiled
    """One :meth:`LeaderObserver.step` (h > 0) on the state vector, in place.

    The neighbours used are the rows ``order[:n_used]`` of ``nb_time`` (s), ``nb_pos`` (·, 5, 3) and
    ``nb_yaw`` (·, 3), in the caller's order; ``nbs`` holds their rate bookkeeping and weights. The
    arithmetic is that of the per-neighbour numpy formulation, operation by operation in the same order,
    so the results are bit-identical to it. The new estimate is written to ``out_pos``/``out_yaw``, the
    feed-forward (snap and ψ̈ low-passed) to ``ff_pos``/``ff_yaw``.
    """
    k1 = params[_P_K1]
    k2 = params[_P_K2]
    alpha = params[_P_ALPHA]
    beta = params[_P_BETA]
    rho = params[_P_RHO]
    max_age = params[_P_MAX_AGE]
    limit = params[_P_LIMIT]
    implicit = params[_P_IMPLICIT] != 0.0
    pos = state[_S_POS:_S_POS + 15].reshape((POSITION_ORDERS, 3))
    yaw = state[_S_YAW:_S_YAW + 3]
    delta = state[_S_DELTA:_S_DELTA + 4]
    err_pos = state[_S_ERR_POS:_S_ERR_POS + 15].reshape((POSITION_ORDERS, 3))
    err_yaw = state[_S_ERR_YAW:_S_ERR_YAW + 3].reshape((YAW_ORDERS, 1))
    lp1 = state[_S_LP1:_S_LP1 + 4]
    lp2 = state[_S_LP2:_S_LP2 + 4]
    own_rate = state[_S_OWN_RATE:_S_OWN_RATE + 4]
    target_p = np.zeros((POSITION_ORDERS, 3))
    target_y = np.zeros((YAW_ORDERS, 1))
    ext_p = np.empty((POSITION_ORDERS, 3))
    ext_y = np.empty(YAW_ORDERS)
    no_top = np.zeros(4)
    top = np.empty(4)
    d = 0.0
    for i in range(n_used):
        s = order[i]
        t_s = nb_time[s]
        p = nb_pos[s]
        y = nb_yaw[s]
        book = nbs[s]
        for a in range(3):
            top[a] = p[POSITION_ORDERS - 1, a]
        top[3] = y[YAW_ORDERS - 1]
        # rate of the neighbour's highest orders by differencing its last two samples
        has_rate = False
        if book[_N_HAS_LAST] == 0.0 or t_s < book[_N_LAST_TIME]:
            book[_N_HAS_LAST] = 1.0
            book[_N_LAST_TIME] = t_s
            book[_N_HAS_RATE] = 0.0
            for c in range(4):
                book[_N_LAST_TOP + c] = top[c]
        elif t_s == book[_N_LAST_TIME]:
            has_rate = book[_N_HAS_RATE] != 0.0
        else:
            dt = t_s - book[_N_LAST_TIME]
            if dt <= max_age:
                has_rate = True
                for c in range(4):
                    book[_N_RATE + c] = _clip((top[c] - book[_N_LAST_TOP + c]) / dt, -limit, limit)
            book[_N_LAST_TIME] = t_s
            book[_N_HAS_RATE] = 1.0 if has_rate else 0.0
            for c in range(4):
                book[_N_LAST_TOP + c] = top[c]
        w = book[_N_WEIGHT]
        tau = time_s - t_s
        if tau == 0.0:
            for k in range(POSITION_ORDERS):
                for a in range(3):
                    target_p[k, a] += w * p[k, a]
            for k in range(YAW_ORDERS):
                target_y[k, 0] += w * y[k]
        else:
            rate = book[_N_RATE:_N_RATE + 4] if has_rate else no_top
            _extrapolate_into(p, y, rate, has_rate, tau, ext_p, ext_y)
            for k in range(POSITION_ORDERS):
                for a in range(3):
                    target_p[k, a] += w * ext_p[k, a]
            for k in range(YAW_ORDERS):
                target_y[k, 0] += w * ext_y[k]
        d += w
    top_before = np.empty(4)
    for a in range(3):
        top_before[a] = pos[POSITION_ORDERS - 1, a]
    top_before[3] = yaw[YAW_ORDERS - 1]
    # the linear (nilpotent) chain integrated exactly, with the neighbours' Taylor rule
    has_own = state[_S_HAS_OWN_RATE] != 0.0 and h <= max_age
    pred_p = np.empty((POSITION_ORDERS, 3))
    pred_y = np.empty((YAW_ORDERS, 1))
    _extrapolate_into(pos, yaw, own_rate if has_own else no_top, has_own, h, pred_p, pred_y[:, 0])
    if n_used == 0:
        # no information: dead-reckon along the estimated chain, adaptation frozen
        pos[:, :] = pred_p
        yaw[:] = pred_y[:, 0]
        err_pos[:, :] = 0.0
        err_yaw[:, :] = 0.0
    else:
        sg_p = np.empty(3)
        for a in range(3):
            sg_p[a] = rho * delta[a]
        sg_y = np.empty(1)
        sg_y[0] = rho * delta[3]
        _chain_step(pos, pred_p, target_p, d, h, k1, k2, alpha, beta, sg_p, implicit, err_pos)
        _chain_step(yaw.reshape((YAW_ORDERS, 1)), pred_y, target_y, d, h, k1, k2, alpha, beta, sg_y, implicit,
                    err_yaw)
        e_top = np.empty(4)
        for a in range(3):
            e_top[a] = err_pos[POSITION_ORDERS - 1, a]
        e_top[3] = err_yaw[YAW_ORDERS - 1, 0]
        _adapt_gains(delta, e_top, h, rho, params[_P_NU], params[_P_LEAK], params[_P_DELTA0],
                     params[_P_DELTA_MAX])
    for a in range(3):
        top[a] = pos[POSITION_ORDERS - 1, a]
    top[3] = yaw[YAW_ORDERS - 1]
    if n_used > 0 and h <= max_age:
        for c in range(4):
            own_rate[c] = _clip((top[c] - top_before[c]) / h, -limit, limit)
        state[_S_HAS_OWN_RATE] = 1.0
    else:
        state[_S_HAS_OWN_RATE] = 0.0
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
    _observer_step(0.004, 0.004, 0.1, 1, np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros((1, 5, 3)),
                   np.zeros((1, 3)), np.ones((1, _N_SIZE)), np.zeros(_S_SIZE), np.ones(_P_SIZE),
                   p.copy(), y.copy(), p.copy(), y.copy())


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
        self._implicit = config.scheme == "implicit"
        self.time_s = float(initial.time_s)
        # all per-period state lives in a few preallocated arrays the compiled step updates in place;
        # the named attributes are views into them
        self._state = np.zeros(_S_SIZE)
        self._pos = self._state[_S_POS:_S_POS + 15].reshape(POSITION_ORDERS, 3)
        self._yaw = self._state[_S_YAW:_S_YAW + 3]
        self._delta = self._state[_S_DELTA:_S_DELTA + 4]
        self._err_pos = self._state[_S_ERR_POS:_S_ERR_POS + 15].reshape(POSITION_ORDERS, 3)
        self._err_yaw = self._state[_S_ERR_YAW:_S_ERR_YAW + 3]
        self._pos[:] = np.array(initial.position, dtype=float).reshape(POSITION_ORDERS, 3)
        self._yaw[:] = np.array(initial.yaw, dtype=float).reshape(YAW_ORDERS)
        self._delta[:] = config.delta0
        # feed-forward low-pass: two first-order sections on [snap x, y, z, ψ̈]
        self._state[_S_LP1:_S_LP1 + 3] = self._pos[-1]
        self._state[_S_LP1 + 3] = self._yaw[-1]
        self._state[_S_LP2:_S_LP2 + 4] = self._state[_S_LP1:_S_LP1 + 4]
        self._params = np.zeros(_P_SIZE)
        self._params[[_P_K1, _P_K2, _P_ALPHA, _P_BETA, _P_RHO, _P_NU, _P_LEAK, _P_DELTA0, _P_DELTA_MAX,
                      _P_MAX_AGE, _P_IMPLICIT, _P_LIMIT]] = (
            config.k1, config.k2, config.m / config.n, config.n / config.m, config.rho, config.nu,
            config.leak_per_s, config.delta0, config.delta_max, config.max_sample_age_s,
            1.0 if self._implicit else 0.0, config.rho * config.delta_max)
        self._max_age = float(config.max_sample_age_s)
        self._slot = {j: s for s, j in enumerate(self.weights)}
        n = len(self._slot)
        self._nbs = np.zeros((n, _N_SIZE))
        self._nbs[:, _N_WEIGHT] = list(self.weights.values())
        self._nb_time = np.zeros(n)
        self._nb_pos = np.zeros((n, POSITION_ORDERS, 3))
        self._nb_yaw = np.zeros((n, YAW_ORDERS))
        self._order = np.zeros(n, dtype=np.int64)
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
        p[-1] = self._state[_S_LP2:_S_LP2 + 3]
        y[-1] = self._state[_S_LP2 + 3]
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
        slots = self._slot
        max_age = self._max_age
        nb_time, nb_pos, nb_yaw, order = self._nb_time, self._nb_pos, self._nb_yaw, self._order
        used = 0
        for j, sample in neighbours.items():
            s = slots.get(j)
            if s is None or abs(time_s - sample.time_s) > max_age:
                continue
            nb_time[s] = sample.time_s
            nb_pos[s] = sample.position
            nb_yaw[s] = sample.yaw
            order[used] = s
            used += 1
        self.neighbours_used = used
        if h != self._gain_h:
            self._gain_h = h
            self._gain = 1.0 - math.exp(-h * 2.0 * math.pi * self.config.feedforward_cutoff_hz)
        out_p = np.empty((POSITION_ORDERS, 3))
        out_y = np.empty(YAW_ORDERS)
        ff_p = np.empty((POSITION_ORDERS, 3))
        ff_y = np.empty(YAW_ORDERS)
        _observer_step(t, h, self._gain, used, order, nb_time, nb_pos, nb_yaw, self._nbs, self._state,
                       self._params, out_p, out_y, ff_p, ff_y)
        self.time_s = t
        self._ff = (ff_p, ff_y)
        return ReferenceSample(t, out_p, out_y)
