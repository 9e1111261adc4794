"""Tests of lsindy_torch.optim: proximal operators, the four solvers and minimize.

The main oracle is independent of every solver: the lasso optimality (KKT) conditions
of F(x) = ½xᵀGx − bᵀx + Σ w_i|x_i| at a candidate x, with ∇f = Gx − b,

    x_i ≠ 0:  ∇f_i + w_i sign(x_i) = 0,        x_i = 0:  |∇f_i| ≤ w_i.
"""
from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from lsindy_torch.optim import (
    APGD,
    FISTA,
    OPTIMIZERS,
    PGD,
    PGDLineSearch,
    ProximalOptimizer,
    SolveInfo,
    l1_norm,
    lipschitz_constant,
    minimize,
    soft_threshold,
)

DT = torch.float64


# ----------------------------------------------------------------------------- helpers
def lasso_problem(seed=0, n=200, p=30, k=5, noise=0.1, cond=None):
    """G = ΘᵀΘ/n, b = Θᵀy/n for y = Θ x_true + noise with a k-sparse x_true.

    ``cond`` sets the condition number of G by replacing Θ's singular values."""
    g = torch.Generator().manual_seed(seed)
    theta = torch.randn(n, p, dtype=DT, generator=g)
    if cond is not None:
        u, _, vt = torch.linalg.svd(theta, full_matrices=False)
        s = torch.logspace(0, -0.5 * math.log10(cond), p, dtype=DT) * math.sqrt(n)
        theta = u @ torch.diag(s) @ vt
    x_true = torch.zeros(p, dtype=DT)
    x_true[:k] = 2.0 * torch.randn(k, dtype=DT, generator=g)
    y = theta @ x_true + noise * torch.randn(n, dtype=DT, generator=g)
    return theta.T @ theta / n, theta.T @ y / n


def quadratic_closure(opt, params, G, b):
    """Closure for f(x) = ½xᵀGx − bᵀx with x the concatenation of ``params``."""

    def closure():
        opt.zero_grad()
        x = torch.cat([q.reshape(-1) for q in params])
        f = 0.5 * x @ (G @ x) - b @ x
        f.backward()
        return f

    return closure


def kkt_violation(x, G, b, w):
    """max over i of the violation of the lasso KKT conditions at x (0 = optimal)."""
    x = x.detach()
    grad = G @ x - b
    w = torch.as_tensor(w, dtype=DT).expand_as(x)
    nz = x != 0
    v_nz = (grad[nz] + w[nz] * torch.sign(x[nz])).abs()
    v_z = (grad[~nz].abs() - w[~nz]).clamp_min(0.0)
    return max(v_nz.max().item() if nz.any() else 0.0, v_z.max().item() if (~nz).any() else 0.0)


def solve(cls, G, b, l1, lr=None, tol=1e-12, max_iter=50000, **kw):
    x = nn.Parameter(torch.zeros(G.shape[0], dtype=DT))
    opt = cls([x], lr=lr if lr is not None else 1.0 / lipschitz_constant(G), l1=l1, **kw)
    info = minimize(opt, quadratic_closure(opt, [x], G, b), tol=tol, max_iter=max_iter)
    return x.detach().clone(), info, opt


ALL = sorted(OPTIMIZERS)


# ----------------------------------------------------------------------------- prox
def test_soft_threshold_scalar_and_tensor():
    x = torch.tensor([-3.0, -0.5, 0.0, 0.2, 1.0, 4.0], dtype=DT)
    assert torch.equal(soft_threshold(x, 1.0), torch.tensor([-2.0, 0.0, 0.0, 0.0, 0.0, 3.0], dtype=DT))
    t = torch.tensor([0.0, 1.0, 1.0, 0.0, 2.0, 0.5], dtype=DT)
    assert torch.equal(soft_threshold(x, t), torch.tensor([-3.0, 0.0, 0.0, 0.2, 0.0, 3.5], dtype=DT))
    # t = 0 leaves x bit-for-bit unchanged (unpenalised terms are never shrunk).
    y = torch.randn(100, dtype=DT)
    assert torch.equal(soft_threshold(y, 0.0), y)
    # Broadcasting a per-column threshold over a matrix.
    m = torch.randn(4, 3, dtype=DT)
    tc = torch.tensor([0.1, 0.0, 10.0], dtype=DT)
    out = soft_threshold(m, tc)
    assert torch.equal(out[:, 1], m[:, 1]) and torch.all(out[:, 2] == 0)


