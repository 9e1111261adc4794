"""Property-based tests (hypothesis) of library construction and hygiene.

Random libraries: 1–3 coordinates with random names and angle flags, poly_order 1–3,
trig_order 0–2, optional total_order cap, with or without positions and a constant. Each
property has an oracle independent of the package's evaluation code:

* the term set is the one enumerated here directly from the definition (products of
  polynomial and trigonometric monomials, sympy expressions compared as sets);
* torch values and Euler–Lagrange columns equal sympy's own lambdify / symbolic
  differentiation of the term expressions (float64, 1e-10 / 1e-9 relative);
* ``library_from_spec(lib.to_spec())`` (through JSON) rebuilds the very same library;
* hygiene removes exactly the terms whose sympy Euler–Lagrange expression vanishes at fresh
  random states or lies in the span of the kept ones, and what it keeps is independent.
"""
from __future__ import annotations

import json
from itertools import combinations_with_replacement

import numpy as np
import pytest
import sympy as sp
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from lsindy_torch.library import PolynomialTrigLibrary, library_from_spec
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.library.symbols import coordinate_symbols

SETTINGS = settings(max_examples=20, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
NAMES = ["x", "y", "theta", "phi", "alpha", "s"]


def paper_like(coords, angles, poly=2, trig=2, **kw) -> dict:
    """Explicit examples (hypothesis shrinks towards tiny libraries): the paper's shapes,
    rich in total derivatives and sin² + cos² = 1 dependences."""
    return {"coordinates": coords, "angles": angles, "poly_order": poly, "trig_order": trig,
            "total_order": None, "include_positions": True, "include_constant": False, **kw}


SINGLE = paper_like(["theta"], [True], include_constant=True)
CART = paper_like(["x", "theta"], [False, True])
DOUBLE = paper_like(["theta", "phi"], [True, True])
BIG = paper_like(["x", "theta", "phi"], [False, True, True], poly=3)


@st.composite
def library_args(draw, max_dof=3, max_poly=3, max_trig=2):
    n = draw(st.integers(1, max_dof))
    coords = draw(st.lists(st.sampled_from(NAMES), min_size=n, max_size=n, unique=True))
    poly, trig = draw(st.integers(1, max_poly)), draw(st.integers(0, max_trig))
    return {"coordinates": coords,
            "angles": draw(st.lists(st.booleans(), min_size=n, max_size=n)),
            "poly_order": poly, "trig_order": trig,
            "total_order": draw(st.one_of(st.none(), st.integers(1, poly + trig))),
            "include_positions": draw(st.booleans()),
            "include_constant": draw(st.booleans())}


def expected_terms(a: dict) -> list[sp.Expr]:
    """The library by definition, enumerated independently of the package."""
    q, qd = coordinate_symbols(a["coordinates"])
    ang = [i for i, flag in enumerate(a["angles"]) if flag]
    poly_vars = [q[i] for i, flag in enumerate(a["angles"])
                 if not flag and a["include_positions"]] + list(qd)
    trig_vars = [sp.sin(q[i]) for i in ang] + [sp.cos(q[i]) for i in ang]
    mono = lambda vs, d: [sp.Mul(*c) for c in combinations_with_replacement(vs, d)]
    terms = []
    for dp in range(a["poly_order"] + 1):
        for dt in range(a["trig_order"] + 1 if trig_vars else 1):
            if (dp, dt) == (0, 0) and not a["include_constant"]:
                continue
            if a["total_order"] is not None and dp + dt > a["total_order"] and dp + dt > 0:
                continue
            terms += [p * t for p in mono(poly_vars, dp) for t in mono(trig_vars, dt)]
    return terms


def states(n: int, angles, seed: int, count: int = 40):
    """Random (q, q̇, q̈) ``(count, n)`` float64: angles U[−π, π], the rest N(0, 1.5²)."""
    rng = np.random.default_rng(seed)
    q = 1.5 * rng.standard_normal((count, n))
    for i, flag in enumerate(angles):
        if flag:
            q[:, i] = rng.uniform(-np.pi, np.pi, count)
    return q, 1.5 * rng.standard_normal((count, n)), 1.5 * rng.standard_normal((count, n))


def sympy_values(exprs, coordinates, q, qd, qdd=None) -> np.ndarray:
    """``(N, len(exprs))``: sympy's lambdify (numpy) of ``exprs`` at the states."""
    qs, qds = coordinate_symbols(coordinates)
    qdds = sp.symbols([f"{c}_ddot_oracle" for c in coordinates])
    fn = sp.lambdify([*qs, *qds, *qdds], list(exprs), modules="numpy")
    qdd = np.zeros_like(q) if qdd is None else qdd
    cols = fn(*q.T, *qd.T, *qdd.T)
    return np.stack([np.broadcast_to(np.asarray(c, dtype=float), q.shape[:1]) for c in cols],
                    axis=1)


def sympy_el(expr, coordinates) -> list[sp.Expr]:
    """Euler–Lagrange expressions d/dt ∂φ/∂q̇_i − ∂φ/∂q_i by direct differentiation
    (the time derivative through the chain rule along (q̇, q̈))."""
    qs, qds = coordinate_symbols(coordinates)
    qdds = sp.symbols([f"{c}_ddot_oracle" for c in coordinates])
    ddt = lambda f: sum(sp.diff(f, a) * b for a, b in zip([*qs, *qds], [*qds, *qdds]))
    return [ddt(sp.diff(expr, qds[i])) - sp.diff(expr, qs[i]) for i in range(len(qs))]


def _t(a):
    return torch.as_tensor(a, dtype=torch.float64)


@SETTINGS
@given(a=library_args())
@example(a=BIG)
def test_library_is_the_defined_term_set(a):
    lib = PolynomialTrigLibrary(**a)
    want = expected_terms(a)
    assert len(set(lib.names)) == len(lib.names) == len(lib)
    assert len(lib) == len(want) and set(lib.exprs) == set(want)
    _, qds = coordinate_symbols(a["coordinates"])
    degree = [sp.Poly(e, *qds).total_degree() for e in lib.exprs]
    assert lib.velocity_degree() == degree


@SETTINGS
@given(a=library_args(), seed=st.integers(0, 2**32 - 1), data=st.data())
def test_torch_values_and_el_columns_match_sympy(a, seed, data):
    lib = PolynomialTrigLibrary(**a)
    n = len(a["coordinates"])
    q, qd, qdd = states(n, a["angles"], seed)
    got = lib(_t(q), _t(qd)).numpy()
    pick = sorted(data.draw(st.sets(st.integers(0, len(lib) - 1), min_size=1,
                                    max_size=min(len(lib), 30))))
    want = sympy_values([lib.exprs[k] for k in pick], a["coordinates"], q, qd)
    np.testing.assert_allclose(got[:, pick], want, rtol=1e-10, atol=1e-10)
    # Euler–Lagrange columns (N, n, p) of a few terms against symbolic differentiation
    cols = lib.euler_lagrange_columns(_t(q), _t(qd), _t(qdd)).numpy()
    for k in pick[:6]:
        el = sympy_values(sympy_el(lib.exprs[k], a["coordinates"]), a["coordinates"], q, qd, qdd)
        np.testing.assert_allclose(cols[:, :, k], el, rtol=1e-9,
                                   atol=1e-9 * max(1.0, np.abs(el).max()))


@SETTINGS
@given(a=library_args(), seed=st.integers(0, 2**32 - 1), data=st.data())
def test_spec_round_trips_through_json(a, seed, data):
    lib = PolynomialTrigLibrary(**a)
    q, qd, _ = states(len(a["coordinates"]), a["angles"], seed, count=8)
    keep = sorted(data.draw(st.sets(st.integers(0, len(lib) - 1), min_size=1)))
    for original in (lib, lib.subset(keep)):
        spec = json.loads(json.dumps(original.to_spec()))
        again = library_from_spec(spec)
        assert type(again) is PolynomialTrigLibrary and again.to_spec() == original.to_spec()
        assert again.names == original.names
        assert torch.equal(again(_t(q), _t(qd)), original(_t(q), _t(qd)))
    assert lib.subset(keep).names == [lib.names[k] for k in keep]


@settings(SETTINGS, max_examples=12)
@given(a=library_args(max_dof=2, max_poly=2), seed=st.integers(0, 2**16))
@example(a=SINGLE, seed=0)
@example(a=CART, seed=1)
@example(a=DOUBLE, seed=2)
def test_hygiene_removes_exactly_the_null_and_dependent_terms(a, seed):
    """Oracle: sympy's Euler–Lagrange expressions of every term, at fresh random states."""
    lib = PolynomialTrigLibrary(**a)
    kept, _, report = clean_library(lib, None, seed=seed)
    coords, n = a["coordinates"], len(a["coordinates"])
    q, qd, qdd = states(n, a["angles"], seed + 1, count=max(40, 3 * len(lib)))
    el = {name: sympy_values(sympy_el(e, coords), coords, q, qd, qdd).reshape(-1)
          for name, e in zip(lib.names, lib.exprs)}
    removed = {r.name: r for r in report.removed}
    assert set(kept.names) | set(removed) == set(lib.names)
    assert not set(kept.names) & set(removed)
    scale = max(1.0, max(np.abs(v).max() for v in el.values()))
    for name, v in el.items():
        is_null = np.abs(v).max() <= 1e-10 * scale
        assert is_null == (name in removed and removed[name].reason == "el_null"), name
    K = np.stack([el[k] / np.linalg.norm(el[k]) for k in kept.names], axis=1) if len(kept) \
        else np.zeros((q.size, 0))
    s = np.linalg.svd(K, compute_uv=False)
    assert len(kept) == 0 or s[-1] > 1e-9 * s[0]  # what is kept is independent
    for r in report.removed:
        if r.reason != "dependent":
            continue
        combo = sum(c * el[k] for k, c in r.relation.items())
        assert set(r.relation) <= set(kept.names)
        assert np.linalg.norm(el[r.name] - combo) <= 1e-7 * np.linalg.norm(el[r.name]), r.name


def test_library_args_cover_the_edges():
    """The strategies reach no-angle, all-angle, capped and constant libraries (a smoke
    check that the properties above are not vacuous)."""
    seen = set()

    @settings(max_examples=25, deadline=None, database=None, derandomize=True)
    @given(a=library_args())
    def collect(a):
        seen.add(("no_angle" if not any(a["angles"]) else
                  "all_angle" if all(a["angles"]) else "mixed"))
        seen.add("capped" if a["total_order"] is not None else "uncapped")
        seen.add("constant" if a["include_constant"] else "no_constant")

    collect()
    assert {"no_angle", "mixed", "capped", "uncapped", "constant"} <= seen, seen


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-q"])
