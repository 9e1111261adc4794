"""The weak form: test functions, exactness on exact data, and robustness where the strong
form fails. Oracles: closed-form integrals, the true model's residual, the true support."""
import math

import numpy as np
import pytest
import torch

from lsindy_torch.runs.metrics import express_in_library
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system
from lsindy_torch.regression.weak_form import (WeakForm, accumulate_weak_normal_equations,
                                              window_weights)

from helpers import run_config


def test_window_weights_integrate_polynomials_and_vanish_at_the_ends():
    t = np.linspace(0.0, 2.0, 2001)
    V, dV = window_weights(t, WeakForm(window=0.5, stride=0.25, power=4))
    assert V.shape == dV.shape and V.shape[0] == 7  # starts 0, .25, ..., 1.5
    # ∫ ψ = h ∫_{-1}^{1} (1 - s²)^4 ds = h · 256/315
    np.testing.assert_allclose(V.sum(axis=1), 0.25 * 256 / 315, rtol=1e-6)
    # ∫ ψ' = 0 (ψ vanishes at both ends), and ∫ ψ' t dt = −∫ ψ dt (by parts)
    np.testing.assert_allclose(dV.sum(axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(dV @ t, -V.sum(axis=1), rtol=1e-6)
    assert np.all(V[:, 0] == 0) and np.all(V[:, -1] == 0)


def test_non_uniform_time_stamps():
    rng = np.random.default_rng(0)
    t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0, 2, 3000)]))
    V, dV = window_weights(t, WeakForm(window=0.5))
    np.testing.assert_allclose(V.sum(axis=1), 0.25 * 256 / 315, rtol=1e-4)
    np.testing.assert_allclose(dV @ np.sin(t), -(V @ np.cos(t)), rtol=0, atol=1e-4)


def test_bad_settings():
    with pytest.raises(ValueError, match="weak.window"):
        window_weights(np.linspace(0, 1, 11), WeakForm(window=2.0))
    with pytest.raises(ValueError, match="weak.power"):
        WeakForm(power=1).validate()


@pytest.mark.parametrize("system_name", ["double_pendulum", "cart_pendulum"])
def test_true_model_has_a_small_weak_residual(system_name):
    """Θ_weak c_true = y_weak up to quadrature error, with a known input τ."""
    from lsindy_torch.data.forcing import Multisine
    system = make_system(system_name)
    data = simulate(system, n_trajectories=3, duration=3.0, seed=1, forcing=Multisine())
    lag, ray, _ = clean_library(PolynomialTrigLibrary(system.coordinates, system.angles),
                                RayleighLibrary(system.coordinates))
    truth = express_in_library(system.lagrangian, system.dissipation, lag, ray, system.angles)
    c = torch.tensor([truth.lagrangian.get(n, 0.0) for n in lag.names]
                     + [truth.dissipation.get(n, 0.0) for n in ray.names], dtype=torch.float64)
    ne = accumulate_weak_normal_equations(lag, ray, data, WeakForm())
    rss = float(c @ ne.gram @ c - 2 * ne.rhs @ c + ne.yy)
    assert math.sqrt(max(rss, 0) / ne.yy) < 1e-3


def test_weak_form_keeps_the_support_where_the_strong_form_fails():
    """Double pendulum, σ = 2e-2 on q and q̇: weak form exact support, strong form not
    (with iid t-statistics; the cluster-robust default also rescues the strong form here)."""
    weak = identify(run_config("double_pendulum", noise={"sigma": 2e-2, "on": "q_qd"},
                               optimizer={"name": "apgd"}, regression={"formulation": "weak"}, selection={"t_test": "iid"}))
    strong = identify(run_config("double_pendulum", noise={"sigma": 2e-2, "on": "q_qd"},
                                 optimizer={"name": "apgd"}, regression={"formulation": "strong"}, selection={"t_test": "iid"}))
    assert weak.metrics()["exact_support"]
    assert weak.metrics()["max_rel_coef_error"] < 0.05
    assert not strong.metrics()["exact_support"]


def test_batched_and_per_trajectory_paths_agree():
    """Shared time grid (one einsum for all trajectories) vs the per-trajectory loop."""
    from dataclasses import replace
    system = make_system("cart_pendulum")
    data = simulate(system, n_trajectories=3, duration=2.0, seed=2)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles)
    ray = RayleighLibrary(system.coordinates)
    fast = accumulate_weak_normal_equations(lag, ray, data, WeakForm(window=0.5))
    shifted = replace(data, t=data.t + np.array([[0.0], [1e-3], [2e-3]]) * np.arange(data.n_samples))
    loop = None
    from lsindy_torch.regression.weak_form import weak_rows
    for k in range(data.n_trajectories):
        th, y = weak_rows(lag, ray, data.t[k], torch.as_tensor(data.q[k]), torch.as_tensor(data.qd[k]),
                          None, WeakForm(window=0.5))
        g = th.T @ th
        loop = g if loop is None else loop + g
    torch.testing.assert_close(fast.gram, loop, rtol=1e-12, atol=1e-10)
    # a different grid per trajectory takes the loop
    assert accumulate_weak_normal_equations(lag, ray, shifted, WeakForm(window=0.5)).n_rows > 0


