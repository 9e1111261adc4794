"""Reliability (issue 7): config validation naming the field, Hydra's refusal of unknown
group options, damaged checkpoints, optimizer divergence, provenance and reproducibility.

Already covered elsewhere, and not repeated here: NaN in the closure / at the initial
point / an exception in a step (test_optim), the ill-conditioning warning with its condition
number (test_fit_exact), singular / indefinite mass matrices and blow-ups in rollouts
(test_rollout), a missing checkpoint and a garbage file (test_cli::test_bad_checkpoints).
"""
from __future__ import annotations

import copy
import json
import math
import re
import shutil
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from torch import nn

from lsindy_torch.runs import provenance as prov
from lsindy_torch.dynamics.checkpoint import FORMAT_VERSION, CheckpointError, load_checkpoint, \
    save_checkpoint
from lsindy_torch.cli.train import CONF_DIR
from lsindy_torch.runs.config_checks import ConfigError, check_config
from lsindy_torch.optim import FISTA, PGD, lipschitz_constant, minimize

from helpers import SYSTEM_NAMES, run_config


def compose_run(overrides, return_hydra=False):
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        return compose(config_name="train", overrides=overrides, return_hydra_config=return_hydra)


def _set(cfg: dict, dotted: str, value) -> dict:
    """``cfg`` with the dotted field set (or deleted, for value ``...``)."""
    *path, last = dotted.split(".")
    node = cfg
    for key in path:
        node = node.setdefault(key, {})
    if value is ...:
        node.pop(last, None)
    else:
        node[last] = value
    return cfg


# --------------------------------------------------------------------------- valid configs
def refusal(cfg: dict) -> str | None:
    """check_config's message for ``cfg``, None when it accepts it (so that an assertion
    on it shows the refused field)."""
    try:
        check_config(cfg)
    except ConfigError as exc:
        return str(exc)
    return None


# A term of another system's library: the near miss that shows a config's library was
# built for its own system and its terms checked against it
FOREIGN_TERM = {"single_pendulum": "x_dot**2", "cart_pendulum": "phi_dot**2",
                "double_pendulum": "theta_dot**2", "spherical_pendulum": "theta1_dot**2"}


@pytest.mark.parametrize("mode", ["passive", "active"])
@pytest.mark.parametrize("system", SYSTEM_NAMES)
def test_the_test_suites_configs_pass(system, mode):
    """The configs the suite runs (test_fit_exact's, and the noisy known-term one) are
    accepted, while the same configs naming a term foreign to the system are refused,
    naming it: acceptance is a checked answer, not a check that looks at nothing."""
    for formulation in ("weak", "strong"):
        cfg = run_config(system, mode=mode, optimizer={"name": "apgd"}, regression={"formulation": formulation})
        assert refusal(cfg) is None
        foreign = FOREIGN_TERM[system]
        head, _, listed = refusal({**cfg, "known": {foreign: 1.0}}).partition(
            "; Lagrangian terms: ")
        assert head == f"known.{foreign} is not a term of the library"
        assert run_config_anchor(system) in listed.split(", ")  # this system's library
    noisy = run_config(system, noise={"sigma": 2e-2, "on": "q"}, anchor=None,
                       known={run_config_anchor(system): 1.0})
    assert refusal(noisy) is None
    # without its known term the passive noisy config has nothing fixing the scale of L
    assert refusal({**noisy, "known": {}}).startswith("anchor is null and no known terms")


def run_config_anchor(system: str) -> str:
    return {"single_pendulum": "theta_dot**2", "cart_pendulum": "x_dot**2",
            "double_pendulum": "theta1_dot**2", "spherical_pendulum": "theta_dot**2"}[system]


