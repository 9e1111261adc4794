"""Library hygiene: EL-null and dependent terms of the paper's libraries and of planted
expression libraries, rank of what is kept, the span of what is removed, Rayleigh terms,
report sizes and serialisation.

Oracles: hand-derived identities (θ̇ f(θ) = d/dt F(θ), sin² + cos² = 1, planted
combinations) and NumPy rank / least squares on the regression columns at states drawn here
(a different generator and seed from the one hygiene uses internally).
"""
import json

import numpy as np
import pytest
import torch

from lsindy_torch.regression.euler_lagrange import lagrangian_columns, rayleigh_columns
from lsindy_torch.library import ExpressionLibrary, PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.systems import CartPendulum, DoublePendulum, SinglePendulum, SphericalPendulum


def _t(a):
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)


def _theta(lib, states, n=120, seed=101, rayleigh=None):
    """(N·n, p [+ h]) regression columns at fresh random states."""
    q, qd, qdd = (_t(a) for a in states(getattr(lib, "angles", (False,) * lib.n_dof), n, seed))
    blocks = [lagrangian_columns(lib, q, qd, qdd)]
    if rayleigh is not None:
        blocks.append(rayleigh_columns(rayleigh, q, qd))
    th = torch.cat(blocks, -1)
    return th.reshape(-1, th.shape[-1]).numpy()


def _by_name(report):
    return {r.name: r for r in report.removed}


SINGLE_EL_NULL = {"theta_dot", "theta_dot*sin(theta)", "theta_dot*cos(theta)",
                  "theta_dot*sin(theta)**2", "theta_dot*sin(theta)*cos(theta)",
                  "theta_dot*cos(theta)**2"}


def test_single_pendulum_el_null_and_dependent():
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    clean, _, report = clean_library(lib)
    removed = _by_name(report)
    el_null = {n for n, r in removed.items() if r.reason == "el_null"}
    assert el_null == SINGLE_EL_NULL  # θ̇ f(θ) = d/dt ∫f: all six, and nothing else
    assert all(removed[n].relation == {} for n in el_null)
    # sin² θ + cos² θ = 1: exactly one of the pair goes, expressed as −1 × the other
    pair = {"sin(theta)**2", "cos(theta)**2"}
    dropped = pair & set(removed)
    assert len(dropped) == 1
    (gone,), (other,) = dropped, pair - dropped
    assert removed[gone].reason == "dependent"
    assert removed[gone].relation.keys() == {other}
    assert removed[gone].relation[other] == pytest.approx(-1.0, abs=1e-8)
    assert other in clean.names
    # θ̇² sin² + θ̇² cos² = θ̇²: exactly one of that pair goes too, relation ±1 on the rest
    pair2 = {"theta_dot**2*sin(theta)**2", "theta_dot**2*cos(theta)**2"}
    dropped2 = pair2 & set(removed)
    assert len(dropped2) == 1
    (gone2,), (other2,) = dropped2, pair2 - dropped2
    rel = removed[gone2].relation
    assert rel.keys() == {"theta_dot**2", other2}
    assert rel["theta_dot**2"] == pytest.approx(1.0, abs=1e-8)
    assert rel[other2] == pytest.approx(-1.0, abs=1e-8)
    # the true terms survive, and nothing else was removed
    assert {"theta_dot**2", "cos(theta)"} <= set(clean.names)
    assert len(report.removed) == 8 and len(clean) == 17 - 8
    assert set(clean.names) | set(removed) == set(lib.names)
    assert not set(clean.names) & set(removed)


def test_constant_is_el_null():
    lib = PolynomialTrigLibrary(("theta",), (True,), 2, 2, include_constant=True)
    clean, _, report = clean_library(lib)
    removed = _by_name(report)
    assert removed["1"].reason == "el_null"
    assert "1" not in clean.names
    assert {n for n, r in removed.items() if r.reason == "el_null"} == SINGLE_EL_NULL | {"1"}
    # with the constant zero-column gone, the sin²/cos² relation is still exactly −1
    gone = ({"sin(theta)**2", "cos(theta)**2"} & set(removed)).pop()
    assert list(removed[gone].relation.values()) == [pytest.approx(-1.0, abs=1e-8)]


