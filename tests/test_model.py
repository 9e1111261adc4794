"""LagrangianModel: forward dynamics with the true coefficients against the reference
systems' hand-written equations of motion, the mass matrix against hand-derived and
autograd-Hessian oracles, symbolic/LaTeX views, and the mass-matrix check.

Oracles: ``closed_form_acceleration`` (NumPy, hand-written), the double pendulum's M written
out here, and ``torch.autograd.functional`` (hessian/jacobian) of a Lagrangian written by
hand in torch, per sample. Tolerance 1e-9 (relative, and absolute × max |q̈|).
"""
import numpy as np
import pytest
import sympy as sp
import torch

from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.runs.metrics import express_in_library
from lsindy_torch.dynamics.model import LagrangianModel, SingularMassMatrixError
from lsindy_torch.library.symbols import coordinate_symbols
from lsindy_torch.systems import CartPendulum, DoublePendulum, SinglePendulum, SphericalPendulum


def _t(a):
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)


SYSTEMS = {
    "single_pendulum": lambda: SinglePendulum(m=0.7, l=1.3, g=9.5, damping=0.4),
    "single_pendulum_quadratic": lambda: SinglePendulum(damping=0.3, damping_kind="quadratic"),
    "cart_pendulum": lambda: CartPendulum(M=2.3, m=0.7, l=1.4, g=9.7, damping=(0.3, 0.8)),
    "double_pendulum": lambda: DoublePendulum(m1=1.5, m2=0.6, l1=0.8, l2=1.2, damping=(0.2, 0.7)),
    "double_pendulum_relative": lambda: DoublePendulum(
        damping=(0.3, 0.6), damping_kind=("coulomb", "viscous"), damping_rates="relative"),
    "spherical_pendulum": lambda: SphericalPendulum(m=0.6, l=1.7, g=9.7, damping=(0.2, 0.4)),
}


def _states(system, n=150, seed=31):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, system.n_dof))
    if isinstance(system, SphericalPendulum):
        q[:, 0] = rng.uniform(0.3, 2.8, n)  # away from the poles (singular M)
    qd = rng.normal(scale=1.5, size=(n, system.n_dof))
    tau = rng.normal(scale=3.0, size=(n, system.n_dof))
    return q, qd, tau


def _libraries(system):
    return (PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2),
            RayleighLibrary(system.coordinates, rates="both" if system.n_dof > 1 else "absolute"))


def _true_model_by_name(system, coefficients_on):
    lag, ray = _libraries(system)
    C = coefficients_on(system.lagrangian, lag, expand=True)
    E = coefficients_on(system.dissipation, ray)
    return LagrangianModel(lag, ray, C, E)


def _true_model_expressed(system):
    lag, ray, _ = clean_library(*_libraries(system))
    truth = express_in_library(system.lagrangian, system.dissipation, lag, ray, system.angles)
    assert truth.representable
    C = [truth.lagrangian.get(n, 0.0) for n in lag.names]
    E = [truth.dissipation.get(n, 0.0) for n in ray.names]
    return LagrangianModel(lag, ray, C, E)


def _assert_acc_close(got, want):
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_true_model_matches_closed_form(name, coefficients_on):
    system = SYSTEMS[name]()
    model = _true_model_by_name(system, coefficients_on)
    q, qd, tau = _states(system)
    with torch.no_grad():
        free = model(_t(q), _t(qd)).numpy()
        forced = model(_t(q), _t(qd), _t(tau)).numpy()
    assert free.shape == q.shape and free.dtype == np.float64
    _assert_acc_close(free, system.closed_form_acceleration(q, qd))
    _assert_acc_close(forced, system.closed_form_acceleration(q, qd, tau))
    assert np.abs(forced - free).max() > 1e-2  # τ really enters


@pytest.mark.parametrize("name", ["single_pendulum", "cart_pendulum", "double_pendulum",
                                  "spherical_pendulum"])
def test_true_model_on_cleaned_library_matches_closed_form(name):
    system = SYSTEMS[name]()
    model = _true_model_expressed(system)
    q, qd, tau = _states(system, seed=32)
    with torch.no_grad():
        _assert_acc_close(model(_t(q), _t(qd)).numpy(), system.closed_form_acceleration(q, qd))
        _assert_acc_close(model(_t(q), _t(qd), _t(tau)).numpy(),
                          system.closed_form_acceleration(q, qd, tau))


