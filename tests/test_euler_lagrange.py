"""Regression matrix Θ (Eqs. 12–14): Euler–Lagrange and dissipation columns against sympy,
shapes and extra force blocks, chunked normal equations, and the residual identity
Θ·[C, E] = τ on data from the reference systems' hand-written equations of motion.

Oracles: per-term columns Σ_j ∂²φ/∂q̇_i∂q̇_j q̈_j + ∂²φ/∂q̇_i∂q_j q̇_j − ∂φ/∂q_i and ∂ψ/∂q̇_i
derived by sympy and lambdified with NumPy (tolerance 1e-10 relative, 1e-10·max|column|
absolute); accelerations from ``closed_form_acceleration`` (NumPy, no sympy, no autograd),
with the true coefficients matched to the library terms by name (not by regression).
"""
import numpy as np
import pytest
import sympy as sp
import torch

from lsindy_torch.regression.euler_lagrange import (accumulate_normal_equations,
                                         generic_lagrangian_columns, lagrangian_columns,
                                         rayleigh_columns, regression_matrix)
from lsindy_torch.library import ExpressionLibrary, PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.runs.metrics import express_in_library
from lsindy_torch.library.symbols import coordinate_symbols
from lsindy_torch.systems import CartPendulum, DoublePendulum, SinglePendulum, SphericalPendulum


def _t(a):
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)


def _sympy_el_columns(exprs, coords, q, qd, qdd):
    """(N, n, p) Euler–Lagrange columns of every term, by sympy differentiation."""
    qs, qds = coordinate_symbols(coords)
    qdds = [sp.Symbol(f"{c}_ddot", real=True) for c in coords]
    n = len(coords)
    cols = []
    for i in range(n):
        for phi in exprs:
            p_i = sp.diff(phi, qds[i])
            cols.append(sum(sp.diff(p_i, qds[j]) * qdds[j] + sp.diff(p_i, qs[j]) * qds[j]
                            for j in range(n)) - sp.diff(phi, qs[i]))
    # d/dq̇ sign(q̇) = DiracDelta(q̇): zero at the (nonzero) random velocities
    f = sp.lambdify([*qs, *qds, *qdds], cols, modules=[{"DiracDelta": np.zeros_like}, "numpy"],
                    cse=True)
    vals = f(*q.T, *qd.T, *qdd.T)
    vals = np.stack([np.broadcast_to(np.asarray(v, dtype=float), q.shape[:1]) for v in vals], -1)
    return vals.reshape(q.shape[0], n, len(exprs))


def _sympy_rayleigh_columns(exprs, coords, qd):
    _, qds = coordinate_symbols(coords)
    cols = [sp.diff(psi, v) for v in qds for psi in exprs]
    f = sp.lambdify(qds, cols, modules="numpy")
    vals = f(*qd.T)
    vals = np.stack([np.broadcast_to(np.asarray(v, dtype=float), qd.shape[:1]) for v in vals], -1)
    return vals.reshape(qd.shape[0], len(coords), len(exprs))


def _assert_columns_close(got, want):
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(want).max()))


LIBRARIES = {
    "double_pendulum": lambda: PolynomialTrigLibrary(("theta1", "theta2"), (True, True), 2, 2),
    "cart_pendulum": lambda: PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2,
                                                   include_positions=True),
    "spherical_pendulum": lambda: PolynomialTrigLibrary(("theta", "phi"), (True, False), 2, 2),
    "cart_no_positions_capped_subset": lambda: PolynomialTrigLibrary(
        ("x", "theta"), (False, True), 3, 2, total_order=4, include_positions=False
    ).subset([0, 2, 5, 9, 14, 20, 27, 33, 40]),
    "single_pendulum_constant": lambda: PolynomialTrigLibrary(("theta",), (True,), 3, 3,
                                                              include_constant=True),
    "unusual_expressions": lambda: ExpressionLibrary(("x", "y"), [
        "exp(x)*x_dot**3", "tanh(x_dot)*sin(y)", "x_dot*y_dot/(1 + x**2)",
        "sqrt(1 + y_dot**2)*cos(x)", "log(2 + x**2)*y_dot**2", "x*y_dot",
        "x_dot**2*Abs(x_dot)*y", "atan(y)*x_dot*y_dot", "cosh(x_dot)", "7"]),
}


@pytest.mark.parametrize("name", list(LIBRARIES))
def test_lagrangian_columns_match_sympy(name, states):
    lib = LIBRARIES[name]()
    angles = getattr(lib, "angles", (False,) * lib.n_dof)
    q, qd, qdd = states(angles, 150, seed=11)
    got = lagrangian_columns(lib, _t(q), _t(qd), _t(qdd))
    assert got.shape == (150, lib.n_dof, len(lib)) and got.dtype == torch.float64
    _assert_columns_close(got.numpy(), _sympy_el_columns(lib.exprs, lib.coordinates, q, qd, qdd))


