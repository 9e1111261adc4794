"""A coordinate held while another moves (a cart stuck by static friction while its pole
swings): its equation rows are cut there, the other coordinates' rows kept.

Oracles: the normal equations of the rows left after deleting the held coordinate's rows by
hand, and a signal whose held interval is known by construction.
"""
from __future__ import annotations

import numpy as np
import torch
from dataclasses import replace

from lsindy_torch.data import Trajectories
from lsindy_torch.diagnosis.rest import held_mask, split_at_rest
from lsindy_torch.euler_lagrange import accumulate_normal_equations
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.rows import design_rows
from lsindy_torch.fit import FitConfig
from lsindy_torch.simulate import simulate
from lsindy_torch.systems import make_system
from lsindy_torch.weak_form import WeakForm, accumulate_weak_normal_equations, weak_rows_all


def _cart(n=3):
    data = simulate(make_system("cart_pendulum"), n_trajectories=n, duration=3.0, rate=50.0,
                    seed=0)
    libs = (PolynomialTrigLibrary(["x", "theta"], angles=[False, True], poly_order=2,
                                  trig_order=1), RayleighLibrary(["x", "theta"], powers=(1,)))
    return data, libs


def _held_x(data, a=40, b=90):
    moving = np.ones(data.q.shape, dtype=bool)
    moving[:, a:b, 0] = False  # x held on samples [a, b) of every trajectory
    return replace(data, moving=moving)


def test_weak_rows_of_a_held_coordinate_are_left_out():
    """Weak form: the normal equations with ``moving`` equal those of the full rows with
    every x-row whose window touches a held sample deleted; θ-rows are all kept."""
    data, (lag, ray) = _cart()
    form = WeakForm(0.6, None, 4)
    held = _held_x(data)
    ne = accumulate_weak_normal_equations(lag, ray, held, form)
    full = weak_rows_all(lag, ray, data, form)
    t = data.t[0]
    from lsindy_torch.weak_form import window_weights
    V, _ = window_weights(t, form)                             # (M, S)
    touches = (np.abs(V[:, 40:90]) > 0).any(axis=1)            # windows over held samples
    assert touches.any() and not touches.all()
    keep = np.ones((V.shape[0], 2), dtype=bool)
    keep[touches, 0] = False
    rows = [(th[torch.as_tensor(keep.reshape(-1))], y[torch.as_tensor(keep.reshape(-1))])
            for th, y in full]
    gram = sum(th.T @ th for th, _ in rows)
    rhs = sum(th.T @ y for th, y in rows)
    torch.testing.assert_close(ne.gram, gram, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(ne.rhs, rhs, rtol=1e-12, atol=1e-12)
    assert ne.n_rows == sum(th.shape[0] for th, _ in rows)
    # the rows the diagnosis materialises: zeros in place of the cut ones
    R = design_rows([held], lag, ray, None, FitConfig())
    x_rows = R.coord == 0
    assert int((R.theta[x_rows].abs().sum(1) == 0).sum()) == int(touches.sum()) * 3


def test_strong_rows_of_a_held_coordinate_are_left_out():
    data, (lag, ray) = _cart(2)
    held = _held_x(data)
    as_t = lambda a: torch.as_tensor(a)
    mov = torch.as_tensor(held.moving.reshape(-1, 2))
    ne = accumulate_normal_equations(lag, ray, as_t(data.flat("q")), as_t(data.flat("qd")),
                                     as_t(data.flat("qdd")), moving=mov)
    from lsindy_torch.euler_lagrange import regression_matrix
    X = regression_matrix(lag, ray, as_t(data.flat("q")), as_t(data.flat("qd")),
                          as_t(data.flat("qdd")), []).reshape(-1, len(lag) + len(ray))
    X = X[mov.reshape(-1)]
    torch.testing.assert_close(ne.gram, X.T @ X, rtol=1e-12, atol=1e-12)
    assert ne.n_rows == int(mov.sum())


def test_a_cart_stuck_while_its_pole_swings_keeps_the_poles_rows():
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
    pieces, summary = split_at_rest([seg], 0.6, 1.2)
    assert len(pieces) == 1 and summary["samples_dropped_at_rest"] == 0
    assert summary["samples_held"]["theta"] == 0
    assert summary["samples_held"]["x"] == int(held[:, 0].sum()) > 0
    np.testing.assert_array_equal(pieces[0].moving[0], ~held)
