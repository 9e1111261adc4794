"""The weak (integral) form of the Euler–Lagrange residual: no q̈ needed.

Multiply the equation of coordinate i by a smooth test function ψ_m(t) that vanishes at both
ends of a time window and integrate by parts (the boundary term drops)::

    ∫ ψ_m (d/dt ∂L/∂q̇_i − ∂L/∂q_i + ∂D/∂q̇_i − τ_i) dt
        = −∫ ψ_m' ∂L/∂q̇_i dt − ∫ ψ_m ∂L/∂q_i dt + ∫ ψ_m ∂D/∂q̇_i dt − ∫ ψ_m τ_i dt = 0

so one weak row (window m, coordinate i) has, for Lagrangian term k, Rayleigh term j and
generalised-force term l (a force f_l on coordinate c_l, see
:class:`~lsindy_torch.library.forces.ForceLibrary`)::

    Θ_k = −∫ ψ_m' ∂φ_k/∂q̇_i dt − ∫ ψ_m ∂φ_k/∂q_i dt,     Θ_j = ∫ ψ_m ∂ψ_j/∂q̇_i dt,
    Θ_l = −[i = c_l] ∫ ψ_m f_l dt,                          y   =  ∫ ψ_m τ_i dt

It needs q and q̇ only, and the integrals average the measurement noise. The test functions
are ψ(s) = (1 − s²)^p on s = (t − c)/h ∈ [−1, 1] (half-width h, centre c), windows of
``window`` seconds every ``stride`` seconds lying wholly inside each trajectory; integrals are
trapezoidal sums over the samples, so non-uniform time stamps are handled.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..library.base import Library, unit_jvps
from ..library.parts import per_part
from .euler_lagrange import NormalEquations
from .held_rates import window_projectors

__all__ = ["WeakForm", "window_starts", "window_weights", "window_batches", "weak_rows",
           "accumulate_weak_normal_equations"]


@dataclass
class WeakForm:
    """Settings: window length [s], stride between window starts [s], exponent p."""

    window: float = 0.6
    stride: float | None = None  # None: half a window
    power: int = 4

    def validate(self) -> None:
        if not self.window > 0:
            raise ValueError(f"weak.window must be positive, got {self.window}")
        if self.stride is not None and not self.stride > 0:
            raise ValueError(f"weak.stride must be positive, got {self.stride}")
        if self.power < 2:
            raise ValueError(f"weak.power must be at least 2 (ψ' must vanish too), got {self.power}")


def window_starts(t: np.ndarray, form: WeakForm) -> np.ndarray:
    """Start times ``(M,)`` of the windows of one trajectory with sample times ``t`` ``(S,)``:
    every ``stride`` seconds, each window wholly inside the trajectory."""
    form.validate()
    t = np.asarray(t, dtype=np.float64)
    span = t[-1] - t[0]
    if form.window > span:
        raise ValueError(f"weak.window = {form.window} s is longer than the trajectory "
                         f"({span:.3g} s)")
    stride = form.stride if form.stride is not None else form.window / 2
    return np.arange(t[0], t[-1] - form.window + 1e-12 * max(span, 1.0), stride)


def _trapezoid(t: np.ndarray) -> np.ndarray:
    """``(S,)`` trapezoidal quadrature weights of the samples ``t``."""
    w = np.zeros_like(t)
    dt = np.diff(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def _test_functions(t: np.ndarray, w: np.ndarray, starts: np.ndarray, form: WeakForm
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``V, dV`` ``(M, S)`` of the windows starting at ``starts`` on samples ``t`` with
    quadrature weights ``w``: ``V[m, j] = w_j ψ_m(t_j)``, ``dV[m, j] = w_j ψ_m'(t_j)``."""
    h = form.window / 2
    s = (t[None, :] - (starts[:, None] + h)) / h
    inside = np.abs(s) < 1
    base = np.where(inside, 1 - s**2, 0.0)
    p = form.power
    return base**p * w, np.where(inside, p * base ** (p - 1) * (-2 * s / h), 0.0) * w


