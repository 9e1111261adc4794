"""Forward selection by cross-validated rollout error (lsindy_torch/identification/cv_rollout.py).

Oracles: on exact data of a damped pendulum the true support rolls out to integration
error only, so a dropped viscous term is the one term that brings the held-out rollout
error to (nearly) zero, whatever other damping law competes; the windows follow from the
sampling grid by hand; the input interpolation is numpy's.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lsindy_torch.identification import cv_rollout
from lsindy_torch.identification.cv_rollout import (cv_rollout_error, rollout_forward,
                                                    rollout_windows)
from lsindy_torch.data.trajectories import Trajectories
from lsindy_torch.errors import ConfigError
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.selection import support_least_squares
from lsindy_torch.identification.problem import build_problem
from lsindy_torch.identification.fit import fit
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.data.noise import add_noise
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.dynamics.rollout import interpolated_signal
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

from helpers import run_config


def _pendulum_problem(sigma=0.0, seed=0, **cfg):
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=10, duration=5.0, rate=50.0, seed=seed)
    if sigma:
        data = add_noise(data, sigma, "q_qd", seed=seed + 1)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=2)
    ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2, 3))
    lag, ray, _ = clean_library(lag, ray)
    # one step of three candidates keeps the tests short; the defaults are 3 and 5
    config = FitConfig(cv_rollout={"enabled": True, "max_add": 1, "candidates": 3, **cfg})
    problem = build_problem(data, lag, ray, {"theta_dot**2": 0.5}, config)
    names = [problem.names[k] for k in problem.free_idx]
    return problem, data, config, names


def _mask(names, terms):
    return torch.tensor([n in terms for n in names])


def test_windows_back_to_back_from_the_edge():
    t = np.arange(0, 5.0 + 1e-9, 0.02)
    seg = Trajectories(t=t, q=np.zeros((2, t.size, 1)), qd=np.zeros((2, t.size, 1)))
    (batch,) = rollout_windows(seg, [0, 1], horizon=2.0, edge=0.3)
    starts = sorted({t[i0] for _, i0, _ in batch})
    np.testing.assert_allclose(starts, [0.3, 2.3])
    assert {k for k, _, _ in batch} == {0, 1}
    for _, i0, i1 in batch:
        assert i1 - i0 == 101  # 2 s at 50 Hz, both ends
    # a trajectory shorter than edge + horizon: one window from its first sample
    short = Trajectories(t=t[:50], q=np.zeros((1, 50, 1)), qd=np.zeros((1, 50, 1)))
    (b2,) = rollout_windows(short, [0], horizon=2.0, edge=0.3)
    assert b2 == [(0, 0, 50)]
    # cover_end: the samples after the last full window form one shorter window
    full, tail = rollout_windows(seg, [0], horizon=2.0, edge=0.0, cover_end=True)
    assert [(i0, i1) for _, i0, i1 in full] == [(0, 101), (100, 201)]
    assert tail == [(0, 200, 251)]


def test_interpolator_matches_numpy():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 3, 40))
    v = rng.standard_normal((3, 40, 2))
    f = interpolated_signal(t, v)
    for s in (t[0] - 1, 0.5, 1.7, t[-1], t[-1] + 1):
        want = np.array([[np.interp(s, t, v[b, :, c]) for c in range(2)] for b in range(3)])
        np.testing.assert_allclose(f(s).numpy(), want, atol=1e-12)


def test_true_support_rolls_out_to_integration_error():
    problem, data, config, names = _pendulum_problem()
    truth = {"cos(theta)", "theta_dot**2/2"}
    full = cv_rollout_error(problem, _mask(names, truth), [data], config, problem.groups)
    undamped = cv_rollout_error(problem, _mask(names, {"cos(theta)"}), [data], config,
                                problem.groups)
    assert len(full) == 20  # 10 trajectories × 2 windows
    e_full = math.sqrt(np.mean(list(full.values())))
    e_undamped = math.sqrt(np.mean(list(undamped.values())))
    assert e_full < 1e-4
    assert e_undamped > 100 * e_full
    assert all(undamped[w] > full[w] for w in full)


@pytest.mark.parametrize("terms", [{"cos(theta)"},
                                   {"cos(theta)", "Abs(theta_dot)", "theta_dot**4/4"}])
def test_joint_rollouts_equal_each_folds_own(terms, monkeypatch):
    """The folds' windows rolled out together, each with its fold's coefficients, give the
    errors of rolling out each fold's windows with its own model (the reference)."""
    problem, data, config, names = _pendulum_problem(sigma=1e-2)
    support = _mask(names, terms)
    joint = cv_rollout_error(problem, support, [data], config, problem.groups)
    monkeypatch.setattr(cv_rollout, "JOINT_ROLLOUTS", False)
    alone = cv_rollout_error(problem, support, [data], config, problem.groups)
    assert list(joint) == list(alone)
    for w in alone:
        assert joint[w] == pytest.approx(alone[w], rel=1e-10, abs=1e-300)