@pytest.mark.parametrize("coords, angles", [
    (("theta",), (True,)),
    (("x", "theta"), (False, True)),
    (("theta1", "theta2"), (True, True)),
    (("theta", "phi"), (True, False)),
])
def test_cleaned_columns_full_rank_and_removed_in_span(coords, angles, states):
    lib = PolynomialTrigLibrary(coords, angles, 2, 2)
    clean, _, report = clean_library(lib)
    full = _theta(lib, states)
    kept = full[:, [lib.names.index(n) for n in clean.names]]
    assert np.linalg.matrix_rank(kept) == len(clean)
    assert np.linalg.matrix_rank(full) == len(clean)  # nothing identifiable was removed
    # the cleaned library itself evaluates to the same columns
    np.testing.assert_allclose(_theta(clean, states), kept, rtol=1e-12, atol=1e-12)
    scale = np.linalg.norm(full, axis=0).max()
    for r in report.removed:
        col = full[:, lib.names.index(r.name)]
        if r.reason == "el_null":
            assert np.linalg.norm(col) <= 1e-10 * scale, r.name
        else:
            coef, *_ = np.linalg.lstsq(kept, col, rcond=None)
            assert np.linalg.norm(kept @ coef - col) <= 1e-9 * np.linalg.norm(col), r.name
            # the reported relation reproduces the column at these (new) states
            rel = sum(c * full[:, lib.names.index(n)] for n, c in r.relation.items())
            np.testing.assert_allclose(rel, col, rtol=1e-8, atol=1e-8 * np.abs(col).max())


def test_double_pendulum_true_terms_survive():
    lib = PolynomialTrigLibrary(("theta1", "theta2"), (True, True), 2, 2)
    clean, _, report = clean_library(lib, RayleighLibrary(("theta1", "theta2")))
    true_terms = ["theta1_dot**2", "theta2_dot**2", "cos(theta1)", "cos(theta2)",
                  "theta1_dot*theta2_dot*sin(theta1)*sin(theta2)",
                  "theta1_dot*theta2_dot*cos(theta1)*cos(theta2)"]
    assert set(true_terms) <= set(lib.names)
    assert set(true_terms) <= set(clean.names)
    assert not set(true_terms) & {r.name for r in report.removed}


def test_planted_total_derivative_and_dependence(states):
    lib = ExpressionLibrary(("x", "y"), [
        "x_dot**2", "y_dot**2*cos(x)", "x*y_dot", "sin(y)",
        "2*x_dot**2 + 3*y_dot**2*cos(x)",  # planted dependence: 2 a + 3 b
        "x_dot*exp(x)",                     # planted total derivative d/dt exp(x)
        "x_dot*y",                          # x_dot*y + x*y_dot = d/dt (x y)
        "y_dot**2"])
    clean, _, report = clean_library(lib)
    removed = _by_name(report)
    assert set(removed) == {"2*x_dot**2 + 3*y_dot**2*cos(x)", "x_dot*exp(x)", "x_dot*y"}
    assert removed["x_dot*exp(x)"].reason == "el_null"
    dep = removed["2*x_dot**2 + 3*y_dot**2*cos(x)"]
    assert dep.reason == "dependent"
    assert dep.relation.keys() == {"x_dot**2", "y_dot**2*cos(x)"}
    assert dep.relation["x_dot**2"] == pytest.approx(2.0, abs=1e-8)
    assert dep.relation["y_dot**2*cos(x)"] == pytest.approx(3.0, abs=1e-8)
    pair = removed["x_dot*y"]
    assert pair.reason == "dependent"
    assert pair.relation.keys() == {"x*y_dot"}
    assert pair.relation["x*y_dot"] == pytest.approx(-1.0, abs=1e-8)
    assert clean.names == ["x_dot**2", "y_dot**2*cos(x)", "x*y_dot", "sin(y)", "y_dot**2"]
    assert isinstance(clean, ExpressionLibrary)
    assert np.linalg.matrix_rank(_theta(clean, states)) == len(clean)
    # the descriptions name the reason and the relation
    assert "identically zero" in removed["x_dot*exp(x)"].describe()
    text = dep.describe()
    assert "dependent" in text and "x_dot**2" in text and "+2" in text and "+3" in text
    assert str(report).splitlines()[0].startswith("library hygiene: lagrangian 8 -> 5")


