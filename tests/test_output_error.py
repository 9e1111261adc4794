"""Output-error refinement of the selected coefficients
(lsindy_torch/identification/output_error.py).

Oracles: the per-term equations of motion (sympy) against the model's autograd ones on a
hand-picked Lagrangian; on exact data the true coefficients are the global minimiser (zero
output error), so a perturbed start must come back to them; under white noise on q the
maximum-likelihood estimate must beat the regression it starts from, with its
Gauss–Newton uncertainties of the right size.
"""
from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch

from lsindy_torch.errors import ConfigError
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.selection import support_least_squares
from lsindy_torch.identification.problem import build_problem
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.dynamics.model import LagrangianModel
from lsindy_torch.data.noise import add_noise
from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
from lsindy_torch.dynamics.terms import TermDynamics
from lsindy_torch.identification.output_error import output_error_refit
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

from helpers import run_config

TRUE_PENDULUM = {"theta_dot**2": 0.5, "cos(theta)": 9.81, "theta_dot**2/2": 0.18}


def test_term_dynamics_match_the_models_autograd():
    system = make_system("cart_pendulum")
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=2)
    ray = RayleighLibrary(system.coordinates, powers=(1, 2, 3))
    rng = np.random.default_rng(0)
    keep_l = sorted(rng.choice(len(lag), 8, replace=False).tolist())
    keep_r = [0, 2, 4]
    coef = torch.as_tensor(rng.normal(size=len(keep_l) + len(keep_r)))
    C = torch.zeros(len(lag), dtype=torch.float64)
    C[keep_l] = coef[:len(keep_l)]
    E = torch.zeros(len(ray), dtype=torch.float64)
    E[keep_r] = coef[len(keep_l):]
    model = LagrangianModel(lag, ray, C, E)
    dyn = TermDynamics([lag.exprs[k] for k in keep_l], [ray.exprs[k] for k in keep_r],
                       system.coordinates)
    q = torch.as_tensor(rng.normal(size=(16, 2)))
    qd = torch.as_tensor(rng.normal(size=(16, 2)))
    M_ref, f_ref = model.mass_and_force(q, qd)
    M, f = dyn(q, qd, coef)
    torch.testing.assert_close(M, M_ref.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(f, f_ref.detach(), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", ["single_pendulum", "cart_pendulum", "double_pendulum",
                                  "spherical_pendulum"])
