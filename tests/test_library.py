"""Candidate libraries: sizes and names of the paper's libraries, term values against sympy
(lambdified with NumPy), options, subsets, spec round trips, Rayleigh terms and their
dissipativity, expression and concatenated libraries, argument validation.

Oracles: the term sets are enumerated independently here (itertools over the base
functions); values come from sympy expressions written in this file, lambdified with NumPy.
Tolerance for values: 1e-12 (relative and absolute; all terms are O(1)–O(10)).
"""
import json
from itertools import combinations_with_replacement

import numpy as np
import pytest
import sympy as sp
import torch

from lsindy_torch.library import (ConcatLibrary, ExpressionLibrary, PolynomialTrigLibrary,
                                  RayleighLibrary, library_from_spec)
from lsindy_torch.library.symbols import coordinate_symbols

PAPER = {  # coordinates, angles, Lagrangian terms (poly 2, trig 2); cart: our count, not the
    # paper's (its cart library is "up to fourth order", 61 incl. Rayleigh)
    "single_pendulum": (("theta",), (True,), 17),
    "double_pendulum": (("theta1", "theta2"), (True, True), 89),
    "spherical_pendulum": (("theta", "phi"), (True, False), 59),
    "cart_pendulum": (("x", "theta"), (False, True), 59),
}


def _t(a):
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)


def _lambdified_values(exprs, coords, q, qd):
    """(N, p) NumPy values of sympy ``exprs`` at the states (the oracle)."""
    qs, qds = coordinate_symbols(coords)
    f = sp.lambdify([*qs, *qds], list(exprs), modules="numpy")
    vals = f(*q.T, *qd.T)
    return np.stack([np.broadcast_to(np.asarray(v, dtype=float), q.shape[:1]) for v in vals], -1)


def _monomials(variables, max_degree):
    """All monomials of degree 1..max_degree in ``variables`` (sympy)."""
    return [sp.Mul(*c) for d in range(1, max_degree + 1)
            for c in combinations_with_replacement(variables, d)]


def _expected_terms(coords, angles, poly_order=2, trig_order=2, include_positions=True):
    """Independent enumeration of the paper's library: polynomial monomials, trigonometric
    monomials and their products (constant excluded)."""
    q, qd = coordinate_symbols(coords)
    poly_vars = [s for s, a in zip(q, angles) if not a and include_positions] + list(qd)
    trig_vars = [sp.sin(s) for s, a in zip(q, angles) if a] + [sp.cos(s) for s, a in zip(q, angles) if a]
    P = _monomials(poly_vars, poly_order)
    T = _monomials(trig_vars, trig_order) if trig_vars else []
    return P, T, [p * t for p in P for t in T]


def _total_degree(expr, coords):
    """Degree of ``expr`` in (non-angle positions, velocities, sin, cos): sin/cos replaced by
    fresh symbols, then sympy's total degree."""
    q, qd = coordinate_symbols(coords)
    rep, gens = {}, []
    for s in q:
        S, C = sp.Symbol(f"S_{s}"), sp.Symbol(f"C_{s}")
        rep[sp.sin(s)], rep[sp.cos(s)] = S, C
        gens += [S, C]
    e = expr.xreplace(rep)
    return sp.Poly(e, *q, *qd, *gens).total_degree()


# ---------------------------------------------------------------- PolynomialTrigLibrary

@pytest.mark.parametrize("system", list(PAPER))
def test_paper_library_sizes_and_term_sets(system):
    coords, angles, size = PAPER[system]
    lib = PolynomialTrigLibrary(coords, angles, poly_order=2, trig_order=2)
    assert len(lib) == size
    assert len(set(lib.names)) == size  # names unique
    P, T, PT = _expected_terms(coords, angles)
    assert set(lib.exprs) == set(P) | set(T) | set(PT)
    # paper order: polynomial-only terms, trig-only terms, then the products
    assert set(lib.exprs[:len(P)]) == set(P)
    assert set(lib.exprs[len(P):len(P) + len(T)]) == set(T)
    assert lib.names == [str(e) for e in lib.exprs]


