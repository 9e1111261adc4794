"""Ensemble-SINDy (lsindy_torch.identification.ensemble): inclusion probabilities, ensemble spread,
stability selection, and their place in fit / result.json / the printed model."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from lsindy_torch.runs.config_checks import ConfigError
from lsindy_torch.identification.ensemble import bootstrap_counts, ensemble_fit
from lsindy_torch.regression.normal_equations import group_statistics
from lsindy_torch.regression.euler_lagrange import regression_matrix
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.fit import fit
from lsindy_torch.regression.normal_equations import normal_equations
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.runs.setup import build_libraries, build_system
from lsindy_torch.runs.result import format_comparison
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.data.simulate import simulate

from helpers import run_config

ANCHOR = {"theta_dot**2": 0.5}
TRUE_FREE = {"cos(theta)", "theta_dot**2/2"}  # single pendulum, anchor known


@pytest.fixture(scope="module")
def pendulum():
    """Exact single-pendulum data (20 trajectories, q̈ included) and cleaned libraries."""
    cfg = run_config("single_pendulum")
    system = build_system(cfg)
    data = simulate(system, n_trajectories=20, duration=5.0, rate=50.0, seed=0)
    lag, ray = build_libraries(cfg, system)
    lag, ray, _ = clean_library(lag, ray)
    return data, lag, ray


@pytest.mark.parametrize("formulation", ["weak", "strong"])
def test_group_statistics_add_up_to_the_normal_equations(pendulum, formulation):
    """Σ_g (G_g, b_g, yy_g, R_g) is the full data's normal equations; with fewer than 10
    trajectories each is cut into time blocks so that there are at least 10 groups."""
    data, lag, ray = pendulum
    tau = np.random.default_rng(0).standard_normal(data.q.shape)
    data = replace(data, tau=tau)
    cfg = FitConfig(regression={"formulation": formulation})
    full = normal_equations([data], lag, ray, None, cfg)
    stats = group_statistics([data], lag, ray, None, cfg)
    assert stats.n_groups == 20
    tot = stats.total()
    assert tot.n_rows == full.n_rows
    assert torch.allclose(tot.gram, full.gram, rtol=1e-10, atol=1e-10 * float(full.gram.abs().max()))
    assert torch.allclose(tot.rhs, full.rhs, rtol=1e-10, atol=1e-10 * float(full.rhs.abs().max()))
    assert float(tot.yy) == pytest.approx(float(full.yy), rel=1e-12)
    few = data.select([0, 1, 2])
    blocks = group_statistics([few], lag, ray, None, cfg)
    assert blocks.n_groups == 12  # ⌈10 / 3⌉ = 4 blocks per trajectory
    assert blocks.total().n_rows == normal_equations([few], lag, ray, None, cfg).n_rows


def test_bootstrap_counts_resample_the_groups():
    c = bootstrap_counts(12, 5, seed=3)
    assert c.shape == (5, 12) and (c.sum(axis=1) == 12).all()
    assert np.array_equal(c, bootstrap_counts(12, 5, seed=3))
    assert not np.array_equal(c, bootstrap_counts(12, 5, seed=4))


def test_exact_data_include_the_true_terms_always_and_no_other():
    """Exact data: every draw fits exactly on the true support, so π = 1 for each true term
    and 0 for every other; the ensemble spread is ~0; result.json and the printed model
    carry the probabilities."""
    run = identify(run_config("single_pendulum", ensemble={"models": 10}))
    pi = run.fit.inclusion_probability
    assert set(pi) == set(run.fit.ensemble.free) and "theta_dot**2" not in pi  # anchor known
    for name, p in pi.items():
        assert p == (1.0 if name in TRUE_FREE else 0.0), name
    assert max(run.fit.ensemble_std.values()) < 1e-6
    assert run.fit.ensemble.median["cos(theta)"] == pytest.approx(9.81, rel=1e-3)  # weak form
    assert run.fit.ensemble.stable_support == sorted(TRUE_FREE, key=run.fit.ensemble.free.index)
    out = run.to_json()
    assert out["inclusion_probability"] == pi and out["ensemble_std"] == run.fit.ensemble_std
    text = format_comparison(run)
    assert "p=1.00)*cos(theta)" in text and "p=1.00)*theta_dot**2/2" in text
    # Without an ensemble: empty, and the printed model has no p=.
    plain = identify(run_config("single_pendulum", uncertainty={"bootstrap": 0}))
    assert plain.fit.inclusion_probability == {} and plain.to_json()["ensemble_std"] == {}
    assert "p=" not in format_comparison(plain)


def test_noisy_pendulum_keeps_the_true_terms():
    """σ = 1e-2 on q and q̇: each true term is selected in at least 90 % of the draws, the
    ensemble median is near the truth, and the std is of the size of the bootstrap's."""
    run = identify(run_config("single_pendulum", noise={"sigma": 1e-2, "on": "q_qd"},
                              ensemble={"models": 20}))
    ens = run.fit.ensemble
    assert ens.n_models == 20 and ens.n_groups == 20
    for name in TRUE_FREE:
        assert run.fit.inclusion_probability[name] >= 0.9, name
    assert ens.median["cos(theta)"] == pytest.approx(9.81, rel=2e-2)
    assert ens.median["theta_dot**2/2"] == pytest.approx(0.18, rel=5e-2)
    assert 0 < run.fit.ensemble_std["cos(theta)"] < 0.1
    assert run.fit.timings["ensemble"] > 0