def test_term_dynamics_monomials_equal_the_compiled_entries(name):
    """The monomial plan (base functions, one weight matrix with the coefficients folded
    in) equals one compiled function per entry, on random states in float64, with one
    coefficient set per member and with one per block of members (``bind``, whose states
    and entries are rows of the batch)."""
    system = make_system(name)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=2)
    ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2, 3), rates="both")
    rng = np.random.default_rng(1)
    keep_l = sorted(rng.choice(len(lag), min(12, len(lag)), replace=False).tolist())
    dyn = TermDynamics([lag.exprs[k] for k in keep_l], list(ray.exprs), system.coordinates)
    n, K = len(system.coordinates), len(keep_l) + len(ray)
    q = torch.as_tensor(rng.normal(size=(60, n)) * 2)
    qd = torch.as_tensor(rng.normal(size=(60, n)) * 2)
    coef = torch.as_tensor(rng.normal(size=(60, K)))
    M, f = dyn(q, qd, coef)
    M_ref, f_ref = dyn.reference(q, qd, coef)
    torch.testing.assert_close(M, M_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(f, f_ref, rtol=1e-12, atol=1e-12)
    blocks = coef[:3]                                      # 3 sets, 20 members each
    entries = dyn.bind(blocks, 60)(torch.cat([q, qd], dim=-1).T).T   # rows in, rows out
    M_ref, f_ref = dyn.reference(q, qd, blocks.repeat_interleave(20, dim=0))
    torch.testing.assert_close(entries[:, :n * n].reshape(60, n, n), M_ref, rtol=1e-12,
                               atol=1e-12)
    torch.testing.assert_close(entries[:, n * n:], f_ref, rtol=1e-12, atol=1e-12)


def test_term_dynamics_base_functions_by_one_op_and_compiled_agree():
    """Base functions other than q, q̇, sin q, cos q: |s| and sign(s) of a state are one op
    on its row, any other (tanh q̇, cosh q here) one compiled function; mixed in one plan,
    the entries equal one compiled function per entry."""
    import sympy as sp
    from lsindy_torch.library.symbols import coordinate_symbols
    (th,), (w,) = coordinate_symbols(["theta"])
    dyn = TermDynamics([w ** 2 / 2, sp.cos(th), sp.tanh(w) * w, sp.cosh(th) * w ** 2],
                       [sp.Abs(w), w ** 2 * sp.Abs(w) / 3], ["theta"])
    rng = np.random.default_rng(3)
    q, qd = (torch.as_tensor(rng.normal(size=(40, 1))) for _ in range(2))
    coef = torch.as_tensor(rng.normal(size=(40, 6)))
    M, f = dyn(q, qd, coef)
    M_ref, f_ref = dyn.reference(q, qd, coef)
    torch.testing.assert_close(M, M_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(f, f_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("case", ["single", "spherical", "fallback"])
def test_term_dynamics_into_one_buffer_equal_new_entries(case):
    """``bind(..., out=buffer)``: every call writes the entries into the one buffer and
    returns it, bit for bit the entries a bind without it returns, also where the state is
    written into the plan's ``state`` (no copy) and where the plan falls back to compiled
    entries (a square root of a sum: no monomial); :func:`spd_solve_columns` into given
    rows equals it returning new ones."""
    import sympy as sp
    from lsindy_torch.dynamics.terms import spd_solve_columns
    from lsindy_torch.library.symbols import coordinate_symbols
    if case == "fallback":
        (th,), (w,) = coordinate_symbols(["theta"])
        dyn = TermDynamics([w ** 2 / 2, sp.cos(th), sp.sqrt(1 + w ** 2)], [w ** 2 / 2],
                           ["theta"])
        assert dyn.exprs == ([w ** 2 / 2, sp.cos(th), sp.sqrt(1 + w ** 2)], [w ** 2 / 2])
    else:
        system = make_system(f"{case}_pendulum")
        lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2,
                                    trig_order=2)
        ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2, 3))
        dyn = TermDynamics(list(lag.exprs)[:14], list(ray.exprs), system.coordinates)
    n, K = dyn.n, dyn.p + dyn.h
    rng = np.random.default_rng(4)
    coef = torch.as_tensor(rng.normal(size=(3, K)))               # 3 sets, 10 members each
    buffer = torch.empty(n * n + n, 30, dtype=torch.float64)
    fresh, into = dyn.bind(coef, 30), dyn.bind(coef, 30, out=buffer)
    assert (into.state is None) == (case == "fallback")
    for _ in range(2):
        z = torch.as_tensor(rng.normal(size=(2 * n, 30)))
        want = fresh(z)
        assert into(z) is buffer and torch.equal(buffer, want)
        if into.state is not None:
            into.state.copy_(z)
            assert torch.equal(into(into.state), want)
        m = [1.0 + torch.as_tensor(rng.uniform(size=30)) for _ in range(n * n)]
        m = [v + (2.0 * n if i % (n + 1) == 0 else 0.0) for i, v in enumerate(m)]
        b = list(want[n * n:])
        rows = torch.empty(n, 30, dtype=torch.float64)
        spd_solve_columns(m, b, out=rows.unbind(0))
        assert torch.equal(rows, torch.stack(spd_solve_columns(m, b)))


def _pendulum(sigma=0.0, on="q", seed=0, n_trajectories=6, damping=0.18, rate=50.0, **cfg):
    system = make_system("single_pendulum", damping=damping)
    raw = simulate(system, n_trajectories=n_trajectories, duration=5.0, rate=rate, seed=seed)
    if sigma:
        raw = add_noise(raw, sigma, on, seed=seed + 1)
    data = estimate_derivatives(raw, SavitzkyGolay())
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, poly_order=2, trig_order=2)
    ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2))
    lag, ray, _ = clean_library(lag, ray)
    config = FitConfig(output_error={"enabled": True, **cfg}, uncertainty={"bootstrap": 0})
    problem = build_problem(data, lag, ray, {"theta_dot**2": 0.5}, config)
    names = [problem.names[k] for k in problem.free_idx]
    support = torch.tensor([n in TRUE_PENDULUM and (bool(damping) or "/" not in n)
                            for n in names])
    return problem, raw, data, config, names, support


def _errors(problem, x):
    coef = problem.coefficients(x)
    return {k: float(coef[problem.names.index(k)]) / v - 1 for k, v in TRUE_PENDULUM.items()}


def test_exact_data_bring_a_perturbed_start_back_to_the_truth():
    problem, raw, data, config, names, support = _pendulum()
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    start = x.clone()
    start[names.index("cos(theta)")] *= 1.02
    start[names.index("theta_dot**2/2")] *= 0.7
    assert max(abs(e) for e in _errors(problem, start).values()) > 0.25
    x_new, report = output_error_refit(problem, start, [data], [raw], config)
    assert report["applied"] and report["cost"] < 1e-6 * report["cost_start"]
    assert max(abs(e) for e in _errors(problem, x_new).values()) < 1e-5
    assert torch.equal(x_new != 0, start != 0)  # the support is kept
    # windows of 0.5 s, 1 s, 2 s, then the whole 4.98 s trajectories
    assert [st["horizon"] for st in report["stages"]] == pytest.approx([0.5, 1.0, 2.0, 4.98])
    assert [st["windows"] for st in report["stages"]] == [10 * 6, 5 * 6, 3 * 6, 6]
    assert report["windows"] == raw.n_trajectories


