"""Admissibility as a constraint of the fit: M(q) = ∂²L/∂q̇² positive definite with a margin
and D dissipative at every sample (lsindy_torch/identification/admissibility.py).

Oracles: the cart pendulum's closed-form mass matrix, the Rayleigh terms' closed-form power
|q̇|^(n+1), the projection onto a half-space, and the model's own autograd mass matrix.
"""
from __future__ import annotations


from dataclasses import replace

import numpy as np
import pytest
import torch

from lsindy_torch.identification.admissibility import (constrained_lstsq, dissipated_power,
                                        velocity_hessians)
from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.selection import InadmissibleError, refit
from lsindy_torch.identification.problem import build_problem
from lsindy_torch.identification.fit import fit
from lsindy_torch.library import ExpressionLibrary, RayleighLibrary
from lsindy_torch.data.noise import add_noise
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system


def test_velocity_hessians_match_the_cart_pendulums_mass_matrix():
    """∂²L/∂q̇² of the cart pendulum, [[M + m, ½ m l cos θ], [½ m l cos θ, ⅓ m l²]],
    summed from the per-term Hessians."""
    lib = ExpressionLibrary(["x", "theta"], ["x_dot**2", "theta_dot*x_dot*cos(theta)",
                                             "theta_dot**2", "cos(theta)", "x_dot**3"])
    g = torch.Generator().manual_seed(0)
    q = torch.randn(50, 2, generator=g, dtype=torch.float64)
    qd = torch.randn(50, 2, generator=g, dtype=torch.float64)
    H = velocity_hessians(lib, q, qd)  # (N, p, 2, 2)
    c = torch.tensor([0.75, 0.5, 1 / 6, 4.905, 0.0], dtype=torch.float64)
    M = torch.einsum("spij,p->sij", H, c)
    cos = torch.cos(q[:, 1])
    exact = torch.stack([torch.stack([torch.full_like(cos, 1.5), 0.5 * cos], -1),
                         torch.stack([0.5 * cos, torch.full_like(cos, 1 / 3)], -1)], -2)
    torch.testing.assert_close(M, exact, rtol=0, atol=1e-14)
    # the cubic term's Hessian depends on the velocity: 6 ẋ in the (x, x) entry
    torch.testing.assert_close(H[:, 4, 0, 0], 6 * qd[:, 0], rtol=0, atol=1e-13)
    assert float(H[:, 3].abs().max()) == 0.0


def test_dissipated_power_is_the_rate_to_the_power_n_plus_one():
    """ψ = |q̇|^(n+1)/(n+1) takes q̇ ψ'(q̇) = |q̇|^(n+1) out of the motion; on a relative rate
    r = q̇₂ − q̇₁ it is |r|^(n+1)."""
    lib = RayleighLibrary(["a", "b"], powers=(0, 1, 2, 3), rates="relative")
    g = torch.Generator().manual_seed(1)
    qd = torch.randn(40, 2, generator=g, dtype=torch.float64)
    P = dissipated_power(lib, torch.zeros_like(qd), qd)
    for k, (w, n) in enumerate(zip(lib.weights, lib.powers)):
        rate = qd @ torch.as_tensor(np.asarray(w, dtype=float))
        torch.testing.assert_close(P[:, k], rate.abs() ** (int(n) + 1), rtol=1e-12, atol=1e-14)


def test_constrained_lstsq_projects_onto_a_half_space():
    """min ½‖x − x*‖² s.t. aᵀx ≥ h is x* + max(0, h − aᵀx*) a/‖a‖²; two contradicting
    constraints are infeasible."""
    rng = np.random.default_rng(0)
    x_star = rng.normal(size=4)
    a = rng.normal(size=4)
    h = float(a @ x_star) + 1.5
    x = constrained_lstsq(np.eye(4), x_star, a[None], np.array([h]))
    np.testing.assert_allclose(x, x_star + (h - a @ x_star) * a / (a @ a), atol=1e-12)
    # an inactive constraint leaves the least squares alone
    x = constrained_lstsq(np.eye(4), x_star, a[None], np.array([float(a @ x_star) - 1.0]))
    np.testing.assert_allclose(x, x_star, atol=1e-14)
    # a general G: the KKT conditions Gx − b = μ a, μ ≥ 0, aᵀx = h
    B = rng.normal(size=(6, 4))
    G, b = B.T @ B, B.T @ rng.normal(size=6)
    x = constrained_lstsq(G, b, a[None], np.array([h]))
    mu = (G @ x - b) / a
    np.testing.assert_allclose(mu, mu[0], rtol=1e-8)
    assert mu[0] > 0 and abs(a @ x - h) < 1e-10
    infeasible = constrained_lstsq(np.eye(4), x_star, np.vstack([a, -a]), np.array([1.0, 0.0]))
    assert infeasible is None


