"""FISTA, the fast iterative shrinkage-thresholding algorithm (Beck & Teboulle 2009).

With y_1 = x_0, t_1 = 1:

    x_k     = prox_{α g}(y_k − α ∇f(y_k))
    t_{k+1} = (1 + √(1 + 4 t_k²)) / 2
    y_{k+1} = x_k + ((t_k − 1)/t_{k+1}) (x_k − x_{k−1})

F(x_k) − F* = O(1/k²) for α ≤ 1/L, but F is not monotone. Optional function restart
(O'Donoghue & Candès 2015): when F(x_k) > F(x_{k−1}), set t ← 1 and y ← x_k.

Cost per step: one closure call at y_k (for ∇f) and one at x_k (for F(x_k), which the
caller monitors; it doubles as ∇f(y) when the next y equals x, i.e. after a restart).
"""
from __future__ import annotations

import math
from typing import List

from torch import Tensor

from .base import Closure, ProximalOptimizer

__all__ = ["FISTA"]


class FISTA(ProximalOptimizer):
    """Beck–Teboulle FISTA with constant step.

    Args:
        params: parameters or param groups (keys ``lr``, ``l1``).
        lr: step size α ≤ 1/L.
        l1: L1 weight (float, or tensor broadcastable to the parameter); 0 = unpenalised.
        restart: if True, reset the momentum whenever F increases (off by default: plain
            FISTA as in the paper's comparison).
    """

    def __init__(self, params, lr: float = 1.0, l1=0.0, restart: bool = False) -> None:
        self.restart = bool(restart)
        super().__init__(params, lr=lr, l1=l1)

    def _step(self, closure: Closure, xs: List[Tensor], f: float, grads: List[Tensor],
              F: float) -> None:
        params = self._params
        gs = self.solver_state
        t = gs.get("t", 1.0)
        if gs.get("y_is_x", True):
            # y = x: ∇f(y) is the cached ∇f(x), no closure call needed.
            ys, gy = xs, grads
        else:
            ys = [self.state[p]["y"] for p in params]
            self._set_params(ys)
            _, gy = self._evaluate_at(closure)
        x_new = self._prox_grad(ys, gy)
        self._set_params(x_new)
        f_new, g_new = self._evaluate_at(closure)
        F_new = self._accept(x_new, f_new, g_new, set_params=False)

        if self.restart and not F_new <= F + self._slack(F):
            gs["t"], gs["y_is_x"] = 1.0, True
            return
        t_next = (1.0 + math.sqrt(1.0 + 4.0 * t * t)) / 2.0
        beta = (t - 1.0) / t_next
        gs["t"] = t_next
        # beta = 0 on the first step (t_1 = 1): then y_2 = x_1 and ∇f is already cached.
        gs["y_is_x"] = beta == 0.0
        if beta != 0.0:
            for p, xn, x in zip(params, x_new, xs):
                self.state[p]["y"] = xn + beta * (xn - x)