def test_every_hydra_option_and_preset_grid_point_passes():
    """Whatever conf/ composes (every group option, every point of every experiment grid)
    is accepted, so wiring check_config into identify rejects no working run."""
    groups = ("system", "optimizer", "derivative", "noise", "data", "library", "logger",
              "rollout")
    runs = [[f"{g}={p.stem}", "noise.sigma=1e-2"] for g in groups
            for p in sorted((Path(CONF_DIR) / g).glob("*.yaml"))]
    n_options = len(runs)
    for preset in sorted((Path(CONF_DIR) / "experiment").glob("*.yaml")):
        params = compose_run([f"+experiment={preset.stem}"], return_hydra=True).hydra.sweeper.params
        grid = {k: str(v).split(",") for k, v in params.items()}
        # every value of every swept key at least once (test_configs composes the full grid)
        for i in range(max(map(len, grid.values()))):
            runs.append([f"+experiment={preset.stem}",
                         *(f"{k}={v[i % len(v)]}" for k, v in grid.items())])
    refused, sections = {}, {}
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        for overrides in runs:
            cfg = OmegaConf.to_container(compose("train", overrides=overrides), resolve=True)
            if (msg := refusal(cfg)) is not None:
                refused[" ".join(overrides)] = msg
            group = overrides[0].split("=")[0]
            if group in groups:
                sections.setdefault(group, set()).add(json.dumps(cfg[group], sort_keys=True))
    assert refused == {}
    # every option of a group composed its own section (none fell back to the default), so
    # what was accepted is the whole of conf/, and every preset added grid points
    assert {g: len(v) for g, v in sections.items()} == {
        g: len(list((Path(CONF_DIR) / g).glob("*.yaml"))) for g in groups}
    assert len(runs) > n_options


