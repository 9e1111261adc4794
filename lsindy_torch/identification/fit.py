"""``fit``: identification as an ordered list of stages, :data:`FIT_STAGES`.

Each stage is a function ``stage_<name>(FitState) -> (FitState, report)``: it takes the
state the stages before it built and returns a new one (``dataclasses.replace``; nothing
is changed in place, the config least of all) with a typed report of what it did. The stages, in
order (the optional ones run when their setting is on):

1. ``validate`` — the config's values and the data's form;
2. ``hygiene`` — the candidate libraries cleaned (:mod:`lsindy_torch.regression.hygiene`),
   unless the caller says they already are (``cleaned``) or ``config.regression.hygiene`` is off;
3. ``problem`` — normal equations, known terms moved right, mass anchors, columns scaled to
   unit RMS, the admissibility constraint (:mod:`.problem`);
4. ``selection`` — the sparse phase's λ path with a pruned refit of each candidate
   support and the BIC choice among them, interleaved because an exact refit ends the
   path (:mod:`.selection`);
5. ``cv_rollout`` (``config.cv_rollout.enabled``) — dropped terms offered back, kept when they
   lower the cross-validated rollout error (:mod:`.cv_rollout`);
6. ``eiv`` (``corrected`` given) — the selected terms re-estimated from the
   errors-in-variables corrected normal equations (:mod:`.eiv`);
7. ``output_error`` (``config.output_error.enabled``) — the coefficients refined by fitting the
   model's trajectories to the measured ones (:mod:`.output_error`);
8. ``unscale`` — the column scaling undone: physical coefficients, known ones put back,
   and the model;
9. ``ensemble`` (``config.ensemble.models`` > 0) — the selection repeated on bootstrap draws
   (inclusion probabilities; with ``ensemble_support`` the stability-selected support
   replaces the fit's) (:mod:`.ensemble`);
10. ``uncertainty`` — the coefficients' standard deviations: output error's own when it
    was applied, else a block bootstrap (``config.uncertainty.bootstrap`` draws).

:func:`fit` runs them and assembles the :class:`FitResult` (with every report in
``FitResult.stages``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import torch

from ..data.trajectories import Trajectories
from ..dynamics.model import LagrangianModel
from ..library.base import Library
from ..library.forces import ForceLibrary
from ..optim import SolveInfo
from ..regression.anchor import MassAnchor, as_anchors
from ..regression.euler_lagrange import NormalEquations
from ..regression.hygiene import HygieneReport, clean_library
from ..regression.rows import coefficient_std
from .config import FitConfig
from .cv_rollout import rollout_forward
from .eiv import corrected_refit
from .ensemble import EnsembleResult, ensemble_fit
from .output_error import output_error_refit
from .problem import ScaledProblem, as_segments, build_problem, model_from_coefficients
from .selection import candidate_supports, select_support, support_spread

__all__ = ["FitResult", "fit", "fit_result", "with_elapsed", "FIT_STAGES", "Stage",
           "FitInputs", "FitState", "StageReport", "ValidationReport", "HygieneStageReport", "ProblemReport",
           "SelectionReport", "RefinementReport", "UnscaleReport", "EnsembleReport",
           "UncertaintyReport", "stage_validate", "stage_hygiene", "stage_problem",
           "stage_selection", "stage_cv_rollout", "stage_eiv", "stage_output_error",
           "stage_unscale", "stage_ensemble", "stage_uncertainty"]


# ---- state and reports ------------------------------------------------------------------
@dataclass(frozen=True)
class FitInputs:
    """What :func:`fit` was given (see its arguments); no stage changes it."""

    data: Trajectories | Sequence[Trajectories]
    lagrangian: Library
    rayleigh: Library | None
    known: Mapping[str, float]
    config: FitConfig
    unpenalized: tuple[str, ...] = ()
    callback: Callable | None = None
    forces: ForceLibrary | None = None
    anchor: MassAnchor | Sequence[MassAnchor] | None = None
    corrected: NormalEquations | None = None
    measured: Trajectories | Sequence[Trajectories] | None = None
    cleaned: HygieneReport | None = None
    progress: Callable[[str], None] | None = None


@dataclass(frozen=True)
class FitState:
    """What the stages have built so far; each returns a new one."""

    inputs: FitInputs
    segments: list[Trajectories] | None = None       # the data as segments (validate)
    lagrangian: Library | None = None                # the libraries the fit uses (hygiene)
    rayleigh: Library | None = None
    hygiene: HygieneReport | None = None
    problem: ScaledProblem | None = None             # the scaled problem (problem)
    # the scaled coefficients of the free terms (selection, then the refinements)
    x: torch.Tensor | None = None
    coef: torch.Tensor | None = None                 # physical, of all terms (unscale)
    model: LagrangianModel | None = None
    # the refinements' records, {stage name: dict}, as they appear in FitResult
    refinements: Mapping[str, dict] = field(default_factory=dict)

    @property
    def config(self) -> FitConfig:
        return self.inputs.config


@dataclass(frozen=True, kw_only=True)
class StageReport:
    """What a stage did; ``timings`` [s] go into ``FitResult.timings`` in stage order."""

    timings: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class ValidationReport(StageReport):
    n_segments: int
    n_trajectories: int


@dataclass(frozen=True, kw_only=True)
class HygieneStageReport(StageReport):
    hygiene: HygieneReport | None   # None: not cleaned (config.regression.hygiene off)
    cleaned_here: bool              # False: the caller's report (fit's ``cleaned``), or none


@dataclass(frozen=True, kw_only=True)
class ProblemReport(StageReport):
    rows: int                # R, the equation rows (samples or windows × coordinates)
    free_terms: int
    condition: float         # of the scaled Gram matrix (see IllConditionedWarning)


@dataclass(frozen=True, kw_only=True)
class SelectionReport(StageReport):
    lam: float                         # λ of the chosen candidate
    phase1: SolveInfo | None           # its lasso solve (None: the λ = 0 end)
    history: list[dict]                # every lasso solve of the path
    candidates: list[dict]             # every candidate's refit (support size, BIC)
    held_by_admissibility: list[str]   # kept with |t| < t_min because admissibility needs them


@dataclass(frozen=True, kw_only=True)
class RefinementReport(StageReport):
    outcome: dict    # the refinement's record (FitResult.cv_rollout / .eiv / .output_error)


@dataclass(frozen=True, kw_only=True)
class UnscaleReport(StageReport):
    support: list[str]


@dataclass(frozen=True, kw_only=True)
class EnsembleReport(StageReport):
    ensemble: EnsembleResult
    support_replaced: bool   # config.ensemble.support: the stability-selected fit is the model


@dataclass(frozen=True, kw_only=True)
class UncertaintyReport(StageReport):
    std: dict[str, float]
    source: str | None       # "output_error", "bootstrap", or None (none drawn)


# ---- the stages -------------------------------------------------------------------------
def stage_validate(state: FitState) -> tuple[FitState, ValidationReport]:
    """The data as a list of segments (the config checked itself when it was made)."""
    segments = as_segments(state.inputs.data)
    return (replace(state, segments=segments),
            ValidationReport(n_segments=len(segments),
                             n_trajectories=sum(s.n_trajectories for s in segments)))


def stage_hygiene(state: FitState) -> tuple[FitState, HygieneStageReport]:
    """The libraries cleaned, unless already (``cleaned``) or ``config.regression.hygiene`` is off."""
    t0 = time.perf_counter()
    inputs, config = state.inputs, state.config
    lagrangian, rayleigh, report = inputs.lagrangian, inputs.rayleigh, inputs.cleaned
    here = config.regression.hygiene and report is None
    if here:
        lagrangian, rayleigh, report = clean_library(lagrangian, rayleigh,
                                                     n_states=config.regression.hygiene_states,
                                                     seed=config.seed)
    return (replace(state, lagrangian=lagrangian, rayleigh=rayleigh, hygiene=report),
            HygieneStageReport(hygiene=report, cleaned_here=here,
                               timings={"library": time.perf_counter() - t0}))


def stage_problem(state: FitState) -> tuple[FitState, ProblemReport]:
    """The scaled problem (see :func:`~.problem.build_problem`)."""
    inputs, timings = state.inputs, {}
    prob = build_problem(state.segments, state.lagrangian, state.rayleigh, inputs.known,
                         state.config, inputs.unpenalized, timings, inputs.forces,
                         inputs.anchor)
    return (replace(state, problem=prob),
            ProblemReport(rows=prob.rows, free_terms=len(prob.free_idx),
                          condition=prob.condition, timings=timings))


def stage_selection(state: FitState) -> tuple[FitState, SelectionReport]:
    """The λ path, a pruned refit per candidate, the lowest BIC (:mod:`.selection`)."""
    t0 = time.perf_counter()
    prob, config, history = state.problem, state.config, []
    x, chosen, candidates = select_support(
        prob, candidate_supports(prob, config, state.inputs.callback, history), config,
        state.inputs.callback)
    # The sparse phase and the refits interleave (the path stops at an exact refit); the
    # refits are timed per candidate inside select_support.
    refit_s = sum(c.pop("refit_s") for c in candidates)
    timings = {"refit": refit_s, "solve": time.perf_counter() - t0 - refit_s}
    return (replace(state, x=x),
            SelectionReport(lam=chosen["lam"], phase1=chosen.get("info"), history=history,
                            candidates=candidates,
                            held_by_admissibility=list(chosen.get("held_by_admissibility", [])),
                            timings=timings))


def _refined(state: FitState, name: str, x: torch.Tensor, outcome: dict, timings: dict
             ) -> tuple[FitState, RefinementReport]:
    return (replace(state, x=x, refinements={**state.refinements, name: outcome}),
            RefinementReport(outcome=outcome, timings=timings))


def stage_cv_rollout(state: FitState) -> tuple[FitState, RefinementReport]:
    """Dropped terms offered back by cross-validated rollout error (:mod:`.cv_rollout`)."""
    t0 = time.perf_counter()
    x, outcome = rollout_forward(state.problem, state.x, state.segments, state.config)
    return _refined(state, "cv_rollout", x, outcome,
                    {"cv_rollout": time.perf_counter() - t0})


def stage_eiv(state: FitState) -> tuple[FitState, RefinementReport]:
    """The selected terms re-estimated from the corrected normal equations (:mod:`.eiv`)."""
    x, outcome = corrected_refit(state.problem, state.inputs.corrected, state.x, state.config)
    return _refined(state, "eiv", x, outcome, {})


def stage_output_error(state: FitState) -> tuple[FitState, RefinementReport]:
    """The coefficients refined by output error (:mod:`.output_error`)."""
    t0 = time.perf_counter()
    measured = state.inputs.measured
    x, outcome = output_error_refit(state.problem, state.x, state.segments,
                                    None if measured is None else as_segments(measured),
                                    state.config, progress=state.inputs.progress)
    return _refined(state, "output_error", x, outcome,
                    {"output_error": time.perf_counter() - t0})


def stage_unscale(state: FitState) -> tuple[FitState, UnscaleReport]:
    """Physical coefficients of every term (x = x̃ / s, known ones back) and the model."""
    coef = state.problem.coefficients(state.x)
    names = state.problem.names
    return (replace(state, coef=coef, model=model_from_coefficients(state.problem, coef)),
            UnscaleReport(support=[names[k] for k in range(len(names)) if coef[k] != 0]))


def stage_ensemble(state: FitState) -> tuple[FitState, EnsembleReport]:
    """The selection bagged over bootstrap draws of the rows (:mod:`.ensemble`)."""
    t0 = time.perf_counter()
    inputs, prob, config = state.inputs, state.problem, state.config
    # the libraries as this fit cleaned them; the draws reuse this fit's settings
    ens = ensemble_fit(inputs.data, prob.lagrangian, prob.rayleigh, inputs.known, config,
                       inputs.unpenalized, prob.forces, anchor=inputs.anchor,
                       cleaned=state.hygiene)
    names, coef = prob.names, state.coef
    ens.single_fit_terms = {names[k]: float(coef[k]) for k in range(len(names))
                            if coef[k] != 0}
    if config.ensemble.support:
        # The stability-selected support, refit on all data, replaces the BIC fit.
        coef = ens.coefficients.to(dtype=coef.dtype, device=coef.device)
        state = replace(state, coef=coef, x=coef[prob.free_idx] * prob.scale, model=ens.model)
    return state, EnsembleReport(ensemble=ens, support_replaced=config.ensemble.support,
                                 timings={"ensemble": time.perf_counter() - t0})


def stage_uncertainty(state: FitState) -> tuple[FitState, UncertaintyReport]:
    """Coefficient standard deviations: output error's own (Gauss–Newton) when it was
    applied, which then stand for the regression's bootstrap; else the block bootstrap."""
    oe, config = state.refinements.get("output_error", {}), state.config
    if oe.get("applied") and oe.get("std"):
        return state, UncertaintyReport(std=dict(oe["std"]), source="output_error")
    if not config.uncertainty.bootstrap:
        return state, UncertaintyReport(std={}, source=None)
    t0 = time.perf_counter()
    std = coefficient_std(state.segments, state.model, dict(state.inputs.known), config,
                          config.uncertainty.bootstrap, config.seed, transform=state.problem.transform)
    return state, UncertaintyReport(std=std, source="bootstrap",
                                    timings={"uncertainty": time.perf_counter() - t0})