def test_noise_on_q_the_refinement_beats_the_regression():
    problem, raw, data, config, names, support = _pendulum(sigma=0.05, n_trajectories=10)
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    before = _errors(problem, x)
    x_new, report = output_error_refit(problem, x, [data], [raw], config)
    after = _errors(problem, x_new)
    assert report["applied"] and report["noise_qd"] is None
    np.testing.assert_allclose(report["noise_q"], [0.05], rtol=0.1)
    # the regression's damping is off by several per cent at this noise, the refit's is not
    assert abs(after["theta_dot**2/2"]) < 0.5 * abs(before["theta_dot**2/2"])
    assert abs(after["cos(theta)"]) < 2e-3
    # the cost per degree of freedom of a right model is one, and the errors are within
    # a few of the reported standard errors
    n_res = sum(raw.q.size for _ in [0]) + 10  # q samples (+ shared window ends)
    assert 0.8 < report["cost"] / n_res < 1.2
    for k, e in after.items():
        if k != "theta_dot**2":
            assert abs(e) * TRUE_PENDULUM[k] < 4 * report["std"][k]


def test_measured_velocities_are_fitted_too():
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, on="q_qd")
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    _, report = output_error_refit(problem, x, [data], [raw], config)
    assert report["applied"]
    np.testing.assert_allclose(report["noise_q"] + report["noise_qd"], [0.02, 0.02], rtol=0.15)


def test_a_model_that_cannot_be_integrated_is_left_alone():
    problem, raw, data, config, names, support = _pendulum()
    only_gravity = torch.tensor([n == "cos(theta)" for n in names])
    x = support_least_squares(problem.G, problem.b, only_gravity, 0.0)
    x_neg = x.clone()
    # a Lagrangian without kinetic energy: M = 0 everywhere
    problem.c_known.zero_()
    x_new, report = output_error_refit(problem, x_neg, [data], [raw], config)
    assert not report["applied"] and "reason" in report
    assert torch.equal(x_new, x_neg)


def test_damping_law_swap_puts_the_viscous_law_back():
    """The damping-law test: started from a support with Coulomb friction |θ̇| where the
    data have viscous damping, the swap to θ̇²/2 lowers the output-error cost by far more
    than the margin and is kept; from the true support no swap is kept."""
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, swaps=True)
    wrong = support.clone()
    wrong[names.index("theta_dot**2/2")] = False
    wrong[names.index("Abs(theta_dot)")] = True
    x = support_least_squares(problem.G, problem.b, wrong, 0.0)
    said: list[str] = []
    x_new, report = output_error_refit(problem, x, [data], [raw], config, progress=said.append)
    kept = [s for s in report["swaps"] if s.get("kept")]
    assert [(s["term"], s["rival"]) for s in kept] == [("Abs(theta_dot)", "theta_dot**2/2")]
    assert kept[0]["cost"] < kept[0]["cost_current"] - 100
    # the progress lines: the test as it starts, and the change it kept with its costs
    # (the swap's refit converged: its cost is the entry's final one)
    assert any(line.startswith("output_error: damping swaps of Abs(theta_dot): ")
               for line in said), said
    assert (f"output_error: kept Abs(theta_dot) -> theta_dot**2/2 (cost "
            f"{kept[0]['cost_current']:.6g} -> {kept[0]['cost']:.6g})") in said, said
    assert torch.equal(x_new != 0, support)
    assert max(abs(e) for e in _errors(problem, x_new).values()) < 0.02
    x_true = support_least_squares(problem.G, problem.b, support, 0.0)
    _, report = output_error_refit(problem, x_true, [data], [raw], config)
    assert report["swaps"] and not any(s.get("kept") for s in report["swaps"])


def test_two_laws_on_one_rate_are_consolidated_into_the_viscous_one():
    """Coulomb |θ̇| and drag θ̇²|θ̇|/3 together stand in for viscous damping; replaced by
    θ̇²/2 alone the cost falls (one term fewer), and that is kept before any one-law swap,
    leaving the true support."""
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, swaps=True)
    wrong = support.clone()
    wrong[names.index("theta_dot**2/2")] = False
    pair = ["Abs(theta_dot)", "theta_dot**2*Abs(theta_dot)/3"]
    for term in pair:
        wrong[names.index(term)] = True
    x = support_least_squares(problem.G, problem.b, wrong, 0.0)
    x_new, report = output_error_refit(problem, x, [data], [raw], config)
    kept = [s for s in report["swaps"] if s.get("kept")]
    assert len(kept) == 1 and sorted(kept[0]["terms"]) == sorted(pair)
    assert kept[0]["rival"] == "theta_dot**2/2"
    assert kept[0]["cost"] < kept[0]["cost_current"] - config.output_error.swap_margin
    assert torch.equal(x_new != 0, support)
    assert max(abs(e) for e in _errors(problem, x_new).values()) < 0.02