def _cart_data(sigma: float, seed: int = 1):
    system = make_system("cart_pendulum", damping_kind="coulomb")
    data = simulate(system, n_trajectories=11, duration=5.0, rate=50.0, seed=seed)
    noisy = add_noise(data, sigma, "q", seed=seed + 1)
    return system, estimate_derivatives(noisy, SavitzkyGolay(window=None, order=3), "q")


def _cart_libraries():
    from lsindy_torch.library import PolynomialTrigLibrary
    lag = PolynomialTrigLibrary(["x", "theta"], angles=[False, True], poly_order=2,
                                trig_order=2)
    return lag, RayleighLibrary(["x", "theta"], powers=(1,))


def test_the_fit_never_returns_the_singular_centre_of_mass_lagrangian():
    """Cart pendulum with undeclared Coulomb friction, σ = 1e-2 on q, ẋ² anchored alone:
    without the constraint the fit returns a Lagrangian whose mass matrix is singular on
    the data (the centre of mass's ¾ (ẋ + ⅓ θ̇ cos θ)²); with it (the default), the
    smallest eigenvalue of the model's own autograd mass matrix over every sample is at
    least the margin, 1e-3 of the anchor's mass, and every Rayleigh force dissipates."""
    _, data = _cart_data(1e-2)
    lag, ray = _cart_libraries()
    known = {"x_dot**2": 0.75}
    q, qd = torch.as_tensor(data.flat("q")), torch.as_tensor(data.flat("qd"))
    least = lambda model: float(torch.linalg.eigvalsh(model.mass_matrix(q, qd).detach()).min())
    free = fit(data, lag, ray, known=known, config=FitConfig(selection={"admissible": False}, uncertainty={"bootstrap": 0}))
    held = fit(data, lag, ray, known=known, config=FitConfig(uncertainty={"bootstrap": 0}))
    assert least(free.model) < 1e-3 * 1.5
    lam = least(held.model)
    assert lam >= 1e-3 * 1.5 * (1 - 1e-6)
    assert held.admissibility["admissible"] and held.admissibility["mass_margin"] == \
        pytest.approx(1.5e-3)
    assert held.admissibility["min_mass_eigenvalue"] == pytest.approx(lam, abs=1e-10)
    power = (held.model.dissipation_terms())
    assert all(v >= 0 for v in power.values())


def test_a_support_without_a_coordinates_inertia_is_no_candidate():
    """With ẋ² known, a support with no θ̇² term has M singular in θ at every sample: its
    refit is None (not a candidate), and the support with θ̇² refits admissibly."""
    system, data = _cart_data(0.0)
    lag, ray = _cart_libraries()
    problem = build_problem(data, lag, ray, {"x_dot**2": 0.75}, FitConfig(uncertainty={"bootstrap": 0}))
    names = [problem.names[k] for k in problem.free_idx]
    mask = lambda terms: torch.tensor([n in terms for n in names])
    no_inertia = mask({"theta_dot*x_dot*cos(theta)", "cos(theta)", "x_dot**2/2",
                       "theta_dot**2/2"} - {"theta_dot**2"})
    assert refit(problem, no_inertia) is None
    x = refit(problem, mask({"theta_dot**2", "theta_dot*x_dot*cos(theta)", "cos(theta)",
                             "x_dot**2/2", "theta_dot**2/2"}))
    assert x is not None
    assert problem.admissibility.report(problem.coefficients(x)).admissible


def test_negative_damping_is_cut_at_zero():
    """A pendulum that gains energy (viscous coefficient −0.1, a known multisine torque
    fixing the scale): the truth's D is not dissipative, so no admissible model holds it;
    the constrained refit keeps D's power non-negative at every sample."""
    from lsindy_torch.data.forcing import Multisine
    from lsindy_torch.systems.generic import SympySystem
    system = SympySystem("anti_damped", ["theta"], "0.5*theta_dot**2 + 9.81*cos(theta)",
                         "-0.05*theta_dot**2", None, angles=[True],
                         initial_conditions={"q": [[-1, 1]], "qd": [[-1, 1]]})
    data = simulate(system, n_trajectories=4, duration=4.0, rate=50.0, seed=0,
                    forcing=Multisine(amplitude=1.0))
    lag = ExpressionLibrary(["theta"], ["theta_dot**2", "cos(theta)"])
    ray = RayleighLibrary(["theta"], powers=(1,))
    cfg = FitConfig(uncertainty={"bootstrap": 0}, selection={"t_min": None},
                    regression={"formulation": "strong", "hygiene": False})
    free = fit(data, lag, ray, config=replace(cfg, selection={"t_min": None, "admissible": False}))
    held = fit(data, lag, ray, config=cfg)
    assert free.model.dissipation_terms()["theta_dot**2/2"] == pytest.approx(-0.1, rel=1e-6)
    assert held.model.dissipation_terms().get("theta_dot**2/2", 0.0) >= -1e-12
    assert held.admissibility["admissible"] and held.admissibility["min_power"] >= -1e-9


