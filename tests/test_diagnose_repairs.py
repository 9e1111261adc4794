"""The widenings the diagnosis loop tries on a degenerate declared model
(:func:`lsindy_torch.diagnosis.loop.dissipation_repairs`): only the declared dissipation
grows, by the rates a declaration commonly leaves out. The whole path (a degenerate MuJoCo
double pendulum repaired before the screen) is in tests/test_mujoco_diagnose.py."""
from __future__ import annotations

import numpy as np

from lsindy_torch.diagnosis import Libraries
from lsindy_torch.diagnosis.loop import dissipation_repairs
from lsindy_torch.library import ExpressionLibrary, RayleighLibrary


def _libs(coordinates, rates, powers=(1,)):
    ray = RayleighLibrary(coordinates, powers=powers, rates=rates)
    return Libraries(ExpressionLibrary(coordinates, [f"{c}_dot**2" for c in coordinates]),
                     ray, None, tuple(coordinates))


def _terms(libs):
    return {(tuple(w), int(p)) for w, p in zip(libs.rayleigh.weights, libs.rayleigh.powers)}


def test_absolute_rates_on_a_chain_of_angles_widen_to_the_relative_rates():
    libs = _libs(("a", "b", "c"), "absolute", powers=(0, 1))
    (what, widened), = dissipation_repairs(libs, [True, True, True])
    assert "relative rates of the chain" in what
    added = _terms(widened) - _terms(libs)
    assert added == {((-1.0, 1.0, 0.0), 0), ((-1.0, 1.0, 0.0), 1),
                     ((0.0, -1.0, 1.0), 0), ((0.0, -1.0, 1.0), 1)}
    # the declared libraries are not touched
    assert len(libs.rayleigh) == 6 and libs.lagrangian is widened.lagrangian


def test_relative_rates_on_a_chain_are_complete():
    # declared θ̇1 and θ̇2 − θ̇1: every joint's rate is there, and θ̇2 alone is no joint's
    libs = _libs(("t1", "t2"), "relative")
    assert dissipation_repairs(libs, [True, True]) == []


def test_a_cart_on_a_slide_is_no_chain():
    # x is no angle, so x and θ are no chain; the own rates are declared already
    assert dissipation_repairs(_libs(("x", "theta"), "absolute"), [False, True]) == []
    assert dissipation_repairs(_libs(("theta",), "absolute"), [True]) == []


def test_a_declaration_missing_a_coordinate_gets_its_own_rate():
    ray = RayleighLibrary(("t1", "t2", "x"), terms=[((1.0, 0.0, 0.0), 1)])
    libs = Libraries(ExpressionLibrary(("t1", "t2", "x"), ["t1_dot**2", "t2_dot**2"]), ray,
                     None, ("t1", "t2", "x"))
    # t1, t2 a chain (t2 is then covered by t2 − t1); x, no angle, is in no chain
    tried = dissipation_repairs(libs, [True, True, False])
    assert [w.split("widened to ")[1] for w, _ in tried] == [
        "the own rate of every coordinate it left out"]
    assert _terms(tried[0][1]) == {((1.0, 0.0, 0.0), 1), ((0.0, 1.0, 0.0), 1),
                                   ((0.0, 0.0, 1.0), 1)}
    # on a chain of three angles missing the third's rate: the chain first, then the own rates
    libs3 = Libraries(libs.lagrangian, ray, None, ("t1", "t2", "x"))
    tried = dissipation_repairs(libs3, [True, True, True])
    assert [w.split("widened to ")[1] for w, _ in tried] == [
        "the relative rates of the chain", "the own rate of every coordinate it left out"]
    assert np.isfinite(tried[0][1].rayleigh.weights).all()