def test_pair_swap_replaces_two_wrong_laws_at_once():
    """Both of the cart pendulum's viscous laws replaced by Coulomb friction: the pair swap
    tries every pair of the two rates' other laws together, and the two viscous laws win,
    by far more than the margin; then no pair lowers the cost further."""
    from lsindy_torch.identification import output_error as oe
    from lsindy_torch.library.base import ExpressionLibrary
    import sympy as sp
    system = make_system("cart_pendulum")
    raw = add_noise(simulate(system, n_trajectories=3, duration=4.0, rate=50.0, seed=0),
                    0.02, "q", seed=1)
    data = estimate_derivatives(raw, SavitzkyGolay())
    lag = ExpressionLibrary(system.coordinates, [a.as_coeff_Mul()[1] for a in
                                                 sp.Add.make_args(sp.expand(system.lagrangian))])
    ray = RayleighLibrary(system.coordinates, powers=(0, 1, 2))
    config = FitConfig(output_error={"enabled": True, "swaps": True}, uncertainty={"bootstrap": 0})
    problem = build_problem(data, lag, ray, {"theta_dot**2": 0.25}, config)
    names = [problem.names[k] for k in problem.free_idx]
    wrong = torch.tensor(["/" not in n or n.startswith("Abs") for n in names])
    x = support_least_squares(problem.G, problem.b, wrong, 0.0)
    setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
    z = setting.smoothed_states()
    fitted = {**setting.run(x, z, None), "z": z}
    got, tried = oe.pair_swaps(setting, fitted, config)
    kept = [e for e in tried if e.get("kept")]
    assert [sorted(e["rivals"]) for e in kept] == [["theta_dot**2/2", "x_dot**2/2"]]
    assert kept[0]["cost"] < kept[0]["cost_current"] - 100
    assert len(tried) == 2 * 4  # the 4 pairs from the wrong laws, then from the right ones
    chosen = {names[k] for k in torch.nonzero(got["x"] != 0).flatten().tolist()}
    assert {n for n in chosen if "/" in n} == {"theta_dot**2/2", "x_dot**2/2"}


def _restored(term, key, **cfg):
    """The σ = 0.02 pendulum refit by output error from its true support less ``term``;
    the true support must be back with its coefficients within 2 %. Returns (problem, raw,
    data, config, support, report, the report's kept ``key`` entries)."""
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, **cfg)
    less = support.clone()
    less[names.index(term)] = False
    x = support_least_squares(problem.G, problem.b, less, 0.0)
    x_new, report = output_error_refit(problem, x, [data], [raw], config)
    assert torch.equal(x_new != 0, support)
    assert max(abs(e) for e in _errors(problem, x_new).values()) < 0.02
    return problem, raw, data, config, support, report, [a for a in report[key] if a.get("kept")]


def test_damping_addition_restores_a_dropped_law():
    """Forward selection of damping: started from the true support without its damping
    (what the regression does at high noise), adding θ̇²/2 lowers the cost by far more than
    the margin and wins over the other laws of the rate; from the true support the rate
    has a law already, so nothing is tried."""
    problem, raw, data, config, support, report, kept = _restored(
        "theta_dot**2/2", "added", add=True)
    assert [a["term"] for a in kept] == ["theta_dot**2/2"]
    assert kept[0]["cost"] < kept[0]["cost_current"] - 100
    assert len(report["added"]) == 3  # the laws of θ̇ in turn, then no rate is bare
    x_true = support_least_squares(problem.G, problem.b, support, 0.0)
    _, report = output_error_refit(problem, x_true, [data], [raw], config)
    assert report["added"] == []


def test_the_misfit_gate_refits_with_finer_steps_where_the_integrator_makes_it():
    """RK4's own error as the misfit: the true double pendulum on exact data at 50 Hz,
    costed against a noise level of 1e-6, misfits by 27 per sample with one step per sample
    interval; with two the error is 16 times smaller (fourth order), so the refit's cost
    is at least 128 times smaller (0.10 per sample: 260 times)."""
    from lsindy_torch.identification import output_error as oe
    from lsindy_torch.library.base import ExpressionLibrary
    import sympy as sp
    system = make_system("double_pendulum")
    raw = simulate(system, n_trajectories=2, duration=4.0, rate=50.0, seed=1)
    data = estimate_derivatives(raw, SavitzkyGolay())
    lag = ExpressionLibrary(system.coordinates, [a.as_coeff_Mul()[1] for a in
                                                 sp.Add.make_args(sp.expand(system.lagrangian))])
    ray = RayleighLibrary(system.coordinates, powers=(1,))
    config = FitConfig(output_error={"enabled": True, "add_lagrangian": True}, uncertainty={"bootstrap": 0})
    problem = build_problem(data, lag, ray, {"theta2_dot**2": 0.5}, config)
    every = torch.ones(len(problem.free_idx), dtype=torch.bool)
    x = support_least_squares(problem.G, problem.b, every, 0.0)
    setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
    setting.sigma = torch.full_like(setting.sigma, 1e-6)
    z = setting.smoothed_states()
    fitted = {**setting.run(x, z, None), "z": z}
    per = fitted["cost"] / fitted["n_res"]
    assert per > 10
    assert oe.misfit(setting, fitted, config) < per / 128


