"""Driving a proximal optimizer to convergence, and the step size 1/L.

``minimize`` iterates ``optimizer.step(closure)`` until the iterate stops moving,

    ‖x_{k+1} − x_k‖ ≤ tol · max(1, ‖x_k‖)        (x = all parameters concatenated)

or, if ``ftol`` is given, |F_{k+1} − F_k| ≤ ftol · max(1, |F_k|). A non-finite objective or
parameter, or an exception inside a step, ends the run with the last finite parameters
restored and ``converged=False``; it never raises mid-run and never leaves NaN
coefficients behind.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import torch
from torch import Tensor

from .base import Closure, ProximalOptimizer

__all__ = ["SolveInfo", "minimize", "lipschitz_constant"]

Callback = Callable[[int, ProximalOptimizer], Optional[bool]]


@dataclass
class SolveInfo:
    """Outcome of :func:`minimize`.

    Attributes:
        iterations: steps taken (steps whose result was kept).
        converged: the tolerance test passed.
        objective: F at the returned parameters.
        history: F after each kept step, ``history[0]`` = F(x_0); length iterations + 1.
        time: wall-clock seconds.
        evaluations: closure calls made, the initial evaluation included.
        message: what ended the run.
    """

    iterations: int
    converged: bool
    objective: float
    history: List[float] = field(default_factory=list)
    time: float = 0.0
    evaluations: int = 0
    message: str = ""

    @property
    def evals_per_iteration(self) -> float:
        return self.evaluations / max(1, self.iterations)


def minimize(
    optimizer: ProximalOptimizer,
    closure: Closure,
    max_iter: int = 10000,
    tol: float = 1e-10,
    ftol: Optional[float] = None,
    callback: Optional[Callback] = None,
    reset: bool = True,
) -> SolveInfo:
    """Run ``optimizer`` on ``closure`` until convergence or ``max_iter`` steps.

    Args:
        optimizer: a :class:`ProximalOptimizer` over the parameters the closure uses.
        closure: zero grads, compute f at the current parameters, backward, return f.
        max_iter: step budget.
        tol: relative tolerance on the parameter change (see module doc); 0 disables.
        ftol: optional relative tolerance on the change of F.
        callback: ``callback(iteration, optimizer)`` after every kept step (iteration
            counts from 1); return True to stop early.
        reset: start from fresh solver state (momentum, adapted step, cached f), so a
            closure whose function changed since the optimizer last ran is safe; False
            continues where the previous steps left off (same function only).

    Returns:
        :class:`SolveInfo`; the parameters hold the returned iterate.
    """
    params = [p for g in optimizer.param_groups for p in g["params"]]
    if reset:
        optimizer.reset()
    t0 = time.perf_counter()
    evals0 = optimizer.n_evals
    # Last accepted iterate, kept in preallocated buffers (copy_, no allocation per step):
    # it is both x_k for the convergence test and the restore point after a failure.
    with torch.no_grad():
        good = [p.detach().clone() for p in params]

    def finish(k: int, converged: bool, message: str, history: List[float]) -> SolveInfo:
        return SolveInfo(
            iterations=k, converged=converged,
            objective=history[-1] if history else math.nan, history=history,
            time=time.perf_counter() - t0, evaluations=optimizer.n_evals - evals0,
            message=message,
        )

    def restore() -> None:
        with torch.no_grad():
            for p, x in zip(params, good):
                p.copy_(x)
        # The optimizer's cache and momentum refer to the discarded point.
        optimizer.reset()

    try:
        F = optimizer.evaluate(closure)
    except Exception as exc:  # noqa: BLE001 -- reported, not raised (see module doc)
        restore()
        return finish(0, False,
                      f"closure raised {type(exc).__name__} at the initial point: {exc}", [])
    if not (math.isfinite(F) and all(bool(torch.isfinite(x).all()) for x in good)):
        restore()
        return finish(0, False,
                      f"non-finite objective or parameters at the initial point (F={F})", [])
    history = [F]
    # The best iterate so far: a run that diverges (a step far beyond 1/L) does not turn
    # non-finite for a hundred iterations or so, and its last finite iterate is garbage.
    best_F = F
    with torch.no_grad():
        best = [x.clone() for x in good]
    # torch's step wrapper (profiler record + hook dispatch) costs about a quarter of a
    # small problem's iteration; skip it unless someone registered a step hook.
    step = optimizer.step if _has_step_hooks(optimizer) else optimizer.iterate

    # The loop runs without autograd recording (the optimizer re-enables it around each
    # closure call): one context here instead of several per iteration.
    with torch.no_grad():
        for k in range(1, max_iter + 1):
            try:
                F_new = step(closure)
            except KeyboardInterrupt:
                restore()  # a trial point may be loaded: hand back the last good iterate
                raise
            except Exception as exc:  # noqa: BLE001
                restore()
                return finish(k - 1, False,
                              f"step raised {type(exc).__name__} at iteration {k}: {exc}; "
                              f"parameters of iteration {k - 1} restored", history)
            if optimizer.stalled:
                # The step left the parameters at x_{k-1}; nothing to restore but the cache.
                restore()
                why = ("the closure returned non-finite values" if optimizer.nonfinite else
                       "no trial step decreased the objective (step too large, or rounding)")
                return finish(k - 1, False,
                              f"{type(optimizer).__name__} made no progress at iteration {k}: "
                              f"{why}; parameters of iteration {k - 1} kept", history)
            dx = _dist(params, good)
            # dx is NaN/inf exactly when a parameter is (the previous iterate is finite).
            if not (math.isfinite(F_new) and math.isfinite(dx)):
                restore()
                return finish(k - 1, False,
                              f"non-finite objective or parameters at iteration {k} (F={F_new}); "
                              f"parameters of iteration {k - 1} restored", history)
            history.append(F_new)
            if F_new > best_F + _DIVERGENCE * (abs(best_F) + abs(history[0]) + 1e-300):
                for p, x in zip(params, best):
                    p.copy_(x)
                optimizer.reset()
                history.append(best_F)  # the objective of the parameters handed back
                return finish(k, False, f"diverging: the objective grew from {best_F:.6g} to "
                              f"{F_new:.6g} by iteration {k} (step size too large?); the best "
                              f"iterate restored", history)
            if F_new < best_F:
                best_F = F_new
                for x, p in zip(best, params):
                    x.copy_(p)
            # ‖x_k‖ is needed only when dx exceeds the absolute threshold tol.
            small_step = dx <= tol or (tol > 0 and dx <= tol * _norm(good))
            for p, x in zip(params, good):
                x.copy_(p)

            if callback is not None and callback(k, optimizer):
                return finish(k, False, f"stopped by callback at iteration {k}", history)
            if small_step:
                return finish(k, True, f"parameter change below tol at iteration {k}", history)
            if ftol is not None and abs(F_new - F) <= ftol * max(1.0, abs(F)):
                return finish(k, True, f"objective change below ftol at iteration {k}", history)
            F = F_new
        return finish(max_iter, False, f"max_iter={max_iter} reached without convergence", history)


_DIVERGENCE = 1e4  # growth of F over its best value (relative) that counts as divergence


def _norm(xs: List[Tensor]) -> float:
    """‖(x_1, …, x_m)‖₂ of the concatenation."""
    if len(xs) == 1:
        return float(torch.linalg.vector_norm(xs[0]))
    return math.sqrt(sum(float(torch.linalg.vector_norm(x)) ** 2 for x in xs))


def _dist(xs: List[Tensor], ys: List[Tensor]) -> float:
    """‖x − y‖₂ over the concatenated tensors."""
    if len(xs) == 1:
        return float(torch.dist(xs[0], ys[0]))
    return math.sqrt(sum(float(torch.dist(x, y)) ** 2 for x, y in zip(xs, ys)))


def _has_step_hooks(optimizer: ProximalOptimizer) -> bool:
    from torch.optim import optimizer as _torch_optimizer

    return bool(
        getattr(optimizer, "_optimizer_step_pre_hooks", None)
        or getattr(optimizer, "_optimizer_step_post_hooks", None)
        or getattr(_torch_optimizer, "_global_optimizer_pre_hooks", None)
        or getattr(_torch_optimizer, "_global_optimizer_post_hooks", None)
    )


def lipschitz_constant(G: Tensor, method: str = "auto", max_iter: int = 500,
                       tol: float = 1e-10) -> float:
    """Largest eigenvalue of a symmetric PSD matrix, L = λ_max(G).

    For f(x) = ½xᵀGx − bᵀx, ∇f is L-Lipschitz with this L, so the step is α = 1/L.

    Args:
        G: ``(n, n)`` symmetric positive semidefinite (symmetrised as (G + Gᵀ)/2).
        method: ``"eigh"`` (``torch.linalg.eigvalsh``, exact), ``"power"`` (power
            iteration, O(n²) per iteration) or ``"auto"`` (eigh for n ≤ 2000).
        max_iter, tol: power-iteration budget and relative tolerance on the estimate.

    Returns:
        L as a float (0.0 for a zero matrix). Power iteration approaches λ_max from
        below, so its 1/L can be slightly too long; the APGD safeguard absorbs that.
    """
    if G.ndim != 2 or G.shape[0] != G.shape[1]:
        raise ValueError(f"G must be square, got shape {tuple(G.shape)}")
    G = 0.5 * (G + G.T)
    n = G.shape[0]
    if n == 0:
        return 0.0
    if method == "auto":
        method = "eigh" if n <= 2000 else "power"
    if method == "eigh":
        return max(float(torch.linalg.eigvalsh(G)[-1]), 0.0)
    if method != "power":
        raise ValueError(f"method must be 'auto', 'eigh' or 'power', got {method!r}")
    # Fixed seed: the estimate (and hence the step) is reproducible run to run.
    gen = torch.Generator(device="cpu").manual_seed(0)
    v = torch.randn(n, generator=gen, dtype=G.dtype).to(G.device)
    v = v / v.norm()
    lam = 0.0
    for _ in range(max_iter):
        w = G @ v
        lam_new = float(v @ w)  # Rayleigh quotient ≤ λ_max
        norm = float(w.norm())
        if norm == 0.0:
            return 0.0
        v = w / norm
        if abs(lam_new - lam) <= tol * max(abs(lam_new), 1e-300):
            return max(lam_new, 0.0)
        lam = lam_new
    return max(lam, 0.0)
