"""The exact active-set finish of the lasso solves (selection.kkt_solution, optimizer.polish).

Oracles: the KKT conditions of the lasso checked directly, and plain proximal gradient run
to a tight tolerance without the finish."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.selection import kkt_solution, lasso
from lsindy_torch.identification.fit import fit
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system


def _problem(seed: int, n: int = 12, rows: int = 60, correlated: float = 0.0,
             unpenalised: int = 0):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((rows, n))
    X[:, 1:] += correlated * X[:, :1]
    x_true = np.zeros(n)
    x_true[: n // 3] = rng.uniform(0.5, 2.0, n // 3) * rng.choice([-1, 1], n // 3)
    y = X @ x_true + 0.1 * rng.standard_normal(rows)
    G = torch.as_tensor(X.T @ X / rows)
    b = torch.as_tensor(X.T @ y / rows)
    w = torch.ones(n, dtype=torch.float64)
    w[n - unpenalised:] = 0.0
    L = float(torch.linalg.eigvalsh(G)[-1])
    return SimpleNamespace(G=G, b=b, c=float(y @ y / rows), weights=w, L=L,
                           names=[f"x{i}" for i in range(n)],
                           coefficients=lambda x: x)


def _kkt_holds(p, lam, x, tol=1e-8):
    g = p.G @ x - p.b
    on = x != 0
    ok_on = torch.allclose(g[on], -lam * p.weights[on] * torch.sign(x[on]), atol=tol)
    ok_off = bool((g[~on].abs() <= lam * p.weights[~on] + tol).all())
    return ok_on and ok_off


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("correlated,unpenalised", [(0.0, 0), (2.0, 0), (0.5, 2)])
def test_active_set_moves_reach_the_lasso_minimiser(seed, correlated, unpenalised):
    p = _problem(seed, correlated=correlated, unpenalised=unpenalised)
    lam = 0.2 * float((p.b.abs()).max())
    # from a crude start (a few proximal-gradient steps), not the answer
    x = torch.zeros_like(p.b)
    for _ in range(3):
        v = x - (p.G @ x - p.b) / p.L
        x = torch.sign(v) * torch.clamp(v.abs() - lam * p.weights / p.L, min=0)
    z = kkt_solution(p, lam, x)
    if z is None:  # allowed, but then the proximal iterations must finish the job
        pytest.skip("no finish from this start")
    assert _kkt_holds(p, lam, z)
    ref, info = lasso(p, lam, torch.zeros_like(p.b),
                       FitConfig(optimizer={"name": "pgd", "polish": False, "max_iter": 200_000, "tol": 1e-14}),
                       None)
    assert info.converged
    torch.testing.assert_close(z, ref, rtol=0, atol=1e-8)


def test_wrong_active_sets_are_repaired_or_refused():
    """From a start with extra and sign-flipped terms the moves still end at the minimiser,
    and a start they cannot repair within max_moves gives None, never a wrong point."""
    p = _problem(3, n=10, correlated=1.0)
    lam = 0.1 * float(p.b.abs().max())
    start = torch.linspace(-1, 1, 10, dtype=torch.float64)
    z = kkt_solution(p, lam, start)
    assert z is not None and _kkt_holds(p, lam, z)
    assert kkt_solution(p, lam, start, max_moves=1) is None


def test_polished_lasso_solves_match_iterated_ones_and_take_fewer_iterations():
    p = _problem(1, n=30, rows=200, correlated=1.5)
    x0 = torch.zeros_like(p.b)
    for frac in (0.3, 0.03, 3e-3):
        lam = frac * float(p.b.abs().max())
        fast, fi = lasso(p, lam, x0, FitConfig(), None)
        slow, si = lasso(p, lam, x0, FitConfig(optimizer={"polish": False, "tol": 1e-12, "max_iter": 100_000}),
                          None)
        assert fi.converged and "exact minimiser" in fi.message
        torch.testing.assert_close(fast, slow, rtol=0, atol=1e-7)
        assert fi.iterations < si.iterations
        assert math.isclose(fi.objective, si.history[-1], rel_tol=1e-10, abs_tol=1e-12)


def test_polish_does_not_change_the_identified_model():
    system = make_system("double_pendulum")
    data = simulate(system, n_trajectories=6, duration=4.0, seed=4)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    ray = RayleighLibrary(system.coordinates)
    known = {"theta1_dot**2": 1.0}
    on = fit(data, lag, ray, known=known, config=FitConfig(uncertainty={"bootstrap": 0}))
    off = fit(data, lag, ray, known=known, config=FitConfig(uncertainty={"bootstrap": 0}, optimizer={"polish": False}))
    assert on.support == off.support
    torch.testing.assert_close(on.model.C.detach(), off.model.C.detach(), rtol=1e-6, atol=1e-9)
    assert sum(h["iterations"] for h in on.history) < sum(h["iterations"] for h in off.history)


def test_polish_must_be_a_bool():
    with pytest.raises(ValueError, match="optimizer.polish"):
        FitConfig(optimizer={"polish": "yes"}).validate()


def test_group_pieces_sum_to_the_problem_and_cluster_t_is_a_sandwich():
    """The per-group pieces add up to the scaled problem (with a mass anchor and a known
    term), and the cluster-robust t-statistics equal a sandwich computed independently
    from the per-group least-squares scores."""
    from lsindy_torch.regression.anchor import MassAnchor
    from lsindy_torch.identification.problem import as_segments, build_problem, group_pieces
    from lsindy_torch.identification.selection import t_statistics
    from lsindy_torch.regression.hygiene import clean_library
    from lsindy_torch.data.noise import add_noise
    from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
    system = make_system("double_pendulum")
    data = estimate_derivatives(add_noise(simulate(system, n_trajectories=6, duration=4.0,
                                                   seed=2), 1e-2, "q", seed=3),
                                SavitzkyGolay())
    lag, ray, _ = clean_library(PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2),
                                RayleighLibrary(system.coordinates))
    cfg = FitConfig(uncertainty={"bootstrap": 0}, regression={"hygiene": False}, selection={"t_test": "cluster"})
    problem = build_problem(data, lag, ray, {"cos(theta2)": 9.81}, cfg,
                            anchor=MassAnchor("theta1", 2.0))
    Gg, bg = group_pieces(as_segments(data), problem, cfg)
    assert Gg.shape[0] >= 10
    torch.testing.assert_close(Gg.sum(0), problem.G, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(bg.sum(0), problem.b, rtol=1e-9, atol=1e-10)
    idx = torch.arange(6)
    x = torch.zeros_like(problem.b)
    x[idx] = torch.linalg.solve(problem.G[idx][:, idx], problem.b[idx])
    # build_problem attached the pieces already (cluster config); they must be these
    torch.testing.assert_close(problem.groups[0], Gg)
    problem.groups = None
    iid = t_statistics(problem, x, idx)
    problem.groups = (Gg, bg)
    cluster = t_statistics(problem, x, idx)
    # independent: scores as per-group gradients, the sandwich by explicit sums
    H_inv = torch.linalg.inv(problem.G[idx][:, idx])
    scores = [Gg[g][idx][:, idx] @ x[idx] - bg[g][idx] for g in range(Gg.shape[0])]
    meat = sum(torch.outer(u, u) for u in scores) * Gg.shape[0] / (Gg.shape[0] - 1)
    se = torch.sqrt(torch.diagonal(H_inv @ meat @ H_inv))
    torch.testing.assert_close(cluster, x[idx] / se, rtol=1e-8, atol=1e-10)
    assert not torch.allclose(cluster, iid)


def test_t_test_must_be_iid_or_cluster():
    with pytest.raises(ValueError, match="selection.t_test"):
        FitConfig(selection={"t_test": "robust"}).validate()


def test_cluster_t_keeps_the_damping_that_iid_t_drops():
    """Single pendulum, σ = 0.1 on q only: the iid standard error of the viscous term puts
    its t below 10 and the elimination drops it; the cluster-robust one (over groups of
    trajectories) keeps it, and the support is exact (measured: 5/5 seeds against 0/5)."""
    from helpers import run_config
    from lsindy_torch.runs.pipeline import identify
    base = dict(anchor="masses", noise={"sigma": 0.1, "on": "q"})
    iid = identify(run_config("single_pendulum", **base,
                              optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0}, selection={"t_test": "iid"}))
    cluster = identify(run_config("single_pendulum", **base,
                                  optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0}, selection={"t_test": "cluster"}))
    assert "theta_dot**2/2" not in iid.fit.model.dissipation_terms()
    assert cluster.metrics()["exact_support"]