def test_lagrangian_addition_restores_a_dropped_potential():
    """Forward selection of L terms: started from the true support without gravity (a
    wrong L the regression can settle on at high noise), adding cos θ lowers the cost by
    far more than the margin and wins over every other excluded term; then no further
    term buys the margin, and the true support is left. From the true support the cost
    per sample is about one, below the misfit that starts the search: nothing is tried."""
    problem, raw, data, config, support, report, kept = _restored(
        "cos(theta)", "added_lagrangian", add_lagrangian=True)
    assert [a["term"] for a in kept] == ["cos(theta)"]
    assert kept[0]["cost"] < kept[0]["cost_current"] - 100
    assert report["misfit"] > 5 * config.output_error.add_lagrangian_misfit
    x_true = support_least_squares(problem.G, problem.b, support, 0.0)
    _, report = output_error_refit(problem, x_true, [data], [raw], config)
    assert 0.9 < report["misfit"] < config.output_error.add_lagrangian_misfit
    assert report["added_lagrangian"] == []


@pytest.mark.parametrize("misfit_after, passes", [(0.99, 1), (1.2, 2)])
def test_lagrangian_search_retests_the_laws_after_each_term_and_stops_without_misfit(
        monkeypatch, misfit_after, passes):
    """After each L term kept the damping tests (``relaw``) run before the next pass, and
    the search stops where the fit then no longer misfits (cost per sample at most the
    gate). The trials are stand-ins: adding term 1 lowers the cost by 100, term 2 by 50
    (each beats the margin of 10)."""
    from types import SimpleNamespace
    from lsindy_torch.identification import output_error as oe
    config = SimpleNamespace(output_error=SimpleNamespace(
        add_margin=10.0, add_lagrangian_misfit=1.0, screen=0.5))
    n_res = 1000

    def fit(x, cost):
        return {"x": x, "cost": cost, "n_res": n_res, "horizon": 1.0, "z": []}

    def run(x, z, horizons, iters=None):  # a kept trial converged: the cost it reached
        return fit(x, run.cost[tuple(x.tolist())])
    setting = SimpleNamespace(
        config=config, run=run, say=lambda line: None,
        problem=SimpleNamespace(lagrangian=[0, 0, 0], free_idx=[0, 1, 2], excited=[True] * 3,
                                names=["a", "b", "c"]))
    calls = {"trials": 0, "relaw": 0}

    def trial_fits(setting, fitted, trials):
        calls["trials"] += bool(trials)
        out = []
        for _, add in trials:
            x = fitted["x"].clone()
            x[add] = 1.0
            run.cost[tuple(x.tolist())] = fitted["cost"] - (100.0 if add == 1 else 50.0)
            out.append((fit(x, run.cost[tuple(x.tolist())]), []))
        return out
    run.cost = {}
    monkeypatch.setattr(oe, "trial_fits", trial_fits)
    monkeypatch.setattr(oe, "scores", lambda setting, fitted, sets, drops=None: (
        [100.0] * len(sets), [None] * len(sets)))

    def relaw(fitted):
        calls["relaw"] += 1
        return {**fitted, "cost": misfit_after * n_res}
    start = fit(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), 1500.0)
    fitted, tried = oe.lagrangian_additions(setting, start, config, relaw)
    assert calls == {"trials": passes, "relaw": passes}
    assert [e["term"] for e in tried if e.get("kept")] == ["b", "c"][:passes]
    assert fitted["cost"] == misfit_after * n_res


def test_windows_that_cannot_be_lengthened_start_the_lagrangian_search(monkeypatch):
    """The gate of the Lagrangian additions: a fit held to windows shorter than whole
    trajectories misfits where its cost per sample on the next longer windows (refit with
    twice the substeps) is above the gate, whatever it is on its own windows; then the
    search runs. The true model on 0.5 s windows tracks the next, 1 s ones to the noise,
    so there it does not, nor on whole trajectories. The search itself is recorded, not
    run, and the longer misfit is set by hand for the gate's other branch."""
    from lsindy_torch.identification import output_error as oe
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, add_lagrangian=True)
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
    searched = []
    monkeypatch.setattr(oe, "lagrangian_additions",
                        lambda s, fitted, c, relaw=None: (searched.append(fitted["horizon"])
                                                          or fitted, []))
    fits = {}
    for horizons in ([0.5], None):
        z = setting.smoothed_states()
        fits[bool(horizons)] = fitted = {**setting.run(x, z, horizons), "z": z}
        _, report = oe.where_it_misfits(setting, fitted, config)
        assert report["misfit"] < config.output_error.add_lagrangian_misfit
        assert "short_horizon" not in report
        assert ("longer_misfit" in report) == (horizons is not None)
    assert 0.8 < oe.longer_misfit(setting, fits[True], config) < 1.1
    assert searched == []
    monkeypatch.setattr(oe, "longer_misfit", lambda *a: 5.0)
    _, report = oe.where_it_misfits(setting, fits[True], config)
    assert report["short_horizon"] == 0.5 and searched == [0.5]