def test_all_null_library_is_emptied():
    lib = ExpressionLibrary(("x",), ["x_dot*sin(x)**2",      # d/dt (x/2 − sin 2x / 4)
                                     "x*x_dot*exp(x)"])      # d/dt ((x − 1) eˣ)
    clean, _, report = clean_library(lib)
    assert {r.name: r.reason for r in report.removed} == {
        "x_dot*sin(x)**2": "el_null", "x*x_dot*exp(x)": "el_null"}
    assert len(clean) == 0


def test_same_null_terms_found_next_to_a_real_term():
    """Control: with one identifiable term present, both total derivatives are EL-null too."""
    lib = ExpressionLibrary(("x",), ["x_dot*sin(x)**2", "x*x_dot*exp(x)", "x_dot**2"])
    clean, _, report = clean_library(lib)
    assert {r.name: r.reason for r in report.removed} == {
        "x_dot*sin(x)**2": "el_null", "x*x_dot*exp(x)": "el_null"}
    assert clean.names == ["x_dot**2"]


def test_report_sizes():
    lib = PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2)
    ray = RayleighLibrary(("x", "theta"), rates="both")
    clean, clean_ray, report = clean_library(lib, ray)
    assert report.size_before == {"lagrangian": len(lib), "rayleigh": len(ray)}
    assert report.size_after == {"lagrangian": len(clean), "rayleigh": len(clean_ray)}
    n_lag = sum(r.library == "lagrangian" for r in report.removed)
    n_ray = sum(r.library == "rayleigh" for r in report.removed)
    assert report.size_after["lagrangian"] == len(lib) - n_lag
    assert report.size_after["rayleigh"] == len(ray) - n_ray
    assert f"lagrangian {len(lib)} -> {len(clean)}" in str(report)


def _system_libraries(system):
    return (PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2),
            RayleighLibrary(system.coordinates, powers=(0, 1, 2, 3)))


@pytest.mark.parametrize("system", [SinglePendulum(), CartPendulum(), DoublePendulum(),
                                    SphericalPendulum()], ids=lambda s: s.name)
def test_rayleigh_terms_not_dropped(system):
    lag, ray = _system_libraries(system)
    _, clean_ray, report = clean_library(lag, ray)
    assert not [r for r in report.removed if r.library == "rayleigh"]
    assert clean_ray.names == ray.names
    assert report.size_after["rayleigh"] == report.size_before["rayleigh"] == len(ray)


def test_duplicate_rayleigh_term_is_dependent():
    lag = PolynomialTrigLibrary(("x", "theta"), (False, True), 2, 2)
    ray = RayleighLibrary(("x", "theta"), terms=[([1.0, 0.0], 1), ([0.0, 1.0], 0),
                                                 ([2.0, 0.0], 1)])  # = 4 × the first
    _, clean_ray, report = clean_library(lag, ray)
    (r,) = [r for r in report.removed if r.library == "rayleigh"]
    assert r.reason == "dependent" and r.name == "2*x_dot**2"
    assert r.relation == {"x_dot**2/2": pytest.approx(4.0, abs=1e-8)}
    assert clean_ray.names == ["x_dot**2/2", "Abs(theta_dot)"]


def test_report_to_dict_is_json_serialisable():
    lag, ray = _system_libraries(DoublePendulum())
    _, _, report = clean_library(lag, ray)
    d = report.to_dict()
    back = json.loads(json.dumps(d))
    assert back == d
    assert set(d) == {"size_before", "size_after", "removed"}
    assert len(d["removed"]) == len(report.removed) > 0
    assert {r["reason"] for r in d["removed"]} == {"el_null", "dependent"}
    for r, rem in zip(d["removed"], report.removed):
        assert r == {"name": rem.name, "library": rem.library, "reason": rem.reason,
                     "relation": rem.relation}
    assert all(type(v) is float for r in d["removed"] for v in r["relation"].values())
    assert all(type(v) is int for k in ("size_before", "size_after") for v in d[k].values())


def test_clean_library_is_deterministic():
    lag, ray = _system_libraries(SphericalPendulum())
    a = clean_library(lag, ray, seed=3)[2].to_dict()
    b = clean_library(lag, ray, seed=3)[2].to_dict()
    assert [r["name"] for r in a["removed"]] == [r["name"] for r in b["removed"]]
    # a different internal seed finds the same null directions
    c = clean_library(lag, ray, seed=4)[2].to_dict()
    assert [(r["name"], r["reason"]) for r in a["removed"]] == \
        [(r["name"], r["reason"]) for r in c["removed"]]