@dataclass(frozen=True)
class Stage:
    """One step of :func:`fit`: ``run`` when ``when(inputs)`` (always, without one);
    ``says``: the line :func:`fit`'s ``progress`` is given as it starts (None: none, a
    stage too quick to announce)."""

    name: str
    run: Callable[[FitState], tuple[FitState, StageReport]]
    when: Callable[[FitInputs], bool] | None = None
    says: str | None = None


#: The stages of :func:`fit`, in order (see the module docstring).
FIT_STAGES: tuple[Stage, ...] = (
    Stage("validate", stage_validate),
    Stage("hygiene", stage_hygiene),
    Stage("problem", stage_problem),
    Stage("selection", stage_selection, says="selection: the λ path, a refit per support"),
    Stage("cv_rollout", stage_cv_rollout, when=lambda inputs: inputs.config.cv_rollout.enabled,
          says="cv_rollout: dropped terms offered back by cross-validated rollouts"),
    Stage("eiv", stage_eiv, when=lambda inputs: inputs.corrected is not None),
    Stage("output_error", stage_output_error,
          when=lambda inputs: inputs.config.output_error.enabled,
          says="output_error: the model's trajectories fitted to the data"),
    Stage("unscale", stage_unscale),
    Stage("ensemble", stage_ensemble, when=lambda inputs: bool(inputs.config.ensemble.models),
          says="ensemble: the selection bagged over bootstrap draws"),
    Stage("uncertainty", stage_uncertainty),
)