def test_paper_totals_with_rayleigh():
    """Fig. 12: 95 candidates (89 + 6 Rayleigh n = 0..2); Fig. 13: 65 (59 + 6)."""
    for system, total in (("double_pendulum", 95), ("spherical_pendulum", 65)):
        coords, angles, _ = PAPER[system]
        lib = PolynomialTrigLibrary(coords, angles, 2, 2)
        ray = RayleighLibrary(coords, powers=(0, 1, 2))
        assert len(lib) + len(ray) == total


def test_single_pendulum_names_exact():
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    assert lib.names == [
        "theta_dot", "theta_dot**2", "sin(theta)", "cos(theta)", "sin(theta)**2",
        "sin(theta)*cos(theta)", "cos(theta)**2", "theta_dot*sin(theta)",
        "theta_dot*cos(theta)", "theta_dot*sin(theta)**2", "theta_dot*sin(theta)*cos(theta)",
        "theta_dot*cos(theta)**2", "theta_dot**2*sin(theta)", "theta_dot**2*cos(theta)",
        "theta_dot**2*sin(theta)**2", "theta_dot**2*sin(theta)*cos(theta)",
        "theta_dot**2*cos(theta)**2"]


@pytest.mark.parametrize("system", list(PAPER))
def test_term_values_match_sympy(system, states):
    coords, angles, _ = PAPER[system]
    lib = PolynomialTrigLibrary(coords, angles, 2, 2)
    q, qd, _ = states(angles, 200, seed=1)
    got = lib(_t(q), _t(qd)).numpy()
    assert got.shape == (200, len(lib)) and got.dtype == np.float64
    # oracle: the independently enumerated expressions, in the library's order (the sets are
    # checked equal above; here each column must equal its own expression)
    want = _lambdified_values(lib.exprs, coords, q, qd)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    P, T, PT = _expected_terms(coords, angles)
    idx = [lib.exprs.index(e) for e in P + T + PT]
    np.testing.assert_allclose(got[:, idx], _lambdified_values(P + T + PT, coords, q, qd),
                               rtol=1e-12, atol=1e-12)


def test_higher_orders_values_match_sympy(states):
    coords, angles = ("x", "theta"), (False, True)
    lib = PolynomialTrigLibrary(coords, angles, poly_order=3, trig_order=3)
    P, T, PT = _expected_terms(coords, angles, 3, 3)
    assert len(lib) == len(P) + len(T) + len(PT) == 19 + 9 + 19 * 9
    q, qd, _ = states(angles, 100, seed=2)
    np.testing.assert_allclose(lib(_t(q), _t(qd)).numpy(),
                               _lambdified_values(lib.exprs, coords, q, qd), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cap", [1, 2, 3])
def test_total_order_cap(cap):
    coords, angles, _ = PAPER["double_pendulum"]
    full = PolynomialTrigLibrary(coords, angles, 2, 2)
    capped = PolynomialTrigLibrary(coords, angles, 2, 2, total_order=cap)
    degrees = {e: _total_degree(e, coords) for e in full.exprs}
    assert set(capped.exprs) == {e for e, d in degrees.items() if d <= cap}
    assert max(_total_degree(e, coords) for e in capped.exprs) == cap
    # total_order = 1: only the base functions themselves
    if cap == 1:
        assert len(capped) == 2 + 4


def test_include_constant(states):
    coords, angles, size = PAPER["single_pendulum"]
    lib = PolynomialTrigLibrary(coords, angles, 2, 2, include_constant=True)
    assert len(lib) == size + 1
    assert lib.names[0] == "1" and lib.exprs[0] == 1
    assert lib.names[1:] == PolynomialTrigLibrary(coords, angles, 2, 2).names
    q, qd, _ = states(angles, 50)
    np.testing.assert_array_equal(lib(_t(q), _t(qd)).numpy()[:, 0], np.ones(50))


def test_include_positions_false(states):
    x, th = coordinate_symbols(("x", "theta"))[0]
    with_pos = PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2)
    no_pos = PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2, include_positions=False)
    assert len(with_pos) == 59 and len(no_pos) == 35  # (9 + 5 + 45) vs (5 + 5 + 25)
    assert all(x not in e.free_symbols for e in no_pos.exprs)
    assert sum(x in e.free_symbols for e in with_pos.exprs) == 59 - 35
    P, T, PT = _expected_terms(("x", "theta"), (False, True), include_positions=False)
    assert set(no_pos.exprs) == set(P + T + PT)
    q, qd, _ = states((False, True), 50)
    np.testing.assert_allclose(no_pos(_t(q), _t(qd)).numpy(),
                               _lambdified_values(no_pos.exprs, ("x", "theta"), q, qd),
                               rtol=1e-12, atol=1e-12)
    # angles are never polynomial variables, whatever include_positions says
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2, include_positions=True)
    assert all(not isinstance(f, sp.Symbol) or f.name != "theta"
               for e in lib.exprs for f in sp.Mul.make_args(e))


