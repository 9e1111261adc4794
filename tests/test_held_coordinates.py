"""A joint held by static friction while the rest moves (a cart stuck on its slide while its
pole swings, an elbow stuck while the arm swings as one body): the equations are projected
off the held rate there, everything else the samples say is kept (held_rates.py).

Oracles: the normal equations of rows projected by hand (for a coordinate, its rows
deleted), and signals whose held intervals are known by construction.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from lsindy_torch.data.trajectories import Trajectories
from lsindy_torch.diagnosis.rest import held_mask, joint_rates, split_at_rest
from lsindy_torch.regression.euler_lagrange import accumulate_normal_equations, regression_matrix
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.rows import design_rows
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system
from lsindy_torch.regression.weak_form import (WeakForm, accumulate_weak_normal_equations,
                                              weak_rows_all, window_weights)


def _cart(n=3):
    data = simulate(make_system("cart_pendulum"), n_trajectories=n, duration=3.0, rate=50.0,
                    seed=0)
    libs = (PolynomialTrigLibrary(["x", "theta"], angles=[False, True], poly_order=2,
                                  trig_order=1), RayleighLibrary(["x", "theta"], powers=(1,)))
    return data, libs


def _held(data, w, a=40, b=90):
    held = np.zeros(data.q.shape)
    held[:, a:b] = np.asarray(w, dtype=float) / np.linalg.norm(w)
    return replace(data, held=held)


def test_weak_rows_of_a_held_coordinate_are_left_out():
    """Weak form, x held on samples [40, 90): the normal equations equal those of the full
    rows with every x-row whose window touches a held sample deleted; θ-rows all kept."""
    data, (lag, ray) = _cart()
    form = WeakForm(0.6, None, 4)
    held = _held(data, [1.0, 0.0])
    ne = accumulate_weak_normal_equations(lag, ray, held, form)
    full = weak_rows_all(lag, ray, data, form)
    V, _ = window_weights(data.t[0], form)                      # (M, S)
    touches = (np.abs(V[:, 40:90]) > 0).any(axis=1)
    assert touches.any() and not touches.all()
    keep = np.ones((V.shape[0], 2), dtype=bool)
    keep[touches, 0] = False
    sel = torch.as_tensor(keep.reshape(-1))
    gram = sum(th[sel].T @ th[sel] for th, _ in full)
    rhs = sum(th[sel].T @ y[sel] for th, y in full)
    torch.testing.assert_close(ne.gram, gram, rtol=1e-11, atol=1e-11)
    torch.testing.assert_close(ne.rhs, rhs, rtol=1e-11, atol=1e-11)
    assert ne.n_rows == sum(int(sel.sum()) for _ in full)
    # the rows the diagnosis materialises: zeros in place of the cut ones
    R = design_rows([held], lag, ray, None, FitConfig())
    x_rows = R.coord == 0
    assert int((R.theta[x_rows].abs().sum(1) == 0).sum()) == int(touches.sum()) * 3


def test_a_held_joint_keeps_the_sum_of_the_equations():
    """Strong form, the joint rate θ̇2 − θ̇1 held: each held sample keeps E1 + E2 (the two
    links as one body) and loses E2 − E1, where the static friction acts."""
    data, (lag, ray) = _cart(2)
    held = _held(data, [-1.0, 1.0])
    as_t = lambda a: torch.as_tensor(a)
    ne = accumulate_normal_equations(lag, ray, as_t(data.flat("q")), as_t(data.flat("qd")),
                                     as_t(data.flat("qdd")), held=as_t(held.flat("held")))
    X = regression_matrix(lag, ray, as_t(data.flat("q")), as_t(data.flat("qd")),
                          as_t(data.flat("qdd")), [])                          # (N, 2, m)
    mask = torch.as_tensor(held.flat("held")[:, 0] != 0)
    rows = [X[~mask].reshape(-1, X.shape[-1]),
            (X[mask, 0] + X[mask, 1]) / np.sqrt(2)]                 # unit-norm combination
    G = sum(r.T @ r for r in rows)
    torch.testing.assert_close(ne.gram, G, rtol=1e-11, atol=1e-10)
    assert ne.n_rows == X.shape[0] * 2 - int(mask.sum())


def test_a_cart_stuck_while_its_pole_swings_is_held_on_x_only():
    """x constant (plus noise) on [1, 2.5] s while θ swings: x is held there and only
    there, θ never; nothing is cut as at rest, and the summary counts the held samples."""
    rng = np.random.default_rng(0)
    t = np.arange(0, 4, 0.02)
    x = np.where(t < 1, 0.3 * np.sin(2 * t), 0.3 * np.sin(2.0))
    x = np.where(t > 2.5, 0.3 * np.sin(2.0) + 0.2 * (t - 2.5) ** 2, x)
    theta = 0.8 * np.cos(3 * t)
    q = np.stack([x, theta], axis=1) + 1e-3 * rng.standard_normal((t.size, 2))
    held = held_mask(t, q, 0.6)
    inside = (t > 1.35) & (t < 2.2)
    assert held[inside, 0].all() and not held[:, 1].any()
    assert not held[(t < 0.6) | (t > 3.0), 0].any()
    seg = Trajectories(t=t, q=q, coordinates=("x", "theta"))
    pieces, summary = split_at_rest([seg], 0.6, 1.2, angles=[False, True])
    assert len(pieces) == 1 and summary["samples_dropped_at_rest"] == 0
    assert summary["samples_held"] == {"x": int(held[:, 0].sum()), "theta": 0}
    np.testing.assert_array_equal(pieces[0].held[0][:, 0], held[:, 0].astype(float))
    assert not pieces[0].held[0][:, 1].any()


def test_a_stuck_elbow_is_held_on_the_joint_rate():
    """Absolute angles θ1, θ2 with θ2 − θ1 constant on [1, 2.5] s while both swing: the
    joint rate (e2 − e1)/√2 is held there, neither coordinate is."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 4, 0.02)
    th1 = 0.7 * np.sin(2.1 * t)
    rel = np.where((t > 1) & (t < 2.5), 0.4, 0.4 + 0.5 * np.sin(3 * (t - 1)))
    rel = np.where(t >= 2.5, 0.4 + 0.5 * np.sin(3 * (t - 2.5)), rel)
    q = np.stack([th1, th1 + rel], axis=1) + 1e-3 * rng.standard_normal((t.size, 2))
    assert joint_rates(2, [True, True]).tolist() == [[1, 0], [0, 1], [-1, 1]]
    seg = Trajectories(t=t, q=q, coordinates=("theta1", "theta2"))
    pieces, summary = split_at_rest([seg], 0.6, 1.2, angles=[True, True])
    assert summary["samples_held"]["theta1"] == summary["samples_held"]["theta2"] == 0
    h = pieces[0].held[0]
    inside = (t > 1.35) & (t < 2.15)
    np.testing.assert_allclose(h[inside], np.tile([-1, 1], (int(inside.sum()), 1)) / np.sqrt(2))
    assert summary["samples_held"]["theta2-theta1"] == int((np.abs(h).sum(1) > 0).sum()) > 0