def test_soft_threshold_is_the_prox():
    # prox minimises ½(u − x)² + t|u|: compare with a fine grid search per entry.
    x = torch.tensor([-2.3, -0.4, 0.7, 1.9], dtype=DT)
    t = 0.6
    grid = torch.linspace(-4, 4, 800001, dtype=DT)
    for xi, pi in zip(x, soft_threshold(x, t)):
        u = grid[torch.argmin(0.5 * (grid - xi) ** 2 + t * grid.abs())]
        assert abs(u.item() - pi.item()) < 1e-4


def test_l1_norm():
    x = torch.tensor([[1.0, -2.0], [0.0, 3.0]], dtype=DT)
    assert l1_norm(x).item() == 6.0
    assert l1_norm(x, 0.5).item() == 3.0
    assert l1_norm(x, torch.tensor([2.0, 0.0], dtype=DT)).item() == 2.0


# ----------------------------------------------------------------------------- lipschitz
def test_lipschitz_constant_eigh_power_agree():
    G, _ = lasso_problem(1)
    exact = float(torch.linalg.eigvalsh(G)[-1])
    assert lipschitz_constant(G) == pytest.approx(exact, rel=1e-14)
    assert lipschitz_constant(G, method="power", max_iter=5000, tol=1e-14) == pytest.approx(exact, rel=1e-8)
    assert lipschitz_constant(torch.zeros(4, 4, dtype=DT)) == 0.0
    assert lipschitz_constant(torch.zeros(4, 4, dtype=DT), method="power") == 0.0
    with pytest.raises(ValueError):
        lipschitz_constant(torch.zeros(3, 4, dtype=DT))


# ----------------------------------------------------------------------------- lasso
@pytest.mark.parametrize("name", ALL)
def test_lasso_kkt(name):
    G, b = lasso_problem(0)
    lam = 0.05
    x, info, opt = solve(OPTIMIZERS[name], G, b, lam)
    assert info.converged, info.message
    assert kkt_violation(x, G, b, lam) < 1e-6
    assert 0 < int((x != 0).sum()) < x.numel()  # a genuinely sparse solution
    assert info.objective == pytest.approx(float(0.5 * x @ G @ x - b @ x + lam * x.abs().sum()), abs=1e-12)
    assert len(info.history) == info.iterations + 1
    assert info.evaluations >= info.iterations and info.time > 0
    assert opt.objective == info.objective


def test_all_optimizers_reach_the_same_minimiser():
    G, b = lasso_problem(3)
    lam = 0.02
    sols = {name: solve(OPTIMIZERS[name], G, b, lam)[0] for name in ALL}
    ref = sols["apgd"]
    for name, x in sols.items():
        assert torch.allclose(x, ref, atol=1e-8, rtol=0), name
        assert torch.equal(x == 0, ref == 0), name  # same support, exact zeros


@pytest.mark.parametrize("name", ALL)
def test_identity_gram_closed_form(name):
    # G = I: F(x) = ½‖x‖² − bᵀx + Σ w|x|, minimised by soft_threshold(b, w) exactly.
    b = torch.tensor([3.0, -0.2, 0.5, -4.0, 0.05, 1.0], dtype=DT)
    w = torch.tensor([1.0, 0.1, 1.0, 0.5, 0.0, 2.0], dtype=DT)
    G = torch.eye(6, dtype=DT)
    x, info, _ = solve(OPTIMIZERS[name], G, b, w, lr=1.0)
    assert info.converged, info.message
    assert torch.allclose(x, soft_threshold(b, w), atol=1e-13, rtol=0)


@pytest.mark.parametrize("restart", ["gradient", "function", None])
def test_apgd_objective_monotone(restart):
    G, b = lasso_problem(2, cond=1e3)
    x, info, opt = solve(APGD, G, b, 1e-3 * lipschitz_constant(G), tol=1e-11, restart=restart)
    assert info.converged, info.message
    h = torch.tensor(info.history, dtype=DT)
    # Non-increasing up to the rounding of F itself (the solver's own slack, ~2e-13).
    assert torch.all(h[1:] - h[:-1] <= 1e3 * torch.finfo(DT).eps * h.abs().clamp_min(1.0)[:-1])
    assert h[-1] < h[0]