def test_same_seed_same_ensemble(pendulum):
    data, lag, ray = pendulum
    noisy = replace(data, qd=data.qd + 0.02 * np.random.default_rng(1).standard_normal(
        data.qd.shape))
    cfg = FitConfig(regression={"hygiene": False, "formulation": "weak"}, uncertainty={"bootstrap": 0})
    a = ensemble_fit(noisy, lag, ray, ANCHOR, cfg, n_models=5, seed=5)
    b = ensemble_fit(noisy, lag, ray, ANCHOR, replace(cfg, seed=5), n_models=5)  # config's
    assert np.array_equal(a.counts, b.counts)
    assert torch.equal(a.draws, b.draws)
    assert a.inclusion_probability == b.inclusion_probability and a.std == b.std
    assert a.stable_support == b.stable_support
    c = ensemble_fit(noisy, lag, ray, ANCHOR, cfg, n_models=5, seed=6)
    assert not np.array_equal(a.counts, c.counts)


def test_stability_selection_drops_a_term_that_one_trajectory_carries(pendulum):
    """A constructed case: exact data, except that one trajectory of twenty is driven by a
    force τ = a·EL(θ̇²cos θ) that no other trajectory has. The single BIC fit on all the data
    takes in spurious terms to explain it; the bagged fits select them only in the draws that
    contain that trajectory (≈ 1 − 1/e of them), below the stability threshold of 0.8, so
    ``ensemble.support`` gives back the true support."""
    data, lag, ray = pendulum
    q, qd, qdd = (torch.as_tensor(getattr(data, k)[0]) for k in ("q", "qd", "qdd"))
    col = regression_matrix(lag, ray, q, qd, qdd)[..., lag.index("theta_dot**2*cos(theta)")]
    tau = np.zeros_like(data.q)
    tau[0] = 0.05 * col.detach().numpy()
    odd = replace(data, tau=tau)
    # iid t-statistics: with them the single fit keeps the term one trajectory carries
    # (the cluster-robust default already doubts it), which is what the ensemble must undo
    cfg = FitConfig(regression={"formulation": "strong", "hygiene": False}, uncertainty={"bootstrap": 0}, ensemble={"models": 30, "support": True}, selection={"t_test": "iid"})
    res = fit(odd, lag, ray, known=ANCHOR, config=cfg)
    single = set(res.ensemble.single_fit_support) - set(ANCHOR)
    assert single > TRUE_FREE  # the single fit has spurious terms
    pi = res.inclusion_probability
    assert all(pi[k] == 1.0 for k in TRUE_FREE)
    assert all(0.4 < pi[k] < 0.8 for k in single - TRUE_FREE)  # ≈ 0.63 each
    assert set(res.ensemble.stable_support) == TRUE_FREE
    assert set(res.support) == TRUE_FREE | set(ANCHOR)  # the final model is the stable one
    terms = res.model.lagrangian_terms()
    assert terms["cos(theta)"] == pytest.approx(9.81, rel=1e-2)
    # Without ensemble.support the model stays the single fit; the ensemble is reported.
    plain = fit(odd, lag, ray, known=ANCHOR, config=replace(cfg, ensemble={"models": 30, "support": False}))
    assert set(plain.support) == single | set(ANCHOR)
    assert plain.inclusion_probability == pi


@pytest.mark.parametrize("options, field", [
    ({"models": -1}, "ensemble.models"),
    ({"models": 1}, "ensemble.models"),
    ({"models": 2.5}, "ensemble.models"),
    ({"models": 10, "threshold": 0.0}, "ensemble.threshold"),
    ({"models": 10, "threshold": 1.5}, "ensemble.threshold"),
    ({"support": True}, "ensemble.support"),
    ({"models": 10, "support": "yes"}, "ensemble.support"),
])
def test_invalid_ensemble_settings_name_the_field(options, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        FitConfig(ensemble=options)
    with pytest.raises(ConfigError) as err:
        identify(run_config("single_pendulum", ensemble=options))
    assert err.value.field == field


def test_ensemble_fit_rejects_a_single_model(pendulum):
    data, lag, ray = pendulum
    with pytest.raises(ValueError, match="n_models"):
        ensemble_fit(data, lag, ray, ANCHOR, FitConfig(regression={"hygiene": False}), n_models=1)
    with pytest.raises(ValueError, match="threshold"):
        ensemble_fit(data, lag, ray, ANCHOR, FitConfig(regression={"hygiene": False}), n_models=3,
                     threshold=0.0)