def test_no_damping_added_where_there_is_none():
    """An undamped pendulum: on the bare rate every law is tried, and none lowers the
    cost by the margin (each buys about one noise unit), so none is kept."""
    problem, raw, data, config, names, support = _pendulum(
        sigma=0.02, add=True, damping=0.0)
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    x_new, report = output_error_refit(problem, x, [data], [raw], config)
    assert len(report["added"]) == 3 and not any(a.get("kept") for a in report["added"])
    assert torch.equal(x_new != 0, support)


def test_prune_drops_a_term_the_trajectories_do_not_need():
    """Backward elimination by likelihood: a spurious position-dependent mass added to the
    true support costs almost nothing to remove (the truth has none), the true terms cost
    thousands of noise units, so only the spurious one goes."""
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, prune=True)
    extra = support.clone()
    spurious = "theta_dot**2*cos(theta)"
    extra[names.index(spurious)] = True
    x = support_least_squares(problem.G, problem.b, extra, 0.0)
    x_new, report = output_error_refit(problem, x, [data], [raw], config)
    out = [p["term"] for p in report["pruned"] if p.get("kept_out")]
    assert out == [spurious]
    assert torch.equal(x_new != 0, support)
    assert max(abs(e) for e in _errors(problem, x_new).values()) < 0.02


def test_prune_takes_out_terms_that_stand_in_for_each_other_together():
    """The group removal: two spurious asymmetric forces (sin θ and sin θ cos θ; the
    truth is symmetric) are each weak alone, so both go out in one step (the cost rises
    by less than the margin per term) and the true support is left."""
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, prune=True)
    extra = support.clone()
    spurious = ["sin(theta)", "sin(theta)*cos(theta)"]
    for term in spurious:
        extra[names.index(term)] = True
    x = support_least_squares(problem.G, problem.b, extra, 0.0)
    x_new, report = output_error_refit(problem, x, [data], [raw], config)
    first = report["pruned"][0]
    assert sorted(first["terms"]) == sorted(spurious) and first.get("kept_out")
    assert all(t * t < config.output_error.prune_margin for t in first["t"])
    assert first["cost"] < first["cost_current"] + 2 * config.output_error.prune_margin
    assert torch.equal(x_new != 0, support)
    assert max(abs(e) for e in _errors(problem, x_new).values()) < 0.02


def test_scores_are_the_cost_decrease_of_a_converged_refit_with_the_term():
    """The score (Rao) statistic of adding one term, from one linearisation at the current
    fit, against its oracle: the decrease of the cost after the output-error fit with the
    term added, converged. From the pendulum's true support less its damping: the viscous
    law (a decrease near 1000), a kinetic term that partly stands in for it (about 100), a
    term the data do not need (a few noise units), and sin²θ, a null direction given
    cos θ (sin² + cos² = 1 with the constant gone): zero."""
    from lsindy_torch.identification import output_error as oe
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, add=True)
    less = support.clone()
    less[names.index("theta_dot**2/2")] = False
    x = support_least_squares(problem.G, problem.b, less, 0.0)
    setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
    z = setting.smoothed_states()
    fitted = {**setting.run(x, z, None), "z": z}
    terms = ["theta_dot**2/2", "theta_dot**2*sin(theta)", "sin(theta)", "sin(theta)**2"]
    got = oe.scores(setting, fitted, [[names.index(t)] for t in terms])
    for term, score in zip(terms, got):
        trial = fitted["x"].clone()
        trial[names.index(term)] = 1e-12
        refit = setting.run(trial, [v.clone() for v in fitted["z"]], [fitted["horizon"]])
        decrease = fitted["cost"] - refit["cost"]
        assert score >= -1e-6 and abs(score - decrease) <= 0.03 * decrease + 0.5, term
    assert got[0] > 500 and 50 < got[1] < 200 and got[2] < 10 and abs(got[3]) < 1e-2