def test_unpenalised_group_matches_least_squares_given_the_rest():
    G, b = lasso_problem(4)
    a_idx, c_idx = slice(0, 4), slice(4, 30)
    a = nn.Parameter(torch.zeros(4, dtype=DT))   # e.g. a known / anchored block, l1 = 0
    c = nn.Parameter(torch.zeros(26, dtype=DT))  # the sparse block
    lr = 1.0 / lipschitz_constant(G)
    lam = 0.2  # large enough to zero most of c and visibly shrink the rest
    opt = APGD([{"params": [a], "l1": 0.0}, {"params": [c], "l1": lam}], lr=lr)
    info = minimize(opt, quadratic_closure(opt, [a, c], G, b), tol=1e-13, max_iter=50000)
    assert info.converged, info.message
    a_, c_ = a.detach(), c.detach()
    # Given c, the a block solves G_aa a = b_a − G_ac c (no shrinkage at all).
    a_ls = torch.linalg.solve(G[a_idx, a_idx], b[a_idx] - G[a_idx, c_idx] @ c_)
    assert torch.allclose(a_, a_ls, atol=1e-9, rtol=0)
    w = torch.cat([torch.zeros(4, dtype=DT), torch.full((26,), lam, dtype=DT)])
    assert kkt_violation(torch.cat([a_, c_]), G, b, w) < 1e-7
    assert int((c_ == 0).sum()) > 10


@pytest.mark.parametrize("name", ALL)
def test_weighted_l1_tensor(name):
    G, b = lasso_problem(5)
    g = torch.Generator().manual_seed(7)
    w = 0.1 * torch.rand(30, dtype=DT, generator=g)
    w[:3] = 0.0     # unpenalised entries
    w[3:6] = 100.0  # forced to zero
    x, info, _ = solve(OPTIMIZERS[name], G, b, w)
    assert info.converged, info.message
    assert kkt_violation(x, G, b, w) < 1e-6
    assert torch.all(x[3:6] == 0)
    grad = G @ x - b
    assert grad[:3].abs().max() < 1e-6


def test_weighted_l1_broadcast_over_a_matrix_parameter():
    # A (3, 10) coefficient matrix with a per-column weight of shape (10,).
    G, b = lasso_problem(6)
    C = nn.Parameter(torch.zeros(3, 10, dtype=DT))
    w_col = torch.linspace(0.0, 0.2, 10, dtype=DT)
    opt = APGD([C], lr=1.0 / lipschitz_constant(G), l1=w_col)
    info = minimize(opt, quadratic_closure(opt, [C], G, b), tol=1e-12, max_iter=50000)
    assert info.converged, info.message
    assert kkt_violation(C.reshape(-1), G, b, w_col.expand(3, 10).reshape(-1)) < 1e-6


@pytest.mark.parametrize("name", ALL)
def test_two_parameters_in_two_groups_match_one_flat_parameter(name):
    G, b = lasso_problem(8)
    lam_c, lam_e = 0.03, 0.08
    C = nn.Parameter(torch.zeros(4, 5, dtype=DT))
    E = nn.Parameter(torch.zeros(10, dtype=DT))
    lr = 1.0 / lipschitz_constant(G)
    opt = OPTIMIZERS[name]([{"params": [C], "l1": lam_c}, {"params": [E], "l1": lam_e}], lr=lr)
    info = minimize(opt, quadratic_closure(opt, [C, E], G, b), tol=1e-12, max_iter=50000)
    assert info.converged, info.message
    w = torch.cat([torch.full((20,), lam_c, dtype=DT), torch.full((10,), lam_e, dtype=DT)])
    x_flat, _, _ = solve(OPTIMIZERS[name], G, b, w)
    x_two = torch.cat([C.detach().reshape(-1), E.detach()])
    assert torch.allclose(x_two, x_flat, atol=1e-9, rtol=0)
    assert kkt_violation(x_two, G, b, w) < 1e-6