# ---- the result -------------------------------------------------------------------------
@dataclass
class FitResult:
    """Outcome of :func:`fit`: the model, the cleaned libraries' report, and diagnostics."""

    model: LagrangianModel
    hygiene: HygieneReport | None
    known: dict[str, float]
    lam: float
    sigma_hat: float
    residual_rms: float
    phase1: SolveInfo | None
    support: list[str]
    timings: dict[str, float] = field(default_factory=dict)
    history: list[dict] = field(default_factory=list)
    candidates: list[dict] = field(default_factory=list)
    condition: float = 1.0
    coefficient_std: dict[str, float] = field(default_factory=dict)
    # With config.ensemble.models > 0 (see ensemble.py), per free term: the fraction of bagged
    # models that select it, and the spread of its coefficient over them (zeros included)
    inclusion_probability: dict[str, float] = field(default_factory=dict)
    ensemble_std: dict[str, float] = field(default_factory=dict)
    ensemble: EnsembleResult | None = None  # the whole ensemble outcome
    # the mass anchors (empty when none fixed the scale) and {coordinate: the term each
    # constraint was solved for}
    anchor: tuple = ()
    anchor_pivot: dict[str, str] = field(default_factory=dict)
    # the errors-in-variables re-estimate (fit's ``corrected``): {applied, change: {term:
    # corrected − uncorrected coefficient}} or {applied: False, reason}; empty when off
    eiv: dict = field(default_factory=dict)
    # the forward selection by cross-validated rollout error (config.cv_rollout.enabled; see
    # cv_rollout.py): {error_start, error, steps: [{term, t, error_before, error_after}],
    # tried: [{term, t, error}]}; empty when off
    cv_rollout: dict = field(default_factory=dict)
    # the output-error refinement (config.output_error.enabled; see output_error.py): {applied,
    # reason?, cost_start, cost, iterations, windows, change, std}
    output_error: dict = field(default_factory=dict)
    # where the model stands on the data (admissibility.py): {min_mass_eigenvalue,
    # min_power, mass_margin, admissible}
    admissibility: dict = field(default_factory=dict)
    # condition number of the scaled Gram matrix on the final support, and the largest
    # RMS generalised force of one term relative to the data's (RMS of y = τ − Θ_K c_K):
    # terms that cancel each other (a back-EMF of −2e12 against a viscous +1e12) show here
    support_condition: float = 1.0
    contribution_ratio: float = 0.0
    # {stage name: its report}, in the order FIT_STAGES ran them (the stages switched off
    # are absent)
    stages: dict[str, StageReport] = field(default_factory=dict)