def test_double_pendulum_mass_matrix(coefficients_on):
    m1, m2, l1, l2 = 1.5, 0.6, 0.8, 1.2
    system = DoublePendulum(m1=m1, m2=m2, l1=l1, l2=l2)
    model = _true_model_by_name(system, coefficients_on)
    q, qd, _ = _states(system, 100)
    M = model.mass_matrix(_t(q), _t(qd)).detach().numpy()
    c = np.cos(q[:, 0] - q[:, 1])
    want = np.empty((100, 2, 2))
    want[:, 0, 0] = (m1 + m2) * l1**2
    want[:, 0, 1] = want[:, 1, 0] = m2 * l1 * l2 * c
    want[:, 1, 1] = m2 * l2**2
    np.testing.assert_allclose(M, want, rtol=1e-12, atol=1e-12)
    model.check_mass_matrix(_t(q), _t(qd))  # positive definite: no error


# ---------------------------------------------------------------- autograd oracle

# A 2-dof (x, theta) Lagrangian and dissipation written by hand, in the library's terms.
L_TERMS = {"x_dot**2": 1.3, "theta_dot*x_dot*cos(theta)": 0.4, "theta_dot**2": 0.6,
           "theta_dot**2*sin(theta)**2": 0.8, "cos(theta)": 2.1, "x**2": -0.5,
           "theta_dot*x*sin(theta)": 0.3, "x*x_dot*sin(theta)": 0.2}
D_TERMS = {"x_dot**2/2": 0.7, "theta_dot**2*Abs(theta_dot)/3": 0.2,
           "(theta_dot - x_dot)**4/4": 0.15}


def _L_torch(q, qd):
    x, th = q
    xd, thd = qd
    return (1.3 * xd**2 + 0.4 * xd * thd * torch.cos(th) + 0.6 * thd**2
            + 0.8 * thd**2 * torch.sin(th)**2 + 2.1 * torch.cos(th) - 0.5 * x**2
            + 0.3 * x * thd * torch.sin(th) + 0.2 * x * xd * torch.sin(th))


def _D_torch(qd):
    xd, thd = qd
    return 0.7 * xd**2 / 2 + 0.2 * torch.abs(thd)**3 / 3 + 0.15 * (thd - xd)**4 / 4


def _oracle(q, qd, tau):
    """Per-sample M = ∂²L/∂q̇², and q̈ = M⁻¹(τ + ∂L/∂q − ∂²L/∂q̇∂q q̇ − ∂D/∂q̇), by autograd."""
    Ms, acc = [], []
    for qi, qdi, ti in zip(q, qd, tau):
        z = torch.cat([qi, qdi])
        H = torch.autograd.functional.hessian(lambda z_: _L_torch(z_[:2], z_[2:]), z)
        dL = torch.autograd.functional.jacobian(lambda z_: _L_torch(z_[:2], z_[2:]), z)
        dD = torch.autograd.functional.jacobian(_D_torch, qdi)
        M, Nqq = H[2:, 2:], H[2:, :2]  # ∂²L/∂q̇², ∂²L/∂q̇∂q
        Ms.append(M)
        acc.append(torch.linalg.solve(M, ti + dL[:2] - Nqq @ qdi - dD))
    return torch.stack(Ms), torch.stack(acc)


