"""Equations with a constraint force in them: a joint held by static friction.

While a joint sticks, its friction is whatever holds it (|F| ≤ μ_s), not μ·sign(rate): an
unknown force λ·w along the held rate r = w·q̇ (w = e_j for a coordinate, e_i − e_{i−1}
for a joint between two links in absolute angles) enters the Euler–Lagrange equations as
λ w. Projecting each equation vector E (one entry per coordinate) onto the complement of
w, P E with P = I − ŵŵᵀ, removes λ and keeps everything else the sample says: a cart stuck
on its slide loses its x row and keeps the pole's; a stuck elbow keeps θ̇1's and θ̇2's
sum, the equation of the two links swinging as one.

``Trajectories.held`` ``(T, S, n)`` holds, per sample, the unit weight vector ŵ of the held
rate (zeros where none is). A weak-form row integrates a window: it is projected onto the
complement of every rate held anywhere in its window.
"""
from __future__ import annotations

import torch

__all__ = ["window_projectors", "sample_projectors"]


def window_projectors(held: torch.Tensor, V: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Projectors ``(T, M, n, n)`` of each window's rows, and the rank each removes
    ``(T, M)``, for held rates ``held`` ``(T, S, n)`` and test functions ``V`` ``(M, S)``:
    P = I − U Uᵀ with U an orthonormal basis of the rates held in the window's support."""
    touch = (V != 0).to(held.dtype)
    A = torch.einsum("ms,tsi,tsj->tmij", touch, held, held)
    ev, U = torch.linalg.eigh(A)
    on = (ev > 1e-6).to(held.dtype)           # a held unit rate gives an eigenvalue ≥ ~1
    P = torch.eye(held.shape[-1], dtype=held.dtype, device=held.device) - torch.einsum(
        "tmik,tmk,tmjk->tmij", U, on, U)
    return P, on.sum(-1)


def sample_projectors(held: torch.Tensor) -> torch.Tensor:
    """``(N, n, n)``: I − ŵŵᵀ per sample, for held rates ``held`` ``(N, n)`` (unit or 0)."""
    return torch.eye(held.shape[-1], dtype=held.dtype, device=held.device) - torch.einsum(
        "si,sj->sij", held, held)
