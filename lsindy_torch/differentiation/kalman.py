"""Kalman filter + Rauch–Tung–Striebel smoothing with a white-noise kinematic model.

Per channel, the signal is the first component of the state ``z = (x, ẋ, ẍ[, x⃛])``
(``d = 3``: ``model: acceleration``, the default, ẍ a random walk; ``d = 4``:
``model: jerk``, x⃛ a random walk), driven by continuous white noise ``w`` of spectral density ``q`` on its last
component and measured with white noise of variance ``R``:

    ż = A z + e_d w,   A = shift (ż_i = z_{i+1}),      x_k = z_0(t_k) + v_k,  v_k ~ N(0, R).

Exact discretisation over each (possibly different) step ``Δ = t_{k+1} − t_k``:

    F(Δ)_ij = Δ^(j−i) / (j−i)!  (j ≥ i),
    Q(Δ)_ij = q Δ^(2d−1−i−j) / ((2d−1−i−j) (d−1−i)! (d−1−j)!).

The smoothed state is the posterior mean ``E[z_k | x_0..x_{S−1}]``, what the RTS smoother
(forward Kalman filter, backward RTS pass) computes. Two equivalent solvers:

* ``solver: banded`` (default): the whole trajectory as one sparse least-squares problem —
  the posterior mean minimises ``‖x − Hz‖² + (1/λ) Σ_k r_kᵀ Q̂_k⁻¹ r_k`` with the transition
  residuals ``r_k = z_{k+1} − F_k z_k`` — solved in its augmented (multiplier) form, a
  banded system that stays well conditioned under heavy smoothing where the normal
  equations (the block-tridiagonal posterior precision) do not (see :class:`Smoother`).
  One LAPACK banded LU for all channels and all trial noise ratios, and the likelihood's
  log-determinant comes with it;
* ``solver: rts``: the classical recursions (filter, then RTS), vectorised over channels,
  with a wide finite prior on ``z_0``. Same result to ~1e-6 (see the tests), slower.

The initial state is diffuse (the banded solver uses the exact limit). Time is scaled by the
median step ``h`` internally (``τ = t/h``), and each channel by its mean and standard
deviation, which keeps the matrices O(1).

Noise parameters (per channel, from the data unless given): with ``λ = q h^(2d−1) / R``
(the scale-free ratio of process to measurement noise), ``L_λ = HᵀH + Λ̂/λ`` the posterior
precision times R (``Λ̂`` the prior precision for unit ``q``), ``quad = xᵀ(I + λHΣ̂Hᵀ)⁻¹x``
and ``N = S d``, the diffuse (restricted) negative log-likelihood is

    −2 log p(x | λ, R) = S log 2π + (S−d) log R + log det L_λ + (N−d) log λ + quad/R
                         + Σ_k log det Q̂_k

(the Kalman filter's prediction-error likelihood less its divergent ``½ d log p0``; checked
against the recursions in the tests). For ``R`` unknown it is maximised in closed form,
``R̂ = quad / (S − d)``, leaving a 1-D profile likelihood in ``λ``: a grid over
``log10 λ ∈ [−14, 8]`` in steps of 2 (all grid points and channels in one banded solve), then
8 golden-section steps in the bracket around the best grid point. So ``q`` and ``R`` are
both maximum-likelihood estimates, no separate noise estimate is needed. Given ``r``,
``q`` is found by ML with ``R`` fixed; given ``q``, ``R``; given both, no search.
"""
from __future__ import annotations

from math import factorial

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs

from .base import Differentiator
from .tv import checked_samples

__all__ = ["KalmanRTS", "kalman_smooth", "rts_smooth", "transition"]

_MODELS = {"acceleration": 3, "jerk": 4}
_LOG10_LAMBDA = (-14.0, 8.0)


def transition(dt: np.ndarray, d: int, q: float = 1.0):
    """``F`` and ``Q`` ``(K, d, d)`` of the ``d``-state integrated white-noise model for the
    steps ``dt`` ``(K,)`` (equations in the module docstring)."""
    dt = np.asarray(dt, dtype=np.float64)[:, None, None]
    i = np.arange(d)[:, None]
    j = np.arange(d)[None, :]
    p = j - i
    fact = np.array([factorial(max(int(v), 0)) for v in p.ravel()], float).reshape(d, d)
    F = np.where(p >= 0, dt ** np.maximum(p, 0) / fact, 0.0)
    e = 2 * d - 1 - i - j
    den = e * np.array([[factorial(d - 1 - a) * factorial(d - 1 - b) for b in range(d)]
                        for a in range(d)], float)
    Q = q * dt ** e / den
    return F, Q


