"""The mass anchor (anchor.py): the scale of L fixed by a mean ∂²L/∂q̇_i² over the data.

Oracles: closed-form second derivatives of hand-written terms, the equality-constrained
least-squares solution from its Lagrange (KKT) system, the true model on exact data."""
import math

import numpy as np
import pytest
import torch

from lsindy_torch.regression.anchor import AnchorTransform, MassAnchor, mass_row
from lsindy_torch.regression.euler_lagrange import NormalEquations
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.fit import fit
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.runs.metrics import express_in_library
from lsindy_torch.data.noise import add_noise
from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
from lsindy_torch.runs.result import format_comparison
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

from helpers import run_config


def _spherical(n=20, seed=0):
    system = make_system("spherical_pendulum")
    return system, simulate(system, n_trajectories=n, duration=5.0, seed=seed)


def test_mass_row_matches_closed_form_second_derivatives():
    system, data = _spherical(n=3)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    th = data.flat("q")[:, 0]
    row_th = mass_row(lag, [data], 0)
    row_ph = mass_row(lag, [data], 1)
    expect = {("theta_dot**2", 0): 2.0, ("theta_dot**2", 1): 0.0,
              ("phi_dot**2*sin(theta)**2", 1): 2 * np.mean(np.sin(th) ** 2),
              ("theta_dot**2*cos(theta)", 0): 2 * np.mean(np.cos(th)),
              ("phi_dot**2*cos(theta)", 1): 2 * np.mean(np.cos(th)),
              ("phi*phi_dot", 1): 0.0, ("phi_dot*theta_dot", 0): 0.0, ("cos(theta)", 0): 0.0}
    for (term, i), value in expect.items():
        k = lag.names.index(term)
        got = float((row_th if i == 0 else row_ph)[k])
        assert got == pytest.approx(value, rel=1e-12, abs=1e-12), term


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("k", [1, 2])
def test_transformed_least_squares_is_the_constrained_least_squares(seed, k):
    """min ‖Θc − y‖² s.t. A c = m (k constraints), via the pivot transform = via the KKT
    system."""
    rng = np.random.default_rng(seed)
    m, R = 7, 40
    X = torch.as_tensor(rng.standard_normal((R, m)))
    y = torch.as_tensor(rng.standard_normal(R))
    A = torch.as_tensor(rng.standard_normal((k, m)))
    masses = torch.as_tensor(rng.uniform(0.5, 2.0, k))
    P = [2, 5][:k]
    T = torch.eye(m, dtype=torch.float64)
    T[P, :] = -torch.linalg.solve(A[:, P], A)
    T[torch.tensor(P)[:, None], torch.tensor(P)[None, :]] = torch.eye(k, dtype=torch.float64)
    tr = AnchorTransform(tuple(MassAnchor(f"q{i}", float(v)) for i, v in enumerate(masses)),
                         A, P, torch.linalg.solve(A[:, P], masses), T)
    ne = tr.normal_equations(NormalEquations(X.T @ X, X.T @ y, y @ y, R))
    free = [j for j in range(m) if j not in P]
    c = torch.zeros(m, dtype=torch.float64)
    c[P] = tr.values
    rhs = ne.rhs - ne.gram[:, P] @ tr.values
    c[free] = torch.linalg.solve(ne.gram[free][:, free], rhs[free])
    c = tr.coefficients(c)
    kkt = torch.zeros(m + k, m + k, dtype=torch.float64)
    kkt[:m, :m], kkt[:m, m:], kkt[m:, :m] = X.T @ X, A.T, A
    ref = torch.linalg.solve(kkt, torch.cat([X.T @ y, masses]))
    torch.testing.assert_close(c, ref[:m], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(A @ c, masses, rtol=1e-12, atol=1e-12)


def test_exact_data_give_the_true_model_and_meet_the_constraint():
    system = make_system("double_pendulum")
    data = simulate(system, n_trajectories=8, duration=4.0, seed=3)
    lag, ray, _ = clean_library(PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2),
                                RayleighLibrary(system.coordinates))
    truth = express_in_library(system.lagrangian, system.dissipation, lag, ray, system.angles)
    c_true = torch.tensor([truth.lagrangian.get(n, 0.0) for n in lag.names], dtype=torch.float64)
    row = mass_row(lag, [data], 1)
    anchor = MassAnchor("theta2", float(row @ c_true))
    res = fit(data, lag, ray, config=FitConfig(uncertainty={"bootstrap": 50}), anchor=anchor)
    learned = {**res.model.lagrangian_terms(), **res.model.dissipation_terms()}
    true = {**truth.lagrangian, **truth.dissipation}
    assert set(learned) == set(true)
    for k, v in true.items():
        assert learned[k] == pytest.approx(v, rel=1e-3), k
    assert float(row @ res.model.C.detach()) == pytest.approx(anchor.value, rel=1e-10)
    assert res.anchor_pivot == {"theta2": "theta2_dot**2"}
    # the pivot is estimated, so it has an uncertainty too
    assert math.isfinite(res.coefficient_std["theta2_dot**2"])
    assert res.coefficient_std["theta2_dot**2"] < 1e-2


