"""Proximal gradient descent (ISTA) with a fixed step.

    x_{k+1} = prox_{α g}(x_k − α ∇f(x_k)) = soft_threshold(x_k − α∇f(x_k), α w)

Converges for α < 2/L and decreases F monotonically for α ≤ 1/L (L the Lipschitz constant
of ∇f); the rate is O(1/k), linear when f is strongly convex on the active set.
Cost per step: one closure call (at x_{k+1}, which also supplies ∇f for the next step).
"""
from __future__ import annotations

from typing import List

from torch import Tensor

from .base import Closure, ProximalOptimizer

__all__ = ["PGD"]


class PGD(ProximalOptimizer):
    """Fixed-step proximal gradient descent.

    Args:
        params: parameters or param groups (keys ``lr``, ``l1``).
        lr: step size α, typically 1/L.
        l1: L1 weight (float, or tensor broadcastable to the parameter); 0 = unpenalised.
    """

    def __init__(self, params, lr: float = 1.0, l1=0.0) -> None:
        super().__init__(params, lr=lr, l1=l1)

    def _step(self, closure: Closure, xs: List[Tensor], f: float, grads: List[Tensor],
              F: float) -> None:
        x_new = self._prox_grad(xs, grads)
        self._set_params(x_new)
        f_new, g_new = self._evaluate_at(closure)
        self._accept(x_new, f_new, g_new, set_params=False)
