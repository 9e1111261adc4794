"""The errors-in-variables correction (lsindy_torch/identification/eiv.py): SIMEX on the
normal equations.

Oracles: for columns Θ = [q, q̇] of smooth signals plus white noise of known σ, the noise
adds exactly σ² to the diagonal of E[ΘᵀΘ]/N; the fourth-order divided-difference noise
estimate must recover per-channel σ; a correction that is no correction changes nothing.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from lsindy_torch.data.trajectories import Trajectories
from lsindy_torch.differentiation import (KalmanRTS, SavitzkyGolay, estimate_derivatives,
                                          tuned_differentiators)
from lsindy_torch.identification.eiv import (EIVConfig, noise_std, simex_copies,
                                             simex_normal_equations)
from lsindy_torch.regression.euler_lagrange import NormalEquations
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.fit import fit
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.runs.config_checks import ConfigError, check_config
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.data.noise import add_noise
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

from helpers import run_config


def _smooth(T=6, S=2000, n=2, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 20.0, S)
    w = rng.uniform(0.5, 1.5, (T, 1, n))
    ph = rng.uniform(0, 2 * np.pi, (T, 1, n))
    q = np.sin(w * t[None, :, None] + ph)
    qd = w * np.cos(w * t[None, :, None] + ph)
    return t, q, qd


def _raw_gram(d: Trajectories) -> NormalEquations:
    """Θ = [q_1..q_n, q̇_1..q̇_n] per sample, y = 0: E[noise part] = σ² I per column."""
    th = torch.as_tensor(np.concatenate([d.flat("q"), d.flat("qd")], axis=1))
    ne = NormalEquations.zeros(th.shape[1], th.dtype, "cpu")
    ne.add(th, torch.zeros(th.shape[0], dtype=th.dtype))
    return ne


@pytest.mark.parametrize("sigma", [(0.05, 0.02), (0.1, 0.0)])
def test_noise_std_per_channel(sigma):
    t, q, _ = _smooth(S=4000)
    rng = np.random.default_rng(1)
    s = np.array(sigma)
    noisy = Trajectories(t=t, q=q + s * rng.standard_normal(q.shape))
    est, est_qd = noise_std(noisy)
    assert est_qd is None
    np.testing.assert_allclose(est, s, rtol=0.06, atol=2e-4)


def test_simex_removes_the_noise_gram():
    """plain = clean + C + eᵀe with C = Θ₀ᵀe + eᵀΘ₀ (zero mean, known here since e is):
    2 NE(σ²) − mean NE(2σ²) removes the eᵀe ≈ σ² N on the diagonal and keeps C."""
    t, q, qd = _smooth(S=4000)
    rng = np.random.default_rng(2)
    sq, sqd = 0.05, 0.08
    clean = _raw_gram(Trajectories(t=t, q=q, qd=qd))
    e_q, e_qd = sq * rng.standard_normal(q.shape), sqd * rng.standard_normal(qd.shape)
    raw = Trajectories(t=t, q=q + e_q, qd=qd + e_qd)
    th0 = torch.as_tensor(np.concatenate([q.reshape(-1, 2), qd.reshape(-1, 2)], axis=1))
    e = torch.as_tensor(np.concatenate([e_q.reshape(-1, 2), e_qd.reshape(-1, 2)], axis=1))
    target = clean.gram + th0.T @ e + e.T @ th0          # what an exact correction leaves
    plain = _raw_gram(raw)
    N = plain.n_rows
    var = torch.tensor([sq ** 2] * 2 + [sqd ** 2] * 2, dtype=torch.float64)
    np.testing.assert_allclose(torch.diagonal(plain.gram - target) / N, var, rtol=0.05)
    fixed = SavitzkyGolay(window=31)                      # a fixed window: fast, linear
    cfg = EIVConfig(draws=50, sigma_q=sq, sigma_qd=sqd)
    corrected, info = simex_normal_equations(raw, fixed, _raw_gram, cfg, seed=3)
    assert info["sigma_q"] == [sq, sq] and info["sigma_qd"] == [sqd, sqd]
    err = torch.diagonal(corrected.gram - target) / N
    assert bool((err.abs() < 0.05 * var).all()), (err / var).tolist()
    # with the noise level estimated from the data (4th-order differences), nearly as well
    est, info = simex_normal_equations(raw, fixed, _raw_gram, EIVConfig(draws=50), seed=3)
    np.testing.assert_allclose(info["sigma_q"], [sq, sq], rtol=0.05)
    err = torch.diagonal(est.gram - target) / N
    assert bool((err.abs() < 0.15 * var).all()), (err / var).tolist()


def test_segments_are_one_container_split():
    """Measured data come as segments: the copies of [A, B] are those of the container A+B
    split (same draws, in the same order, for noise on q only at a given level), so the
    corrected statistics are the same; the estimated level pools the segments. The draws
    tell ``progress`` one line and change nothing by it."""
    t, q, _ = _smooth(T=4, S=600)
    rng = np.random.default_rng(5)
    raw = Trajectories(t=t, q=q + 0.03 * rng.standard_normal(q.shape))
    a, b = raw.select([0, 1]), raw.select([2, 3])
    cfg = EIVConfig(draws=4, sigma_q=0.03)
    fixed = SavitzkyGolay(window=21)
    lines = []
    one, _ = simex_normal_equations(raw, fixed, _raw_gram, cfg, seed=7, progress=lines.append)
    assert lines == ["eiv: 4 re-noised copies of the data and their normal equations"]
    quiet, _ = simex_normal_equations(raw, fixed, _raw_gram, cfg, seed=7)
    assert torch.equal(quiet.gram, one.gram) and torch.equal(quiet.rhs, one.rhs)
    two = simex_copies([a, b], fixed, cfg, seed=7)
    assert len(two.copies) == 4 and len(two.copies[0]) == 2
    split = two.corrected(_raw_gram)
    np.testing.assert_allclose(split.gram, one.gram, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(split.rhs, one.rhs, atol=1e-9)
    est = simex_copies([a, b], fixed, EIVConfig(draws=1), seed=7)
    np.testing.assert_allclose(est.info["sigma_q"], [0.03, 0.03], rtol=0.1)
    with pytest.raises(ValueError, match="draws"):
        simex_copies([a, b], fixed, EIVConfig(draws=0), seed=7)


def test_tuned_savgol_fixes_the_window_and_smooth_false_keeps_measured():
    t, q, qd = _smooth(T=2, S=500)
    rng = np.random.default_rng(4)
    raw = Trajectories(t=t, q=q + 0.02 * rng.standard_normal(q.shape),
                       qd=qd + 0.02 * rng.standard_normal(qd.shape))
    sg = SavitzkyGolay()
    pairs = tuned_differentiators(raw, sg)
    assert [p[0].window for p in pairs] == [sg.window_for(raw.q[k]) for k in range(2)]
    assert [p[1].window for p in pairs] == [sg.window_for(raw.qd[k]) for k in range(2)]
    a = estimate_derivatives(raw, sg)
    b = estimate_derivatives(raw, pairs)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.qdd, b.qdd)
    kept = estimate_derivatives(raw, sg, smooth_positions=False, smooth_velocities=False)
    np.testing.assert_array_equal(kept.q, raw.q)
    np.testing.assert_array_equal(kept.qd, raw.qd)
    np.testing.assert_array_equal(kept.qdd, a.qdd)
    with pytest.raises(ValueError, match="pairs"):
        estimate_derivatives(raw, pairs[:1])


def test_tuned_kalman_fixes_its_noise_parameters_and_is_a_linear_filter():
    t, q, _ = _smooth(T=1, S=400)
    rng = np.random.default_rng(5)
    x = q[0] + 0.02 * rng.standard_normal(q[0].shape)
    km = KalmanRTS()
    fixed = km.tuned(t, x)
    assert fixed is not km and fixed.q.shape == fixed.r.shape == (x.shape[1],)
    for a, b in zip(km.smooth_and_differentiate(t, x), fixed.smooth_and_differentiate(t, x)):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    # fixed q and r: the smoother is linear in the signal (ML would re-choose on each copy)
    y = 0.02 * rng.standard_normal(x.shape)
    s = lambda v: fixed.smooth_and_differentiate(t, v)[1]
    np.testing.assert_allclose(s(x + y), s(x) + s(y), atol=1e-8)
    assert KalmanRTS(q=1.0, r=1e-4).tuned(t, x).q == 1.0


def _single_pendulum_noisy(sigma=0.05):
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=8, duration=4.0, rate=50.0, seed=0)
    data = estimate_derivatives(add_noise(data, sigma, "q_qd", seed=1), SavitzkyGolay())
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=2)
    ray = RayleighLibrary(system.coordinates, powers=(1, 2))
    return data, lag, ray


def test_fit_with_an_identity_correction_changes_nothing():
    from lsindy_torch.regression.normal_equations import normal_equations
    from lsindy_torch.regression.hygiene import clean_library

    data, lag, ray = _single_pendulum_noisy()
    lag, ray, _ = clean_library(lag, ray, seed=0)
    cfg = FitConfig(uncertainty={"bootstrap": 0}, regression={"hygiene": False})
    known = {"theta_dot**2": 0.5}
    plain = fit(data, lag, ray, known=known, config=cfg)
    same = normal_equations([data], lag, ray, None, cfg)
    again = fit(data, lag, ray, known=known, config=cfg, corrected=same)
    assert again.eiv["applied"]
    assert max(abs(v) for v in again.eiv["change"].values()) < 1e-9 if again.eiv["change"] else True
    assert again.support == plain.support
    # a corrected Gram that is not positive definite on the support: the plain refit stays
    bad = NormalEquations(-same.gram, same.rhs, same.yy, same.n_rows)
    kept = fit(data, lag, ray, known=known, config=cfg, corrected=bad)
    assert not kept.eiv["applied"] and "positive definite" in kept.eiv["reason"]
    np.testing.assert_allclose(kept.model.C.detach(), plain.model.C.detach())


def test_pipeline_records_the_correction():
    cfg = run_config("single_pendulum", noise={"sigma": 0.05, "on": "q_qd"},
                     data={"n_trajectories": 6, "duration": 4.0},
                     optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0}, eiv={"draws": 3})
    run = identify(cfg)
    out = run.to_json()["eiv"]
    assert out["draws"] == 3 and out["applied"] and out["signals"] == "measured"
    np.testing.assert_allclose(out["sigma_q"], [0.05], rtol=0.15)
    np.testing.assert_allclose(out["sigma_qd"], [0.05], rtol=0.15)
    assert run.timings["eiv"] > 0
    # positions only: the corrected statistics come from the smoothed signals
    q_only = identify(run_config("single_pendulum", noise={"sigma": 0.05, "on": "q"},
                                 data={"n_trajectories": 6, "duration": 4.0},
                                 optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0}, eiv={"draws": 2}))
    assert q_only.eiv["signals"] == "smoothed" and q_only.eiv["sigma_qd"] is None
    # exact data: nothing to correct, no correction
    exact = identify(run_config("single_pendulum", data={"n_trajectories": 6, "duration": 4.0},
                                optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0}, eiv={"draws": 3}))
    assert exact.to_json()["eiv"] == {}


@pytest.mark.parametrize("bad, field", [({"eiv": {"draws": -1}}, "eiv.draws"),
                                        ({"eiv": {"draws": 2, "sigma": 1}}, "eiv.sigma"),
                                        ({"eiv": {"sigma_q": -0.1}}, "eiv.sigma_q"),
                                        ({"eiv": {"signals": "raw"}}, "eiv.signals"),
                                        ({"derivative": {"name": "savgol", "smooth": "no"}},
                                         "derivative.smooth")])
def test_config_errors(bad, field):
    with pytest.raises(ConfigError) as err:
        check_config(run_config("single_pendulum", **bad))
    assert err.value.field == field


@pytest.mark.slow
def test_eiv_removes_the_coupling_bias_of_the_double_pendulum():
    """q and q̇ measured at σ = 6e-2: the smoothed fit's cos θ₁ cos θ₂ θ̇₁θ̇₂ coefficient is
    about 1.3 % low in every seed (std 0.3 %); the corrected refit removes that bias."""
    errs = {0: [], 10: []}
    for seed in range(3):
        for draws in errs:
            cfg = run_config("double_pendulum", seed=seed, anchor="masses",
                             noise={"sigma": 0.06, "on": "q_qd"},
                             optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0}, selection={"t_test": "cluster"},
                             eiv={"draws": draws})
            run = identify(cfg)
            name = "theta1_dot*theta2_dot*cos(theta1)*cos(theta2)"
            errs[draws].append(run.fit.model.lagrangian_terms()[name] - 1.0)
    plain, corrected = np.mean(errs[0]), np.mean(errs[10])
    assert plain < -0.008
    assert abs(corrected) < abs(plain) / 3