def fit(data: Trajectories | Sequence[Trajectories], lagrangian: Library,
        rayleigh: Library | None = None, known: Mapping[str, float] | None = None,
        config: FitConfig | None = None, unpenalized: tuple[str, ...] = (),
        callback: Callable | None = None, forces: ForceLibrary | None = None,
        anchor: MassAnchor | Sequence[MassAnchor] | None = None,
        corrected: NormalEquations | None = None,
        measured: Trajectories | Sequence[Trajectories] | None = None,
        cleaned: HygieneReport | None = None,
        progress: Callable[[str], None] | None = None) -> FitResult:
    """Identify L and D from trajectories with estimated (or exact) q̇, q̈.

    Args:
        data: trajectories with ``qd`` (and ``qdd`` for the strong form), or a list of them
            (measured segments of different lengths); ``tau`` (known generalised forces)
            makes the problem active (Eq. 14), otherwise it is passive (Eq. 13) and
            ``known`` must anchor the scale (a known force gain does too).
        forces: optional generalised-force candidates (inputs with unknown gain, effects
            that are neither in L nor in D), learned as the model's ``F``.
        lagrangian, rayleigh: candidate libraries (cleaned here unless ``config.regression.hygiene`` is
            off or ``cleaned`` says they already are).
        cleaned: the report of the hygiene (:func:`~lsindy_torch.regression.hygiene.clean_library`)
            the caller already ran on these libraries: they are fitted as they are and the
            report is ``FitResult.hygiene``.
        known: {term name: coefficient} of known terms, moved to the right-hand side (Eq. 15):
            the passive anchor, or any partial prior knowledge.
        unpenalized: free terms that the L1 penalty must not shrink.
        anchor: a :class:`~lsindy_torch.regression.anchor.MassAnchor` (or one per coordinate,
            a sequence): the scale fixed by a mean generalised mass over the data instead of
            (or besides) known terms.
        corrected: noise-corrected normal equations of the same libraries and form
            (:func:`lsindy_torch.identification.eiv.simex_normal_equations`): the support is
            selected on ``data`` as usual, then its coefficients are re-estimated from these
            (``FitResult.eiv`` says whether, and by how much). The bootstrap uncertainties
            and the ensemble stay those of the uncorrected rows.
        measured: the measured signals behind ``data`` (same trajectories, before
            smoothing): the targets of the output-error refinement (``config.output_error.enabled``),
            whose q̇ is fitted too when it was measured; None: ``data``'s q.
        callback: ``callback(phase, info)``, for monitoring. Phase 1 calls it after every
            solver iteration with ``info`` = {iteration, lam, lr, data_loss, penalty, objective,
            active, coefficients (physical, all terms, ``(m,)``), names}; phase 2 after each
            candidate refit with {candidate, lam, data_loss, active, bic, coefficients, names}.
        progress: called with a line as each slow stage starts (:attr:`Stage.says`) and, in
            the output-error refinement, as each likelihood test starts (its trials) and
            when one keeps a change: where a long fit is (``lsindy-train`` prints them).
    """
    t_start = time.perf_counter()
    state = FitState(FitInputs(
        data=data, lagrangian=lagrangian, rayleigh=rayleigh, known=dict(known or {}),
        config=config or FitConfig(), unpenalized=tuple(unpenalized), callback=callback,
        forces=forces, anchor=anchor, corrected=corrected, measured=measured,
        cleaned=cleaned, progress=progress))
    reports: dict[str, StageReport] = {}
    for stage in FIT_STAGES:
        if stage.when is None or stage.when(state.inputs):
            if progress is not None and stage.says is not None:
                progress(stage.says)
            state, reports[stage.name] = stage.run(state)
    return fit_result(state, reports, time.perf_counter() - t_start)


