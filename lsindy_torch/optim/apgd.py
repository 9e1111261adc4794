"""Monotone accelerated proximal gradient (APGD), Li & Lin 2015, Algorithm 1, with restart.

With x_1 = z_1 = x_0, t_0 = 0, t_1 = 1 and step α:

    y_k     = x_k + (t_{k−1}/t_k)(z_k − x_k) + ((t_{k−1} − 1)/t_k)(x_k − x_{k−1})
    z_{k+1} = prox_{α g}(y_k − α ∇f(y_k))                    (accelerated candidate)
    v_{k+1} = prox_{α g}(x_k − α ∇f(x_k))                    (plain prox-gradient, the monitor)
    t_{k+1} = (√(4 t_k² + 1) + 1) / 2
    x_{k+1} = z_{k+1} if F(z_{k+1}) ≤ F(v_{k+1}) else v_{k+1}

so F(x_{k+1}) ≤ F(v_{k+1}) ≤ F(x_k): monotone, O(1/k²) for convex problems and every
accumulation point critical for nonconvex ones (Li & Lin 2015, Theorems 1–2).

Additions, each of which keeps that monotonicity:
* restart — reset to the initial state (t_{k−1} = 0, t_k = 1, z = x, so y = x) when
  the momentum misbehaves: ``"function"`` when z is rejected (F(z) > F(v)),
  ``"gradient"`` additionally when the extrapolation opposes progress,
  (y_k − z_{k+1})ᵀ(z_{k+1} − x_k) > 0 (O'Donoghue & Candès 2015). ``None``: Algorithm 1.
* ``delta`` — if set, accept z without computing v when it already decreases enough,
  F(z) ≤ F(x_k) − δ‖z − y_k‖² (the sufficient-descent monitor of Li & Lin's Algorithm 2,
  here with reference F(x_k)); saves one closure call per accepted step.
* a step safeguard — if even v increases F (beyond rounding), the step was larger than
  1/L: halve it (persistently) and recompute v.

Cost per step: 3 closure calls (y, z, v) while accelerating; 2 with ``delta`` when z is
accepted; 1 right after a restart (y = x, so z = v and ∇f(y) is cached).
"""
from __future__ import annotations

import math
from typing import List, Optional

import torch
from torch import Tensor

from .base import Closure, ProximalOptimizer

__all__ = ["APGD"]


def _dot(a: List[Tensor], b: List[Tensor]) -> float:
    return sum(float(torch.dot(u.reshape(-1), v.reshape(-1))) for u, v in zip(a, b))