def test_no_angles_pure_polynomial():
    lib = PolynomialTrigLibrary(("x",), (False,), poly_order=3, trig_order=2)
    x, xd = (s[0] for s in coordinate_symbols(("x",)))
    assert set(lib.exprs) == {x, xd, x**2, x * xd, xd**2, x**3, x**2 * xd, x * xd**2, xd**3}


def test_subset_keeps_names_and_values(states):
    coords, angles, _ = PAPER["double_pendulum"]
    lib = PolynomialTrigLibrary(coords, angles, 2, 2)
    keep = [0, 3, 4, 17, 40, 88]
    sub = lib.subset(keep)
    assert isinstance(sub, PolynomialTrigLibrary)
    assert sub.names == [lib.names[k] for k in keep]
    q, qd, _ = states(angles, 60)
    np.testing.assert_allclose(sub(_t(q), _t(qd)).numpy(), lib(_t(q), _t(qd)).numpy()[:, keep],
                               rtol=1e-14, atol=1e-14)


def _spec_round_trip(lib):
    spec = json.loads(json.dumps(lib.to_spec()))  # JSON friendly
    return library_from_spec(spec)


@pytest.mark.parametrize("make", [
    lambda: PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2),
    lambda: PolynomialTrigLibrary(("theta",), (True,), 3, 1, total_order=3, include_constant=True),
    lambda: PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2,
                                  include_positions=False).subset([1, 5, 20, 34]),
    lambda: RayleighLibrary(("x", "theta"), powers=(0, 1, 3), rates="both"),
    lambda: RayleighLibrary(("x", "theta"), terms=[([0.5, -2.0], 2), ([1.0, 0.0], 0)]),
    lambda: ExpressionLibrary(("x", "theta"), ["exp(x)*theta_dot**2", "x_dot*sin(theta)"]),
    lambda: ConcatLibrary([PolynomialTrigLibrary(("x", "theta"), (False, True), 1, 1),
                           ExpressionLibrary(("x", "theta"), ["tanh(x_dot)"])]),
], ids=["poly_trig", "poly_trig_options", "poly_trig_subset", "rayleigh", "rayleigh_terms",
        "expression", "concat"])
def test_spec_round_trip(make, states):
    lib = make()
    back = _spec_round_trip(lib)
    assert type(back) is type(lib)
    assert back.names == lib.names and back.coordinates == lib.coordinates
    q, qd, _ = states((False,) * lib.n_dof, 40)
    torch.testing.assert_close(back(_t(q), _t(qd)), lib(_t(q), _t(qd)), rtol=0, atol=0)


def test_library_from_spec_unknown_kind():
    with pytest.raises(ValueError, match="unknown library spec kind"):
        library_from_spec({"kind": "nope"})


@pytest.mark.parametrize("kwargs, match", [
    (dict(poly_order=-1), "poly_order"),
    (dict(trig_order=-2), "trig_order"),
    (dict(poly_order=1.5), "poly_order"),
    (dict(poly_order=0, trig_order=0), "at least 1"),
    (dict(total_order=0), "total_order"),
])
def test_poly_trig_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PolynomialTrigLibrary(("theta",), (True,), **{"poly_order": 2, "trig_order": 2, **kwargs})