# --------------------------------------------------------------------------- invalid configs
BAD = [  # (dotted field, value, message regex)
    ("noise.sigma", -0.1, r"^noise\.sigma must be a finite number >= 0, got -0\.1$"),
    ("noise.sigma", float("nan"), r"^noise\.sigma must be a finite number"),
    ("noise.sigma", "1e-2", r"^noise\.sigma must be a finite number"),
    ("noise.on", "qd", r"^noise\.on must be 'q_qd' or 'q', got 'qd'"),
    ("system.name", "foo", r"^system\.name 'foo' unknown; known: \['cart_pendulum', "),
    ("system.params", {"mass": 2.0}, r"^system\.params rejected by single_pendulum: .*'mass'"),
    ("system.params", {"damping": -1.0}, r"^system\.params .*damping coefficients must be >= 0"),
    ("system.initial_conditions", {"q": [[1, 0]]},
     r"^system\.initial_conditions .*lo <= hi"),
    ("mode", "semi", r"^mode must be 'passive' or 'active', got 'semi'"),
    ("seed", -1, r"^seed must be an integer >= 0, got -1"),
    ("seed", 1.5, r"^seed must be an integer >= 0"),
    ("threads", 0, r"^threads must be an integer >= 1, got 0"),
    ("threads", 1.5, r"^threads must be an integer >= 1"),
    ("dtype", "float16", r"^dtype must be 'float32' or 'float64', got 'float16'"),
    ("device", "meta", r"^device must be cpu, cuda\[:N\] or mps, got 'meta'"),
    ("device", "not a device", r"^device 'not a device' is not a torch device"),
    ("data.rate", 0, r"^data\.rate must be a finite number > 0, got 0"),
    ("data.rate", -50.0, r"^data\.rate must be a finite number > 0"),
    ("data.duration", 0.0, r"^data\.duration must be a finite number > 0"),
    ("data.duration", 0.001, r"^data\.duration \* data\.rate .* gives no sample"),
    ("data.n_trajectories", 0, r"^data\.n_trajectories must be an integer >= 1, got 0"),
    ("data.n_trajectories", 2.5, r"^data\.n_trajectories must be an integer >= 1, got 2\.5"),
    ("data.kind", "csv", r"^data\.kind must be 'simulated' or 'measured', got 'csv'"),
    ("library.poly_order", 0, r"^library\.poly_order must be an integer >= 1, got 0$"),
    ("library.poly_order", 2.5, r"^library\.poly_order must be an integer >= 1"),
    ("system.library.poly_order", 0, r"^system\.library\.poly_order must be an integer >= 1"),
    ("library.poly_order", 1, r"^library\.poly_order = 1 gives no term quadratic in the "
                              r"velocities, which anchor=auto needs"),
    ("library.trig_order", -1, r"^library\.trig_order must be an integer >= 0, got -1"),
    ("library.total_order", 0, r"^library\.total_order must be null or an integer >= 1"),
    ("library.include_constant", "yes", r"^library\.include_constant must be true or false"),
    ("library.rayleigh.powers", [1, -1], r"^library\.rayleigh\.powers must be a list of "
                                         r"integers >= 0"),
    ("library.rayleigh.rates", "sideways", r"^library\.rayleigh rejected: rayleigh\.rates must"),
    ("derivative.name", "finite_difference", r"^derivative\.name must be one of "
                                             r"\['kalman', 'savgol', 'spline', 'tv'\], got 'finite_difference'"),
    ("derivative.window", 4, r"^derivative\.window must be odd and > order\+1, got 4"),
    ("derivative.window", 301, r"^derivative\.window = 301 samples is longer than a "
                               r"trajectory \(250 samples\)$"),
    ("derivative.lam", 1.0, r"^derivative\.lam is not an option of 'savgol'; accepted: "),
    ("derivative.order", -1, r"^derivative\.order must be an integer >= 0"),
    ("optimizer.name", "adam", r"^optimizer\.name must be one of 'apgd', 'fista', 'pgd', "
                               r"'pgd_ls', got 'adam'$"),
    ("optimizer.learning_rate", 0.1, r"^optimizer\.learning_rate is not an option; known: name, "),
    ("optimizer.seed", 3, r"^optimizer\.seed is not an option \(set at the top level of the "
                          r"config, not under optimizer\)"),
    ("optimizer.penalty", "ridge", r"^optimizer\.penalty must be one of 'path', 'fixed', "
                                   r"got 'ridge'$"),
    ("optimizer.penalty", "scaled_lasso", r"^optimizer\.penalty = 'scaled_lasso' was removed "
                                          r"\(docs/robustness\.md, 'Options removed'\): use "),
    ("optimizer.path_patience", 2, r"^optimizer\.path_patience was removed \(docs/robustness"),
    ("optimizer.scaled_lasso_iters", 8, r"^optimizer\.scaled_lasso_iters was removed"),
    ("optimizer.max_iter", 0, r"^optimizer\.max_iter must be an integer >= 1, got 0$"),
    ("selection.support_threshold", -1.0, r"^selection\.support_threshold must be a number "
                                          r">= 0, got -1\.0$"),
    ("regression.formulation", "mixed", r"^regression\.formulation must be one of 'weak', "
                                        r"'strong', got 'mixed'$"),
    ("regression.weak_window", 0.0, r"^regression\.weak_window must be a number > 0, got 0\.0$"),
    ("regression.weak_window", 6.0, r"^regression\.weak_window = 6\.0 s is longer than a "
                                   r"trajectory \(4\.98 s\)"),
    ("regression.weak_power", 1, r"^regression\.weak_power must be an integer >= 2, got 1$"),
    ("output_error.swaps", True, r"^output_error\.swaps needs output_error\.enabled=true$"),
    ("cv_rollout.folds", 1, r"^cv_rollout\.folds must be an integer >= 2, got 1$"),
    ("ensemble.threshold", 0.0, r"^ensemble\.threshold must be a number > 0 and <= 1, got 0\.0$"),
    ("uncertainty.bootstrap", -2, r"^uncertainty\.bootstrap must be an integer >= 0, got -2$"),
    ("selection", [1], r"^selection must be a mapping of its keys, got \[1\]$"),
    ("seed", -1, r"^seed must be an integer >= 0, got -1$"),
    ("dtype", "float16", r"^dtype must be 'float32' or 'float64', got 'float16'$"),
    ("anchor", "first", r"^anchor must be auto, mass, masses, null, .*got 'first'"),
    ("anchor", {"theta_dot**4": 1.0}, r"^anchor\.theta_dot\*\*4 is not a term of the library; "
                                      r"Lagrangian terms: theta_dot, theta_dot\*\*2"),
    ("anchor", {"theta_dot**2": 0.0}, r"^anchor\.theta_dot\*\*2 must be nonzero"),
    ("anchor", {"theta_dot**2": "half"}, r"^anchor\.theta_dot\*\*2 must be a finite number"),
    ("anchor", None, r"^anchor is null and no known terms are given: passive data fix L only "
                     r"up to a scale"),
    ("known", {"sin(theta)**3": 1.0}, r"^known\.sin\(theta\)\*\*3 is not a term of the library"),
    ("known", [1.0], r"^known must be a mapping term → value"),
]