class Smoother:
    """The smoothing problem of one trajectory as one banded linear system (scaled time).

    The posterior mean minimises ``‖x − Hz‖² + (1/λ) Σ_k r_kᵀ Q̂_k⁻¹ r_k`` with the
    transition residuals ``r_k = z_{k+1} − F_k z_k`` (``Q̂`` for unit ``q``; the objective
    is ``R`` times the negative log posterior). Its normal equations ``L z = Hᵀx``, with
    ``L = HᵀH + Λ̂/λ`` the posterior precision, become hopelessly ill-conditioned under heavy
    smoothing (small λ: ``Λ̂/λ`` dominates and is singular on polynomials of degree < d), so
    the multipliers ``μ_k = (λ Q̂_k)⁻¹ r_k`` are kept as unknowns instead:

        ⎡ HᵀH   Gᵀ  ⎤ ⎡z⎤   ⎡Hᵀx⎤
        ⎣  G   −λQ̂  ⎦ ⎣μ⎦ = ⎣ 0 ⎦         (G z)_k = z_{k+1} − F_k z_k,

    which stays well posed as λ → 0 (it tends to the polynomial least-squares fit). Ordered
    ``(z_0, μ_0, z_1, μ_1, …, z_{S−1})``, it has half-bandwidth ``2d − 1``; banded LU with
    partial pivoting (LAPACK ``gbtrf``) solves it, one call for all channels and grid
    values. With ``det KKT = det(−λQ̂) det L``, the log-determinant the likelihood needs is
    ``log det L = Σ log|U_ii| − Σ_k log det(λ Q̂_k)``, and ``quad = xᵀ(I + λHΣ̂Hᵀ)⁻¹x`` is
    the objective at its minimum, ``‖x − z_0‖² + λ Σ_k μ_kᵀ Q̂_k μ_k``.
    """

    def __init__(self, t: np.ndarray, d: int):
        S = t.shape[0]
        self.S, self.d = S, d
        self.h = float(np.median(np.diff(t)))
        F, Q = transition(np.diff(t) / self.h, d)
        self.Q = Q
        self.logdetQ = float(np.sum(np.linalg.slogdet(Q)[1]))
        self.nb = (2 * S - 1) * d                               # unknowns per signal
        self.kl = 2 * d - 1
        k = np.arange(S - 1)[:, None, None]
        a = np.arange(d)[None, :, None]
        b = np.arange(d)[None, None, :]
        zi = lambda kk, aa: 2 * d * kk + aa
        mi = lambda kk, aa: 2 * d * kk + d + aa
        ones = np.ones((S - 1, d, d), dtype=np.int64)
        eye = np.broadcast_to(np.eye(d), (S - 1, d, d))
        # Fixed entries: HᵀH, G (rows μ_k) and Gᵀ (columns μ_k).
        rows = [zi(np.arange(S), 0),
                (mi(k, a) * ones).ravel(), (mi(k, a) * ones).ravel(),
                (zi(k + 1, b) * ones).ravel(), (zi(k, b) * ones).ravel()]
        cols = [zi(np.arange(S), 0),
                (zi(k + 1, b) * ones).ravel(), (zi(k, b) * ones).ravel(),
                (mi(k, a) * ones).ravel(), (mi(k, a) * ones).ravel()]
        vals = [np.ones(S), eye.ravel(), -F.ravel(), eye.ravel(), -F.ravel()]
        keep = [np.ones(S, bool), eye.ravel() != 0, np.ones(F.size, bool),
                eye.ravel() != 0, np.ones(F.size, bool)]
        r = np.concatenate([v[m] for v, m in zip(rows, keep)])
        c = np.concatenate([v[m] for v, m in zip(cols, keep)])
        v = np.concatenate([v[m] for v, m in zip(vals, keep)])
        kl, nb = self.kl, self.nb
        # LAPACK band storage for gbtrf: A[i, j] at ab[2 kl + i − j, j] (kl rows of fill-in).
        self.fixed = np.zeros((3 * kl + 1, nb))
        np.add.at(self.fixed, (2 * kl + r - c, c), v)
        qr, qc = (mi(k, a) * ones).ravel(), (mi(k, b) * ones).ravel()
        self.qpos = (2 * kl + qr - qc, qc)
        self.zi0 = zi(np.arange(S), 0)
        self.zi = zi(np.arange(S)[:, None], np.arange(d)[None, :])          # (S, d)
        self.mi = mi(np.arange(S - 1)[:, None], np.arange(d)[None, :])      # (S-1, d)

    def evaluate(self, x: np.ndarray, lam: np.ndarray, mean: bool = False):
        """For signals ``x`` ``(B, S)`` and ratios ``lam`` ``(B,)``: ``quad`` ``(B,)``,
        ``log|det KKT|`` ``(B,)`` and, with ``mean``, the posterior mean ``(B, S, d)``."""
        B, nb, kl = lam.shape[0], self.nb, self.kl
        ab = np.tile(self.fixed[:, None, :], (1, B, 1))          # (rows, B, nb)
        ab[self.qpos[0], :, self.qpos[1]] = -self.Q.ravel()[:, None] * lam[None, :]
        lu, piv, info = dgbtrf(ab.reshape(3 * kl + 1, B * nb), kl, kl, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"Kalman smoother: singular system (info {info})")
        logdet = np.sum(np.log(np.abs(lu[2 * kl].reshape(B, nb))), axis=1)
        rhs = np.zeros((B, nb))
        rhs[:, self.zi0] = x
        sol, info = dgbtrs(lu, kl, kl, rhs.ravel(), piv, overwrite_b=1)
        sol = sol.reshape(B, nb)
        z, mu = sol[:, self.zi], sol[:, self.mi]                 # (B, S, d), (B, S-1, d)
        quad = (np.sum((x - z[:, :, 0]) ** 2, axis=1)
                + lam * np.einsum("bka,kac,bkc->b", mu, self.Q, mu))
        return quad, logdet, (z if mean else None)

    def nll(self, quad, logdet, R):
        """−log p(x | λ, R) with a diffuse initial state, elementwise (see the module
        docstring; ``logdet`` is ``log|det KKT|``, which absorbs the λ and Q̂ terms)."""
        S, d = self.S, self.d
        return 0.5 * (S * np.log(2 * np.pi) + (S - d) * np.log(R) + logdet + quad / R)


