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

from .euler_lagrange import NormalEquations, unit_jvps
from .library.base import Library

__all__ = ["WeakForm", "window_weights", "weak_rows", "accumulate_weak_normal_equations"]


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


def window_weights(t: np.ndarray, form: WeakForm) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature-weighted test functions of one trajectory with sample times ``t`` ``(S,)``.

    Returns ``(V, dV)``, each ``(M, S)``: ``V[m, j] = w_j ψ_m(t_j)`` and
    ``dV[m, j] = w_j ψ_m'(t_j)`` with trapezoidal weights w, so Σ_j V[m, j] f(t_j) ≈ ∫ ψ_m f dt.
    """
    form.validate()
    t = np.asarray(t, dtype=np.float64)
    span = t[-1] - t[0]
    if form.window > span:
        raise ValueError(f"weak.window = {form.window} s is longer than the trajectory "
                         f"({span:.3g} s)")
    stride = form.stride if form.stride is not None else form.window / 2
    starts = np.arange(t[0], t[-1] - form.window + 1e-12 * max(span, 1.0), stride)
    w = np.zeros_like(t)
    dt = np.diff(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    h = form.window / 2
    s = (t[None, :] - (starts[:, None] + h)) / h  # (M, S)
    inside = np.abs(s) < 1
    base = np.where(inside, 1 - s**2, 0.0)
    p = form.power
    V = base**p * w
    dV = np.where(inside, p * base ** (p - 1) * (-2 * s / h), 0.0) * w
    return V, dV


def weak_rows(lagrangian: Library, rayleigh: Library | None, t: np.ndarray, q: torch.Tensor,
              qd: torch.Tensor, tau: torch.Tensor | None, form: WeakForm,
              forces=None, u: torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Weak rows of one trajectory: Θ ``(M·n, p + h + k)`` and y ``(M·n,)``.

    ``t`` ``(S,)``, ``q``, ``qd``, ``tau`` ``(S, n)``; ``forces`` a ForceLibrary (k terms)
    reading the input signals ``u`` ``(S, n_u)``.
    """
    V, dV = (torch.as_tensor(a, dtype=q.dtype, device=q.device)
             for a in window_weights(t, form))
    dphi_dqd = unit_jvps(lambda v: lagrangian(q, v), qd)  # (n, S, p)
    dphi_dq = unit_jvps(lambda u: lagrangian(u, qd), q)   # (n, S, p)
    blocks = [-(torch.einsum("ms,isp->mip", dV, dphi_dqd)
                + torch.einsum("ms,isp->mip", V, dphi_dq))]
    if rayleigh is not None and len(rayleigh):
        dpsi = unit_jvps(lambda v: rayleigh(q, v), qd)
        blocks.append(torch.einsum("ms,isp->mip", V, dpsi))
    if forces is not None and len(forces):
        cols = forces.columns(q, qd, u, torch.as_tensor(t, dtype=q.dtype, device=q.device))
        blocks.append(torch.einsum("ms,sik->mik", V, cols))
    theta = torch.cat(blocks, dim=-1)  # (M, n, m)
    y = V @ tau if tau is not None else torch.zeros(theta.shape[:2], dtype=q.dtype,
                                                     device=q.device)
    return theta.reshape(-1, theta.shape[-1]), y.reshape(-1)


def accumulate_weak_normal_equations(lagrangian: Library, rayleigh: Library | None, data,
                                     form: WeakForm, dtype=torch.float64,
                                     device="cpu", forces=None) -> NormalEquations:
    """ΘᵀΘ, Θᵀy, yᵀy of the weak rows of every trajectory of ``data`` (q and q̇ needed),
    with the columns of an optional ForceLibrary ``forces`` last.

    When all trajectories share one relative time grid (simulated data), the library
    derivatives are taken for all samples at once and one set of test functions serves every
    trajectory; otherwise trajectory by trajectory.
    """
    if data.qd is None:
        raise ValueError("the weak form needs velocities: measure or estimate q̇ first")
    as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
    rel = data.t - data.t[:, :1]
    if np.allclose(rel, rel[0], rtol=0, atol=1e-12 * max(1.0, float(np.abs(rel).max()))):
        T, S, n = data.q.shape
        V, dV = (as_t(a) for a in window_weights(data.t[0], form))
        q, qd = as_t(data.flat("q")), as_t(data.flat("qd"))
        dphi_dqd = unit_jvps(lambda v: lagrangian(q, v), qd).reshape(n, T, S, -1)
        dphi_dq = unit_jvps(lambda u: lagrangian(u, qd), q).reshape(n, T, S, -1)
        blocks = [-(torch.einsum("ms,itsp->tmip", dV, dphi_dqd)
                    + torch.einsum("ms,itsp->tmip", V, dphi_dq))]
        if rayleigh is not None and len(rayleigh):
            dpsi = unit_jvps(lambda v: rayleigh(q, v), qd).reshape(n, T, S, -1)
            blocks.append(torch.einsum("ms,itsp->tmip", V, dpsi))
        if forces is not None and len(forces):
            u = as_t(data.flat_inputs()) if data.u is not None else None
            cols = forces.columns(q, qd, u, as_t(data.flat("t"))).reshape(T, S, n, -1)
            blocks.append(torch.einsum("ms,tsik->tmik", V, cols))
        theta = torch.cat(blocks, dim=-1).reshape(-1, sum(b.shape[-1] for b in blocks))
        if data.tau is not None:
            y = torch.einsum("ms,tsi->tmi", V, as_t(data.tau)).reshape(-1)
        else:
            y = torch.zeros(theta.shape[0], dtype=dtype, device=device)
        ne = NormalEquations.zeros(theta.shape[-1], theta.dtype, theta.device)
        ne.add(theta, y)
        return ne
    ne = None
    for k in range(data.n_trajectories):
        tau = as_t(data.tau[k]) if data.tau is not None else None
        u = as_t(data.u[k]) if data.u is not None else None
        theta, y = weak_rows(lagrangian, rayleigh, data.t[k], as_t(data.q[k]), as_t(data.qd[k]),
                             tau, form, forces, u)
        if ne is None:
            ne = NormalEquations.zeros(theta.shape[-1], theta.dtype, theta.device)
        ne.add(theta, y)
    return ne