def window_weights(t: np.ndarray, form: WeakForm) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature-weighted test functions of one trajectory with sample times ``t`` ``(S,)``.

    Returns ``(V, dV)``, each ``(M, S)``: ``V[m, j] = w_j ψ_m(t_j)`` and
    ``dV[m, j] = w_j ψ_m'(t_j)`` with trapezoidal weights w, so Σ_j V[m, j] f(t_j) ≈ ∫ ψ_m f dt.
    Dense in S: for long recordings use :func:`window_batches`.
    """
    t = np.asarray(t, dtype=np.float64)
    return _test_functions(t, _trapezoid(t), window_starts(t, form), form)


def window_batches(t: np.ndarray, form: WeakForm, max_samples: int, max_windows: int = 32
                   ) -> list[tuple[slice, np.ndarray, np.ndarray]]:
    """The windows of one trajectory in consecutive batches, each of at most
    ``max_windows`` windows spanning at most ``max_samples`` samples (or one window, when a
    window alone spans more).

    Returns ``[(samples, V, dV)]``: the sample slice a batch covers and its test functions
    ``(M_b, S_b)`` on those samples. Concatenated over batches, the rows come in the same
    window order as :func:`window_weights`; memory is ``M_b · S_b`` per batch instead of
    ``M · S``, so it stays flat as the recording grows. (The test functions are dense over
    a batch's samples, so a batch of many windows would hold mostly zeros: ``max_windows``
    bounds that waste, while the samples shared by neighbouring batches, about one window
    per batch, are few.)
    """
    t = np.asarray(t, dtype=np.float64)
    w = _trapezoid(t)
    starts = window_starts(t, form)
    # samples each window touches (ψ vanishes at its ends, so one sample margin suffices)
    lo = np.maximum(np.searchsorted(t, starts, side="left") - 1, 0)
    hi = np.minimum(np.searchsorted(t, starts + form.window, side="right") + 1, len(t))
    batches, m0 = [], 0
    while m0 < len(starts):
        m1 = m0 + 1
        while (m1 < len(starts) and m1 - m0 < max_windows
               and hi[m1] - lo[m0] <= max_samples):
            m1 += 1
        sl = slice(int(lo[m0]), int(hi[m1 - 1]))
        V, dV = _test_functions(t[sl], w[sl], starts[m0:m1], form)
        batches.append((sl, V, dV))
        m0 = m1
    return batches


def _weak_block(lagrangian: Library, rayleigh: Library | None, forces, V: torch.Tensor,
                dV: torch.Tensor, q: torch.Tensor, qd: torch.Tensor, tau, u, t: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Weak rows of G trajectories sharing one batch of test functions ``V, dV`` ``(M, S)``.

    ``q, qd, tau`` ``(G, S, n)``, ``u`` ``(G, S, n_u)`` or None, ``t`` ``(G, S)``.
    Returns Θ ``(G, M, n, m)`` and y ``(G, M, n)``.
    """
    G, S, n = q.shape
    qf, qdf = q.reshape(-1, n), qd.reshape(-1, n)

    def lagrangian_block(lib):
        dphi_dqd = unit_jvps(lambda v: lib(qf, v), qdf).reshape(n, G, S, -1)
        dphi_dq = unit_jvps(lambda x: lib(x, qdf), qf).reshape(n, G, S, -1)
        return -(torch.einsum("ms,igsp->gmip", dV, dphi_dqd)
                 + torch.einsum("ms,igsp->gmip", V, dphi_dq))

    def rayleigh_block(lib):
        dpsi = unit_jvps(lambda v: lib(qf, v), qdf).reshape(n, G, S, -1)
        return torch.einsum("ms,igsp->gmip", V, dpsi)

    # part by part, remembered: the diagnosis refits the same declared part many times
    blocks = [per_part(lagrangian, "weak_lagrangian", lagrangian_block, (V, dV, q, qd))]
    if rayleigh is not None and len(rayleigh):
        blocks.append(per_part(rayleigh, "weak_rayleigh", rayleigh_block, (V, q, qd)))
    if forces is not None and len(forces):
        uf = u.reshape(G * S, -1) if u is not None else None
        cols = forces.columns(qf, qdf, uf, t.reshape(-1)).reshape(G, S, n, -1)
        blocks.append(torch.einsum("ms,gsik->gmik", V, cols))
    theta = torch.cat(blocks, dim=-1)
    if tau is not None:
        y = torch.einsum("ms,gsi->gmi", V, tau)
    else:
        y = torch.zeros(theta.shape[:3], dtype=q.dtype, device=q.device)
    return theta, y


