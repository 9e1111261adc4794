"""``fit`` as an ordered list of stages (identification/fit.py): the order, which stages run
for which settings, their reports, and that no stage changes the config or its inputs."""
import copy
import dataclasses

import pytest
import torch

from lsindy_torch.data.simulate import simulate
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.fit import (FIT_STAGES, HygieneStageReport, ProblemReport,
                                             SelectionReport, UncertaintyReport, fit)
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.systems import make_system

from helpers import run_config

KNOWN = {"theta_dot**2": 0.5}


@pytest.fixture(scope="module")
def pendulum():
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=4, duration=3.0, seed=0)
    lagrangian = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    return data, lagrangian, RayleighLibrary(system.coordinates)


def test_the_stages_in_order():
    assert [s.name for s in FIT_STAGES] == [
        "validate", "hygiene", "problem", "selection", "cv_rollout", "eiv", "output_error",
        "unscale", "ensemble", "uncertainty"]


def test_the_default_fit_runs_the_unconditional_stages_and_changes_no_input(pendulum):
    data, lagrangian, rayleigh = pendulum
    config = FitConfig(uncertainty={"bootstrap": 4})
    before = copy.deepcopy(dataclasses.asdict(config))
    known = dict(KNOWN)
    names = list(lagrangian.names)
    result = fit(data, lagrangian, rayleigh, known=known, config=config)
    assert dataclasses.asdict(config) == before
    assert known == KNOWN and lagrangian.names == names
    assert list(result.stages) == ["validate", "hygiene", "problem", "selection", "unscale",
                                   "uncertainty"]
    hygiene = result.stages["hygiene"]
    assert isinstance(hygiene, HygieneStageReport) and hygiene.cleaned_here
    assert result.hygiene is hygiene.hygiene is not None
    problem = result.stages["problem"]
    assert isinstance(problem, ProblemReport) and problem.condition == result.condition
    selection = result.stages["selection"]
    assert isinstance(selection, SelectionReport)
    assert selection.lam == result.lam and selection.candidates is result.candidates
    uncertainty = result.stages["uncertainty"]
    assert isinstance(uncertainty, UncertaintyReport) and uncertainty.source == "bootstrap"
    assert uncertainty.std == result.coefficient_std and set(result.coefficient_std)
    # the stages' timings, in stage order, then the total
    assert list(result.timings)[:2] == ["library", "theta"]
    assert list(result.timings)[-1] == "total"
    assert {"refit", "solve", "uncertainty"} <= set(result.timings)
    assert result.model.lagrangian_terms()["cos(theta)"] == pytest.approx(9.81, rel=1e-4)


def test_progress_is_told_each_slow_stage_as_it_starts_and_changes_nothing(pendulum):
    data, lagrangian, rayleigh = pendulum
    config = FitConfig(cv_rollout={"enabled": True}, uncertainty={"bootstrap": 0})
    said: list[str] = []
    told = fit(data, lagrangian, rayleigh, known=KNOWN, config=config, progress=said.append)
    quiet = fit(data, lagrangian, rayleigh, known=KNOWN, config=config)
    ran = [s for s in FIT_STAGES if s.name in told.stages and s.says is not None]
    assert said == [s.says for s in ran] and [s.name for s in ran] == ["selection", "cv_rollout"]
    assert torch.equal(told.model.C, quiet.model.C) and torch.equal(told.model.E, quiet.model.E)


def test_libraries_cleaned_by_the_caller_are_not_cleaned_again(pendulum):
    data, lagrangian, rayleigh = pendulum
    config = FitConfig(uncertainty={"bootstrap": 0})
    cleaned_lag, cleaned_ray, report = clean_library(lagrangian, rayleigh,
                                                     n_states=config.regression.hygiene_states,
                                                     seed=config.seed)
    ours = fit(data, lagrangian, rayleigh, known=KNOWN, config=config)
    theirs = fit(data, cleaned_lag, cleaned_ray, known=KNOWN, config=config, cleaned=report)
    assert config.regression.hygiene  # not switched off to say so
    assert not theirs.stages["hygiene"].cleaned_here and theirs.hygiene is report
    assert theirs.model.lagrangian_library.names == ours.model.lagrangian_library.names
    assert torch.equal(theirs.model.C, ours.model.C) and torch.equal(theirs.model.E, ours.model.E)
    assert theirs.stages["uncertainty"].source is None and theirs.coefficient_std == {}


# the raw library holds sin² + cos² = 1 and its kin: that is what hygiene is for
@pytest.mark.filterwarnings("ignore::lsindy_torch.identification.problem.IllConditionedWarning")
def test_hygiene_off_fits_the_libraries_as_given(pendulum):
    data, lagrangian, rayleigh = pendulum
    result = fit(data, lagrangian, rayleigh, known=KNOWN,
                 config=FitConfig(regression={"hygiene": False}, uncertainty={"bootstrap": 0}))
    assert result.hygiene is None and not result.stages["hygiene"].cleaned_here
    assert result.model.lagrangian_library.names == lagrangian.names


def test_identify_hands_fit_its_cleaned_libraries_and_keeps_its_config():
    cfg = run_config("single_pendulum", data={"n_trajectories": 4, "duration": 3.0},
                     optimizer={"name": "apgd"}, uncertainty={"bootstrap": 0})
    before = copy.deepcopy(cfg)
    run = identify(cfg)
    assert cfg == before
    assert run.fit.hygiene is not None and not run.fit.stages["hygiene"].cleaned_here


def test_the_switched_on_refinements_run_in_their_place(pendulum):
    data, lagrangian, rayleigh = pendulum
    result = fit(data, lagrangian, rayleigh, known=KNOWN,
                 config=FitConfig(uncertainty={"bootstrap": 0}, ensemble={"models": 3}, cv_rollout={"enabled": True, "folds": 2}))
    assert list(result.stages) == ["validate", "hygiene", "problem", "selection",
                                   "cv_rollout", "unscale", "ensemble", "uncertainty"]
    assert result.stages["cv_rollout"].outcome is result.cv_rollout
    assert result.stages["ensemble"].ensemble is result.ensemble
    assert not result.stages["ensemble"].support_replaced