def test_the_screen_skips_the_trials_that_cannot_pass_and_changes_no_decision():
    """``output_error.screen`` (0.5 by default): from Coulomb friction where the data are viscous, the
    swap to the viscous law has a score far above the margin and is kept, as without the
    screen (``screen=0``: every trial run), with the same coefficients; from the true support every rival law scores
    below half the margin, so no trial is run and the fit is the unscreened one."""
    import dataclasses
    from lsindy_torch.identification import output_error as oe
    from lsindy_torch.identification.config import OutputErrorConfig
    problem, raw, data, screened, names, support = _pendulum(sigma=0.02, swaps=True)
    assert screened.output_error.screen == 0.5  # the default
    config = dataclasses.replace(screened, output_error=OutputErrorConfig(
        **{**dataclasses.asdict(screened.output_error), "screen": 0.0}))
    wrong = support.clone()
    wrong[names.index("theta_dot**2/2")] = False
    wrong[names.index("Abs(theta_dot)")] = True
    for start in (wrong, support):
        x = support_least_squares(problem.G, problem.b, start, 0.0)
        x_all, all_trials = output_error_refit(problem, x, [data], [raw], config)
        x_scr, some = output_error_refit(problem, x, [data], [raw], screened)
        assert torch.equal(x_all, x_scr)
        run = [e for e in some["swaps"] if not e.get("skipped")]
        assert [e for e in all_trials["swaps"] if e.get("kept")] == \
            [e for e in run if e.get("kept")]
        # screen=0 runs every trial and records the same scores and predictions the
        # screen judged by
        for key in ("score", "predicted_change"):
            assert [e[key] for e in all_trials["swaps"]] == [e[key] for e in some["swaps"]]
        skipped = [e for e in some["swaps"] if e.get("skipped")]
        assert all(e["score"] < 0.5 * config.output_error.swap_margin
                   or e["predicted_change"] > oe.SWAP_SCREEN * e["cost_current"]
                   for e in skipped)
        assert len(skipped) + len(run) == len(all_trials["swaps"])
    assert not run and skipped  # from the true support: nothing to run


def test_a_swaps_predicted_change_is_its_converged_refits_and_a_hopeless_one_is_screened():
    """The cost change :func:`scores` predicts for a swap (a law dropped, a rival added),
    from one linearisation at the current fit, against its oracle: the output-error fit of
    the swapped support, converged. From Coulomb friction where the data are viscous, the
    swaps to the viscous and the drag law lower the cost by about 267 and 144 noise
    units, as predicted to a few per cent; from the true support, the swap of the viscous
    law to Coulomb friction raises it by 1000 times the current cost, which the prediction
    says too (more than :data:`SWAP_SCREEN` times it): the screen does not run it."""
    from lsindy_torch.identification import output_error as oe
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, swaps=True)
    wrong = support.clone()
    wrong[names.index("theta_dot**2/2")] = False
    wrong[names.index("Abs(theta_dot)")] = True
    cases = [(wrong, "Abs(theta_dot)", ["theta_dot**2/2", "theta_dot**2*Abs(theta_dot)/3"]),
             (support, "theta_dot**2/2", ["Abs(theta_dot)"])]
    for start, law, rivals in cases:
        x = support_least_squares(problem.G, problem.b, start, 0.0)
        setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
        z = setting.smoothed_states()
        fitted = {**setting.run(x, z, None), "z": z}
        j = names.index(law)
        _, predicted = oe.scores(setting, fitted, [[names.index(r)] for r in rivals],
                                 [[j]] * len(rivals))
        for rival, pred in zip(rivals, predicted):
            trial = fitted["x"].clone()
            trial[j] = 0.0
            trial[names.index(rival)] = 1e-12
            refit = setting.run(trial, [v.clone() for v in fitted["z"]], [fitted["horizon"]])
            change = refit["cost"] - fitted["cost"]
            if start is wrong:
                assert change < -100 and abs(pred - change) <= 0.05 * abs(change), rival
            else:
                assert change > 1000 * fitted["cost"], rival
                assert pred > oe.SWAP_SCREEN * fitted["cost"], rival


def test_a_trial_starts_the_new_term_at_the_regressions_coordinate_step(monkeypatch):
    """A rival or added term starts where the regression's quadratic ½xᵀGx − bᵀx is
    least along its own coordinate, the other terms held at the current output-error fit
    (and the dropped one at zero): ∂/∂x_a = (Gx − b)_a = 0 there."""
    from lsindy_torch.identification import output_error as oe
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, swaps=True)
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
    z = setting.smoothed_states()
    fitted = {**setting.run(x, z, None), "z": z}
    drop, add = names.index("theta_dot**2/2"), names.index("Abs(theta_dot)")
    seen = []
    monkeypatch.setattr(setting, "run", lambda trial, *a, **k: seen.append(trial) or {})
    oe.trial_fit(setting, fitted, drop, add)
    start = seen[0]
    assert start[drop] == 0 and start[add] != 0
    others = [k for k in range(len(names)) if k not in (drop, add)]
    torch.testing.assert_close(start[others], fitted["x"][others], rtol=0, atol=0)
    grad = problem.G @ start - problem.b
    assert abs(float(grad[add])) < 1e-9 * float(problem.b.abs().max())