def _noisy_spherical(sigma, on, seed):
    system, exact = _spherical(seed=seed)
    data = estimate_derivatives(add_noise(exact, sigma, on, seed=seed + 100), SavitzkyGolay())
    lag, ray, _ = clean_library(PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2),
                                RayleighLibrary(system.coordinates))
    truth = express_in_library(system.lagrangian, system.dissipation, lag, ray, system.angles)
    return data, lag, ray, truth


def test_mass_anchor_fixes_the_spherical_pendulum_where_a_known_term_cannot():
    """σ = 1e-3 on q only: the polar angle stays in about [0.3, π/2], where θ̇²·(trig mix)
    imitates θ̇², so fixing the θ̇² coefficient leaves the scale free (the fit drifts to
    L ≈ 0); fixing the mean mass does not."""
    data, lag, ray, truth = _noisy_spherical(1e-3, "q", 0)
    true = {**truth.lagrangian, **truth.dissipation}
    cfg = FitConfig(uncertainty={"bootstrap": 0}, regression={"hygiene": False})
    by_term = fit(data, lag, ray, known={"theta_dot**2": 0.5}, config=cfg)
    by_mass = fit(data, lag, ray, config=cfg, anchor=MassAnchor("theta", 1.0))
    learned_t = {**by_term.model.lagrangian_terms(), **by_term.model.dissipation_terms()}
    learned_m = {**by_mass.model.lagrangian_terms(), **by_mass.model.dissipation_terms()}
    assert set(learned_t) != set(true)
    assert abs(learned_t.get("cos(theta)", 0.0) - 9.81) > 1.0  # gravity lost or rescaled
    assert set(learned_m) == set(true)
    for k, v in true.items():
        assert learned_m[k] == pytest.approx(v, rel=0.03), k


def test_pipeline_anchor_mass_and_its_report():
    run = identify(run_config("single_pendulum", anchor="mass", noise={"sigma": 1e-3}))
    assert run.metrics()["exact_support"]
    out = run.to_json()
    assert out["anchor"] == {"mass": {"theta": pytest.approx(1.0)},
                             "pivot": {"theta": "theta_dot**2"}}
    assert out["known"] == {}
    assert "mass anchor" in format_comparison(run)
    user = identify(run_config("single_pendulum", anchor={"mass": {"theta": 2.0}}))
    assert user.fit.model.lagrangian_terms()["theta_dot**2"] == pytest.approx(1.0, rel=1e-6)
    assert user.fit.model.lagrangian_terms()["cos(theta)"] == pytest.approx(2 * 9.81, rel=1e-4)


@pytest.mark.parametrize("anchor,match", [
    ({"mass": {"theta": -1.0}}, r"^anchor\.mass\.theta must be a positive number"),
    ({"mass": {}}, r"^anchor\.mass must map coordinates to mean masses"),
    ({"mass": {"theta": 1.0}, "pivot": 3}, r"^anchor\.pivot must be a term"),
    ({"mass": {"theta": 1.0}, "theta_dot**2": 0.5}, r"^anchor\.theta_dot\*\*2 a mass anchor"),
    ("weight", r"^anchor must be auto, mass, masses, null"),
])
def test_bad_mass_anchors_are_named(anchor, match):
    from lsindy_torch.runs.config_checks import ConfigError
    with pytest.raises(ConfigError, match=match):
        identify(run_config("single_pendulum", anchor=anchor))