@pytest.mark.parametrize("field,value,match", BAD, ids=[f"{f}={v!r}" for f, v, _ in BAD])
def test_bad_value_is_named(field, value, match):
    cfg = _set(run_config("single_pendulum", noise={"sigma": 1e-2}), field, value)
    with pytest.raises(ConfigError, match=match) as err:
        check_config(cfg)
    # the class itself (what the CLI turns into its one-line error), not a relative of it
    assert type(err.value) is ConfigError
    # the message is "<field> <what is wrong>", and the field is the one set, or the section
    # holding it, or the entry inside it that is wrong (anchor.<term>)
    named, _, rest = str(err.value).partition(" ")
    assert named == err.value.field and rest
    assert err.value.field.startswith(field) or field.startswith(err.value.field + "."), (
        err.value.field, field)


def test_the_system_suggestion_applies_when_the_library_leaves_it_open():
    """``system.library.*`` is a suggestion that ``library.*`` overrides; the checks and the
    pipeline's libraries follow the same precedence. Order 3 is neither the default (2)
    nor the other setting, so the library built tells which one applied."""
    from lsindy_torch.library import PolynomialTrigLibrary
    from lsindy_torch.runs.setup import build_libraries, build_system

    def names(order: int) -> list[str]:
        return PolynomialTrigLibrary(("theta",), (True,), order, 2).names

    cfg = run_config("single_pendulum")
    system = build_system(cfg)
    cfg["library"]["poly_order"] = None
    cfg["system"]["library"]["poly_order"] = 3
    assert refusal(cfg) is None
    assert build_libraries(cfg, system)[0].names == names(3)  # the suggestion
    cfg["system"]["library"]["poly_order"] = 0  # and it is the suggestion that is checked
    assert refusal(cfg).startswith("system.library.poly_order must be an integer >= 1, got 0")
    cfg["library"]["poly_order"] = 2  # library.* wins, so the bad suggestion is unused
    assert refusal(cfg) is None
    cfg["system"]["library"]["poly_order"] = 3
    assert build_libraries(cfg, system)[0].names == names(2) != names(3)


def test_equivalent_anchor_expression_and_rayleigh_known_terms_are_accepted():
    """An anchor spelt as an expression equal to a library term, and a known Rayleigh term,
    are accepted and act on those terms in the fit; an expression equal to no term is
    refused, naming it."""
    from lsindy_torch.runs.pipeline import identify

    strong = {"formulation": "strong"}
    small = {"n_trajectories": 3, "duration": 2.0}
    cfg = run_config("single_pendulum", anchor={"0.5*theta_dot**2*2": 0.5},
                     known={"theta_dot**2/2": 0.18}, data=small, regression=strong)
    assert refusal(cfg) is None
    model = identify(cfg).fit.model
    assert model.lagrangian_terms()["theta_dot**2"] == 0.5  # the anchor, on theta_dot**2
    assert model.dissipation_terms() == {"theta_dot**2/2": 0.18}  # known: held, not fitted
    assert model.lagrangian_terms()["cos(theta)"] == pytest.approx(9.81, rel=1e-9)
    assert refusal({**cfg, "anchor": {"0.5*theta_dot**3": 0.5}}).startswith(
        "anchor.0.5*theta_dot**3 is not a term of the library")
    assert refusal({**cfg, "known": {"theta_dot**2/3": 0.18}}).startswith(
        "known.theta_dot**2/3 is not a term of the library")


