"""The initial state of a rollout estimated from the measured positions that follow it.

A validation rollout started from a smoother's q̇ inherits that estimate's error, and with
friction the error does not decay: a cart that sticks and slips under Coulomb friction,
started 0.076–0.091 m/s off (σ = 1e-2 on q at 50 Hz), breaks away at other times, and the exact
model then rolls out worse than a viscous stand-in (held-out x RMSE 0.066 against 0.040;
from fitted starts 0.006 against 0.046: scripts/rollout_starts.py). As system
identification tools do when they compare a model with data, the start z₀ = (q₀, q̇₀) is
instead the one whose rollout fits the first samples best::

    z₀ = argmin_z Σ_{s ≤ S_w} Σ_i ((q_i(t_s; z) − q_i^data(t_s)) / w_i)²

(angles wrapped), by Levenberg–Marquardt from the smoothed state, with a forward-difference
Jacobian from one batched rollout of 2n + 1 states per iteration. The model is fixed: every
model compared gets the same chance to be started well.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import torch

from .rollout import rollout
from .rollout_metrics import wrapped_difference

__all__ = ["fit_initial_state"]


def fit_initial_state(model, t, q_data, q0, qd0, scale, angles: Sequence[bool] | None = None,
                      u: Callable | None = None, method: str = "rk4",
                      options: dict | None = None, iters: int = 6,
                      rtol: float = 1e-3
                      ) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(q₀ (n,), q̇₀ (n,), info)`` minimising the weighted squared rollout error over the
    grid ``t`` ``(S,)`` against ``q_data`` ``(S, n)``, each coordinate's error divided by
    ``scale`` ``(n,)``; started from ``q0``, ``qd0`` ``(n,)``. ``u``: the inputs ``u(t)``
    ``(1, n_u)`` the model reads (None: none). ``info``: {cost_start, cost, iterations}.
    Where a rollout of the start does not reach the window's end the start is returned as
    it is; a step is kept only when it lowers the cost, and the iterations (at most
    ``iters``) stop once one lowers it by less than ``rtol`` of itself."""
    q_data = torch.as_tensor(np.asarray(q_data), dtype=torch.float64)
    tt = torch.as_tensor(np.asarray(t), dtype=torch.float64)
    w = torch.as_tensor(np.asarray(scale, dtype=float), dtype=torch.float64).clamp_min(1e-12)
    z = torch.cat([torch.as_tensor(np.asarray(q0), dtype=torch.float64),
                   torch.as_tensor(np.asarray(qd0), dtype=torch.float64)])
    n, S = q_data.shape[1], q_data.shape[0]
    # perturbations well above the fixed-step solver's rounding, small next to the state
    h = 1e-6 * torch.cat([w, w / max(float(tt[-1] - tt[0]), 1e-9)])

    def residuals(Z: torch.Tensor) -> torch.Tensor | None:
        """``(B, S·n)`` weighted errors of the states ``Z`` ``(B, 2n)``; None if any stops."""
        B = Z.shape[0]
        ub = None if u is None else (lambda s: u(s).expand(B, -1))
        res = rollout(model, Z[:, :n], Z[:, n:], tt, u=ub, method=method, options=options)
        if res.q.shape[1] < S:
            return None
        return (wrapped_difference(q_data, res.q, angles) / w).reshape(B, -1)

    def linearised(z: torch.Tensor):
        """(r, J, cost) at ``z`` from one batched rollout of z and its 2n perturbations."""
        R = residuals(torch.cat([z[None], z[None] + torch.diag(h)]))
        if R is None:
            return None
        return R[0], ((R[1:] - R[0]) / h[:, None]).T, float(R[0] @ R[0])

    here = linearised(z)
    if here is None:
        return np.asarray(q0), np.asarray(qd0), {"cost_start": float("inf"),
                                                 "cost": float("inf"), "iterations": 0}
    r, J, cost = here
    cost0, mu, it = cost, 1e-3, 0
    for it in range(1, iters + 1):
        A, g = J.T @ J, J.T @ r
        # each trial is linearised at once: when it is kept, its Jacobian is the next one
        for _ in range(6):
            step = torch.linalg.solve(A + mu * torch.diag(A.diagonal().clamp_min(1e-12)), -g)
            trial = linearised(z + step)
            if trial is not None and trial[2] < cost:
                break
            mu *= 10
        else:
            break
        z, mu = z + step, max(mu / 3, 1e-9)
        (r, J, cost_new), previous = trial, cost
        cost = cost_new
        if previous - cost < rtol * previous:
            break
    return (z[:n].numpy(), z[n:].numpy(),
            {"cost_start": cost0, "cost": cost, "iterations": it})
