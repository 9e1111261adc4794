"""Total-variation regularised differentiation (after Chartrand's TVRegDiff, written anew).

Per channel, the derivative ``u ≈ dx/dt`` at the sample times and an offset ``c`` minimise

    ½ ‖c + A u − x‖² + α TV_p(u),

where ``(A u)_i = Σ_{k<i} (t_{k+1} − t_k)(u_k + u_{k+1})/2`` is the cumulative trapezoid
integral on the actual (possibly non-uniform) time stamps and

* ``order: 1`` — ``TV_1(u) = Σ_k |u_{k+1} − u_k|  ≈ ∫|u'| dt`` (Chartrand: piecewise-constant
  derivative, for signals with kinks);
* ``order: 2`` — ``TV_2(u) = Σ_k |s_{k+1} − s_k| ≈ ∫|u''| dt`` with the slopes
  ``s_k = (u_{k+1} − u_k)/(t_{k+1} − t_k)`` (piecewise-linear derivative, piecewise-constant
  second derivative: far less staircase bias on smooth mechanical signals).

The offset is estimated with ``u`` (Chartrand subtracts the noisy first sample ``x_0``
instead, which biases the whole integral by that sample's noise). Writing the smoothed
signal as ``y = c + A u`` turns the problem into an equality-constrained one,

    min ½‖y − x‖² + α TV_p(u)   s.t.  y_{k+1} − y_k = h_k (u_k + u_{k+1})/2,

solved by lagged diffusivity (IRLS): with ``W = diag(1/√((D u)² + ε²))`` from the previous
iterate (``D`` the difference operator of ``TV_p``, ``ε`` a small smoothing of |·|) each step
solves the KKT system of ``½‖y − x‖² + ½ α uᵀDᵀWDu`` under the constraint (multipliers λ),

    ⎡ I    0       Δᵀ ⎤ ⎡y⎤   ⎡x⎤
    ⎢ 0  αDᵀWD   −Bᵀ  ⎥ ⎢u⎥ = ⎢0⎥        (Δ: first differences of y, B: the trapezoid rule).
    ⎣ Δ   −B      0   ⎦ ⎣λ⎦   ⎣0⎦

``y = x − Δᵀλ`` is eliminated, leaving the unknowns ``(u_i, λ_i)`` interleaved: a banded
matrix of half-bandwidth ``2p``, all channels stacked block-diagonally into one
``scipy.linalg.solve_banded`` call (≈ 0.1 ms for 2 × 250 samples). Time is scaled by the
median step ``h`` internally, so the numbers stay O(1).

α (per channel) is given, or chosen from the data by ``rule``:

* ``gcv`` (default): generalised cross-validation of the smoothed signal,
  ``GCV(α) = S · ‖y − x‖² / (S − tr H)²`` with ``H = ∂y/∂x`` the smoother matrix of the
  last IRLS step (its trace by Hutchinson's estimator with 16 fixed Rademacher probes, the
  same banded factorisation solving for them), scanned from large α down to the first
  local minimum, then golden-section refined. Not the global minimum: GCV falls again
  towards interpolation (``tr H → S``), where the derivative is pure noise, so the
  scan stops at the first minimum and ignores ``tr H > S/2``.
* ``discrepancy``: the RMS residual ``‖y − x‖/√S`` must equal ``discrepancy · σ̂``, with
  ``σ̂`` from :func:`estimate_noise_std`; the residual grows with α, so a safeguarded false
  position on ``log α`` finds it. Cheaper, but fragile: the residual is flat in α near
  σ̂ (it approaches ``σ√(1 − tr H/S)``), so an underestimate of σ̂ by 10 % can under-smooth
  the derivative several-fold. Kept as an option for comparison.

Second derivative: ``second: direct`` (default) takes the nodal slope of ``u``
(``numpy.gradient`` on the time stamps). For ``order: 2`` this is what the penalty controls:
``u`` is piecewise linear, its slope piecewise constant with sparse jumps, so ẍ is itself the
TV-regularised estimate. ``second: tv`` differentiates ``u`` again by the same method (α by
the same rule, on ``u``); measured worse (``u``'s errors are smooth and correlated, which
misleads both rules) and twice the cost, kept as an option. For ``order: 1`` ``u`` is a
staircase and its slope a row of spikes either way: order 1 is not meant for q̈.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_banded

from .base import Differentiator

__all__ = ["TotalVariation", "estimate_noise_std", "tv_derivative"]

_MIN_SAMPLES = 8


def checked_samples(t, x, min_samples: int, what: str):
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    squeeze = x.ndim == 1
    if squeeze:
        x = x[:, None]
    if t.ndim != 1 or x.ndim != 2 or x.shape[0] != t.shape[0]:
        raise ValueError(f"{what}: t must be (S,) and x (S, c) with the same S, got t "
                         f"{t.shape} and x {np.shape(x)}")
    if t.shape[0] < min_samples:
        raise ValueError(f"{what} needs at least {min_samples} samples, got {t.shape[0]}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError(f"{what}: t and x must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError(f"{what}: time stamps must be strictly increasing")
    return t, x, squeeze


def estimate_noise_std(t: np.ndarray, x: np.ndarray, order: int = 4) -> np.ndarray:
    """Standard deviation of white measurement noise on ``x`` ``(S, c)``, per channel ``(c,)``.

    Each window of ``order + 1`` consecutive samples gives the divided difference of that
    order, ``z_i = Σ_k w_k x_{i+k}`` with ``w_k = 1/Π_{j≠k}(t_{i+k} − t_{i+j})``, scaled to
    ``‖w‖ = 1``: it annihilates polynomials of degree < ``order`` (a smooth signal leaves
    ``O((ω h)^order)``), and turns white noise of std σ into values of std σ. The estimate
    is the robust ``median|z| / 0.6745`` (Gaussian MAD). Works on non-uniform time stamps.
    """
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    x2 = x[:, None] if x.ndim == 1 else x
    S = t.shape[0]
    if S < order + 2:
        raise ValueError(f"a noise estimate of order {order} needs at least {order + 2} "
                         f"samples, got {S}")
    scale = float(np.median(np.diff(t)))
    tt = t / scale
    idx = np.arange(S - order)[:, None] + np.arange(order + 1)[None, :]     # (M, m+1)
    tw = tt[idx]
    diff = tw[:, :, None] - tw[:, None, :]
    diff[:, np.arange(order + 1), np.arange(order + 1)] = 1.0
    w = 1.0 / np.prod(diff, axis=2)                                          # (M, m+1)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    z = np.einsum("mk,mkc->mc", w, x2[idx])
    sigma = np.median(np.abs(z), axis=0) / 0.6744897501960817
    return sigma if x.ndim > 1 else sigma[0]


class _TVProblem:
    """The banded KKT system for all channels of one trajectory (time scaled by ``h``).

    ``y = x − Δᵀλ`` eliminates the smoothed signal, leaving, per channel, the symmetric
    indefinite system in the interleaved unknowns ``(u_0, λ_0, u_1, λ_1, …)``::

        ⎡ αDᵀWD   −Bᵀ  ⎤ ⎡u⎤   ⎡  0 ⎤
        ⎣  −B    −ΔΔᵀ  ⎦ ⎣λ⎦ = ⎣ −Δx⎦

    of half-bandwidth ``2p`` (``λ_{S−1}`` is a dummy fixed at 0).
    """

    def __init__(self, t: np.ndarray, c: int, order: int):
        S = t.shape[0]
        self.S, self.c, self.p = S, c, order
        self.h = float(np.median(np.diff(t)))
        dtau = np.diff(t) / self.h                      # (S-1,) scaled steps
        nb = 2 * S                                      # unknowns per channel (u, λ)
        self.nb, self.n = nb, nb * c
        self.bw = 2 * order
        ui, li = 2 * np.arange(S), 2 * np.arange(S) + 1
        k = np.arange(S - 1)
        # Fixed part (lower triangle + diagonal, mirrored below): −B, −ΔΔᵀ, dummy λ_{S−1}.
        r = np.concatenate([li[k], li[k], li[k], li[k[:-1] + 1]])
        cc = np.concatenate([ui[k], ui[k + 1], li[k], li[k[:-1]]])
        v = np.concatenate([-dtau / 2, -dtau / 2, -2.0 * np.ones(S - 1), np.ones(S - 2)])
        off_diag = r != cc
        r, cc, v = (np.concatenate([r, cc[off_diag], li[S - 1:]]),
                    np.concatenate([cc, r[off_diag], li[S - 1:]]),
                    np.concatenate([v, v[off_diag], np.ones(1)]))
        off = (np.arange(c) * nb)[:, None]
        self.fixed = self._flat(r[None] + off, cc[None] + off,
                                np.broadcast_to(v, (c, v.size)))
        # Difference operator D of TV_p on u (scaled time): rows (m, p+1) at u_j..u_{j+p}.
        if order == 1:
            self.D = np.stack([-np.ones(S - 1), np.ones(S - 1)], axis=1)
        else:
            a, b = 1.0 / dtau[:-1], 1.0 / dtau[1:]
            self.D = np.stack([a, -(a + b), b], axis=1)
        m = self.D.shape[0]
        j = np.arange(m)[:, None, None]
        ra = ui[j + np.arange(order + 1)[None, :, None]]          # (m, p+1, 1)
        cb = ui[j + np.arange(order + 1)[None, None, :]]          # (m, 1, p+1)
        ra, cb = np.broadcast_arrays(ra, cb)
        self.DD = (self.D[:, :, None] * self.D[:, None, :]).reshape(m, -1)
        self.didx = self._index(ra.reshape(m, -1)[None] + off[:, :, None],
                                cb.reshape(m, -1)[None] + off[:, :, None]).ravel()
        self.ui, self.li = ui, li
        self.size = (2 * self.bw + 1) * self.n

    def _index(self, r, c):
        return (self.bw + r - c) * self.n + c

    def _flat(self, r, c, v):
        return np.bincount(self._index(r, c).ravel(), weights=np.ravel(v),
                           minlength=(2 * self.bw + 1) * self.n)

    def diff(self, u: np.ndarray) -> np.ndarray:
        """``D u`` for ``u`` (c, S) → (c, m)."""
        m = self.D.shape[0]
        out = self.D[None, :, 0] * u[:, :m]
        for a in range(1, self.p + 1):
            out += self.D[None, :, a] * u[:, a:a + m]
        return out

    def solve(self, x: np.ndarray, alpha: np.ndarray, weights: np.ndarray,
              probes: np.ndarray | None = None):
        """One weighted solve: x (c, S), alpha (c,), weights (c, m) → y, u (c, S).

        With ``probes`` ``(S, P)`` also ``H z`` ``(c, S, P)`` for each probe column, ``H``
        the (linear, at these weights) smoother matrix ``∂y/∂x``: the same factorisation
        solves for the extra right-hand sides.
        """
        vals = (alpha[:, None, None] * weights[:, :, None]) * self.DD[None]
        ab = self.fixed + np.bincount(self.didx, weights=vals.ravel(), minlength=self.size)
        sig = x[:, :, None] if probes is None else np.concatenate(
            [x[:, :, None], np.broadcast_to(probes, (self.c,) + probes.shape)], axis=2)
        k = sig.shape[2]
        rhs = np.zeros((self.c, self.nb, k))
        rhs[:, self.li[:-1]] = -np.diff(sig, axis=1)
        sol = solve_banded((self.bw, self.bw), ab.reshape(2 * self.bw + 1, self.n),
                           rhs.reshape(self.n, k), overwrite_ab=True, overwrite_b=True,
                           check_finite=False).reshape(self.c, self.nb, k)
        lam = sol[:, self.li]
        lam[:, -1] = 0.0
        y = sig + np.diff(lam, axis=1, prepend=0.0)       # y = x − Δᵀλ, (Δᵀλ)_i = λ_{i−1} − λ_i
        if probes is None:
            return y[:, :, 0], sol[:, self.ui, 0]
        return y[:, :, 0], sol[:, self.ui, 0], y[:, :, 1:]


def _irls(prob: _TVProblem, x, alpha, u, eps, n_iter, probes=None):
    """``n_iter`` lagged-diffusivity steps from the derivative ``u`` (None: unit weights
    ``1/ε``); with ``probes``, the last step also returns the Hutchinson estimate of the
    effective degrees of freedom ``tr H ≈ mean_p z_pᵀ H z_p`` ``(c,)``."""
    if u is None:
        w = np.ones((prob.c, prob.D.shape[0])) / eps[:, None]
    else:
        w = 1.0 / np.sqrt(prob.diff(u) ** 2 + eps[:, None] ** 2)
    for i in range(n_iter):
        if probes is not None and i == n_iter - 1:
            y, u, hz = prob.solve(x, alpha, w, probes)
            dof = np.einsum("sp,csp->c", probes, hz) / probes.shape[1]
            return y, u, dof
        y, u = prob.solve(x, alpha, w)
        w = 1.0 / np.sqrt(prob.diff(u) ** 2 + eps[:, None] ** 2)
    return y, u


def _gcv_search(prob, xs, s_lo, s_hi, u, eps, iters, n_probes=16, step=1.0, refine=4,
                max_dof=0.5):
    """Per channel, ``s = log α`` at the first local minimum of

        GCV(α) = S · RSS(α) / (S − tr H(α))²

    met coming from the smooth side (large α). A scan from ``s_hi`` down to ``s_lo`` in
    steps of ``step`` (each a warm-started ``iters``-step IRLS, so the iterates move from
    smooth to rough) stops once every channel's score has risen twice in a row past its
    minimum; ``refine`` golden-section steps then narrow the bracket around it. Why the
    first minimum and not the global one: near interpolation (``tr H → S``) GCV falls
    again, the well-known GCV failure, and there the derivative is pure noise; scores with
    ``tr H > max_dof · S`` are discarded for the same reason. ``tr H`` by Hutchinson's
    estimator with ``n_probes`` fixed (seeded) Rademacher vectors, the same for every α, so
    the score is a smooth function of α.
    """
    c, S = xs.shape
    probes = np.random.default_rng(12345).choice([-1.0, 1.0], size=(S, n_probes))

    def score(s, u):
        y, u, dof = _irls(prob, xs, np.exp(s), u, eps, iters, probes)
        rss = np.sum((y - xs) ** 2, axis=1)
        v = S * rss / np.maximum(S - dof, 1.0) ** 2
        return np.where(dof > max_dof * S, np.inf, v), u

    n_grid = int(np.ceil(np.max(s_hi - s_lo) / step)) + 1
    best_v, best_s = np.full(c, np.inf), s_hi.copy()
    best_u = u
    prev, rises = np.full(c, np.inf), np.zeros(c, dtype=int)
    found = np.zeros(c, dtype=bool)
    for g in range(n_grid):
        sg = np.maximum(s_hi - g * step, s_lo)
        v, u = score(sg, u)
        better = (v < best_v) & ~found
        best_v, best_s = np.where(better, v, best_v), np.where(better, sg, best_s)
        best_u = np.where(better[:, None], u, best_u)
        rises = np.where(v > prev, rises + 1, 0)
        found |= (rises >= 2) & np.isfinite(best_v)
        prev = v
        if found.all():
            break
    a, b = np.maximum(best_s - step, s_lo), np.minimum(best_s + step, s_hi)
    gr = 0.5 * (np.sqrt(5.0) - 1.0)
    x1, x2 = b - gr * (b - a), a + gr * (b - a)
    f1, u1 = score(x1, best_u)
    f2, u2 = score(x2, best_u)
    for _ in range(refine):
        left = f1 < f2                                          # minimum in [a, x2]
        b = np.where(left, x2, b)
        a = np.where(left, a, x1)
        xn = np.where(left, b - gr * (b - a), a + gr * (b - a))
        fn, un = score(xn, np.where(left[:, None], u1, u2))
        x1, x2, f1n, f2n = (np.where(left, xn, x2), np.where(left, x1, xn),
                            np.where(left, fn, f2), np.where(left, f1, fn))
        u1, u2 = (np.where(left[:, None], un, u2), np.where(left[:, None], u1, un))
        f1, f2 = f1n, f2n
    pick = f1 < f2
    s_best = np.where(pick, x1, x2)
    u_best = np.where(pick[:, None], u1, u2)
    keep = best_v <= np.minimum(f1, f2)                         # refinement did not help
    return np.where(keep, best_s, s_best), np.where(keep[:, None], best_u, u_best)


def _discrepancy_search(prob, xs, target, s0, s_min, s_max, u, eps, steps, iters, tol=0.02):
    """Per channel, ``s = log α`` with ``log(RMS(y − x)/target) = f(s) ≈ 0``.

    ``f`` grows with ``s``: a bracket is grown from ``s0`` in steps of ``e³`` until the sign
    changes, then narrowed by safeguarded false position (Illinois), each evaluation a
    warm-started ``iters``-step IRLS; channels that are within ``tol`` stop moving.
    """
    c = xs.shape[0]
    s = s0.copy()
    lo, hi = np.full(c, -np.inf), np.full(c, np.inf)
    flo, fhi = np.zeros(c), np.zeros(c)
    done = np.zeros(c, dtype=bool)
    for _ in range(steps):
        y, u = _irls(prob, xs, np.exp(s), u, eps, iters)
        f = np.log(np.sqrt(np.mean((y - xs) ** 2, axis=1)) / target)
        done |= np.abs(f) < tol
        up = f > 0
        hi_new, lo_new = np.where(up & ~done, s, hi), np.where(~up & ~done, s, lo)
        # Illinois: halve the stale end's value when the same end moves twice.
        fhi = np.where(up, f, np.where(np.isfinite(hi), fhi * 0.5, fhi))
        flo = np.where(~up, f, np.where(np.isfinite(lo), flo * 0.5, flo))
        lo, hi = lo_new, hi_new
        both = np.isfinite(lo) & np.isfinite(hi)
        with np.errstate(invalid="ignore", divide="ignore"):
            fp = lo - flo * (hi - lo) / (fhi - flo)
            width = hi - lo
            safe = both & (fp > lo + 0.05 * width) & (fp < hi - 0.05 * width)
        s_new = np.where(both, np.where(safe, fp, 0.5 * (lo + hi)),
                         np.where(np.isfinite(hi), s - 3.0, s + 3.0))
        s_new = np.clip(s_new, s_min, s_max)
        s = np.where(done, s, s_new)
        if done.all():
            break
    return s, u


def tv_derivative(t: np.ndarray, x: np.ndarray, order: int = 2, alpha=None,
                  rule: str = "gcv", discrepancy: float = 1.0, eps: float = 1e-2,
                  n_iter: int = 10, search_iter: int = 3, return_alpha: bool = False):
    """TV-regularised derivative of ``x`` ``(S, c)`` on times ``t`` ``(S,)``.

    Returns ``(y, u)``, the smoothed signal ``c + A u`` and the derivative, both ``(S, c)``
    (and the per-channel α in physical units, ``(c,)``, with ``return_alpha``).
    ``alpha``: None (chosen by ``rule``: ``gcv`` or ``discrepancy``), a number or a
    ``(c,)`` array, in physical units (``x · s^order``, so that the penalty reads
    ``α TV_p(u)`` with ``u`` in x/s). ``eps``: the smoothing of ``|·|`` in ``√((Du)² + ε²)``,
    relative to the RMS of ``D u`` of a quadratic-penalty start. The search evaluates each
    α with ``search_iter`` warm-started IRLS steps; ``n_iter`` IRLS steps follow at the
    chosen α.
    """
    t, x2, squeeze = checked_samples(t, x, _MIN_SAMPLES, "TV differentiation")
    S, c = x2.shape
    prob = _TVProblem(t, c, order)
    xs = x2.T.copy()                                             # (c, S)
    scale_x = np.maximum(np.std(xs, axis=1), 1e-12 * np.max(np.abs(xs), axis=1))
    scale_x = np.maximum(scale_x, 1e-300)
    # A quadratic-penalty start (unit weights, α = 1 in scaled units) fixes the scale of D u.
    y0, u0 = prob.solve(xs, np.ones(c), np.ones((c, prob.D.shape[0])))
    du = prob.diff(u0)
    du_rms = np.sqrt(np.mean(du ** 2, axis=1))
    eps_abs = np.maximum(eps * du_rms, 1e-6 * scale_x)
    if alpha is not None:
        a_phys = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (c,)).copy()
        if np.any(~np.isfinite(a_phys)) or np.any(a_phys <= 0):
            raise ValueError(f"derivative.alpha must be positive, got {alpha}")
        a = a_phys / prob.h ** order          # α in scaled time: TV_p scales with h^p
        y, u = _irls(prob, xs, a, u0, eps_abs, n_iter)
    else:
        sigma = estimate_noise_std(t, x2)
        # α_ref balances the data term at the noise level, S σ²/2, against the TV at start;
        # a floor at 1e-6 of the signal's spread keeps noise-free data well conditioned.
        tv0 = np.maximum(np.sum(np.sqrt(du ** 2 + eps_abs[:, None] ** 2), axis=1), 1e-300)
        floor = 1e-6 * scale_x
        s_ref = np.log(0.5 * S * np.maximum(sigma, floor) ** 2 / tv0)
        s_min = np.log(0.5 * S * floor ** 2 / tv0) - 3.0
        if rule == "gcv":
            s, u = _gcv_search(prob, xs, np.maximum(s_ref - 12.0, s_min), s_ref + 6.0, u0,
                               eps_abs, search_iter)
        elif rule == "discrepancy":
            target = discrepancy * np.maximum(sigma, floor)
            s, u = _discrepancy_search(prob, xs, target, s_ref, s_min, s_ref + 25.0, u0,
                                       eps_abs, 12, search_iter)
        else:
            raise ValueError(f"derivative.rule must be 'gcv' or 'discrepancy', got {rule!r}")
        a = np.exp(s)
        y, u = _irls(prob, xs, a, u, eps_abs, n_iter)
        a_phys = a * prob.h ** order
    y, u = y.T.copy(), u.T / prob.h
    if squeeze:
        y, u, a_phys = y[:, 0], u[:, 0], a_phys[0]
    return (y, u, a_phys) if return_alpha else (y, u)


class TotalVariation(Differentiator):
    """TV-regularised differentiation (see the module docstring for the equations).

    ``order``: 1 (TV of u … Chartrand's piecewise-constant derivative) or 2 (TV of the
    derivative's slope; the default, the better choice for smooth mechanical signals).
    ``alpha``: None chooses α per channel by ``rule`` (``gcv`` or ``discrepancy``), else a
    positive number (physical units, applied to the first pass). ``discrepancy``: the factor
    on the noise estimate that the residual RMS must match (``rule: discrepancy``).
    ``second``: ``direct`` (nodal slope of u) or ``tv`` (differentiate u again by the same
    method, α by the same rule). ``eps``: relative smoothing of |·| in the TV. ``n_iter``:
    IRLS iterations at the final α.
    """

    def __init__(self, order: int = 2, alpha: float | None = None, rule: str = "gcv",
                 discrepancy: float = 1.0, second: str = "direct", eps: float = 1e-2,
                 n_iter: int = 10):
        if order not in (1, 2):
            raise ValueError(f"derivative.order must be 1 or 2 for TV differentiation, "
                             f"got {order!r}")
        if alpha is not None and not (isinstance(alpha, (int, float)) and np.isfinite(alpha)
                                      and alpha > 0):
            raise ValueError(f"derivative.alpha must be a positive number or null, got {alpha!r}")
        if rule not in ("gcv", "discrepancy"):
            raise ValueError(f"derivative.rule must be 'gcv' or 'discrepancy', got {rule!r}")
        if not (np.isfinite(discrepancy) and discrepancy > 0):
            raise ValueError(f"derivative.discrepancy must be positive, got {discrepancy}")
        if second not in ("tv", "direct"):
            raise ValueError(f"derivative.second must be 'tv' or 'direct', got {second!r}")
        if not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"derivative.eps must be positive, got {eps}")
        if int(n_iter) != n_iter or n_iter < 1:
            raise ValueError(f"derivative.n_iter must be a positive integer, got {n_iter}")
        self.order, self.alpha, self.rule, self.discrepancy = order, alpha, rule, discrepancy
        self.second, self.eps, self.n_iter = second, eps, int(n_iter)

    def _kw(self):
        return dict(order=self.order, rule=self.rule, discrepancy=self.discrepancy,
                    eps=self.eps, n_iter=self.n_iter)

    def smooth_and_differentiate(self, t, x):
        t, x2, squeeze = checked_samples(t, x, _MIN_SAMPLES, "TV differentiation")
        y, u = tv_derivative(t, x2, alpha=self.alpha, **self._kw())
        if self.second == "tv":
            # α of the second pass is chosen from u itself: a given α is in units of x.
            _, uu = tv_derivative(t, u, alpha=None, **self._kw())
        else:
            uu = np.gradient(u, t, axis=0)
        if squeeze:
            return y[:, 0], u[:, 0], uu[:, 0]
        return y, u, uu