def test_derivative_window_is_checked_only_when_derivatives_are_estimated():
    long = {"name": "savgol", "window": 301, "order": 3}
    check_config(run_config("single_pendulum", derivative=long))  # σ = 0: exact derivatives
    short = {"n_trajectories": 2, "duration": 0.5, "rate": 50.0}
    check_config(run_config("single_pendulum", data=short, optimizer={"name": "apgd"}, regression={"formulation": "strong"}))
    with pytest.raises(ConfigError, match=r"^derivative\.window = null \(chosen by GCV\) needs "
                                          r"trajectories of at least 28 samples for order 3; "
                                          r"they have 25"):
        check_config(run_config("single_pendulum", data=short, noise={"sigma": 1e-2},
                                optimizer={"name": "apgd"}, regression={"formulation": "strong"}))
    cfg = run_config("single_pendulum", data={"duration": 0.06}, noise={"sigma": 1e-2},
                     optimizer={"name": "apgd"}, regression={"formulation": "strong"})
    cfg["derivative"] = {"name": "spline", "lam": None}
    with pytest.raises(ConfigError, match=r"^derivative\.name 'spline' needs at least 5"):
        check_config(cfg)


def test_active_mode_checks_the_forcing():
    base = dict(run_config("single_pendulum")["data"]["forcing"])
    cases = [({"kind": "chirp"}, r"^data\.forcing\.kind must be 'multisine', got 'chirp'"),
             ({"f_min": 3.0}, r"^data\.forcing rejected: Multisine needs 0 <= f_min <= f_max"),
             ({"phase": 1.0}, r"^data\.forcing has unknown option\(s\) \['phase'\]"),
             ({"amplitude": [1.0, 2.0]}, r"^data\.forcing\.amplitude has 2 entries, the system "
                                         r"has 1 coordinates")]
    for change, match in cases:
        cfg = run_config("single_pendulum", mode="active")
        cfg["data"]["forcing"] = {**base, **change}
        with pytest.raises(ConfigError, match=match):
            check_config(cfg)
        check_config({**cfg, "mode": "passive"})  # the forcing is unused without an input


def test_cuda_device_without_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"^device 'cuda' requested but CUDA is not available"):
        check_config(run_config("single_pendulum", device="cuda"))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    check_config(run_config("single_pendulum", device="cuda:0"))
    with pytest.raises(ConfigError, match=r"^device 'cuda:1' requested but only 1 CUDA device"):
        check_config(run_config("single_pendulum", device="cuda:1"))


def test_measured_data_skip_the_simulated_protocol():
    cfg = run_config("single_pendulum", noise={"sigma": 1e-2},
                     derivative={"name": "savgol", "window": 301, "order": 3})
    cfg["data"] = {"kind": "measured", "path": "/nonexistent.csv", "time": "t",
                   "coordinates": ["theta"]}
    check_config(cfg)  # the loader checks the file; no length known here
    del cfg["system"]
    check_config(cfg)
    cfg["noise"]["sigma"] = -1.0  # but the other sections are still checked
    with pytest.raises(ConfigError, match=r"^noise\.sigma"):
        check_config(cfg)


def test_validation_is_fast():
    """The point is to fail before the simulation: checking the largest default config
    (double pendulum, 89 + 16 terms) takes well under a second."""
    import time

    cfg = run_config("double_pendulum", anchor={"theta1_dot**2": 1.0})
    t0 = time.perf_counter()
    check_config(cfg)
    assert time.perf_counter() - t0 < 1.0


def test_unknown_group_option_is_refused_by_hydra():
    from hydra.errors import MissingConfigException

    for group, option in (("system", "foo"), ("optimizer", "adam")):
        with pytest.raises(MissingConfigException) as err:
            compose_run([f"{group}={option}"])
        msg = str(err.value)
        assert f"Could not find '{group}/{option}'" in msg, msg
        # the available options are listed, every one of them
        for p in (Path(CONF_DIR) / group).glob("*.yaml"):
            assert f"\t{p.stem}\n" in msg, (p.stem, msg)


def test_identify_rejects_a_bad_config_before_simulating(monkeypatch):
    """Once wired (check_config at the top of identify): the same message, and no
    simulation started."""
    import lsindy_torch.runs.pipeline as pipeline

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulate() ran before the config was checked")

    monkeypatch.setattr(pipeline, "simulate", no_simulation)
    cfg = run_config("single_pendulum", noise={"sigma": -0.1})
    with pytest.raises(ConfigError) as expected:
        check_config(cfg)
    with pytest.raises(ConfigError) as got:
        pipeline.identify(cfg)
    assert type(got.value) is ConfigError and str(got.value) == str(expected.value)


