"""Base class of the proximal-gradient optimizers.

Problem, over the optimizer's parameters x = (x_1, …, x_m) (any shapes, e.g. the
coefficient tensors C and E of a Lagrangian model):

    minimise  F(x) = f(x) + g(x),    g(x) = Σ_groups Σ_{p in group} Σ_i w_{p,i} |x_{p,i}|

with f smooth (in lsindy f(x) = ½ xᵀGx − bᵀx + c, G = ΘᵀΘ/n) and evaluated by a closure
that follows the torch convention: zero the gradients, compute f at the *current values
of the parameters*, call ``backward()``, return f. The optimizer moves the parameters to
the points where it needs f and ∇f (as ``torch.optim.LBFGS`` does), so one ``step`` may
call the closure several times; it always does so under ``torch.enable_grad()``.

Param-group keys:
    ``lr``  step size α (> 0); 1/L for an L-smooth f, see ``lipschitz_constant``.
    ``l1``  L1 weight w ≥ 0: a float, or a tensor broadcastable to each parameter of the
            group (a weighted L1). 0 means unpenalised: those entries are never shrunk.

The shared building block is the proximal-gradient map with step s·α (s a solver-side
scale, 1 unless a safeguard backtracked):

    T(x) = prox_{s α g}(x − s α ∇f(x)) = soft_threshold(x − s α ∇f(x), s α w).

State, LBFGS style, lives in ``self.state`` under the first parameter (solver-wide
scalars: ``objective`` F(x_k), ``f``, ``scale``, ...) and under each parameter (tensors:
``x`` the current iterate, ``grad`` ∇f at it, and whatever the solver keeps). The
optimizer caches f and ∇f at the current iterate so the next step does not recompute
them; if the parameters are changed from outside between steps the cache is detected as
stale and refreshed. If the *closure* changes (new data), call :meth:`reset`
(:func:`minimize` does so by default).
"""
from __future__ import annotations

import math
from typing import Callable, Iterable, List, Optional, Tuple

import torch
from torch import Tensor
from torch.optim import Optimizer

from ..lean_torch import without_dynamo


__all__ = ["ProximalOptimizer", "Closure"]

Closure = Callable[[], Tensor]