def test_poly_trig_mismatched_angles():
    with pytest.raises(ValueError, match="angle flags"):
        PolynomialTrigLibrary(("theta1", "theta2"), (True,), 2, 2)
    with pytest.raises(ValueError, match="angle flags"):
        PolynomialTrigLibrary(("theta",), (True, False), 2, 2)


# ---------------------------------------------------------------- RayleighLibrary

def test_rayleigh_names_and_order():
    lib = RayleighLibrary(("theta",))
    assert lib.names == ["Abs(theta_dot)", "theta_dot**2/2", "theta_dot**2*Abs(theta_dot)/3",
                         "theta_dot**4/4"]
    lib2 = RayleighLibrary(("a", "b"), powers=(0, 1), rates="both")
    assert lib2.names == ["Abs(a_dot)", "a_dot**2/2", "Abs(b_dot)", "b_dot**2/2",
                          "Abs(a_dot - b_dot)", "(-a_dot + b_dot)**2/2"]
    np.testing.assert_array_equal(lib2.powers, [0, 1, 0, 1, 0, 1])


@pytest.mark.parametrize("rates, weights", [
    ("absolute", np.eye(3)),
    ("relative", [[1, 0, 0], [-1, 1, 0], [0, -1, 1]]),
    ("both", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 1, 0], [0, -1, 1]]),
    ([[0.5, -2.0, 0.0], [1.0, 1.0, 1.0]], [[0.5, -2.0, 0.0], [1.0, 1.0, 1.0]]),
])
def test_rayleigh_rates_and_values(rates, weights, states):
    coords = ("a", "b", "c")
    powers = (0, 1, 2, 3)
    lib = RayleighLibrary(coords, powers=powers, rates=rates)
    W = np.asarray(weights, dtype=float)
    assert len(lib) == len(W) * len(powers)
    np.testing.assert_array_equal(lib.weights, np.repeat(W, len(powers), axis=0))
    np.testing.assert_array_equal(lib.powers, np.tile(powers, len(W)))
    # sympy oracle: |w·q̇|^(n+1) / (n+1), for each rate then each power
    _, qd_s = coordinate_symbols(coords)
    expected = []
    for w in W:
        r = sum(sp.nsimplify(c) * v for c, v in zip(w, qd_s))
        expected += [sp.Abs(r) ** (n + 1) / sp.Integer(n + 1) for n in powers]
    for e, want in zip(lib.exprs, expected):
        assert sp.simplify(e - want) == 0, (e, want)
    q, qd, _ = states((False,) * 3, 150, seed=3)
    got = lib(_t(q), _t(qd)).numpy()
    np.testing.assert_allclose(got, _lambdified_values(expected, coords, q, qd),
                               rtol=1e-12, atol=1e-12)
    # independent NumPy formula as well
    r = qd @ W.T
    want = np.concatenate([[np.abs(r[:, j]) ** (n + 1) / (n + 1) for n in powers]
                           for j in range(len(W))]).T
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_rayleigh_explicit_weights_exprs_match_values(states):
    coords = ("a", "b")
    lib = RayleighLibrary(coords, powers=(1, 2), rates=[[1.7320508, 1.0], [0.70710678, -1.0]])
    assert "sqrt" not in " ".join(lib.names)
    q, qd, _ = states((False, False), 50, seed=7)
    np.testing.assert_allclose(lib(_t(q), _t(qd)).numpy(),
                               _lambdified_values(lib.exprs, coords, q, qd), rtol=1e-12)


def test_rayleigh_single_dof_both_is_absolute():
    assert RayleighLibrary(("theta",), rates="both").names == RayleighLibrary(("theta",)).names