# --------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A real model.pt from a small fit (single pendulum, exact data)."""
    from lsindy_torch.identification.config import FitConfig
    from lsindy_torch.identification.fit import fit
    from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
    from lsindy_torch.data.simulate import simulate
    from lsindy_torch.systems import make_system

    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=2, duration=2.0, seed=0)
    lib = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    result = fit(data, lib, RayleighLibrary(system.coordinates), known={"theta_dot**2": 0.5},
                 config=FitConfig(regression={"formulation": "strong"}))
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    config = run_config("single_pendulum")
    save_checkpoint(path, result.model, system.angles, {"theta_dot**2": 0.5}, config=config)
    model, meta = load_checkpoint(path)  # sanity: the intact file loads
    assert model.lagrangian_terms() == result.model.lagrangian_terms()
    assert meta["config"] == config  # the full run config is stored
    return path


@pytest.mark.parametrize("fraction", [0.0, 0.5, 0.99])
def test_truncated_checkpoint(checkpoint, tmp_path, fraction):
    raw = checkpoint.read_bytes()
    bad = tmp_path / "model.pt"
    bad.write_bytes(raw[:int(len(raw) * fraction)])
    with pytest.raises(CheckpointError, match=rf"checkpoint {re.escape(str(bad))} cannot be "
                                              rf"read .*truncated"):
        load_checkpoint(bad)


def test_checkpoint_from_another_format_version(checkpoint, tmp_path):
    payload = torch.load(checkpoint, map_location="cpu", weights_only=False)
    payload["format_version"] = FORMAT_VERSION + 1
    bad = tmp_path / "model.pt"
    torch.save(payload, bad)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(bad)
    msg = str(err.value)
    assert str(bad) in msg
    assert f"format version {FORMAT_VERSION + 1}" in msg
    assert f"reads version {FORMAT_VERSION}" in msg


@pytest.mark.parametrize("payload", [{"C": [1.0]}, [1, 2, 3], torch.zeros(3)],
                         ids=["no_version", "list", "tensor"])
def test_torch_file_that_is_not_a_model(tmp_path, payload):
    bad = tmp_path / "model.pt"
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(bad))} is not an lsindy_torch"):
        load_checkpoint(bad)


def test_run_directory_without_model(tmp_path):
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(tmp_path / 'model.pt'))} does "
                                              rf"not exist"):
        load_checkpoint(tmp_path)


# --------------------------------------------------------------------------- optimizer
def _diverging(cls):
    """A lasso with a step 10/L: fixed-step methods grow ~9x per iteration."""
    g = torch.Generator().manual_seed(0)
    A = torch.randn(50, 10, dtype=torch.float64, generator=g)
    G, b = A.T @ A / 50, A.T @ torch.randn(50, dtype=torch.float64, generator=g) / 50
    x = nn.Parameter(torch.zeros(10, dtype=torch.float64))
    opt = cls([x], lr=10.0 / lipschitz_constant(G), l1=0.01)

    def closure():
        with torch.no_grad():
            Gx = G @ x
            x.grad = Gx - b
            return 0.5 * (x @ Gx) - b @ x

    return x, opt, closure


@pytest.mark.parametrize("cls", [PGD, FISTA])
def test_divergence_stops_with_a_message_and_finite_coefficients(cls):
    x, opt, closure = _diverging(cls)
    info = minimize(opt, closure, max_iter=5000, tol=1e-12)
    assert not info.converged and ("non-finite" in info.message or "diverg" in info.message)
    assert torch.isfinite(x).all() and math.isfinite(info.objective)


@pytest.mark.parametrize("cls", [PGD, FISTA])
def test_divergence_returns_coefficients_no_worse_than_the_start(cls):
    x, opt, closure = _diverging(cls)
    F0 = float(closure())
    info = minimize(opt, closure, max_iter=5000, tol=1e-12)
    assert "diverg" in info.message
    assert info.objective <= F0 and float(x.abs().max()) < 1e3