def _search(sm: Smoother, xs: np.ndarray, q_s, r, step: float = 2.0, refine: int = 8):
    """Per channel ``(λ, R)`` maximising the likelihood of the normalised signals ``xs``
    ``(c, S)`` (``q_s``: the given q in scaled units, ``r``: the given R, or None).

    A grid over ``log10 λ`` (all grid values and channels in one banded solve), then
    ``refine`` golden-section steps in the bracket around each channel's best grid value.
    ``R`` is floored at ``1e-16`` (the signals have unit variance): exactly polynomial,
    noise-free data would otherwise drive the likelihood to infinity.
    """
    c = xs.shape[0]
    lg = np.arange(_LOG10_LAMBDA[0], _LOG10_LAMBDA[1] + 1e-9, step)
    G = lg.size

    def objective(loglam):                                      # (c, k) → nll, R (c, k)
        k = loglam.shape[1]
        lam = 10.0 ** loglam
        quad, logdet, _ = sm.evaluate(np.repeat(xs, k, axis=0), lam.ravel())
        quad, logdet = quad.reshape(c, k), logdet.reshape(c, k)
        if r is None and q_s is None:
            R = np.maximum(quad / (sm.S - sm.d), 1e-16)
        elif r is not None:
            R = np.broadcast_to(r[:, None], lam.shape)
        else:
            R = q_s[:, None] / lam
        return sm.nll(quad, logdet, R), R

    f, _ = objective(np.broadcast_to(lg, (c, G)).copy())
    best = np.argmin(f, axis=1)
    a = lg[np.clip(best - 1, 0, G - 1)]
    b = lg[np.clip(best + 1, 0, G - 1)]
    gr = 0.5 * (np.sqrt(5.0) - 1.0)
    x1, x2 = b - gr * (b - a), a + gr * (b - a)
    f12, _ = objective(np.stack([x1, x2], axis=1))
    f1, f2 = f12[:, 0], f12[:, 1]
    for _ in range(refine):
        left = f1 < f2
        b = np.where(left, x2, b)
        a = np.where(left, a, x1)
        xn = np.where(left, b - gr * (b - a), a + gr * (b - a))
        fn = objective(xn[:, None])[0][:, 0]
        x1, x2, f1, f2 = (np.where(left, xn, x2), np.where(left, x1, xn),
                          np.where(left, fn, f2), np.where(left, f1, fn))
    loglam = np.where(f1 < f2, x1, x2)
    loglam = np.where(np.minimum(f1, f2) <= f[np.arange(c), best], loglam, lg[best])
    _, R = objective(loglam[:, None])
    return 10.0 ** loglam, R[:, 0]


