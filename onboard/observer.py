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


class LeaderObserver:
    """The observer of one follower.

    Parameters
    ----------
    config
        Gains and discretisation (``mission.observer``).
    initial
        Initial estimate x̂(0) (any value; e.g. zeros, or the formation point at rest).
    weights
        a_ij for every agent j this follower hears (leader included), normally 1.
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
        self._alpha = config.m / config.n
        self._beta = config.n / config.m
        self._implicit = config.scheme == "implicit"
        self.time_s = float(initial.time_s)
        self._pos = np.array(initial.position, dtype=float).reshape(POSITION_ORDERS, 3)
        self._yaw = np.array(initial.yaw, dtype=float).reshape(YAW_ORDERS, 1)
        self._delta = np.full(4, config.delta0)
        self._err_pos = np.zeros((POSITION_ORDERS, 3))
        self._err_yaw = np.zeros((YAW_ORDERS, 1))
        # feed-forward low-pass: two first-order sections on [snap x, y, z, ψ̈]
        top = np.concatenate((self._pos[-1], self._yaw[-1]))
        self._lp1 = top.copy()
        self._lp2 = top.copy()
        self._own_rate: np.ndarray | None = None
        self._last_top: dict[int, tuple[float, np.ndarray, np.ndarray | None]] = {}
        self.neighbours_used: int = 0
        """Neighbours that contributed to the last step."""

    # -- outputs -----------------------------------------------------------
    @property
    def estimate(self) -> ReferenceSample:
        """The raw estimate x̂ of the leader reference at :attr:`time_s`."""
        return ReferenceSample(self.time_s, self._pos.copy(), self._yaw.reshape(-1).copy())

    def feedforward(self) -> ReferenceSample:
        """What the follower's controller gets: the estimate with snap and ψ̈ low-passed."""
        p = self._pos.copy()
        y = self._yaw.reshape(-1).copy()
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
        return self._err_pos.copy(), self._err_yaw.reshape(-1).copy()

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
        h = float(time_s) - self.time_s
        if not h > 0.0:
            return self.estimate
        cfg = self.config
        target_p = np.zeros((POSITION_ORDERS, 3))
        target_y = np.zeros((YAW_ORDERS, 1))
        d = 0.0
        used = 0
        for j, sample in neighbours.items():
            w = self.weights.get(j)
            if w is None or abs(time_s - sample.time_s) > cfg.max_sample_age_s:
                continue
            s = extrapolate(sample, time_s, self._top_rate(j, sample))
            target_p += w * np.asarray(s.position, dtype=float)
            target_y[:, 0] += w * np.asarray(s.yaw, dtype=float)
            d += w
            used += 1
        self.neighbours_used = used
        top_before = np.concatenate((self._pos[-1], self._yaw[-1]))
        # the linear (nilpotent) chain x̂̇_k = x̂_{k+1} integrated exactly, with the same
        # Taylor rule the neighbours' samples are extrapolated with
        own_rate = self._own_rate if h <= cfg.max_sample_age_s else None
        pred = extrapolate(self.estimate, time_s, own_rate)
        pred_p = np.array(pred.position)
        pred_y = np.array(pred.yaw).reshape(YAW_ORDERS, 1)
        if used == 0:
            # no information: dead-reckon along the estimated chain, adaptation frozen
            self._pos = pred_p
            self._yaw = pred_y
            self._err_pos[:] = 0.0
            self._err_yaw[:] = 0.0
        else:
            rho_delta = cfg.rho * self._delta
            _chain_step(self._pos, pred_p, target_p, d, h, cfg.k1, cfg.k2, self._alpha, self._beta,
                        np.ascontiguousarray(rho_delta[:3]), self._implicit, self._err_pos)
            _chain_step(self._yaw, pred_y, target_y, d, h, cfg.k1, cfg.k2, self._alpha, self._beta,
                        np.ascontiguousarray(rho_delta[3:]), self._implicit, self._err_yaw)
            self._adapt(h, np.concatenate((self._err_pos[-1], self._err_yaw[-1])))
        limit = cfg.rho * cfg.delta_max
        top_after = np.concatenate((self._pos[-1], self._yaw[-1]))
        fresh = used and h <= cfg.max_sample_age_s
        self._own_rate = np.clip((top_after - top_before) / h, -limit, limit) if fresh else None
        self.time_s = float(time_s)
        self._filter(h)
        return self.estimate

    def _top_rate(self, j: int, sample: ReferenceSample) -> np.ndarray | None:
        """Rate of neighbour j's highest orders, by differencing its last two samples."""
        top = np.concatenate((np.asarray(sample.position, dtype=float)[-1], np.asarray(sample.yaw, dtype=float)[-1:]))
        last = self._last_top.get(j)
        if last is None or sample.time_s < last[0]:
            self._last_top[j] = (sample.time_s, top, None)
            return None
        if sample.time_s == last[0]:
            return last[2]
        dt = sample.time_s - last[0]
        rate = None
        if dt <= self.config.max_sample_age_s:
            limit = self.config.rho * self.config.delta_max
            rate = np.clip((top - last[1]) / dt, -limit, limit)
        self._last_top[j] = (sample.time_s, top, rate)
        return rate

    def _adapt(self, h: float, e_top: np.ndarray) -> None:
        cfg = self.config
        _adapt_gains(self._delta, e_top, h, cfg.rho, cfg.nu, cfg.leak_per_s, cfg.delta0, cfg.delta_max)

    def _filter(self, h: float) -> None:
        top = np.concatenate((self._pos[-1], self._yaw[-1]))
        g = 1.0 - math.exp(-h * 2.0 * math.pi * self.config.feedforward_cutoff_hz)
        self._lp1 += g * (top - self._lp1)
        self._lp2 += g * (self._lp1 - self._lp2)