# --------------------------------------------------------------------------- provenance
def test_provenance_inside_the_repository():
    p = prov.provenance()
    assert re.fullmatch(r"[0-9a-f]{40}", p["git"]["commit"]), p["git"]
    assert isinstance(p["git"]["dirty"], bool)
    assert set(p["versions"]) == set(prov.PACKAGES)
    assert p["versions"]["torch"].split("+")[0] == torch.__version__.split("+")[0]
    assert p["python"].count(".") == 2 and p["platform"]
    json.dumps(p)


def test_provenance_outside_a_repository(tmp_path, monkeypatch):
    copy_dir = tmp_path / "lsindy_torch"
    shutil.copytree(prov.SOURCE_DIR, copy_dir,
                    ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(prov, "SOURCE_DIR", copy_dir)
    assert prov.provenance()["git"] == {"commit": None, "dirty": None}
    # a directory under the repository that git does not track counts as outside too
    untracked = Path(__file__).resolve().parents[1] / "outputs"
    if untracked.is_dir():
        assert prov.git_state(str(untracked)) == {"commit": None, "dirty": None}
    monkeypatch.setattr(prov, "SOURCE_DIR", tmp_path / "missing")
    assert prov.provenance()["git"]["commit"] is None


def test_provenance_without_git_and_missing_packages(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(prov.subprocess, "run", no_git)
    prov.git_state.cache_clear()
    try:
        assert prov.provenance()["git"] == {"commit": None, "dirty": None}
    finally:
        prov.git_state.cache_clear()
    assert prov.package_versions(("numpy", "surely-not-a-package-xyz")) == {
        "numpy": prov.package_versions(("numpy",))["numpy"],
        "surely-not-a-package-xyz": "not installed"}


def test_git_is_asked_once_per_process(monkeypatch):
    prov.git_state.cache_clear()
    calls = []
    real = prov.subprocess.run
    monkeypatch.setattr(prov.subprocess, "run", lambda *a, **k: calls.append(a) or real(*a, **k))
    first = prov.provenance()
    n = len(calls)
    assert prov.provenance() == first and len(calls) == n > 0


# --------------------------------------------------------------------------- reproducibility
def _strip_times(obj):
    """``obj`` without the fields that legitimately differ run to run (wall-clock times)."""
    if isinstance(obj, dict):
        return {k: _strip_times(v) for k, v in obj.items()
                if k not in ("timings", "time", "wall_time")}
    if isinstance(obj, list):
        return [_strip_times(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    from lsindy_torch.runs.pipeline import identify
    from lsindy_torch.runs.result import write_outputs

    cfg = run_config("single_pendulum", noise={"sigma": 1e-2},
                     data={"n_trajectories": 5, "duration": 2.0})
    out = []
    for k in range(2):
        run = identify(copy.deepcopy(cfg))
        d = tmp_path_factory.mktemp(f"run{k}")
        write_outputs(run, d)
        out.append((run, d))
    return cfg, out


def test_same_config_and_seed_give_identical_results(two_runs):
    _, ((a, da), (b, db)) = two_runs
    assert _strip_times(a.to_json()) == _strip_times(b.to_json())
    ja, jb = (json.loads((d / "result.json").read_text()) for d in (da, db))
    assert _strip_times(ja) == _strip_times(jb)
    assert torch.equal(a.fit.model.C, b.fit.model.C) and torch.equal(a.fit.model.E, b.fit.model.E)
    assert a.to_json()["timings"]  # timings are there, just not compared


def test_run_outputs_store_the_full_config(two_runs):
    cfg, ((a, da), _) = two_runs
    _, meta = load_checkpoint(da / "model.pt")
    assert meta["config"] == cfg


def test_result_json_records_the_provenance(two_runs):
    _, ((a, da), _) = two_runs
    result = json.loads((da / "result.json").read_text())
    assert result["provenance"]["git"] == prov.provenance()["git"]
    assert set(result["provenance"]["versions"]) == set(prov.PACKAGES)


def test_threads_key_sets_torch_threads():
    from lsindy_torch.cli import apply_threads
    before = torch.get_num_threads()
    try:
        apply_threads({"threads": 1})
        assert torch.get_num_threads() == 1
        apply_threads({"threads": None})  # null: left as it is
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