def test_autograd_oracle_mass_matrix_and_acceleration():
    coords = ("x", "theta")
    lag = PolynomialTrigLibrary(coords, (False, True), 2, 2)
    ray = RayleighLibrary(coords, rates="both")
    C = torch.zeros(len(lag), dtype=torch.float64)
    for name, c in L_TERMS.items():
        C[lag.index(name)] = c
    E = torch.zeros(len(ray), dtype=torch.float64)
    for name, c in D_TERMS.items():
        E[ray.index(name)] = c
    model = LagrangianModel(lag, ray, C, E)
    g = torch.Generator().manual_seed(5)
    n = 25
    q = torch.stack([torch.randn(n, generator=g, dtype=torch.float64),
                     (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * torch.pi], -1)
    qd = 1.5 * torch.randn(n, 2, generator=g, dtype=torch.float64)
    tau = 2.0 * torch.randn(n, 2, generator=g, dtype=torch.float64)
    M_want, acc_want = _oracle(q, qd, tau)
    # the model's L is the hand-written one
    torch.testing.assert_close(model.lagrangian(q, qd).detach(),
                               torch.stack([_L_torch(a, b) for a, b in zip(q, qd)]),
                               rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(model.mass_matrix(q, qd).detach(), M_want, rtol=1e-10, atol=1e-10)
    acc = model(q, qd, tau).detach()
    torch.testing.assert_close(acc, acc_want, rtol=1e-9,
                               atol=1e-9 * float(acc_want.abs().max()))


def test_forward_is_differentiable_in_coefficients(coefficients_on):
    """Gradients reach C and E (the model is trained through forward())."""
    system = SYSTEMS["cart_pendulum"]()
    model = _true_model_by_name(system, coefficients_on)
    q, qd, tau = _states(system, 20)
    model(_t(q), _t(qd), _t(tau)).pow(2).sum().backward()
    assert model.C.grad is not None and model.E.grad is not None
    assert float(model.C.grad.abs().max()) > 0 and float(model.E.grad.abs().max()) > 0


# ---------------------------------------------------------------- symbolic views

def _numeric_equal(a, b, coords, rtol):
    qs, qds = coordinate_symbols(coords)
    rng = np.random.default_rng(0)
    f, g = (sp.lambdify([*qs, *qds], e, "numpy") for e in (a, b))
    for _ in range(10):
        x = rng.normal(size=2 * len(coords))
        assert float(f(*x)) == pytest.approx(float(g(*x)), rel=rtol, abs=rtol)


@pytest.mark.parametrize("make", [SinglePendulum, CartPendulum, DoublePendulum,
                                  SphericalPendulum], ids=lambda c: c.__name__)
def test_expressions_equal_truth(make, coefficients_on):
    """Default parameters: every true coefficient has at most 4 significant digits, so the
    4-digit expression, as printed, is the truth exactly (after nsimplify)."""
    system = make()
    rational = lambda e: sp.nsimplify(sp.sympify(str(e), locals={
        s.name: s for s in (*system.q_symbols, *system.qd_symbols)}), rational=True)
    for model in (_true_model_by_name(system, coefficients_on), _true_model_expressed(system)):
        L, D = model.lagrangian_expr(), model.dissipation_expr()
        assert L.free_symbols <= set(system.q_symbols) | set(system.qd_symbols)
        assert sp.simplify(rational(L) - rational(system.lagrangian)) == 0
        assert sp.simplify(rational(D) - rational(system.dissipation)) == 0
        # unrounded: numerically the truth
        _numeric_equal(model.lagrangian_expr(None), system.lagrangian, system.coordinates, 1e-9)
        _numeric_equal(model.dissipation_expr(None), system.dissipation, system.coordinates, 1e-9)
        # rounded to 4 digits: numerically the truth to rounding
        _numeric_equal(L, system.lagrangian, system.coordinates, 1e-3)


def _rounding_model():
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    ray = RayleighLibrary(("theta",))
    C = torch.zeros(len(lib), dtype=torch.float64)
    C[lib.index("theta_dot**2")] = 1.23456789
    C[lib.index("cos(theta)")] = -16.4808
    E = torch.zeros(len(ray), dtype=torch.float64)
    E[ray.index("theta_dot**2/2")] = 0.333333333
    return lib, ray, C, E, LagrangianModel(lib, ray, C, E)


def test_expression_rounding_and_terms():
    lib, ray, C, E, model = _rounding_model()
    th, thd = (s[0] for s in coordinate_symbols(("theta",)))
    exact = model.lagrangian_expr(None)
    assert float(exact.coeff(thd**2)) == 1.23456789
    rounded = model.lagrangian_expr(3)
    assert str(rounded) == "1.23*theta_dot**2 - 16.5*cos(theta)"
    assert float(rounded.coeff(thd**2)) == pytest.approx(1.23, rel=5e-3)
    assert len(rounded.args) == 2  # zero coefficients are left out
    assert str(model.dissipation_expr(3)) == "0.167*theta_dot**2"
    assert float(model.dissipation_expr(None).coeff(thd**2)) == pytest.approx(0.333333333 / 2)
    assert model.lagrangian_terms() == {"theta_dot**2": 1.23456789, "cos(theta)": -16.4808}
    assert model.lagrangian_terms(tol=2.0) == {"cos(theta)": -16.4808}
    assert model.dissipation_terms() == {"theta_dot**2/2": 0.333333333}
    assert LagrangianModel(lib, None, C).dissipation_expr() == 0


def test_rounded_coefficients_have_the_rounded_value():
    *_, model = _rounding_model()
    th, thd = (s[0] for s in coordinate_symbols(("theta",)))
    rounded = model.lagrangian_expr(3)
    assert float(rounded.coeff(thd**2)) == pytest.approx(1.23, abs=1e-12)
    assert float(rounded.coeff(sp.cos(th))) == pytest.approx(-16.5, abs=1e-12)
    assert sp.nsimplify(rounded, rational=True) == sp.Rational(123, 100) * thd**2 \
        - sp.Rational(33, 2) * sp.cos(th)


def test_latex(coefficients_on):
    model = _true_model_by_name(SYSTEMS["double_pendulum"](), coefficients_on)
    tex = model.latex()
    assert set(tex) == {"lagrangian", "dissipation"}
    assert all(isinstance(v, str) for v in tex.values())
    assert r"\dot{\theta}_{1}" in tex["lagrangian"] and r"\dot{\theta}_{2}" in tex["lagrangian"]
    assert r"\cos" in tex["lagrangian"] and r"\dot" in tex["dissipation"]
    single = _true_model_by_name(SYSTEMS["single_pendulum"](), coefficients_on).latex()
    assert r"\dot{\theta}" in single["lagrangian"] and r"\dot{\theta}" in single["dissipation"]


def test_constructor_shape_error():
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    with pytest.raises(ValueError, match="shape"):
        LagrangianModel(lib, None, C=[1.0, 2.0])
    with pytest.raises(ValueError, match="shape"):
        LagrangianModel(lib, RayleighLibrary(("theta",)), E=[1.0])


# ---------------------------------------------------------------- mass-matrix check

def _single_model(**terms):
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    C = torch.zeros(len(lib), dtype=torch.float64)
    for name, c in terms.items():
        C[lib.index(name)] = c
    return LagrangianModel(lib, None, C)


def test_potential_only_model_is_singular():
    model = _single_model(**{"cos(theta)": 9.81})
    q, qd = _t([[0.3], [1.0]]), _t([[0.5], [-0.2]])
    with pytest.raises(SingularMassMatrixError, match="singular"):
        model(q, qd)
    with pytest.raises(SingularMassMatrixError, match="singular"):
        model.check_mass_matrix(q, qd)
    assert issubclass(SingularMassMatrixError, ValueError)


def test_negative_kinetic_coefficient_is_indefinite():
    model = _single_model(**{"theta_dot**2": -0.5, "cos(theta)": 9.81})
    q, qd = _t([[0.3], [1.0]]), _t([[0.5], [-0.2]])
    with pytest.raises(SingularMassMatrixError, match="indefinite"):
        model(q, qd)
    # check=False skips the check and solves M q̈ = f with M = −1: q̈ = 9.81 sin θ
    acc = model(q, qd, check=False).detach().numpy()
    np.testing.assert_allclose(acc, 9.81 * np.sin(q.numpy()), rtol=1e-12)


def test_indefinite_two_dof(coefficients_on):
    system = DoublePendulum()
    lag, _ = _libraries(system)
    C = coefficients_on(system.lagrangian, lag, expand=True)
    C[lag.index("theta2_dot**2")] = -0.5
    model = LagrangianModel(lag, None, C)
    q, qd, _ = _states(system, 10)
    with pytest.raises(SingularMassMatrixError, match="indefinite"):
        model(_t(q), _t(qd))
    assert torch.isfinite(model(_t(q), _t(qd), check=False)).all()


def test_singular_at_one_sample_is_named(coefficients_on):
    """Spherical pendulum truth: M = diag(m l², m l² sin²θ) is singular at the pole θ = 0."""
    system = SphericalPendulum()
    model = _true_model_by_name(system, coefficients_on)
    q, qd, _ = _states(system, 6)
    q[3, 0] = 0.0
    with pytest.raises(SingularMassMatrixError, match=r"singular at sample 3"):
        model(_t(q), _t(qd))
    q[3, 0] = 0.3
    model(_t(q), _t(qd))  # away from the pole: fine