def test_a_library_without_inertia_raises_a_named_error():
    """A library with no kinetic term in θ̇ has no admissible model at all."""
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=3, duration=3.0, rate=50.0, seed=0)
    lag = ExpressionLibrary(["theta"], ["cos(theta)", "theta_dot*sin(theta)**2"])
    with pytest.raises(InadmissibleError, match="admissible"):
        fit(data, lag, None, known={"cos(theta)": 9.81},
            config=FitConfig(uncertainty={"bootstrap": 0}, regression={"hygiene": False}))


class _Plain:
    """The least a refit reads of a problem: unscaled, no anchor transform, no known terms."""

    def __init__(self, G, b):
        self.G, self.b = G, b
        self.c_known = torch.zeros_like(b)
        self.free_idx = list(range(b.numel()))
        self.scale = torch.ones_like(b)
        self.transform = None

    def coefficients(self, x):
        return x.clone()


def test_cutting_planes_reach_the_qps_minimiser_whatever_cuts_came_before():
    """One coordinate, M(q_s) = c₀ + c₁ cos q_s + c₂ cos 2q_s + c₃ q_s² (linear in c) ≥ ε
    at 400 samples; the least squares alone is indefinite near q = ±π. The refit on each
    support equals the minimiser of the same QP with all 400 linear constraints, found by
    SLSQP (scipy), to 1e-6; refits after other supports (whose cuts and hot samples the
    loop keeps) give what a fresh constraint gives on that support alone."""
    from scipy.optimize import minimize
    from lsindy_torch.identification.admissibility import Admissibility

    # shuffled, so that no sample's index says where it is
    q = torch.linspace(-3.1, 3.1, 400, dtype=torch.float64)[torch.randperm(
        400, generator=torch.Generator().manual_seed(0))]
    Hk = torch.stack([torch.ones_like(q), torch.cos(q), torch.cos(2 * q), q ** 2], 1)
    H = Hk[:, :, None, None]
    rng = np.random.default_rng(3)
    B = rng.normal(size=(12, 4))
    G = torch.as_tensor(B.T @ B + 0.5 * np.eye(4))
    x_ls = torch.tensor([0.2, 1.0, 0.4, -0.02], dtype=torch.float64)
    b = G @ x_ls
    eps = 1e-3
    problem = _Plain(G, b)

    def qp(sup):
        idx = np.flatnonzero(sup)
        Gs, bs, A = G.numpy()[np.ix_(idx, idx)], b.numpy()[idx], Hk.numpy()[:, idx]
        start = np.zeros(idx.size)
        start[0] = 1.0                          # M = 1: feasible (every support has c₀)
        res = minimize(lambda x: 0.5 * x @ Gs @ x - bs @ x, start,
                       jac=lambda x: Gs @ x - bs, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda x: A @ x - eps,
                                     "jac": lambda x: A}],
                       options={"ftol": 1e-13, "maxiter": 500})
        assert res.success, res.message
        x = np.zeros(4)
        x[idx] = res.x
        return x

    supports = [[1, 1, 1, 1], [1, 1, 0, 1], [1, 1, 1, 0], [1, 1, 0, 0], [1, 0, 1, 1]]
    warm = Admissibility(H, [0, 1, 2, 3], torch.zeros(400, 0, dtype=torch.float64), 4, 1.0)
    for sup in supports:
        mask = torch.tensor(sup, dtype=torch.bool)
        got = warm.refit(problem, mask)
        fresh = Admissibility(H, [0, 1, 2, 3], torch.zeros(400, 0, dtype=torch.float64),
                              4, 1.0).refit(problem, mask)
        want = qp(np.array(sup, dtype=bool))
        assert got is not None and fresh is not None
        np.testing.assert_allclose(got.numpy(), want, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(got.numpy(), fresh.numpy(), rtol=1e-6, atol=1e-7)
        assert float((Hk @ got).min()) >= eps * (1 - 1e-6)
    # the least squares itself was inadmissible, so cuts were made and kept
    assert float((Hk @ x_ls).min()) < 0 and warm.n_cuts > 0
