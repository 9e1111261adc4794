"""Shared helpers for the library / Euler–Lagrange / hygiene / model tests."""
import numpy as np
import pytest
import sympy as sp


def _coefficients_on(expr, library, expand: bool = False) -> np.ndarray:
    """Coefficients of ``expr`` (a sum of library terms times numbers) on ``library``.

    Independent of the package's regression: each additive term ``a * f`` of ``expr`` is
    matched structurally to the library term ``c * f`` with the same non-numeric factor ``f``,
    and contributes ``a / c``. Raises KeyError when a term is not in the library.
    """
    lookup = {}
    for k, e in enumerate(library.exprs):
        c, f = e.as_coeff_Mul()
        lookup.setdefault(f, (k, c))
    coef = np.zeros(len(library))
    expr = sp.expand(expr) if expand else expr
    if expr == 0:
        return coef
    for term in sp.Add.make_args(expr):
        a, f = term.as_coeff_Mul()
        if f not in lookup:
            raise KeyError(f"{f} is not a term of the library")
        k, c = lookup[f]
        coef[k] += float(a / c)
    return coef


@pytest.fixture
def coefficients_on():
    """``coefficients_on(expr, library, expand=False) -> np.ndarray`` (see above)."""
    return _coefficients_on


def random_states(angles, n_states=200, seed=0, polar=None):
    """Random NumPy (q, q̇, q̈) (N, n): angles U[−π, π], other positions N(0, 1.5²),
    velocities and accelerations N(0, 1.5²). ``polar``: index of an angle to draw from
    [0.3, 2.8] instead (spherical pendulum: away from the poles)."""
    rng = np.random.default_rng(seed)
    n = len(angles)
    q = 1.5 * rng.standard_normal((n_states, n))
    for i, a in enumerate(angles):
        if a:
            q[:, i] = rng.uniform(-np.pi, np.pi, n_states)
    if polar is not None:
        q[:, polar] = rng.uniform(0.3, 2.8, n_states)
    qd = 1.5 * rng.standard_normal((n_states, n))
    qdd = 1.5 * rng.standard_normal((n_states, n))
    return q, qd, qdd


@pytest.fixture
def states():
    """``states(angles, n_states=200, seed=0, polar=None) -> (q, qd, qdd)`` NumPy float64."""
    return random_states