def test_dropped_damping_comes_back_first():
    problem, data, config, names = _pendulum_problem()
    x = support_least_squares(problem.G, problem.b, _mask(names, {"cos(theta)"}), 0.0)
    x_new, report = rollout_forward(problem, x, [data], config)
    assert report["steps"][0]["term"] == "theta_dot**2/2"
    assert report["steps"][0]["windows_improved"] == 1.0
    assert report["error"] < 1e-3 * report["error_start"]
    coef = problem.coefficients(x_new)
    got = {problem.names[k]: float(coef[k]) for k in range(coef.numel()) if coef[k] != 0}
    assert set(got) == {"theta_dot**2", "cos(theta)", "theta_dot**2/2"}
    assert got["theta_dot**2/2"] == pytest.approx(0.18, rel=1e-3)  # D = 0.09 θ̇²
    # the other damping laws were tried and lost
    assert len(report["tried"]) >= 2


def test_nothing_added_to_the_true_support_under_noise():
    problem, data, config, names = _pendulum_problem(sigma=1e-2)
    x = support_least_squares(problem.G, problem.b, _mask(names, {"cos(theta)", "theta_dot**2/2"}),
                              0.0)
    x_new, report = rollout_forward(problem, x, [data], config)
    assert report["steps"] == []
    assert torch.equal(x_new, x)


def test_gain_and_agreement_gate_the_step():
    """With the gain set unreachable, nothing is added even where the term is missing."""
    problem, data, config, names = _pendulum_problem(gain=0.999999)
    x = support_least_squares(problem.G, problem.b, _mask(names, {"cos(theta)"}), 0.0)
    _, report = rollout_forward(problem, x, [data], config)
    assert report["steps"] == [] and report["tried"]


def test_one_trajectory_is_left_alone():
    problem, data, config, names = _pendulum_problem()
    one = data.select([0])
    x = support_least_squares(problem.G, problem.b, _mask(names, {"cos(theta)"}), 0.0)
    x_new, report = rollout_forward(problem, x, [one], config)
    assert torch.equal(x_new, x) and "2 trajectories" in report["reason"]


@pytest.mark.parametrize("bad", [{"folds": 1}, {"candidates": 0}, {"horizon": 0.0},
                                 {"gain": 1.0}, {"agree": 1.5}, {"enabled": "yes"},
                                 {"max_add": 1.5}])
def test_bad_settings_are_rejected(bad):
    with pytest.raises(ConfigError) as err:
        FitConfig(cv_rollout=bad)
    assert err.value.field == f"cv_rollout.{next(iter(bad))}"


def test_fit_reports_the_step():
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=10, duration=5.0, rate=50.0, seed=0)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=2)
    ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2, 3))
    res = fit(data, lag, ray, known={"theta_dot**2": 0.5},
              config=FitConfig(cv_rollout={"enabled": True, "max_add": 1, "candidates": 2}, uncertainty={"bootstrap": 0}))
    assert set(res.cv_rollout) == {"error_start", "error", "steps", "tried"}
    assert "cv_rollout" in res.timings
    off = fit(data, lag, ray, known={"theta_dot**2": 0.5}, config=FitConfig(uncertainty={"bootstrap": 0}))
    assert off.cv_rollout == {} and "cv_rollout" not in off.timings


def test_active_data_feed_the_known_torque():
    """Active mode: the rollouts read the known torque τ(t); on exact data the selected
    model rolls out to integration error only."""
    run = identify(run_config("single_pendulum", mode="active", rollout_after_train=False,
                              cv_rollout={"enabled": True, "max_add": 1, "candidates": 2}, uncertainty={"bootstrap": 0}))
    assert run.fit.cv_rollout["error"] < 1e-4
    assert "cv_rollout" in run.to_json()


def test_cart_damping_recovered_under_q_noise():
    """The case the step is for (docs/robustness.md): noise 6e-2 on the cart pendulum's q
    only. The t-test drops the cart's viscous damping (|t| = 8 < 10); its rollouts drift,
    and the step puts it back."""
    cfg = run_config("cart_pendulum", anchor="masses", noise={"sigma": 0.06, "on": "q"},
                     rollout_after_train=False, uncertainty={"bootstrap": 0})
    off = identify(cfg)
    assert "x_dot**2/2" not in off.fit.model.dissipation_terms()
    cfg["cv_rollout"] = {"enabled": True, "max_add": 1}
    on = identify(cfg)
    assert on.fit.cv_rollout["steps"][0]["term"] == "x_dot**2/2"
    assert on.metrics()["exact_support"]
    assert on.fit.model.dissipation_terms()["x_dot**2/2"] == pytest.approx(0.5, rel=0.15)
