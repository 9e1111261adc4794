"""Proximal gradient descent with an adaptive backtracking line search.

With trial step α_g = s·lr_g per group (s a solver-wide scale) and
x⁺ = prox_{αg}(x − α∇f(x)), accept x⁺ when the sufficient-decrease (majorisation)
condition holds:

    f(x⁺) ≤ f(x) + ∇f(x)ᵀ(x⁺ − x) + Σ_g ‖x⁺_g − x_g‖² / (2 α_g),

otherwise s ← shrink·s and retry. When f(x⁺) − f(x) is too small to be resolved in
floating point, the test is evaluated in its gradient form

    ½ (∇f(x⁺) − ∇f(x))ᵀ(x⁺ − x) ≤ Σ_g ‖x⁺_g − x_g‖² / (2 α_g)

(identical for quadratic f, and free of the cancellation). After an accepted step
s ← grow·s, so the step adapts upward to the local curvature instead of staying at the
smallest value ever needed (in the spirit of the adaptive methods of Latafat et al.
2024, ref. [29] of the paper).
Cost per step: 1 closure call plus one per rejected trial.
"""
from __future__ import annotations

import math
from typing import List

import torch
from torch import Tensor

from .base import Closure, ProximalOptimizer

__all__ = ["PGDLineSearch"]


class PGDLineSearch(ProximalOptimizer):
    """Proximal gradient with backtracking (shrink) and step growth after success.

    Args:
        params: parameters or param groups (keys ``lr``, ``l1``).
        lr: initial step size (each group's ``lr`` is scaled by the common factor s).
        l1: L1 weight (float, or tensor broadcastable to the parameter); 0 = unpenalised.
        shrink: factor in (0, 1) applied to s after a rejected trial.
        grow: factor ≥ 1 applied to s after an accepted step (1 = classic monotone
            backtracking whose step never increases).
        max_backtracks: rejected trials allowed per step before the step gives up
            (parameters left unchanged, ``stalled`` set).
        approx_rtol: the gradient form of the test is used when
            |f(x⁺) − f(x)| ≤ approx_rtol · max(1, |f(x)|).
    """

    def __init__(self, params, lr: float = 1.0, l1=0.0, shrink: float = 0.5, grow: float = 1.1,
                 max_backtracks: int = 60, approx_rtol: float = 1e-8) -> None:
        if not 0.0 < shrink < 1.0:
            raise ValueError(f"shrink must be in (0, 1), got {shrink}")
        if grow < 1.0:
            raise ValueError(f"grow must be ≥ 1, got {grow}")
        self.shrink, self.grow, self.max_backtracks = shrink, grow, int(max_backtracks)
        self.approx_rtol = float(approx_rtol)
        super().__init__(params, lr=lr, l1=l1)

    def _step(self, closure: Closure, xs: List[Tensor], f: float, grads: List[Tensor],
              F: float) -> None:
        gs = self.solver_state
        s = gs.get("scale", 1.0)
        lrs = [g["lr"] for g in self.param_groups for _ in g["params"]]
        # Below this |f(x⁺) − f(x)| the value test is unreliable (rounding of f, made worse
        # by cancellation in ½xᵀGx − bᵀx + c): switch to the gradient form, as Hager–Zhang's
        # approximate Wolfe conditions do (they use 1e-6).
        switch = self.approx_rtol * max(1.0, abs(f))
        for trial in range(self.max_backtracks + 1):
            x_new = self._prox_grad(xs, grads, s)
            d = [xn - x for xn, x in zip(x_new, xs)]
            sq = [float(torch.dot(di.reshape(-1), di.reshape(-1))) for di in d]
            if all(v == 0.0 for v in sq):
                gs["scale"] = s
                # First trial: x is a fixed point of the prox-gradient map, i.e.
                # stationary. After rejections it only means s·α·∇f fell below the
                # resolution of x: the search failed.
                self.stalled = trial > 0
                return
            self._set_params(x_new)
            f_new, g_new = self._evaluate_at(closure)
            quad = sum(v / (2.0 * s * lr) for v, lr in zip(sq, lrs))
            if not math.isfinite(f_new):
                ok = False  # NaN/inf at the trial point: step far too long
            elif abs(f_new - f) <= switch:
                # f(x⁺) − f(x) is lost in rounding, so the value test would pass or fail
                # at random (and random passes let s grow without bound). Use its
                # second-order equivalent from gradients, exact for quadratic f:
                # f(x⁺) − f(x) − ∇f(x)ᵀd ≈ ½ (∇f(x⁺) − ∇f(x))ᵀd.
                ok = 0.5 * sum(float(torch.dot((gn - g).reshape(-1), di.reshape(-1)))
                               for gn, g, di in zip(g_new, grads, d)) <= quad
            else:
                lin = sum(float(torch.dot(g.reshape(-1), di.reshape(-1)))
                          for g, di in zip(grads, d))
                ok = f_new <= f + lin + quad
            if ok:
                self._accept(x_new, f_new, g_new, set_params=False)
                gs["scale"] = s * self.grow
                return
            s *= self.shrink
        # Out of backtracks: stay at x (restore it; its cached f, ∇f remain valid).
        self._set_params(xs)
        gs["scale"] = s
        self.stalled = True