def rts_smooth(t: np.ndarray, x: np.ndarray, q, r, d: int = 4, p0: float = 1e4):
    """The textbook recursions: Kalman filter, then Rauch–Tung–Striebel, all channels at once.

    ``x`` ``(S, c)``; ``q``, ``r`` per channel (physical units); the prior on ``z_0`` is
    ``N(0, p0 I)`` in scaled time (states ``x, h ẋ, h² ẍ, …``): large against O(1) signals,
    but not so large that the covariance recursions lose digits (1e8 costs ~4). Returns the smoothed states ``(S, c, d)`` (physical
    units) and the negative log-likelihood ``(c,)`` from the innovations.
    """
    t, x, _ = checked_samples(t, x, 2, "Kalman smoothing")
    S, c = x.shape
    h = float(np.median(np.diff(t)))
    q_s = np.broadcast_to(np.asarray(q, float), (c,)) * h ** (2 * d - 1)
    r = np.broadcast_to(np.asarray(r, float), (c,))
    F, Qh = transition(np.diff(t) / h, d)
    Q = Qh[:, None] * q_s[None, :, None, None]                # (K, c, d, d)
    m = np.zeros((c, d))
    P = np.broadcast_to(p0 * np.eye(d), (c, d, d)).copy()
    ms, Ps, mp, Pp = (np.empty((S, c, d)), np.empty((S, c, d, d)),
                      np.empty((S, c, d)), np.empty((S, c, d, d)))
    nll = np.zeros(c)
    for k in range(S):
        if k > 0:
            m = np.einsum("ab,cb->ca", F[k - 1], m)
            P = np.einsum("ab,cbe,fe->caf", F[k - 1], P, F[k - 1]) + Q[k - 1]
        mp[k], Pp[k] = m, P
        s = P[:, 0, 0] + r                                    # innovation variance
        e = x[k] - m[:, 0]
        nll += 0.5 * (np.log(2 * np.pi * s) + e * e / s)
        K = P[:, :, 0] / s[:, None]
        m = m + K * e[:, None]
        P = P - K[:, :, None] * P[:, None, 0, :]
        P = 0.5 * (P + np.swapaxes(P, 1, 2))
        ms[k], Ps[k] = m, P
    out = np.empty((S, c, d))
    out[-1] = ms[-1]
    Pn = Ps[-1]
    for k in range(S - 2, -1, -1):
        G = np.swapaxes(np.linalg.solve(Pp[k + 1], np.einsum("ab,cbe->cae", F[k],
                                                               Ps[k])), 1, 2)
        out[k] = ms[k] + np.einsum("cab,cb->ca", G, out[k + 1] - mp[k + 1])
        Pn = Ps[k] + np.einsum("cab,cbe,cfe->caf", G, Pn - Pp[k + 1], G)
    return out / h ** np.arange(d), nll