@pytest.mark.parametrize("chunk", [40, 157, 1000])
def test_window_batches_reproduce_the_dense_test_functions(chunk):
    """Batches of windows over sample slices = the dense (M, S) test functions."""
    from lsindy_torch.regression.weak_form import window_batches
    rng = np.random.default_rng(3)
    t = np.sort(np.concatenate([[0.0, 3.0], rng.uniform(0, 3, 600)]))
    form = WeakForm(window=0.4, stride=0.1)
    V, dV = window_weights(t, form)
    Vb, dVb = np.zeros_like(V), np.zeros_like(dV)
    m = 0
    for sl, v, dv in window_batches(t, form, chunk, max_windows=7):
        assert chunk >= sl.stop - sl.start or v.shape[0] == 1
        Vb[m:m + len(v), sl], dVb[m:m + len(v), sl] = v, dv
        m += len(v)
    assert m == V.shape[0]
    np.testing.assert_allclose(Vb, V, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dVb, dV, rtol=0, atol=1e-12)


def test_chunked_weak_normal_equations_do_not_depend_on_the_chunk_size():
    """Chunks along time and over trajectories give the same ΘᵀΘ, Θᵀy as one block, with a
    known input τ (y ≠ 0)."""
    from lsindy_torch.data.forcing import Multisine
    system = make_system("double_pendulum")
    data = simulate(system, n_trajectories=3, duration=3.0, seed=1, forcing=Multisine())
    lag = PolynomialTrigLibrary(system.coordinates, system.angles)
    ray = RayleighLibrary(system.coordinates)
    whole = accumulate_weak_normal_equations(lag, ray, data, WeakForm(), chunk_size=10**7)
    for chunk in (50, 400):
        part = accumulate_weak_normal_equations(lag, ray, data, WeakForm(), chunk_size=chunk)
        assert part.n_rows == whole.n_rows
        torch.testing.assert_close(part.gram, whole.gram, rtol=1e-11, atol=1e-10)
        torch.testing.assert_close(part.rhs, whole.rhs, rtol=1e-11, atol=1e-10)


@pytest.mark.parametrize("n_traj, jitter", [(12, False), (3, False), (4, True)])
def test_batched_group_statistics_and_rows_match_one_trajectory_at_a_time(n_traj, jitter):
    """weak_rows_all and weak_group_normal_equations (batched over trajectories) against
    weak_rows of one trajectory at a time, with design_rows' grouping (trajectories, cut
    into blocks when there are fewer than 10); jitter: time grids not shared."""
    from dataclasses import replace
    from lsindy_torch.regression.weak_form import (weak_group_normal_equations, weak_rows,
                                                  weak_rows_all)
    system = make_system("double_pendulum")
    data = simulate(system, n_trajectories=n_traj, duration=3.0, rate=50.0, seed=3)
    if jitter:
        data = replace(data, t=data.t + np.linspace(0, 0.004, n_traj)[:, None] * data.t / 3.0)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=1)
    ray = RayleighLibrary(system.coordinates, powers=(1, 2))
    form = WeakForm(0.6)
    as_t = lambda a: torch.as_tensor(a)
    one = [weak_rows(lag, ray, data.t[k], as_t(data.q[k]), as_t(data.qd[k]), None, form)
           for k in range(n_traj)]
    batched = weak_rows_all(lag, ray, data, form, chunk_size=200)
    for (a, ya), (b, yb) in zip(one, batched):
        torch.testing.assert_close(b, a, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(yb, ya, rtol=1e-12, atol=1e-12)
    blocks = max(1, math.ceil(10 / n_traj))
    gram, rhs, yy, counts = weak_group_normal_equations(lag, ray, data, form, blocks,
                                                        chunk_size=200)
    g = 0
    for theta, y in one:
        R = theta.shape[0]
        block = (torch.arange(R) * blocks) // R
        for b in range(blocks):
            X, yb = theta[block == b], y[block == b]
            torch.testing.assert_close(gram[g], X.T @ X, rtol=1e-10, atol=1e-10)
            torch.testing.assert_close(rhs[g], X.T @ yb, rtol=1e-10, atol=1e-10)
            assert int(counts[g]) == X.shape[0]
            g += 1
    assert g == gram.shape[0]


@pytest.mark.parametrize("formulation, n_traj, chunk", [
    ("strong", 12, 400), ("strong", 3, 400), ("strong", 3, 64), ("weak", 4, 400)])
def test_group_statistics_match_the_rows_of_each_group(formulation, n_traj, chunk):
    """ensemble.group_statistics (batched over trajectories, or in chunks of samples along
    trajectories longer than the chunk) against design_rows' materialised rows and groups,
    summed group by group."""
    from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
    from lsindy_torch.regression.normal_equations import group_statistics
    from lsindy_torch.identification.config import FitConfig
    from lsindy_torch.data.noise import add_noise
    from lsindy_torch.regression.rows import design_rows
    system = make_system("cart_pendulum")
    data = estimate_derivatives(add_noise(simulate(system, n_trajectories=n_traj, duration=3.0,
                                                   rate=50.0, seed=4), 1e-3, "q_qd", seed=5),
                                SavitzkyGolay())
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=1)
    ray = RayleighLibrary(system.coordinates, powers=(1, 2))
    cfg = FitConfig(regression={"formulation": formulation, "chunk_size": chunk})
    stats = group_statistics([data, data.select([0])], lag, ray, None, cfg)
    rows = design_rows([data, data.select([0])], lag, ray, None, cfg,
                       min_groups=10)
    assert stats.n_groups == rows.n_groups
    for g in range(rows.n_groups):
        X, y = rows.theta[rows.group == g], rows.y[rows.group == g]
        torch.testing.assert_close(stats.gram[g], X.T @ X, rtol=1e-10, atol=1e-9)
        torch.testing.assert_close(stats.rhs[g], X.T @ y, rtol=1e-10, atol=1e-9)
        assert int(stats.n_rows[g]) == X.shape[0]