class APGD(ProximalOptimizer):
    """Li & Lin monotone APG with restart.

    Args:
        params: parameters or param groups (keys ``lr``, ``l1``).
        lr: step size α ≤ 1/L (Li & Lin allow α_x, α_y < 1/L; one α is used for both).
        l1: L1 weight (float, or tensor broadcastable to the parameter); 0 = unpenalised.
        restart: ``"gradient"`` (default), ``"function"`` or ``None`` (see module doc).
        delta: sufficient-descent constant δ ≥ 0 for skipping v, or ``None`` to always
            compute v as in Algorithm 1.
        max_backtracks: step halvings the safeguard may do in one step before giving up
            (parameters unchanged, ``stalled`` set).
    """

    def __init__(self, params, lr: float = 1.0, l1=0.0, restart: Optional[str] = "gradient",
                 delta: Optional[float] = None, max_backtracks: int = 30) -> None:
        if restart not in ("gradient", "function", None):
            raise ValueError(f"restart must be 'gradient', 'function' or None, got {restart!r}")
        if delta is not None and not delta >= 0:
            raise ValueError(f"delta must be None or ≥ 0, got {delta}")
        self.restart, self.delta, self.max_backtracks = restart, delta, int(max_backtracks)
        super().__init__(params, lr=lr, l1=l1)

    def _step(self, closure: Closure, xs: List[Tensor], f: float, grads: List[Tensor],
              F: float) -> None:
        params = self._params
        gs = self.solver_state
        s = gs.get("scale", 1.0)
        t_prev, t = gs.get("t_prev", 0.0), gs.get("t", 1.0)
        # Which terms of y_k vanish: z_k = x_k whenever z was accepted (or at a restart);
        # t_{k−1} = 1 kills the x_k − x_{k−1} term, x_{k−1} = x_k also does.
        z_is_x = gs.get("z_is_x", True)
        c1 = 0.0 if z_is_x else t_prev / t
        c2 = 0.0 if gs.get("xprev_is_x", True) else (t_prev - 1.0) / t
        y_is_x = c1 == 0.0 and c2 == 0.0

        # --- accelerated candidate z_{k+1} from y_k
        if y_is_x:
            ys, gy = xs, grads
        else:
            ys = []
            for p, x in zip(params, xs):
                st = self.state[p]
                # x + c1 (z − x) is lerp(x, z, c1): one kernel instead of three.
                y = torch.lerp(x, st["z"], c1) if c1 != 0.0 else x
                if c2 != 0.0:
                    y = torch.add(y, x - st["x_prev"], alpha=c2)
                ys.append(y)
            self._set_params(ys)
            _, gy = self._evaluate_at(closure)
        zs = self._prox_grad(ys, gy, s)
        self._set_params(zs)
        f_z, g_z = self._evaluate_at(closure)
        P_z = self._penalty(zs)
        F_z = f_z + P_z

        # --- monitor v_{k+1} from x_k, unless z = v (y = x) or z passes the δ test
        chosen = (zs, f_z, g_z, P_z)
        took_v = False
        need_v = not y_is_x
        if need_v and self.delta is not None and math.isfinite(F_z):
            dz = [z - y for z, y in zip(zs, ys)]
            need_v = not F_z <= F - self.delta * _dot(dz, dz)
        if need_v:
            vs = self._prox_grad(xs, grads, s)
            self._set_params(vs)
            f_v, g_v = self._evaluate_at(closure)
            P_v = self._penalty(vs)
            F_v = f_v + P_v
            # NaN-safe choice: a non-finite F never wins.
            if not (math.isfinite(F_z) and (F_z <= F_v or not math.isfinite(F_v))):
                chosen, took_v = (vs, f_v, g_v, P_v), True

        # --- safeguard: the chosen point must not increase F beyond rounding
        slack = self._slack(F)
        backtracks = 0
        while not chosen[1] + chosen[3] <= F + slack:
            # Give up after max_backtracks halvings, or once the step is so short that v
            # rounds to x (accepting that would fake convergence).
            if backtracks == self.max_backtracks or (
                backtracks > 0 and all(torch.equal(v, x) for v, x in zip(chosen[0], xs))
            ):
                self._set_params(xs)  # give up: stay at x_k (its cache is still valid)
                gs["scale"] = s
                self.stalled = True
                self._restart_state(gs, xs)
                return
            s *= 0.5
            backtracks += 1
            vs = self._prox_grad(xs, grads, s)
            self._set_params(vs)
            f_v, g_v = self._evaluate_at(closure)
            chosen, took_v = (vs, f_v, g_v, self._penalty(vs)), True
        gs["scale"] = s

        x_new, f_new, g_new, P_new = chosen
        restart = self.restart is not None and took_v
        if self.restart == "gradient" and not took_v and not y_is_x:
            # O'Donoghue–Candès gradient test with the generalised gradient (y − z)/α at
            # y: a positive component along the step z − x_k means the momentum is
            # carrying the iterate uphill.
            restart = _dot([y - z for y, z in zip(ys, zs)], [z - x for z, x in zip(zs, xs)]) > 0.0
        self._accept(x_new, f_new, g_new, penalty=P_new)
        if restart:
            self._restart_state(gs, x_new)
            return
        for p, x, z in zip(params, xs, zs):
            st = self.state[p]
            st["x_prev"] = x
            st["z"] = z
        gs["t_prev"], gs["t"] = t, (math.sqrt(4.0 * t * t + 1.0) + 1.0) / 2.0
        gs["z_is_x"] = not took_v
        gs["xprev_is_x"] = False

    def _restart_state(self, gs: dict, xs: List[Tensor]) -> None:
        """Back to the initial state at x: t_{k−1} = 0, t_k = 1, z_k = x_{k−1} = x_k."""
        gs["t_prev"], gs["t"] = 0.0, 1.0
        gs["z_is_x"] = gs["xprev_is_x"] = True
        for p in self._params:
            self.state[p].pop("z", None)
            self.state[p].pop("x_prev", None)

