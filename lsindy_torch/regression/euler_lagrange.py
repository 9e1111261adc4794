"""The regression matrix Θ of the Euler–Lagrange residual (paper Eqs. 12–14).

For Lagrangian candidates φ_k and dissipation candidates ψ_j the residual of coordinate i at
one sample is linear in the coefficients (C, E)::

    Σ_k c_k (M_k q̈ + N_k q̇ − O_k)_i + Σ_j e_j (P_j)_i = τ_i

with M_k q̈ + N_k q̇ = d/dt ∂φ_k/∂q̇, O_k = ∂φ_k/∂q, P_j = ∂ψ_j/∂q̇. The time derivative is one
forward-mode jvp of z ↦ ∂φ/∂q̇(z) along ż = (q̇, q̈), and ∂φ/∂q̇_i itself is a jvp along the
unit velocity direction e_i, so no Hessian is formed: 2n nested jvps give all p columns of all
n coordinates for the whole batch (libraries are sample-wise, so a batched tangent gives each
sample's own directional derivative).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from ..library.base import Library, jvp, unit_jvps

__all__ = ["lagrangian_columns", "generic_lagrangian_columns", "euler_lagrange_parts",
           "rayleigh_columns", "regression_matrix", "NormalEquations",
           "accumulate_normal_equations"]


def _unit(x: torch.Tensor, i: int) -> torch.Tensor:
    e = torch.zeros_like(x)
    e[..., i] = 1.0
    return e


def lagrangian_columns(library: Library, q: torch.Tensor, qd: torch.Tensor,
                       qdd: torch.Tensor) -> torch.Tensor:
    """Euler–Lagrange columns ``(N, n, p)``: ``d/dt ∂φ_k/∂q̇_i − ∂φ_k/∂q_i``.

    ``q, qd, qdd``: ``(N, n)``. A library may provide a faster ``euler_lagrange_columns``
    of its own (structured libraries do); :func:`generic_lagrangian_columns` is the
    reference for any library.
    """
    fast = getattr(library, "euler_lagrange_columns", None)
    if fast is not None:
        return fast(q, qd, qdd)
    return generic_lagrangian_columns(library, q, qd, qdd)


def euler_lagrange_parts(library: Library, q: torch.Tensor, qd: torch.Tensor,
                         qdd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two parts of every Euler–Lagrange column, each ``(N, n, p)``:
    ``d/dt ∂φ_k/∂q̇_i`` and ``∂φ_k/∂q_i``, by nested jvps (any sample-wise library)."""
    ddts, dqs = [], []
    for i in range(q.shape[-1]):
        e = _unit(qd, i)

        def dphi_dqd_i(q_, qd_, e=e):
            return jvp(lambda v: library(q_, v), (qd_,), (e,))[1]

        ddts.append(jvp(dphi_dqd_i, (q, qd), (qd, qdd))[1])
        dqs.append(jvp(lambda u: library(u, qd), (q,), (_unit(q, i),))[1])
    return torch.stack(ddts, dim=1), torch.stack(dqs, dim=1)


def generic_lagrangian_columns(library: Library, q: torch.Tensor, qd: torch.Tensor,
                               qdd: torch.Tensor) -> torch.Tensor:
    """Euler–Lagrange columns ``(N, n, p)`` of any sample-wise library by nested jvps."""
    ddt, dq = euler_lagrange_parts(library, q, qd, qdd)
    return ddt - dq


def rayleigh_columns(library: Library, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
    """Dissipation columns ``(N, n, h)``: ``(P_j)_i = ∂ψ_j/∂q̇_i`` (one jvp, vmapped over the n
    unit directions)."""
    return unit_jvps(lambda v: library(q, v), qd).transpose(0, 1)


def regression_matrix(lagrangian: Library, rayleigh: Library | None, q: torch.Tensor,
                      qd: torch.Tensor, qdd: torch.Tensor,
                      forces: Sequence[torch.Tensor] = ()) -> torch.Tensor:
    """Θ ``(N, n, p + h + f)``: Lagrangian columns, then dissipation columns, then any extra
    generalised-force columns given as ``(N, n, f_i)`` tensors (inputs with unknown gains,
    added effects)."""
    blocks = [lagrangian_columns(lagrangian, q, qd, qdd)]
    if rayleigh is not None and len(rayleigh):
        blocks.append(rayleigh_columns(rayleigh, q, qd))
    blocks.extend(forces)
    return torch.cat(blocks, dim=-1)


@dataclass
class NormalEquations:
    """Sufficient statistics of a least-squares problem ‖Θx − y‖², accumulated over rows.

    ``gram`` = ΘᵀΘ ``(m, m)``, ``rhs`` = Θᵀy ``(m,)``, ``yy`` = yᵀy over ``n_rows`` rows.
    """

    gram: torch.Tensor
    rhs: torch.Tensor
    yy: torch.Tensor
    n_rows: int

    def add(self, theta: torch.Tensor, y: torch.Tensor) -> None:
        """Add rows ``theta`` ``(r, m)`` and ``y`` ``(r,)``."""
        self.gram += theta.T @ theta
        self.rhs += theta.T @ y
        self.yy += y @ y
        self.n_rows += theta.shape[0]

    def merge(self, other: "NormalEquations") -> "NormalEquations":
        """The statistics of both sets of rows together."""
        return NormalEquations(self.gram + other.gram, self.rhs + other.rhs,
                               self.yy + other.yy, self.n_rows + other.n_rows)

    @classmethod
    def zeros(cls, m: int, dtype: torch.dtype, device: torch.device | str) -> "NormalEquations":
        z = lambda *s: torch.zeros(*s, dtype=dtype, device=device)
        return cls(z(m, m), z(m), z(()), 0)


def accumulate_normal_equations(lagrangian: Library, rayleigh: Library | None,
                                q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor,
                                tau: torch.Tensor | None = None, chunk_size: int = 50_000,
                                forces=None, held: torch.Tensor | None = None
                                ) -> NormalEquations:
    """ΘᵀΘ, Θᵀτ and τᵀτ built chunk by chunk over samples, so memory does not grow with N.

    ``forces``: optional callable ``(slice) -> (N_chunk, n, f)`` giving extra force columns
    for the samples in the slice (generalised forces with learned gains). ``held``
    ``(N, n)``: the unit rate held at each sample (zeros: none); each sample's equations are
    projected off it (:mod:`lsindy_torch.regression.held_rates`).
    """
    N = q.shape[0]
    ne = None
    for start in range(0, N, chunk_size):
        sl = slice(start, min(N, start + chunk_size))
        extra = [forces(sl)] if forces is not None else []
        theta = regression_matrix(lagrangian, rayleigh, q[sl], qd[sl], qdd[sl], extra)
        theta = theta.reshape(-1, theta.shape[-1])
        y = tau[sl].reshape(-1) if tau is not None else torch.zeros_like(theta[:, 0])
        if held is not None:
            from .held_rates import sample_projectors
            n = q.shape[1]
            P = sample_projectors(held[sl].to(theta.dtype))                  # (N_c, n, n)
            theta = torch.einsum("sij,sjk->sik", P, theta.reshape(-1, n, theta.shape[-1]))
            y = torch.einsum("sij,sj->si", P, y.reshape(-1, n)).reshape(-1)
            theta = theta.reshape(-1, theta.shape[-1])
        if ne is None:
            ne = NormalEquations.zeros(theta.shape[-1], theta.dtype, theta.device)
        ne.add(theta, y)
        if held is not None:
            ne.n_rows -= int((held[sl].abs().sum(-1) > 0).sum())
    return ne