class ProximalOptimizer(Optimizer):
    """Common machinery; subclasses implement :meth:`_step` (one iteration).

    Args:
        params: parameters or param-group dicts (keys ``params``, ``lr``, ``l1``, ...).
        lr: default step size α for groups that do not set one.
        l1: default L1 weight for groups that do not set one.
        **defaults: further per-group defaults of a subclass.

    Attributes:
        n_evals: closure evaluations since construction.
        last_step_evals: closure evaluations made by the last ``step``/``evaluate``.
        stalled: True when the last step could not make progress (a safeguard or line
            search ran out of backtracks); :func:`minimize` stops on it.
        nonfinite: True when the closure returned a non-finite f during the last step
            (the solvers treat such a trial point as a rejected, too-long step).
    """

    def __init__(self, params: Iterable, lr: float = 1.0, l1=0.0, **defaults) -> None:
        if not (isinstance(lr, (int, float)) and lr > 0 and math.isfinite(lr)):
            raise ValueError(f"lr must be a positive finite number, got {lr!r}")
        self.n_evals = 0
        self.last_step_evals = 0
        self.stalled = False
        self.nonfinite = False
        self._cache_ok = False
        super().__init__(params, dict(lr=float(lr), l1=l1, **defaults))

    # ------------------------------------------------------------------ groups
    def add_param_group(self, param_group: dict) -> None:
        with without_dynamo():  # torch wraps it for torch.compile (lsindy_torch.lean_torch)
            super().add_param_group(param_group)
        group = self.param_groups[-1]
        lr = group["lr"]
        if not (isinstance(lr, (int, float)) and lr > 0 and math.isfinite(lr)):
            raise ValueError(f"param group lr must be a positive finite number, got {lr!r}")
        w = group["l1"]
        if isinstance(w, Tensor):
            if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
                raise ValueError("param group l1 tensor must be finite and non-negative")
            for p in group["params"]:
                try:
                    ok = torch.broadcast_shapes(w.shape, p.shape) == p.shape
                except RuntimeError:
                    ok = False
                if not ok:
                    raise ValueError(
                        f"l1 weight of shape {tuple(w.shape)} does not broadcast to a "
                        f"parameter of shape {tuple(p.shape)}"
                    )
            # Stored in the parameter's dtype/device once, not converted every step.
            p0 = group["params"][0]
            group["l1"] = w.detach().to(dtype=p0.dtype, device=p0.device)
        else:
            if not (isinstance(w, (int, float)) and w >= 0 and math.isfinite(w)):
                raise ValueError(f"param group l1 must be a non-negative number, got {w!r}")
            group["l1"] = float(w)
        # A new group makes the cached f, ∇f, F incomplete.
        self.reset()
        self._plan_key = None
        self._refresh_plan()

    @property
    def _params(self) -> List[Tensor]:
        """All parameters, group by group (cached by :meth:`_refresh_plan`)."""
        return self._params_cache

    @property
    def solver_state(self) -> dict:
        """Solver-wide state, kept under the first parameter like LBFGS does."""
        return self.state[self.param_groups[0]["params"][0]]

    @property
    def objective(self) -> Optional[float]:
        """F at the current iterate (f + weighted L1), or None before the first evaluation."""
        return self.solver_state.get("objective")

    def load_state_dict(self, state_dict: dict) -> None:
        """Load as torch does, keeping momentum but re-evaluating f at the next step (the
        cached f, ∇f belong to whatever closure the saved optimizer ran)."""
        with without_dynamo():
            super().load_state_dict(state_dict)
        self._cache_ok = False
        self._plan_key = None
        self._refresh_plan()

    def reset(self) -> None:
        """Forget cached values and momentum (call when the closure's function changes)."""
        self.state.clear()
        self.stalled = False
        self._cache_ok = False

    # ------------------------------------------------------------------ helpers
    def _slack(self, value: float) -> float:
        """Tolerance for "F did not increase" tests: ``1e3 · eps · max(1, |value|)``.

        F carries rounding of order eps·|F| (more with the cancellation in
        ½xᵀGx − bᵀx + c), so an exact test would reject mathematically valid steps near
        the optimum; eps is that of the parameters' dtype (≈2e-13 relative in float64).
        """
        eps = torch.finfo(self.param_groups[0]["params"][0].dtype).eps
        return 1e3 * eps * max(1.0, abs(value))

    def _evaluate_at(self, closure: Closure) -> Tuple[float, List[Tensor]]:
        """f and ∇f at the parameters' current values: one closure call.

        Returns ``(f, grads)`` with ``grads[i]`` of the i-th parameter's shape (zeros for a
        parameter f does not depend on). The gradients are cloned so a closure that zeroes
        in place (``set_to_none=False``) cannot overwrite cached ones.
        """
        with torch.enable_grad():
            loss = closure()
        self.n_evals += 1
        self.last_step_evals += 1
        # detach first: float() of a tensor that requires grad warns on every call.
        f = float(loss.detach()) if isinstance(loss, Tensor) else float(loss)
        if not math.isfinite(f):
            self.nonfinite = True
        grads = [
            p.grad.detach().clone() if p.grad is not None else torch.zeros_like(p)
            for p in self._params
        ]
        return f, grads

    def _refresh_plan(self) -> None:
        """Per-parameter (lr, w) in ``_params`` order, rebuilt only when a group's lr or
        l1 changed. w is None (unpenalised), a float, or a tensor expanded to the
        parameter's shape, so the hot loops below do no broadcasting or type tests."""
        # The l1 objects themselves are compared (by identity, plus the in-place version
        # of tensors), and kept referenced by the key so their ids cannot be recycled.
        old = getattr(self, "_plan_key", None)
        groups = self.param_groups
        if old is not None and len(old) == len(groups):
            for (w, version, lr, n), g in zip(old, groups):
                gw = g["l1"]
                if not (gw is w and g["lr"] == lr and len(g["params"]) == n
                        and (not isinstance(gw, Tensor) or gw._version == version)):
                    break
            else:
                return
        key = [(g["l1"], g["l1"]._version if isinstance(g["l1"], Tensor) else 0, g["lr"],
                len(g["params"])) for g in groups]
        plan = []
        for group in self.param_groups:
            w = group["l1"]
            for p in group["params"]:
                if isinstance(w, Tensor):
                    we = w.to(dtype=p.dtype, device=p.device).expand_as(p).contiguous()
                    plan.append([group["lr"], we, None, None])  # [lr, w, step, (−sw, sw)]
                else:
                    plan.append([group["lr"], float(w) if w != 0 else None, None, None])
        self._plan, self._plan_key = plan, key
        # A new plan may change g(x): cached penalties carry the generation they used.
        self._plan_gen = getattr(self, "_plan_gen", 0) + 1
        self._params_cache = [p for g in self.param_groups for p in g["params"]]

    def _penalty(self, xs: List[Tensor]) -> float:
        """g(x) = Σ_p Σ_i w_{p,i}|x_{p,i}| for parameter values ``xs`` (in _params order)."""
        total = 0.0
        for (_, w, _, _), x in zip(self._plan, xs):
            if w is None:
                continue
            if isinstance(w, Tensor):
                if x.dim() == 1:  # the common case: skip two reshapes
                    total += float(torch.dot(w, x.abs()))
                else:
                    total += float(torch.dot(w.reshape(-1), x.abs().reshape(-1)))
            else:
                total += w * float(torch.linalg.vector_norm(x, 1))
        return total

    def _prox_grad(self, xs: List[Tensor], grads: List[Tensor], scale: float = 1.0) -> List[Tensor]:
        """T(x) = soft_threshold(x − sα∇f, sα w), per parameter, as new tensors."""
        out = []
        for entry, x, g in zip(self._plan, xs, grads):
            lr, w = entry[0], entry[1]
            step = scale * lr
            u = torch.add(x, g, alpha=-step)
            if w is None:
                out.append(u)
            elif isinstance(w, Tensor):
                # soft_threshold(u, t) = u − clamp(u, −t, t); the bounds are cached per
                # step value (constant for PGD/FISTA/APGD, so computed once).
                if entry[2] != step:
                    t = step * w
                    entry[2], entry[3] = step, (-t, t)
                lo, hi = entry[3]
                out.append(u - torch.clamp(u, lo, hi))
            else:
                out.append(torch.nn.functional.softshrink(u, step * w))
        return out

    def _set_params(self, xs: List[Tensor]) -> None:
        for p, x in zip(self._params, xs):
            p.copy_(x)

    def _current(self, closure: Closure) -> Tuple[List[Tensor], float, List[Tensor], float]:
        """(x, f(x), ∇f(x), F(x)) at the current parameters, from cache when valid.

        The cache is stale when the parameters were changed from outside since the last
        step (compared exactly: cheap next to a closure call) or after :meth:`reset`.
        """
        params = self._params
        gs = self.solver_state
        if self._cache_ok and "f" in gs:
            xs = [self.state[p]["x"] for p in params]
            if all(torch.equal(p, x) for p, x in zip(params, xs)):
                grads = [self.state[p]["grad"] for p in params]
                if gs.get("plan_gen") != self._plan_gen:
                    # The l1 weights were edited between steps: F changes, f does not.
                    gs["penalty"], gs["plan_gen"] = self._penalty(xs), self._plan_gen
                    gs["objective"] = gs["f"] + gs["penalty"]
                return xs, gs["f"], grads, gs["objective"]
            # Parameters moved under us: momentum built on the old iterate is meaningless.
            self.state.clear()
            gs = self.solver_state
        xs = [p.detach().clone() for p in params]
        f, grads = self._evaluate_at(closure)
        F = self._accept(xs, f, grads, set_params=False)
        return xs, f, grads, F

    def _accept(self, xs: List[Tensor], f: float, grads: List[Tensor], set_params: bool = True,
                penalty: Optional[float] = None) -> float:
        """Make ``xs`` the current iterate with its f, ∇f (and g(x) if already known);
        returns and stores F = f + g."""
        if set_params:
            self._set_params(xs)
        for p, x, g in zip(self._params, xs, grads):
            st = self.state[p]
            st["x"] = x
            st["grad"] = g
        gs = self.solver_state
        if penalty is None:
            penalty = self._penalty(xs)
        gs["f"], gs["penalty"], gs["plan_gen"] = f, penalty, self._plan_gen
        F = f + penalty
        gs["objective"] = F
        self._cache_ok = True
        return F

    # ------------------------------------------------------------------ public
    @torch.no_grad()
    def evaluate(self, closure: Closure) -> float:
        """F at the current parameters (uses the cache when valid)."""
        self.last_step_evals = 0
        self.nonfinite = False
        self._refresh_plan()
        return self._current(closure)[3]

    def step(self, closure: Closure) -> float:  # type: ignore[override]
        """One iteration; returns F at the new iterate (also ``self.objective``).

        torch wraps ``step`` in a profiler record and hook dispatch (≈ 25 µs);
        :func:`minimize` calls :meth:`iterate` directly when no step hooks are registered.
        """
        return self.iterate(closure)

    def iterate(self, closure: Closure) -> float:
        """The body of :meth:`step`, without torch's step wrapper."""
        if torch.is_grad_enabled():
            with torch.no_grad():
                return self._iterate(closure)
        return self._iterate(closure)

    def _iterate(self, closure: Closure) -> float:
        if closure is None:
            raise ValueError(f"{type(self).__name__}.step requires a closure")
        self.last_step_evals = 0
        self.stalled = self.nonfinite = False
        self._refresh_plan()
        xs, f, grads, F = self._current(closure)
        self._step(closure, xs, f, grads, F)
        gs = self.solver_state
        gs["step"] = gs.get("step", 0) + 1
        return gs["objective"]

    def _step(self, closure: Closure, xs: List[Tensor], f: float, grads: List[Tensor],
              F: float) -> None:
        """Advance from iterate ``xs`` (with f, ∇f, F there) and :meth:`_accept` the next."""
        raise NotImplementedError