def weak_rows(lagrangian: Library, rayleigh: Library | None, t: np.ndarray, q: torch.Tensor,
              qd: torch.Tensor, tau: torch.Tensor | None, form: WeakForm,
              forces=None, u: torch.Tensor | None = None, chunk_size: int = 100_000
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Weak rows of one trajectory: Θ ``(M·n, p + h + k)`` and y ``(M·n,)``, window-major.

    ``t`` ``(S,)``, ``q``, ``qd``, ``tau`` ``(S, n)``; ``forces`` a ForceLibrary (k terms)
    reading the input signals ``u`` ``(S, n_u)``. Built ``chunk_size`` samples at a time.
    """
    tt = torch.as_tensor(t, dtype=q.dtype, device=q.device)
    thetas, ys = [], []
    for sl, V, dV in window_batches(t, form, chunk_size):
        V, dV = (torch.as_tensor(a, dtype=q.dtype, device=q.device) for a in (V, dV))
        th, y = _weak_block(lagrangian, rayleigh, forces, V, dV, q[None, sl], qd[None, sl],
                            None if tau is None else tau[None, sl],
                            None if u is None else u[None, sl], tt[None, sl])
        thetas.append(th.reshape(-1, th.shape[-1]))
        ys.append(y.reshape(-1))
    return torch.cat(thetas), torch.cat(ys)


def _weak_batches(lagrangian: Library, rayleigh: Library | None, data, form: WeakForm,
                  dtype, device, forces, chunk_size: int):
    """The weak rows of every trajectory of ``data``, in blocks of about ``chunk_size``
    samples: batches of windows along time, times groups of trajectories. When all
    trajectories share one relative time grid (simulated data), one set of test functions
    serves a whole group; otherwise each trajectory takes its own.

    Yields ``(members, m0, M, theta, y, cut)``: the trajectory indices of the block, the
    index of its first window and the number of windows per trajectory, Θ ``(T_b, M_b, n,
    m)`` and y ``(T_b, M_b, n)``, and ``removed`` ``(T_b, M_b)``: the rank each window's
    rows lost to a rate held in it (``data.held``; the rows are projected off it, see
    :mod:`lsindy_torch.regression.held_rates`), or None when nothing is held.
    """
    if data.qd is None:
        raise ValueError("the weak form needs velocities: measure or estimate q̇ first")
    as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
    rel = data.t - data.t[:, :1]
    shared = np.allclose(rel, rel[0], rtol=0, atol=1e-12 * max(1.0, float(np.abs(rel).max())))
    grids = [(data.t[0], np.arange(data.n_trajectories))] if shared else \
        [(data.t[k], np.array([k])) for k in range(data.n_trajectories)]
    for t_grid, members in grids:
        M, m0 = len(window_starts(t_grid, form)), 0
        for sl, V, dV in window_batches(t_grid, form, chunk_size):
            V, dV = as_t(V), as_t(dV)
            step = max(1, chunk_size // (sl.stop - sl.start))
            for g0 in range(0, len(members), step):
                idx = members[g0:g0 + step]
                pick = lambda a: as_t(a[idx][:, sl]) if a is not None else None
                theta, y = _weak_block(lagrangian, rayleigh, forces, V, dV, pick(data.q),
                                       pick(data.qd), pick(data.tau), pick(data.u),
                                       pick(data.t))
                removed = None
                if data.held is not None:
                    P, removed = window_projectors(pick(data.held), V)
                    theta = torch.einsum("tmij,tmjk->tmik", P, theta)
                    y = torch.einsum("tmij,tmj->tmi", P, y)
                yield idx, m0, M, theta, y, removed
            m0 += V.shape[0]


def accumulate_weak_normal_equations(lagrangian: Library, rayleigh: Library | None, data,
                                     form: WeakForm, dtype=torch.float64,
                                     device="cpu", forces=None,
                                     chunk_size: int = 100_000) -> NormalEquations:
    """ΘᵀΘ, Θᵀy, yᵀy of the weak rows of every trajectory of ``data`` (q and q̇ needed),
    with the columns of an optional ForceLibrary ``forces`` last, built in the blocks of
    :func:`_weak_batches`, so memory does not grow with the recording's length or the
    number of trajectories."""
    ne = None
    for _, _, _, theta, y, removed in _weak_batches(lagrangian, rayleigh, data, form, dtype,
                                                    device, forces, chunk_size):
        theta, y = theta.reshape(-1, theta.shape[-1]), y.reshape(-1)
        if ne is None:
            ne = NormalEquations.zeros(theta.shape[-1], theta.dtype, theta.device)
        ne.add(theta, y)
        if removed is not None:  # projected rows count by the rank they keep
            ne.n_rows -= int(removed.sum())
    return ne


def weak_group_normal_equations(lagrangian: Library, rayleigh: Library | None, data,
                                form: WeakForm, blocks: int = 1, dtype=torch.float64,
                                device="cpu", forces=None, chunk_size: int = 100_000
                                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normal equations per group of weak rows, built in the blocks of
    :func:`_weak_batches`. Groups: each trajectory of ``data`` cut into ``blocks``
    consecutive row blocks (row r of a trajectory's R = M·n window-major rows is in block
    ⌊r · blocks / R⌋, as :func:`~lsindy_torch.regression.rows.design_rows` assigns them),
    trajectory-major. Returns ``gram`` ``(g, m, m)``, ``rhs`` ``(g, m)``, ``yy`` ``(g,)``,
    ``n_rows`` ``(g,)`` with g = T · blocks.
    """
    n = data.n_dof
    g_total = data.n_trajectories * blocks
    gram = rhs = None
    yy = torch.zeros(g_total, dtype=dtype, device=device)
    counts = torch.zeros(g_total, dtype=torch.int64)
    for members, m0, M, theta, y, removed in _weak_batches(lagrangian, rayleigh, data, form,
                                                           dtype, device, forces, chunk_size):
        rows = torch.arange(m0 * n, (m0 + theta.shape[1]) * n)
        block = (rows * blocks) // (M * n)
        idx = torch.as_tensor(members)
        X = theta.reshape(theta.shape[0], -1, theta.shape[-1])   # (T_b, R_b, m)
        Y = y.reshape(y.shape[0], -1)                             # (T_b, R_b)
        if gram is None:
            m = X.shape[-1]
            gram = torch.zeros(g_total, m, m, dtype=dtype, device=device)
            rhs = torch.zeros(g_total, m, dtype=dtype, device=device)
        for b in torch.unique(block).tolist():
            sel = (block == b).to(X.device)
            Xb, Yb = X[:, sel], Y[:, sel]
            gid = (idx * blocks + b).to(X.device)
            gram.index_add_(0, gid, torch.einsum("tri,trj->tij", Xb, Xb))
            rhs.index_add_(0, gid, torch.einsum("tri,tr->ti", Xb, Yb))
            yy.index_add_(0, gid, (Yb * Yb).sum(dim=1))
            live = torch.full((len(idx),), int(sel.sum()))
            if removed is not None:  # rows of window w are rows w·n .. w·n + n − 1
                win = sel.reshape(-1, n)[:, 0].cpu()
                live = live - removed[:, win].sum(dim=1).round().to(torch.int64).cpu()
            counts.index_add_(0, gid.cpu(), live)
    return gram, rhs, yy, counts


def weak_rows_all(lagrangian: Library, rayleigh: Library | None, data, form: WeakForm,
                  dtype=torch.float64, forces=None, chunk_size: int = 100_000
                  ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Weak rows of every trajectory of ``data``, per trajectory ``(Θ (M·n, m), y (M·n,))``
    in the order :func:`weak_rows` gives them, built in the blocks of :func:`_weak_batches`."""
    thetas = [[] for _ in range(data.n_trajectories)]
    ys = [[] for _ in range(data.n_trajectories)]
    for members, _, _, theta, y, _ in _weak_batches(lagrangian, rayleigh, data, form, dtype,
                                                    "cpu", forces, chunk_size):
        for j, k in enumerate(members):
            thetas[k].append(theta[j].reshape(-1, theta.shape[-1]))
            ys[k].append(y[j].reshape(-1))
    return [(torch.cat(a), torch.cat(b)) for a, b in zip(thetas, ys)]