# ----------------------------------------------------------------------------- failures
@pytest.mark.parametrize("name", ALL)
def test_nan_in_closure_stops_with_last_good_parameters(name):
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = OPTIMIZERS[name]([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    inner = quadratic_closure(opt, [x], G, b)
    calls = {"n": 0}
    seen = []

    def closure():
        calls["n"] += 1
        f = inner()
        if calls["n"] > 12:  # the data "go bad" mid-run
            x.grad.fill_(float("nan"))
            return f * float("nan")
        return f

    info = minimize(opt, closure, tol=1e-14, callback=lambda k, o: seen.append(x.detach().clone()))
    assert not info.converged
    assert "non-finite" in info.message and f"iteration {info.iterations + 1}" in info.message
    assert torch.isfinite(x).all()
    assert torch.equal(x.detach(), seen[-1])  # the last accepted iterate, restored
    assert info.objective == info.history[-1] and math.isfinite(info.objective)
    xd = x.detach()
    assert info.objective == pytest.approx(float(0.5 * xd @ G @ xd - b @ xd + 0.05 * xd.abs().sum()), abs=1e-12)


def test_exception_in_closure_is_reported_not_raised():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    inner = quadratic_closure(opt, [x], G, b)
    calls = {"n": 0}

    def closure():
        calls["n"] += 1
        if calls["n"] == 9:
            raise RuntimeError("linalg failure")
        return inner()

    info = minimize(opt, closure)
    assert not info.converged and "RuntimeError" in info.message and "linalg failure" in info.message
    assert torch.isfinite(x).all() and info.iterations >= 1


def test_nan_at_initial_point():
    x = nn.Parameter(torch.full((3,), float("nan"), dtype=DT))
    opt = APGD([x], lr=1.0, l1=0.1)

    def closure():
        opt.zero_grad()
        f = (x ** 2).sum()
        f.backward()
        return f

    info = minimize(opt, closure)
    assert not info.converged and info.iterations == 0 and "initial point" in info.message


# ----------------------------------------------------------------------------- speed
def test_accelerated_methods_need_fewer_iterations_when_ill_conditioned():
    G, b = lasso_problem(0, cond=1e3)
    c = torch.linalg.cond(G).item()
    assert 5e2 < c < 2e3
    lam = 1e-3 * lipschitz_constant(G)
    its = {}
    for name in ("pgd", "fista", "apgd"):
        x, info, _ = solve(OPTIMIZERS[name], G, b, lam, tol=1e-10, max_iter=100000)
        assert info.converged, (name, info.message)
        assert kkt_violation(x, G, b, lam) < 1e-6
        its[name] = info.iterations
    assert its["fista"] < its["pgd"] and its["apgd"] < its["pgd"], its
    assert its["apgd"] < its["fista"], its


def test_evaluation_counts():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = PGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    closure = quadratic_closure(opt, [x], G, b)
    opt.step(closure)
    assert opt.last_step_evals == 2  # f(x_0) and f(x_1)
    opt.step(closure)
    assert opt.last_step_evals == 1 and opt.n_evals == 3  # f(x_1) reused from the cache
    apgd = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    apgd.step(closure)
    assert apgd.last_step_evals == 2  # y_1 = x_1: one for x_1, one for z = v


# ----------------------------------------------------------------------------- robustness
def test_line_search_recovers_from_a_too_long_step():
    G, b = lasso_problem(0)
    L = lipschitz_constant(G)
    x, info, opt = solve(PGDLineSearch, G, b, 0.05, lr=100.0 / L)
    assert info.converged, info.message
    assert kkt_violation(x, G, b, 0.05) < 1e-6
    h = torch.tensor(info.history, dtype=DT)
    assert torch.all(h[1:] - h[:-1] <= 1e-12)  # sufficient decrease ⇒ monotone


def test_apgd_safeguard_handles_lr_above_one_over_L():
    G, b = lasso_problem(0)
    L = lipschitz_constant(G)
    x, info, opt = solve(APGD, G, b, 0.05, lr=3.0 / L)
    assert info.converged, info.message
    assert kkt_violation(x, G, b, 0.05) < 1e-6
    assert opt.solver_state["scale"] <= 0.5  # the step was halved at least once
    h = torch.tensor(info.history, dtype=DT)
    assert torch.all(h[1:] - h[:-1] <= 1e-12)


def test_parameters_changed_between_steps_invalidate_the_cache():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    closure = quadratic_closure(opt, [x], G, b)
    for _ in range(5):
        opt.step(closure)
    with torch.no_grad():
        x[:] = 1.0  # e.g. a caller thresholding or re-initialising coefficients
    F = opt.evaluate(closure)
    assert opt.last_step_evals == 1
    xd = x.detach()
    assert F == pytest.approx(float(0.5 * xd @ G @ xd - b @ xd + 0.05 * 30), rel=1e-14)


def test_l1_edit_between_steps_updates_the_objective():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.ones(30, dtype=DT))
    opt = PGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    closure = quadratic_closure(opt, [x], G, b)
    opt.step(closure)
    F1 = opt.evaluate(closure)
    opt.param_groups[0]["l1"] = 0.0
    F0 = opt.evaluate(closure)
    assert opt.last_step_evals == 0  # f unchanged, only the penalty is recomputed
    assert F1 - F0 == pytest.approx(0.05 * float(x.detach().abs().sum()), rel=1e-12)


def test_callback_every_iteration_and_early_stop():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    ks = []
    info = minimize(opt, quadratic_closure(opt, [x], G, b), callback=lambda k, o: ks.append(k) or k == 7)
    assert ks == list(range(1, 8)) and info.iterations == 7 and not info.converged
    assert "callback" in info.message


def test_max_iter_and_ftol():
    G, b = lasso_problem(0, cond=1e3)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = PGD([x], lr=1.0 / lipschitz_constant(G), l1=1e-3)
    info = minimize(opt, quadratic_closure(opt, [x], G, b), max_iter=5)
    assert isinstance(info, SolveInfo) and not info.converged and info.iterations == 5
    assert "max_iter" in info.message
    info = minimize(opt, quadratic_closure(opt, [x], G, b), tol=0.0, ftol=1e-6)
    assert info.converged and "ftol" in info.message


def test_step_hooks_still_fire_under_minimize():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    count = []
    opt.register_step_post_hook(lambda o, a, k: count.append(1))
    info = minimize(opt, quadratic_closure(opt, [x], G, b), max_iter=10, tol=0.0)
    assert len(count) == info.iterations == 10


def test_state_dict_round_trip():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    closure = quadratic_closure(opt, [x], G, b)
    for _ in range(5):
        opt.step(closure)
    sd = opt.state_dict()
    opt2 = APGD([x], lr=1.0, l1=0.0)
    opt2.load_state_dict(sd)
    assert opt2.param_groups[0]["l1"] == 0.05 and opt2.objective == opt.objective


def test_invalid_settings_raise():
    x = nn.Parameter(torch.zeros(3, dtype=DT))
    with pytest.raises(ValueError):
        APGD([x], lr=-1.0)
    with pytest.raises(ValueError):
        APGD([x], l1=-0.1)
    with pytest.raises(ValueError):
        APGD([x], l1=torch.ones(4, dtype=DT))
    with pytest.raises(ValueError):
        APGD([x], restart="sometimes")
    with pytest.raises(ValueError):
        PGDLineSearch([x], shrink=1.5)


def test_registry_and_base_class():
    assert OPTIMIZERS == {"pgd": PGD, "pgd_ls": PGDLineSearch, "fista": FISTA, "apgd": APGD}
    for cls in OPTIMIZERS.values():
        assert issubclass(cls, ProximalOptimizer) and issubclass(cls, torch.optim.Optimizer)


def test_apgd_delta_skips_the_monitor_step():
    G, b = lasso_problem(0, cond=1e3)
    lam = 1e-3 * lipschitz_constant(G)
    x1, info1, _ = solve(APGD, G, b, lam, tol=1e-10)
    x2, info2, _ = solve(APGD, G, b, lam, tol=1e-10, delta=0.0)
    assert info1.converged and info2.converged
    assert kkt_violation(x2, G, b, lam) < 1e-6 and torch.allclose(x1, x2, atol=1e-7, rtol=0)
    assert info2.evals_per_iteration < info1.evals_per_iteration
    h = torch.tensor(info2.history, dtype=DT)
    assert torch.all(h[1:] - h[:-1] <= 1e3 * torch.finfo(DT).eps * h.abs().clamp_min(1.0)[:-1])


def test_fista_function_restart():
    G, b = lasso_problem(0, cond=1e3)
    lam = 1e-3 * lipschitz_constant(G)
    _, plain, _ = solve(FISTA, G, b, lam, tol=1e-10, max_iter=100000)
    x, restarted, _ = solve(FISTA, G, b, lam, tol=1e-10, max_iter=100000, restart=True)
    assert restarted.converged and kkt_violation(x, G, b, lam) < 1e-6
    assert restarted.iterations < plain.iterations


def test_step_called_under_no_grad_still_gets_gradients():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    closure = quadratic_closure(opt, [x], G, b)
    with torch.no_grad():
        for _ in range(3):
            opt.step(closure)
    assert opt.objective < 0.0 and bool((x != 0).any())


def test_minimize_warm_continuation():
    G, b = lasso_problem(0)
    x = nn.Parameter(torch.zeros(30, dtype=DT))
    opt = APGD([x], lr=1.0 / lipschitz_constant(G), l1=0.05)
    closure = quadratic_closure(opt, [x], G, b)
    first = minimize(opt, closure, max_iter=5)
    second = minimize(opt, closure, tol=1e-12, reset=False)
    assert not first.converged and second.converged
    assert second.history[0] == first.history[-1]
    assert kkt_violation(x, G, b, 0.05) < 1e-6