def with_elapsed(progress: Callable[[str], None]) -> Callable[[str], None]:
    """``progress`` with each line led by the seconds since this call, ``[   t s] line``:
    how ``lsindy-train`` and the diagnosis loop show where a long run is."""
    t0 = time.perf_counter()
    return lambda line: progress(f"[{time.perf_counter() - t0:6.1f} s] {line}")


def fit_result(state: FitState, reports: Mapping[str, StageReport], total: float
               ) -> FitResult:
    """The :class:`FitResult` of the stages' final ``state`` and their ``reports``."""
    prob, coef, x = state.problem, state.coef, state.x
    names = prob.names
    timings = {k: v for r in reports.values() for k, v in r.timings.items()}
    timings["total"] = total
    sel: SelectionReport = reports["selection"]
    ens: EnsembleReport | None = reports.get("ensemble")
    tr = prob.transform
    pivots = ({a.coordinate: names[p] for a, p in zip(tr.anchors, tr.pivots)}
              if tr is not None else {})
    admissible = (prob.admissibility.report(coef).as_dict()
                  if prob.admissibility is not None else {})
    if admissible:
        # terms the t-test would drop but admissibility needs: the data alone do not
        # hold the kinetic energy up
        admissible["held_terms"] = [n for n in sel.held_by_admissibility
                                    if coef[names.index(n)] != 0]
    support_condition, contribution = support_spread(prob, x)
    return FitResult(model=state.model, hygiene=state.hygiene, known=dict(state.inputs.known),
                     anchor=as_anchors(state.inputs.anchor), anchor_pivot=pivots,
                     lam=sel.lam, sigma_hat=prob.sigma(x), residual_rms=prob.residual_rms(coef),
                     phase1=sel.phase1,
                     support=[names[k] for k in range(len(names)) if coef[k] != 0],
                     timings=timings, history=sel.history, candidates=sel.candidates,
                     condition=prob.condition,
                     coefficient_std=reports["uncertainty"].std,
                     inclusion_probability=(dict(ens.ensemble.inclusion_probability)
                                            if ens else {}),
                     ensemble_std=dict(ens.ensemble.std) if ens else {},
                     ensemble=ens.ensemble if ens else None,
                     eiv=state.refinements.get("eiv", {}),
                     cv_rollout=state.refinements.get("cv_rollout", {}),
                     output_error=state.refinements.get("output_error", {}),
                     admissibility=admissible, support_condition=support_condition,
                     contribution_ratio=contribution, stages=dict(reports))