def _trial_set(names):
    """Trials of every kind on the σ = 0.02 pendulum's fit from its true support: law swaps
    (same terms), Lagrangian additions (each its own term: the union differs from every
    trial's model), a pair drop with an addition, one repeated."""
    swaps = [(names.index("theta_dot**2/2"), names.index(r))
             for r in ("Abs(theta_dot)", "theta_dot**2*Abs(theta_dot)/3")]
    adds = [(None, k) for k, n in enumerate(names)
            if n in ("sin(theta)", "theta_dot**2*cos(theta)", "theta*theta_dot")]
    pair = [([names.index("theta_dot**2/2"), names.index("cos(theta)")],
             names.index("Abs(theta_dot)"))]
    return swaps + adds + pair + swaps[:1]


@pytest.mark.parametrize("joint_fails", [False, True])
def test_trials_run_together_equal_each_run_alone(monkeypatch, joint_fails):
    """``trial_fits`` runs its trials' simulations in joint batches (the union of their
    terms, each member zero on the others' terms): each result equals ``trial_fit`` of
    the trial alone, coefficients and cost to 1e-12 relative, the same iterations and
    states; a joint simulation that raises is answered trial by trial, with the same
    results."""
    from lsindy_torch.identification import output_error as oe
    problem, raw, data, config, names, support = _pendulum(sigma=0.02, swaps=True)
    x = support_least_squares(problem.G, problem.b, support, 0.0)
    setting = oe.OutputErrorSetting(problem, [data], [raw], config, x.dtype)
    z = setting.smoothed_states()
    fitted = {**setting.run(x, z, None), "z": z}
    trials = _trial_set(names)
    alone = [oe.trial_fit(setting, fitted, d, a) for d, a in trials]
    setting.trials.clear()
    joint = []
    bind = TermDynamics.bind

    def spy(self, coef, members, out=None):
        if any(f.function == "_answer_jointly" for f in inspect.stack(0)):
            joint.append(members)
            if joint_fails:
                raise RuntimeError("joint simulation refused")
        return bind(self, coef, members, out)
    monkeypatch.setattr(TermDynamics, "bind", spy)
    together = oe.trial_fits(setting, fitted, trials)
    assert joint  # some simulations were joint (or tried to be)
    assert len(together) == len(trials) == len(alone)
    for (got, zg), (ref, zr) in zip(together, alone):
        assert (got["x"] is None) == (ref["x"] is None)
        if ref["x"] is None:
            continue
        torch.testing.assert_close(got["x"], ref["x"], rtol=1e-12, atol=0)
        assert got["cost"] == pytest.approx(ref["cost"], rel=1e-12)
        assert got["iterations"] == ref["iterations"]
        for a, b in zip(zg, zr):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("bad, field", [
    ({"enabled": "yes"}, "enabled"), ({"horizon": 0.0}, "horizon"), ({"iters": 0}, "iters"),
    ({"substeps": 1.5}, "substeps"), ({"swaps": True}, "swaps"),
    ({"enabled": True, "swap_margin": -1.0}, "swap_margin"), ({"prune": True}, "prune"),
    ({"add": True}, "add"), ({"add_lagrangian": True}, "add_lagrangian"),
    ({"enabled": True, "add_lagrangian": 1}, "add_lagrangian"),
    ({"enabled": True, "add_margin": -1.0}, "add_margin"),
    ({"enabled": True, "add_lagrangian_misfit": "high"}, "add_lagrangian_misfit"),
    ({"enabled": True, "prune_margin": -2.0}, "prune_margin"),
    ({"horizon": 1.0, "horizon_max": 0.5}, "horizon_max"), ({"screen": -1.0}, "screen"),
    ({"screen": None}, "screen")])  # 0 runs every trial; null is no longer a second way
def test_bad_settings_are_rejected(bad, field):
    with pytest.raises(ConfigError) as err:
        FitConfig(output_error=bad)
    assert err.value.field == f"output_error.{field}"


def test_pipeline_reports_it_and_active_data_feed_the_torque():
    cfg = run_config("single_pendulum", mode="active", rollout_after_train=False,
                     noise={"sigma": 0.02, "on": "q"}, output_error={"enabled": True})
    run = identify(cfg)
    oe = run.to_json()["output_error"]
    assert oe["applied"] and "output_error" in run.timings
    # the refined model's own uncertainties are the reported ones
    assert run.fit.coefficient_std == oe["std"]
    # σ = 2e-2 on q only: the regression's scale is tens of per cent low (noise in the
    # regressors), the refined one within its uncertainty of the truth
    coef = {**run.fit.model.lagrangian_terms(), **run.fit.model.dissipation_terms()}
    for k, v in {"theta_dot**2": 0.5, "cos(theta)": 9.81, "theta_dot**2/2": 0.18}.items():
        assert abs(coef[k] - v) < max(4 * oe["std"][k], 1e-3 * v)
        assert abs(coef[k] / v - 1) < 0.02
    off = identify(run_config("single_pendulum", rollout_after_train=False,
                              uncertainty={"bootstrap": 0}))
    assert off.fit.output_error == {} and "output_error" not in off.timings
