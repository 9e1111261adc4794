"""How well a rollout of the learned model follows the truth.

All functions take trajectories ``(B, S, n)`` (or one ``(S, n)``) as tensors or arrays and
compare over the *common horizon*: the first ``min(S_true, S_learned)`` samples, since a
rollout that stopped early (blow-up, singular mass matrix) is shorter than the truth.
Differences of angle coordinates are wrapped to (−π, π]: θ and θ + 2π are the same pose.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch.func import grad

__all__ = ["wrapped_difference", "rmse_per_coordinate", "time_in_band", "learned_energy",
           "energy_drift"]


def _as_batch(x) -> torch.Tensor:
    x = torch.as_tensor(x, dtype=torch.float64)
    return x[None] if x.ndim == 2 else x


def wrapped_difference(q_true, q_learned, angles: Sequence[bool] | None = None) -> torch.Tensor:
    """``q_learned − q_true`` ``(B, S, n)`` over the common horizon; for angle coordinates
    wrapped to (−π, π] as ``d − 2π ⌈(d − π) / 2π⌉``."""
    a, b = _as_batch(q_true), _as_batch(q_learned)
    S = min(a.shape[1], b.shape[1])
    d = b[:, :S] - a[:, :S]
    if angles is not None and any(angles):
        mask = torch.as_tensor([bool(x) for x in angles], device=d.device)
        wrapped = d - 2.0 * math.pi * torch.ceil((d - math.pi) / (2.0 * math.pi))
        d = torch.where(mask, wrapped, d)
    return d


def rmse_per_coordinate(q_true, q_learned, angles: Sequence[bool] | None = None) -> torch.Tensor:
    """``(n,)`` root-mean-square error per coordinate, over trajectories and the common
    horizon: ``sqrt(mean_{b,k} (q̂_bkj − q_bkj)²)``."""
    return wrapped_difference(q_true, q_learned, angles).pow(2).mean(dim=(0, 1)).sqrt()


def time_in_band(t, q_true, q_learned, tolerance, angles: Sequence[bool] | None = None
                 ) -> torch.Tensor:
    """``(B,)`` time from ``t[0]`` until the rollout first leaves the band ``|q̂_j − q_j| <= tol_j``.

    ``t`` ``(S,)`` sample times; ``tolerance`` one number or one per coordinate ``(n,)``.
    The exit is placed by linear interpolation of ``|error_j| / tol_j`` between the last
    sample inside and the first outside (exact for an error growing linearly in time);
    ``0`` if it starts outside. A trajectory that never leaves gets the whole common
    horizon ``t[S−1] − t[0]``, so with a rollout that stopped early the band time is at
    most the time it reached.
    """
    d = wrapped_difference(q_true, q_learned, angles).abs()
    B, S, n = d.shape
    t = torch.as_tensor(t, dtype=torch.float64).reshape(-1)[:S]
    tol = torch.as_tensor(tolerance, dtype=torch.float64).expand(n)
    if not bool((tol > 0).all()):
        raise ValueError(f"tolerance must be > 0, got {tol.tolist()}")
    r = d / tol  # (B, S, n): the band is r <= 1
    out = torch.full((B,), float(t[-1] - t[0]), dtype=torch.float64)
    for b in range(B):
        for j in range(n):
            outside = torch.nonzero(r[b, :, j] > 1.0)
            if not len(outside):
                continue
            k = int(outside[0])
            if k == 0:
                exit_t = t[0]
            else:  # r crosses 1 between samples k−1 (inside) and k (outside)
                r0, r1 = r[b, k - 1, j], r[b, k, j]
                exit_t = t[k - 1] + (1.0 - r0) / (r1 - r0) * (t[k] - t[k - 1])
            out[b] = torch.minimum(out[b], exit_t - t[0])
    return out


def _energy_parts(model, q, qd) -> tuple[torch.Tensor, torch.Tensor]:
    """``(q̇·∂L/∂q̇, L)``, each ``(...)``, at states ``(..., n)``."""
    q, qd = torch.as_tensor(q, dtype=torch.float64), torch.as_tensor(qd, dtype=torch.float64)
    shape, n = q.shape[:-1], q.shape[-1]
    q, qd = q.reshape(-1, n), qd.reshape(-1, n)
    L_sum = lambda q_, qd_: model.lagrangian(q_, qd_).sum()  # samplewise: the sum is harmless
    with torch.no_grad():
        p = grad(L_sum, argnums=1)(q, qd)
        return (qd * p).sum(-1).reshape(shape), model.lagrangian(q, qd).reshape(shape)


def learned_energy(model, q, qd) -> torch.Tensor:
    """``(...)`` energy of the learned Lagrangian, ``E = q̇·∂L/∂q̇ − L``, at states ``(..., n)``."""
    qdp, L = _energy_parts(model, q, qd)
    return qdp - L


def energy_drift(model, q, qd) -> torch.Tensor:
    """``(B,)`` largest relative change of the learned energy along each rollout ``(B, S, n)``::

        max_k |E_k − E_0| / max(|E_0|, max_k |q̇_k·∂L/∂q̇_k|),   E = q̇·∂L/∂q̇ − L

    The second scale (= 2 T_max for a quadratic kinetic energy) keeps the ratio meaningful
    where E_0 is near zero, which depends only on the arbitrary constant in L. Meaningful
    when the truth is conservative (no dissipation, no input): then a good model conserves
    E up to the integration error.
    """
    qdp, L = _energy_parts(model, _as_batch(q), _as_batch(qd))  # (B, S)
    E = qdp - L
    scale = torch.maximum(E[:, 0].abs(), qdp.abs().amax(dim=1))
    return (E - E[:, :1]).abs().amax(dim=1) / scale.clamp_min(torch.finfo(E.dtype).tiny)