def kalman_smooth(t: np.ndarray, x: np.ndarray, model: str = "acceleration", q=None, r=None,
                  solver: str = "banded"):
    """Smoothed ``(x, ẋ, ẍ)`` of ``x`` ``(S, c)`` at ``t`` ``(S,)``, each ``(S, c)``, and the
    noise parameters used, ``{"q": (c,), "r": (c,), "lambda": (c,)}`` (``q`` in signal² /
    s^(2d−1), ``r`` in signal²). ``q``/``r``: None (maximum likelihood) or given."""
    if model not in _MODELS:
        raise ValueError(f"derivative.model must be one of {sorted(_MODELS)}, got {model!r}")
    if solver not in ("banded", "rts"):
        raise ValueError(f"derivative.solver must be 'banded' or 'rts', got {solver!r}")
    d = _MODELS[model]
    t, x2, squeeze = checked_samples(t, x, d + 3, "Kalman smoothing")
    S, c = x2.shape
    xs = x2.T.copy()
    # Remove the mean and scale: the model is linear, and λ is scale free.
    mu = xs.mean(axis=1, keepdims=True)
    sc = np.maximum(np.std(xs, axis=1, keepdims=True), 1e-300)
    xn = (xs - mu) / sc
    sm = Smoother(t, d)
    hs = sm.h ** (2 * d - 1)
    q_s = None if q is None else np.broadcast_to(np.asarray(q, float), (c,)) * hs / sc[:, 0] ** 2
    r_s = None if r is None else np.broadcast_to(np.asarray(r, float), (c,)) / sc[:, 0] ** 2
    if q_s is not None and r_s is not None:
        lam, R = q_s / r_s, r_s
    else:
        lam, R = _search(sm, xn, q_s, r_s)
    if solver == "banded":
        _, _, m = sm.evaluate(xn, lam, mean=True)
        z = np.moveaxis(m / sm.h ** np.arange(d), 0, 1)      # (S, c, d) physical units
    else:
        z, _ = rts_smooth(t, xn.T, lam * R / hs, R, d=d)
    z = z * sc[None, :, 0, None]
    z[:, :, 0] += mu[None, :, 0]
    out = tuple(z[:, :, k] for k in range(3))
    params = {"q": lam * R / hs * sc[:, 0] ** 2, "r": R * sc[:, 0] ** 2, "lambda": lam}
    if squeeze:
        out = tuple(o[:, 0] for o in out)
        params = {k: v[0] for k, v in params.items()}
    return out, params


class KalmanRTS(Differentiator):
    """Kalman/RTS smoothing with a white-noise jerk (``model: jerk``, state x, ẋ, ẍ, x⃛) or
    acceleration (``model: acceleration``) model; see the module docstring.

    ``q``: spectral density of the driving noise (signal² / s^(2d−1)); ``r``: measurement
    noise variance (signal²); either None → maximum likelihood per trajectory and channel.
    ``solver``: ``banded`` (one banded LU of the augmented system) or ``rts`` (the
    recursions). Default ``acceleration``: the jerk model gives slightly smaller RMS errors
    on smooth signals, but its ML smoothing shrinks the peaks of q̈ more, which biased the
    identification (e.g. g 6 % low and a spurious term on the single pendulum, q only,
    σ = 0.1); see docs/derivatives.md.
    """

    def __init__(self, model: str = "acceleration", q: float | None = None,
                 r: float | None = None, solver: str = "banded"):
        if model not in _MODELS:
            raise ValueError(f"derivative.model must be one of {sorted(_MODELS)}, "
                             f"got {model!r}")
        for name, v in (("q", q), ("r", r)):
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"derivative.{name} must be a positive number or null, "
                                 f"got {v!r}")
        if solver not in ("banded", "rts"):
            raise ValueError(f"derivative.solver must be 'banded' or 'rts', got {solver!r}")
        self.model, self.q, self.r, self.solver = model, q, r, solver

    def smooth_and_differentiate(self, t, x):
        out, _ = kalman_smooth(t, x, self.model, self.q, self.r, self.solver)
        return out

    def tuned(self, t, x):
        """The smoother with the maximum-likelihood q and r of ``x`` fixed per channel: a
        linear filter that re-noised copies of ``x`` go through unchanged."""
        if self.q is not None and self.r is not None:
            return self
        _, params = kalman_smooth(t, x, self.model, self.q, self.r, self.solver)
        fixed = KalmanRTS(self.model, solver=self.solver)
        # per-channel arrays (the constructor checks the scalar settings of a config)
        fixed.q, fixed.r = np.atleast_1d(params["q"]), np.atleast_1d(params["r"])
        return fixed