@pytest.mark.parametrize("rates", ["absolute", "relative", "both", [[0.3, -1.7, 2.0]]])
def test_rayleigh_force_is_dissipative(rates, states):
    """−∂ψ/∂q̇ opposes the motion: q̇·∂ψ/∂q̇ = |r|^(n+1) ≥ 0 (autograd on the library)."""
    lib = RayleighLibrary(("a", "b", "c"), powers=(0, 1, 2, 3), rates=rates)
    q, qd, _ = states((False,) * 3, 120, seed=4)
    qd[:5] = 0.0  # at rest: no force, no power
    qd_t = _t(qd).requires_grad_(True)
    vals = lib(_t(q), qd_t)
    power = []
    for j in range(len(lib)):
        (g,) = torch.autograd.grad(vals[:, j].sum(), qd_t, retain_graph=True)
        power.append((qd_t.detach() * g).sum(-1))
    power = torch.stack(power, -1).numpy()
    assert (power >= -1e-14).all()
    r = qd @ lib.weights.T
    np.testing.assert_allclose(power, np.abs(r) ** (lib.powers + 1), rtol=1e-12, atol=1e-12)


def test_rayleigh_ignores_positions(states):
    lib = RayleighLibrary(("a", "b"))
    q, qd, _ = states((False, False), 30)
    torch.testing.assert_close(lib(_t(q), _t(qd)), lib(_t(q * 0 + 7.0), _t(qd)), rtol=0, atol=0)


def test_rayleigh_subset(states):
    lib = RayleighLibrary(("a", "b"), rates="both")
    sub = lib.subset([1, 6, 11])
    assert sub.names == [lib.names[k] for k in (1, 6, 11)]
    q, qd, _ = states((False, False), 30)
    torch.testing.assert_close(sub(_t(q), _t(qd)), lib(_t(q), _t(qd))[:, [1, 6, 11]])


@pytest.mark.parametrize("kwargs, match", [
    (dict(rates="sideways"), "rates"),
    (dict(rates=[[1.0, 2.0, 3.0]]), "length 2"),
    (dict(rates=[1.0, 2.0]), "length 2"),
    (dict(powers=(0, -1)), "non-negative"),
    (dict(powers=(0.5,)), "non-negative"),
])
def test_rayleigh_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RayleighLibrary(("a", "b"), **kwargs)


# ---------------------------------------------------------------- Expression / Concat

def test_expression_library_from_strings(states):
    coords = ("x", "theta")
    strings = ["exp(x)*x_dot**3", "tanh(theta_dot)*sin(theta)", "sqrt(1 + x**2)*theta_dot",
               "x_dot**2/(2 + cos(theta))", "log(2 + x**2)", "pi*x", "3"]
    lib = ExpressionLibrary(coords, strings)
    q_s, qd_s = coordinate_symbols(coords)
    assert all(e.free_symbols <= set(q_s) | set(qd_s) for e in lib.exprs)  # the real symbols
    x, th = q_s
    xd, thd = qd_s
    want_exprs = [sp.exp(x) * xd**3, sp.tanh(thd) * sp.sin(th), sp.sqrt(1 + x**2) * thd,
                  xd**2 / (2 + sp.cos(th)), sp.log(2 + x**2), sp.pi * x, sp.Integer(3)]
    assert list(lib.exprs) == want_exprs
    assert lib.names == [str(e) for e in want_exprs]
    q, qd, _ = states((False, True), 100, seed=5)
    got = lib(_t(q), _t(qd)).numpy()
    assert got.shape == (100, len(strings))
    np.testing.assert_allclose(got, _lambdified_values(want_exprs, coords, q, qd),
                               rtol=1e-12, atol=1e-12)
    sub = lib.subset([4, 0])
    assert sub.names == [lib.names[4], lib.names[0]]
    np.testing.assert_allclose(sub(_t(q), _t(qd)).numpy(), got[:, [4, 0]], rtol=1e-14)


def test_library_index_by_name_and_equivalent_expression():
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    assert lib.index("theta_dot**2*cos(theta)") == lib.names.index("theta_dot**2*cos(theta)")
    assert lib.index("cos(theta)*theta_dot*theta_dot") == lib.names.index("theta_dot**2*cos(theta)")
    with pytest.raises(ValueError):
        lib.index("theta_dot**3")