@pytest.mark.parametrize("name", ["double_pendulum", "cart_pendulum",
                                  "cart_no_positions_capped_subset"])
def test_generic_columns_match_sympy_and_structured(name, states):
    """The generic nested-jvp path (the reference for any library) on the structured
    libraries: equal to sympy, and to the libraries' own fast path."""
    lib = LIBRARIES[name]()
    q, qd, qdd = states(lib.angles, 100, seed=15)
    generic = generic_lagrangian_columns(lib, _t(q), _t(qd), _t(qdd))
    _assert_columns_close(generic.numpy(),
                          _sympy_el_columns(lib.exprs, lib.coordinates, q, qd, qdd))
    fast = lagrangian_columns(lib, _t(q), _t(qd), _t(qdd))
    torch.testing.assert_close(fast, generic, rtol=1e-12, atol=1e-12 * float(generic.abs().max()))


def test_lagrangian_columns_known_values():
    """Hand-derived columns of a few single-pendulum terms (no sympy at all)."""
    lib = ExpressionLibrary(("theta",), ["theta_dot**2", "cos(theta)", "theta_dot*sin(theta)",
                                         "theta_dot**2*cos(theta)"])
    th, w, a = np.array([[0.7], [-2.0]]), np.array([[1.3], [0.4]]), np.array([[-0.9], [2.5]])
    got = lagrangian_columns(lib, _t(th), _t(w), _t(a)).numpy()[:, 0, :]
    th, w, a = th[:, 0], w[:, 0], a[:, 0]
    want = np.stack([2 * a, np.sin(th), 0 * th,  # θ̇ sin θ is a total derivative: column 0
                     2 * a * np.cos(th) - 2 * w**2 * np.sin(th) + w**2 * np.sin(th)], -1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("rates", ["absolute", "both", [[0.5, -2.0, 1.0], [0.0, 3.0, -1.0]]])
def test_rayleigh_columns_match_sympy(rates, states):
    coords = ("a", "b", "c")
    lib = RayleighLibrary(coords, powers=(0, 1, 2, 3), rates=rates)
    q, qd, _ = states((False,) * 3, 150, seed=12)
    got = rayleigh_columns(lib, _t(q), _t(qd))
    assert got.shape == (150, 3, len(lib))
    _assert_columns_close(got.numpy(), _sympy_rayleigh_columns(lib.exprs, coords, qd))


def test_rayleigh_columns_zero_rate_coulomb():
    """At zero rate the Coulomb column is sign(0) = 0 (the convention of the systems)."""
    lib = RayleighLibrary(("a", "b"), powers=(0, 1))
    qd = _t([[0.0, 2.0], [-1.0, 0.0]])
    got = rayleigh_columns(lib, qd * 0, qd).numpy()
    want = np.array([[[0, 0, 0, 0], [0, 0, 1, 2]], [[-1, -1, 0, 0], [0, 0, 0, 0]]], dtype=float)
    np.testing.assert_array_equal(got, want)


def test_regression_matrix_blocks(states):
    lag = PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2)
    ray = RayleighLibrary(("x", "theta"), rates="both")
    q, qd, qdd = (_t(a) for a in states((False, True), 40, seed=13))
    f1 = torch.randn(40, 2, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    f2 = torch.randn(40, 2, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    p, h = len(lag), len(ray)
    theta = regression_matrix(lag, ray, q, qd, qdd)
    assert theta.shape == (40, 2, p + h)
    theta_f = regression_matrix(lag, ray, q, qd, qdd, forces=[f1, f2])
    assert theta_f.shape == (40, 2, p + h + 3)
    torch.testing.assert_close(theta_f[..., :p], lagrangian_columns(lag, q, qd, qdd))
    torch.testing.assert_close(theta_f[..., p:p + h], rayleigh_columns(ray, q, qd))
    torch.testing.assert_close(theta_f[..., p + h:p + h + 2], f1, rtol=0, atol=0)
    torch.testing.assert_close(theta_f[..., p + h + 2:], f2, rtol=0, atol=0)
    assert regression_matrix(lag, None, q, qd, qdd).shape == (40, 2, p)
    assert regression_matrix(lag, None, q, qd, qdd, forces=[f2]).shape == (40, 2, p + 1)
    assert regression_matrix(lag, ray.subset([]), q, qd, qdd).shape == (40, 2, p)


@pytest.mark.parametrize("chunk_size", [7, 50, 1000])
def test_accumulate_normal_equations_matches_full(chunk_size, states):
    lag = PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2)
    ray = RayleighLibrary(("x", "theta"))
    N = 50
    q, qd, qdd = (_t(a) for a in states((False, True), N, seed=14))
    tau = torch.randn(N, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    forces = lambda q_, qd_, qdd_: torch.stack([torch.sin(q_), qd_ * qdd_], -1)  # (N, 2, 2)
    theta = regression_matrix(lag, ray, q, qd, qdd, [forces(q, qd, qdd)]).reshape(N * 2, -1)
    y = tau.reshape(-1)
    ne = accumulate_normal_equations(lag, ray, q, qd, qdd, tau, chunk_size=chunk_size,
                                     forces=lambda sl: forces(q[sl], qd[sl], qdd[sl]))
    scale = float((theta.T @ theta).abs().max())
    torch.testing.assert_close(ne.gram, theta.T @ theta, rtol=1e-10, atol=1e-10 * scale)
    torch.testing.assert_close(ne.rhs, theta.T @ y, rtol=1e-10, atol=1e-10 * scale)
    torch.testing.assert_close(ne.yy, y @ y, rtol=1e-10, atol=0)
    assert ne.n_rows == N * 2
    assert ne.gram.shape == (len(lag) + len(ray) + 2,) * 2
    # without τ: the right-hand side is zero
    ne0 = accumulate_normal_equations(lag, ray, q, qd, qdd, None, chunk_size=chunk_size)
    assert float(ne0.rhs.abs().max()) == 0.0 and float(ne0.yy) == 0.0
    torch.testing.assert_close(ne0.gram, ne.gram[:-2, :-2], rtol=1e-10, atol=1e-10 * scale)


# ---------------------------------------------------------------- residual identity (Eq. 14)

SYSTEMS = {
    "single_pendulum": lambda: SinglePendulum(m=0.7, l=1.3, g=9.5, damping=0.4),
    "single_pendulum_coulomb": lambda: SinglePendulum(damping=0.3, damping_kind="coulomb"),
    "cart_pendulum": lambda: CartPendulum(M=2.3, m=0.7, l=1.4, g=9.7, damping=(0.3, 0.8)),
    "double_pendulum": lambda: DoublePendulum(m1=1.5, m2=0.6, l1=0.8, l2=1.2, damping=(0.2, 0.7)),
    "double_pendulum_relative": lambda: DoublePendulum(
        damping=(0.3, 0.6), damping_kind=("coulomb", "quadratic"), damping_rates="relative"),
    "spherical_pendulum": lambda: SphericalPendulum(m=0.6, l=1.7, g=9.7, damping=(0.2, 0.4),
                                                    damping_kind=3),
}


def _system_data(system, n=200, seed=21):
    rng = np.random.default_rng(seed)
    dof = system.n_dof
    q = rng.uniform(-np.pi, np.pi, (n, dof))
    if isinstance(system, SphericalPendulum):
        q[:, 0] = rng.uniform(0.3, 2.8, n)
    qd = rng.normal(scale=1.5, size=(n, dof))
    tau = rng.normal(scale=3.0, size=(n, dof))
    qdd = system.closed_form_acceleration(q, qd, tau)
    return q, qd, qdd, tau


def _libraries(system):
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2, 3),
                          rates="both" if system.n_dof > 1 else "absolute")
    return lag, ray


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_residual_identity_with_true_coefficients(name, coefficients_on):
    system = SYSTEMS[name]()
    lag, ray = _libraries(system)
    C = coefficients_on(system.lagrangian, lag, expand=True)
    E = coefficients_on(system.dissipation, ray)
    assert np.count_nonzero(C) >= 2 and np.count_nonzero(E) >= 1
    q, qd, qdd, tau = _system_data(system)
    theta = regression_matrix(lag, ray, _t(q), _t(qd), _t(qdd)).numpy()
    pred = theta @ np.concatenate([C, E])
    np.testing.assert_allclose(pred, tau, rtol=1e-9, atol=1e-9 * np.abs(tau).max())
    # the dissipation block is needed: without E the identity fails
    pred_no_e = theta[..., :len(lag)] @ C
    assert np.abs(pred_no_e - tau).max() > 1e-3


@pytest.mark.parametrize("name", ["cart_pendulum", "double_pendulum_relative",
                                  "spherical_pendulum"])
def test_residual_identity_express_in_library(name):
    """Same identity with the truth expressed on the *cleaned* libraries by the package."""
    system = SYSTEMS[name]()
    lag, ray = _libraries(system)
    lag, ray, _ = clean_library(lag, ray)
    truth = express_in_library(system.lagrangian, system.dissipation, lag, ray, system.angles)
    assert truth.representable
    C = np.array([truth.lagrangian.get(n, 0.0) for n in lag.names])
    E = np.array([truth.dissipation.get(n, 0.0) for n in ray.names])
    q, qd, qdd, tau = _system_data(system, seed=22)
    theta = regression_matrix(lag, ray, _t(q), _t(qd), _t(qdd)).numpy()
    np.testing.assert_allclose(theta @ np.concatenate([C, E]), tau, rtol=1e-9,
                               atol=1e-9 * np.abs(tau).max())