def test_fit_refuses_an_unknown_coordinate_and_a_known_pivot():
    system, data = _spherical(n=3)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    with pytest.raises(ValueError, match="not a coordinate"):
        fit(data, lag, config=FitConfig(uncertainty={"bootstrap": 0}), anchor=MassAnchor("psi", 1.0))
    with pytest.raises(ValueError, match="also a known term"):
        fit(data, lag, known={"theta_dot**2": 0.5}, config=FitConfig(uncertainty={"bootstrap": 0}),
            anchor=MassAnchor("theta", 1.0))


def test_ensemble_draws_meet_the_constraint():
    from lsindy_torch.identification.ensemble import ensemble_fit
    system = make_system("single_pendulum")
    data = add_noise(simulate(system, n_trajectories=10, duration=4.0, seed=1), 1e-3, "q_qd",
                     seed=2)
    data = estimate_derivatives(data, SavitzkyGolay())
    lag, ray, _ = clean_library(PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2),
                                RayleighLibrary(system.coordinates))
    anchor = MassAnchor("theta", 1.0)
    ens = ensemble_fit(data, lag, ray, config=FitConfig(uncertainty={"bootstrap": 0}, regression={"hygiene": False}),
                       n_models=8, anchor=anchor)
    row = mass_row(lag, [data], 0)
    assert ens.draws.shape == (8, len(lag) + len(ray))  # every draw is checked, and there are 8
    for draw in ens.draws:
        assert float(row @ draw[:len(lag)]) == pytest.approx(1.0, rel=1e-9)


def test_one_mass_per_coordinate_rules_out_the_centre_of_mass_lagrangian():
    """Cart pendulum, σ = 6e-2 on q and q̇: with one anchor and no admissibility constraint
    the fit settles on the degenerate L ≈ ¾ (ẋ + ⅓ θ̇ cos θ)² of the centre of mass
    (gravity lost, singular mass matrix); the constraint (the default) excludes it, and so
    does a mean mass per coordinate (anchor=masses)."""
    noise = {"sigma": 6e-2, "on": "q_qd"}
    free = identify(run_config("cart_pendulum", anchor="mass", noise=noise,
                               optimizer={"name": "apgd"}, selection={"admissible": False}))
    one = identify(run_config("cart_pendulum", anchor="mass", noise=noise))
    every = identify(run_config("cart_pendulum", anchor="masses", noise=noise))
    assert "cos(theta)" not in free.fit.model.lagrangian_terms()
    L = free.fit.model.lagrangian_terms()  # mass matrix ≈ singular: det / (M_xx M_θθ) at θ = 0
    det = 2 * L["x_dot**2"] * 2 * (L["theta_dot**2"] + L.get("theta_dot**2*cos(theta)**2", 0))
    assert det - L["theta_dot*x_dot*cos(theta)"] ** 2 < 0.1 * det
    assert free.fit.admissibility == {}
    # the constrained fit: M positive definite at every sample by the model's own autograd
    # mass matrix, with the margin 1e-3 of the anchor's mass (1.5 kg)
    q = torch.as_tensor(one.data.flat("q"))
    qd = torch.as_tensor(one.data.flat("qd"))
    lam = torch.linalg.eigvalsh(one.fit.model.mass_matrix(q, qd).detach()).min()
    assert float(lam) >= 1e-3 * 1.5 * (1 - 1e-6)
    assert one.fit.admissibility["admissible"]
    assert abs(one.fit.admissibility["min_mass_eigenvalue"] - float(lam)) < 1e-8
    assert every.metrics()["exact_support"]
    assert every.metrics()["max_rel_coef_error"] < 0.1
    assert set(every.to_json()["anchor"]["pivot"]) == {"x", "theta"}