def test_expression_library_sign(states):
    lib = ExpressionLibrary(("x",), ["x_dot*sign(x_dot)"])
    q, qd, _ = states((False,), 20)
    np.testing.assert_allclose(lib(_t(q), _t(qd)).numpy()[:, 0], np.abs(qd[:, 0]), rtol=1e-14)


def test_concat_library(states):
    coords = ("x", "theta")
    a = PolynomialTrigLibrary(coords, (False, True), 1, 1)
    b = ExpressionLibrary(coords, ["exp(x)*theta_dot**2", "tanh(x_dot)"])
    c = ConcatLibrary([a, b])
    assert len(c) == len(a) + len(b)
    assert c.names == a.names + b.names
    q, qd, _ = states((False, True), 50, seed=6)
    full = c(_t(q), _t(qd))
    torch.testing.assert_close(full, torch.cat([a(_t(q), _t(qd)), b(_t(q), _t(qd))], -1),
                               rtol=0, atol=0)
    np.testing.assert_allclose(full.numpy(), _lambdified_values(c.exprs, coords, q, qd),
                               rtol=1e-12, atol=1e-12)
    # subset across the boundary: still a concat, same names and columns
    keep = [0, 2, len(a), len(a) + 1]
    sub = c.subset(keep)
    assert isinstance(sub, ConcatLibrary)
    assert sub.names == [c.names[k] for k in keep]
    torch.testing.assert_close(sub(_t(q), _t(qd)), full[:, keep])
    # subset inside one part: that part's own type
    only_b = c.subset([len(a) + 1])
    assert isinstance(only_b, ExpressionLibrary) and only_b.names == [b.names[1]]
    only_a = c.subset([1, 3])
    assert isinstance(only_a, PolynomialTrigLibrary) and only_a.names == [a.names[1], a.names[3]]


def test_concat_bad_arguments():
    a = PolynomialTrigLibrary(("x",), (False,), 2, 0)
    b = ExpressionLibrary(("y",), ["y_dot**2"])
    with pytest.raises(ValueError, match="same coordinates"):
        ConcatLibrary([a, b])
    with pytest.raises(ValueError, match="at least one"):
        ConcatLibrary([])


def test_our_jvp_leaves_torchs_forward_mode_as_it_was():
    """lsindy_torch.library.base.jvp skips torch's one-time load of TorchScript
    decompositions for backward ops while it runs (none of our terms use those ops), and
    of torch._dynamo (a nested jvp with a constant runs torch's Python references, which
    import it only to mark themselves untraceable), and leaves no trace: the results equal
    torch.func.jvp's, and afterwards the real modules load for a caller's own code."""
    import subprocess
    import sys
    code = (
        "import sys, torch, torch.func\n"
        "from lsindy_torch.library.base import jvp\n"
        "name = 'torch._decomp.decompositions_for_jvp'\n"
        "x, t = torch.randn(7, 2, dtype=torch.float64), torch.randn(7, 2, dtype=torch.float64)\n"
        "f = lambda v: 0.5 * torch.sin(v) * v ** 2\n"
        "e = torch.tensor([1.0, 0.0], dtype=torch.float64).expand(7, 2)\n"
        "def nested(jvp_):\n"
        "    return jvp_(lambda v: jvp_(f, (v,), (e,))[1], (x,), (t,))\n"
        "ours, ours2 = jvp(f, (x,), (t,)), nested(jvp)\n"
        "assert name not in sys.modules\n"
        "assert 'torch._dynamo' not in sys.modules and '_dynamo' not in vars(torch)\n"
        "theirs, theirs2 = torch.func.jvp(f, (x,), (t,)), nested(torch.func.jvp)\n"
        "assert name in sys.modules and hasattr(sys.modules[name], 'decomposition_table_for_jvp')\n"
        "assert hasattr(sys.modules['torch._dynamo'], 'optimize')\n"
        "again = nested(jvp)\n"
        "for a, b in [(ours, theirs), (ours2, theirs2), (again, theirs2)]:\n"
        "    assert all(torch.equal(u, v) for u, v in zip(a, b))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
