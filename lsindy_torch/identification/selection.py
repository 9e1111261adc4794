"""Selection on a :class:`~lsindy_torch.identification.problem.ScaledProblem`: the sparse
phase gives candidate supports, each is refit and pruned, and the BIC picks one.

* **Sparse phase** (:func:`candidate_supports`). APGD (or another proximal method) on the
  scaled lasso gives candidate supports; the L1 weight is chosen from the data, never tuned
  per system. ``penalty="path"`` (default): a geometric λ grid from λ_max down to
  ``lambda_floor``·λ_max, warm-started, plus the λ = 0 end (least squares on every term).
  ``penalty="fixed"``: one λ (``lam``).
* **Refit and pruning** (:func:`prune_refit`). On each candidate support: least squares in
  physical units (optionally a light ridge, under the admissibility constraint), dropping
  terms whose contribution |x̃_k| is below ``support_threshold``·max(RMS(y), largest
  contribution) until the support is stable, then eliminating the least significant term
  while its t-statistic (:func:`t_statistics`) is below ``t_min``.
* **Choice** (:func:`select_support`). The refit with the lowest BIC, R log(RSS/R) +
  k log R, wins. (A path rather than one λ because data can have directions along which
  the lasso trades a tiny misfit for a smaller L1 norm: on exact data only the
  least-squares end of the path lands on the true support for some systems.) The path and
  the refits interleave: a refit that fits exactly ends the path.
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch
from torch import nn

from ..errors import DataError
from ..optim import OPTIMIZERS, SolveInfo, minimize
from .config import FitConfig
from .problem import ScaledProblem

__all__ = ["kkt_solution", "POLISH_EVERY", "lasso", "candidate_supports",
           "support_least_squares", "refit", "t_statistics", "prune_refit", "select_support",
           "InadmissibleError", "support_spread"]


def kkt_solution(problem: ScaledProblem, lam: float, x: torch.Tensor,
                  max_moves: int | None = None) -> torch.Tensor | None:
    """The exact lasso minimiser, by active-set moves from ``x``, or None.

    On an active set A with signs s the stationarity condition is linear:
    G_AA z_A = b_A − λ w_A s_A. The point z (zero off A) minimises
    ½xᵀGx − bᵀx + λ Σ w_i |x_i| exactly when z keeps the signs s on A and every inactive
    gradient satisfies |(Gz − b)_i| ≤ λ w_i (the KKT conditions of the convex problem).
    From the iterate's own active set, a sign change moves to the first zero crossing on
    the segment towards z and drops that term; a violated inactive condition adds the worst
    term (Osborne, Presnell & Turlach's active-set step). None when that does not settle
    within ``max_moves`` moves (the proximal iterations then go on).
    """
    G, b, w = problem.G, problem.b, problem.weights
    x = x.clone()
    active = x != 0
    sign = torch.sign(x)
    slack = 1e-9 * max(float(b.abs().max()), 1e-300)
    max_moves = max_moves if max_moves is not None else 2 * int(active.sum()) + 10
    for _ in range(max_moves):
        act = torch.nonzero(active).flatten()
        if act.numel():
            try:
                z_a = torch.linalg.solve(G[act][:, act], b[act] - lam * w[act] * sign[act])
            except RuntimeError:  # singular on A: leave it to the proximal iterations
                return None
            if not bool(torch.isfinite(z_a).all()):
                return None
            # unpenalised terms (w = 0) may take either sign
            bad = (w[act] > 0) & (torch.sign(z_a) != sign[act])
            if bool(bad.any()):
                xa = x[act]
                frac = torch.where(bad, xa / (xa - z_a), torch.full_like(xa, math.inf))
                i = int(torch.argmin(frac))
                x[act] = xa + float(frac[i]) * (z_a - xa)
                x[act[i]] = 0.0
                active[act[i]] = False
                continue
            x = torch.zeros_like(x)
            x[act] = z_a
        g = G @ x - b
        viol = torch.where(active, torch.full_like(g, -math.inf), g.abs() - lam * w)
        j = int(torch.argmax(viol))
        if float(viol[j]) <= slack:
            return x
        active[j] = True
        sign[j] = -torch.sign(g[j])
    return None


POLISH_EVERY = 10  # APGD iterations between attempts at the exact active-set solution


def lasso(problem: ScaledProblem, lam: float, x0: torch.Tensor, config: FitConfig,
           callback: Callable | None) -> tuple[torch.Tensor, SolveInfo]:
    """A proximal method (APGD by default) on ½xᵀGx − bᵀx + ½c + λ Σ w_i |x_i|, step 1/L.

    Every ``POLISH_EVERY`` iterations the active set and signs of the iterate are tried
    for the exact minimiser (:func:`kkt_solution`); once they are right the solve ends
    there. The proximal iterations find the active set quickly, and the last digits of an
    ill-conditioned problem, which they approach slowly, come from one small linear solve.
    """
    G, b, c = problem.G, problem.b, problem.c
    x = nn.Parameter(x0.clone())
    opt = OPTIMIZERS[config.optimizer.name]([{"params": [x], "l1": lam * problem.weights}],
                                       lr=1.0 / problem.L)

    def closure():
        # The gradient of the quadratic is written out (one matvec) rather than taken by
        # autograd: the closure runs thousands of times and autograd would dominate.
        with torch.no_grad():
            Gx = G @ x
            x.grad = Gx - b
            return 0.5 * (x @ Gx) - b @ x + 0.5 * c

    names = problem.names
    exact: list[torch.Tensor] = []

    def hook(k, o):
        if callback is not None:
            with torch.no_grad():
                xs = x.detach()
                data_loss = float(0.5 * (xs @ (G @ xs)) - b @ xs + 0.5 * c)
                penalty = float(lam * (problem.weights * xs.abs()).sum())
                callback(1, {"iteration": k, "lam": lam, "lr": float(o.param_groups[0]["lr"]),
                             "data_loss": data_loss, "penalty": penalty,
                             "objective": data_loss + penalty, "active": int((xs != 0).sum()),
                             "coefficients": problem.coefficients(xs), "names": names})
        if config.optimizer.polish and k % POLISH_EVERY == 0:
            z = kkt_solution(problem, lam, x.detach())
            if z is not None:
                exact.append(z)
                return True
        return False

    info = minimize(opt, closure, max_iter=config.optimizer.max_iter, tol=config.optimizer.tol, callback=hook)
    if exact:
        z = exact[0]
        info.converged = True
        info.objective = float(0.5 * (z @ (G @ z)) - b @ z + 0.5 * c
                               + lam * (problem.weights * z.abs()).sum())
        info.message = (f"exact minimiser on the active set ({int((z != 0).sum())} terms) "
                        f"at iteration {info.iterations}")
        return z.clone(), info
    return x.detach().clone(), info


def candidate_supports(problem: ScaledProblem, config: FitConfig, callback, history: list[dict]):
    """Candidate supports from the sparse phase, yielded as ``{"support", "lam", "info"}``
    (a generator, so that selection can stop the path early); appends to ``history``."""
    n = problem.b.shape[0]
    x = torch.zeros(n, dtype=problem.b.dtype, device=problem.b.device)
    lam_max = problem.lam_max
    if not lam_max > 0:
        # Θᵀy = 0: nothing to explain (constant signals, or inputs / known terms that are
        # all zero); the λ path would start at 0 and fail with an obscure message.
        raise DataError("the data carry no signal to fit: every library column is "
                        "orthogonal to the right-hand side (constant signals, or an all-zero "
                        "input / known term?); check that the coordinates move")
    floor = config.optimizer.lambda_floor * lam_max
    if config.optimizer.penalty == "fixed":
        x, info = lasso(problem, float(config.optimizer.lam), x, config, callback)
        history.append({"lam": float(config.optimizer.lam), "sigma": problem.sigma(x),
                        "iterations": info.iterations, "active": int((x != 0).sum())})
        yield {"support": x != 0, "lam": float(config.optimizer.lam), "info": info}
    else:  # "path": a geometric λ grid from λ_max down to the floor, warm-started
        n_lam = max(2, config.optimizer.path_length)
        for lam in np.geomspace(lam_max, max(floor, 1e-300), n_lam)[1:]:
            x, info = lasso(problem, float(lam), x, config, callback)
            history.append({"lam": float(lam), "sigma": problem.sigma(x),
                            "iterations": info.iterations, "active": int((x != 0).sum())})
            yield {"support": x != 0, "lam": float(lam), "info": info}
        # The λ = 0 end of the path: least squares on every excited term, then pruned.
        yield {"support": problem.excited.clone(), "lam": 0.0, "info": None}


def support_least_squares(G: torch.Tensor, b: torch.Tensor, support: torch.Tensor,
                          ridge: float) -> torch.Tensor:
    """Least squares on ``support`` (bool mask) of the scaled normal equations, without the
    admissibility constraint (:func:`refit` adds it)."""
    x = torch.zeros_like(b)
    idx = torch.nonzero(support).flatten()
    if idx.numel() == 0:
        return x
    A = G[idx][:, idx] + ridge * torch.eye(idx.numel(), dtype=G.dtype, device=G.device)
    try:
        sol = torch.linalg.solve(A, b[idx])
    except RuntimeError:  # singular on the support: minimum-norm least squares instead
        sol = torch.linalg.lstsq(A, b[idx].unsqueeze(-1), driver="gelsd").solution.squeeze(-1)
    x[idx] = sol
    return x


def refit(problem: ScaledProblem, support: torch.Tensor, ridge: float = 0.0,
          G: torch.Tensor | None = None, b: torch.Tensor | None = None
          ) -> torch.Tensor | None:
    """The refit on ``support`` of ``problem`` (or of the statistics ``G``, ``b`` in its
    scaling, e.g. one fold's): least squares under the problem's admissibility
    constraint, None when no admissible coefficients exist on the support."""
    G = problem.G if G is None else G
    b = problem.b if b is None else b
    if problem.admissibility is None:
        return support_least_squares(G, b, support, ridge)
    return problem.admissibility.refit(problem, support, ridge, G=G, b=b)


def t_statistics(problem: ScaledProblem, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """t-statistics x̂_k / se_k of a least-squares refit on ``idx``.

    Without ``problem.groups``: se² = σ̂² (G⁻¹)_kk / R with σ̂² the residual variance on
    R − k degrees of freedom. Rows are not independent (windows overlap, derivative errors
    are smooth), so these are optimistic; t_min is a threshold on them, not a p-value.
    With groups (rows of one trajectory, or one block, are correlated; groups are not):
    the cluster-robust sandwich V = G⁻¹ (g/(g−1) Σ_g u_g u_gᵀ) G⁻¹ with the group scores
    u_g = G_g x − b_g (the pieces of G, b of group g), se² = V_kk.
    """
    G = problem.G[idx][:, idx]
    if problem.groups is not None:
        Gg, bg = problem.groups
        u = torch.einsum("gij,j->gi", Gg[:, idx][:, :, idx], x[idx]) - bg[:, idx]   # (g, k)
        g = u.shape[0]
        meat = u.T @ u * (g / max(g - 1, 1))
        bread = torch.linalg.pinv(G, hermitian=True)   # a Gram matrix: eigh, not SVD
        var = torch.diagonal(bread @ meat @ bread).clamp_min(0.0)
    else:
        k = idx.numel()
        s2 = problem.sigma(x) ** 2 * problem.rows / max(problem.rows - k, 1)
        var = (torch.diagonal(torch.linalg.pinv(G, hermitian=True)).clamp_min(0.0) * s2
               / problem.rows)
    return x[idx] / torch.sqrt(var).clamp_min(torch.finfo(x.dtype).tiny)


def prune_refit(problem: ScaledProblem, support: torch.Tensor, config: FitConfig,
                 held: list | None = None) -> torch.Tensor | None:
    """Phase 2: least squares on the support, then drop terms contributing less than
    ``support_threshold`` · max(RMS(y), largest contribution) and refit, until the support
    is stable; then, if
    ``t_min`` is set, drop the least significant term while its |t| < t_min. None when the
    support has no admissible refit; ``held`` (a list) receives the free-term indices kept
    with |t| < t_min only because without them no refit is admissible."""
    # Unpenalised terms (a learned input gain, an effect the diagnosis added) are kept:
    # they are in the model by decision, not by selection.
    keep = (problem.weights == 0) & problem.excited
    support = (support & problem.excited) | keep
    x = refit(problem, support, config.selection.refit_ridge)
    if x is None:  # no admissible model on this support: not a candidate
        return None
    threshold = None
    for _ in range(config.selection.max_refit_passes):
        if threshold is None:
            # Relative to the larger of RMS(y) and the largest term's contribution: with a
            # known input, y = τ can be much smaller than the terms that balance each other.
            big = float(x.abs().max()) if x.numel() else 0.0
            threshold = config.selection.support_threshold * max(problem.rms_y, big)
        new_support = ((x.abs() > threshold) & support) | keep
        if bool((new_support == support).all()):
            break
        x_new = refit(problem, new_support, config.selection.refit_ridge)
        if x_new is None:  # the small terms keep the model admissible: they stay
            break
        support, x = new_support, x_new
    if config.selection.t_min is not None:
        # terms whose removal leaves no admissible model are needed, whatever their t
        needed = torch.zeros_like(support)
        while bool(support.any()):
            idx = torch.nonzero(support).flatten()
            t = t_statistics(problem, x, idx).abs()
            t = torch.where(keep[idx] | needed[idx], torch.full_like(t, math.inf), t)
            j = int(torch.argmin(t))
            if (float(t[j]) >= config.selection.t_min or not math.isfinite(float(t[j]))
                    or problem.sigma(x) <= problem.exact_rms):
                break
            trial = support.clone()
            trial[idx[j]] = False
            x_new = refit(problem, trial, config.selection.refit_ridge)
            if x_new is None:
                needed[idx[j]] = True
                continue
            support, x = trial, x_new
        if held is not None:
            held.extend(int(k) for k in torch.nonzero(needed & support).flatten())
    return torch.where(support, x, torch.zeros_like(x))


def select_support(problem: ScaledProblem, candidates, config: FitConfig, callback=None
            ) -> tuple[torch.Tensor, dict, list[dict]]:
    """Phase 2 on every candidate support; the refit with the lowest BIC wins (ties go to
    the earlier, sparser end of the path). A refit that fits exactly (to rounding) ends the
    path: every later, larger support can only tie."""
    best, seen = None, []
    for cand in candidates:
        t0 = time.perf_counter()
        held: list[int] = []
        x_c = prune_refit(problem, cand.pop("support"), config, held)
        cand["refit_s"] = time.perf_counter() - t0
        if held:
            cand["held_by_admissibility"] = [problem.names[problem.free_idx[k]] for k in held]
        if x_c is None:
            cand.update(n_terms=None, bic=None, admissible=False)
            seen.append(cand)
            continue
        score = problem.bic(x_c)
        cand.update(n_terms=int((x_c != 0).sum()), bic=score)
        seen.append(cand)
        if callback is not None:
            callback(2, {"candidate": len(seen) - 1, "lam": cand["lam"],
                         "data_loss": 0.5 * problem.sigma(x_c) ** 2, "active": cand["n_terms"],
                         "bic": score, "coefficients": problem.coefficients(x_c),
                         "names": problem.names})
        if best is None or score < best[0] - 1e-9 * abs(best[0]):
            best = (score, x_c, cand)
        if problem.sigma(x_c) <= problem.exact_rms:
            break
    if best is None:
        raise InadmissibleError(
            "no support of the library gives a physically admissible model on these data "
            "(a mass matrix ∂²L/∂q̇² positive definite at every sample, with a margin of "
            "1e-3 of the anchor's mass, and dissipative Rayleigh forces): the library needs "
            "a kinetic term in every coordinate's velocity, and the anchor must fix the "
            "scale (selection.admissible=false fits without the constraint)")
    return best[1], best[2], seen


class InadmissibleError(DataError):
    """No coefficients on any candidate support make an admissible model: the library or
    the anchor cannot describe a physical system on these data (a user can fix that)."""


def support_spread(problem: ScaledProblem, x: torch.Tensor) -> tuple[float, float]:
    """(condition number of G on the support of ``x``, max |x̃_k| / RMS(y)): x̃_k is the
    RMS generalised force of term k (columns are scaled to unit RMS)."""
    idx = torch.nonzero(x).flatten()
    if idx.numel() == 0:
        return 1.0, 0.0
    ev = torch.linalg.eigvalsh(0.5 * (problem.G[idx][:, idx] + problem.G[idx][:, idx].T))
    cond = math.inf if float(ev[0]) <= 0 else float(ev[-1] / ev[0])
    return cond, float(x[idx].abs().max()) / max(problem.rms_y, 1e-300)
