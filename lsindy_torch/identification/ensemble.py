"""Ensemble-SINDy: bagging over groups of rows, inclusion probabilities, stability selection.

The single fit (:func:`~lsindy_torch.identification.fit.fit`) picks one support by BIC
along a λ path. How firmly the data back each of its terms is measured here by repeating the *whole* staged
selection on B resampled data sets (Fasel et al. 2022, "Ensemble-SINDy"; stability
selection of Meinshausen & Bühlmann 2010):

* **Groups.** Rows are grouped by trajectory (every trajectory of every segment); with fewer
  than ``min_groups`` = 10 trajectories each one is cut into consecutive time blocks so that
  there are at least 10 groups (rows within a group are correlated — overlapping weak-form
  windows, smoothed derivatives — so single rows must not be resampled). The normal
  equations of each group g are accumulated once::

      G_g = Θ_gᵀ Θ_g  (m, m),   b_g = Θ_gᵀ τ_g  (m,),   yy_g = τ_gᵀ τ_g,   R_g rows

* **Draws.** Draw b resamples the g groups with replacement (multiplicities
  w_b ``(g,)``, Σ w_bg = g), so its normal equations are the weighted sums::

      G⁽ᵇ⁾ = Σ_g w_bg G_g,   b⁽ᵇ⁾ = Σ_g w_bg b_g,   yy⁽ᵇ⁾ = Σ_g w_bg yy_g,   R⁽ᵇ⁾ = Σ_g w_bg R_g

  and on them runs the same selection as the single fit: scaling to unit column RMS, the λ
  path (or the configured penalty), pruned refits and BIC
  (:func:`~lsindy_torch.identification.problem.scale_problem`,
  :func:`~lsindy_torch.identification.selection.candidate_supports`,
  :func:`~lsindy_torch.identification.selection.select_support`). No row is rebuilt.

* **Outputs.** The inclusion probability of term k is π_k = (1/B) Σ_b [c_k⁽ᵇ⁾ ≠ 0]; the
  ensemble median and standard deviation of each coefficient are taken over the B draws
  with the zeros of the draws that drop the term included (so a term kept half the time has
  a large spread). The stability-selected support is {k : π_k ≥ π_thr}, refit by least
  squares on all the data (the sum of all groups).

Threshold. π_thr = 0.8 by default (``FitConfig.ensemble_threshold``). Meinshausen and
Bühlmann bound the expected number of falsely selected terms by q̄² / ((2π_thr − 1) m) for
any π_thr > 1/2 (q̄ the average support size per draw) and recommend 0.6–0.9. With
bootstrap draws (rather than their half-subsamples) a further number sets the scale: a term
that only one group of rows supports (one odd trajectory, one time block) is selected in
about the fraction of draws that contain that group, 1 − (1 − 1/g)^g ≈ 1 − 1/e = 0.63
(0.65 for g = 10), with a binomial spread of ≈ 0.09 over B = 30 draws; 0.8 sits two spreads
above it, so such terms are rejected, while a term that two groups support independently
(1 − e⁻² ≈ 0.86) passes. ``scripts/ensemble_table1.py`` reports the exact-support rate at
thresholds 0.5–0.9 from the recorded inclusion probabilities (docs/ensemble.md).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import torch

from ..data.trajectories import Trajectories
from ..dynamics.model import LagrangianModel
from ..library.base import Library
from ..library.forces import ForceLibrary
from ..regression.euler_lagrange import NormalEquations
from ..regression.hygiene import HygieneReport, clean_library
from ..regression.normal_equations import group_statistics
from .config import FitConfig
from .problem import (admissibility_for, anchor_transform, model_from_coefficients,
                      problem_inputs, scale_problem)
from .selection import InadmissibleError, candidate_supports, refit, select_support

__all__ = ["EnsembleResult", "bootstrap_counts", "ensemble_fit"]

DEFAULT_MODELS = 50  # bagged models when neither n_models nor config.ensemble.models says


def bootstrap_counts(n_groups: int, n_models: int, seed: int) -> np.ndarray:
    """``(n_models, n_groups)`` multiplicities of a with-replacement resample of the groups
    per draw (each row sums to ``n_groups``). The stream is derived from ``seed`` apart
    from the coefficient bootstrap's (:func:`~lsindy_torch.regression.rows.bootstrap_std`), so
    the two do not reuse the same resamples."""
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0xE5,)))
    picks = rng.integers(0, n_groups, size=(n_models, n_groups))
    return np.stack([np.bincount(row, minlength=n_groups) for row in picks])


@dataclass
class EnsembleResult:
    """Outcome of :func:`ensemble_fit`.

    Attributes:
        names: all m terms [Lagrangian | Rayleigh | forces] (after hygiene).
        free: the free terms (``names`` less the known ones); the dicts below are keyed by
            these, in this order.
        draws: ``(B, m)`` physical coefficients of each bagged model (known terms at their
            known values, unselected terms 0).
        counts: ``(B, g)`` group multiplicities of each draw.
        inclusion_probability: π_k, the fraction of draws selecting free term k.
        median, std: ensemble median and standard deviation (ddof = 1) of each free
            coefficient over the draws, zeros included.
        threshold: π_thr of the stability selection.
        stable_support: free terms with π_k ≥ π_thr (library order).
        coefficients: ``(m,)`` least-squares refit of ``stable_support`` on all the data,
            known terms included; ``model`` the same as a :class:`LagrangianModel`.
        single_fit_terms: {term: coefficient} of the nonzero terms (known ones included)
            of the single BIC fit on all data, when :func:`~lsindy_torch.identification.fit.fit`
            ran the ensemble (None standalone).
    """

    names: list[str]
    free: list[str]
    draws: torch.Tensor
    counts: np.ndarray
    inclusion_probability: dict[str, float]
    median: dict[str, float]
    std: dict[str, float]
    threshold: float
    stable_support: list[str]
    coefficients: torch.Tensor
    model: LagrangianModel
    n_groups: int
    seed: int
    timings: dict[str, float] = field(default_factory=dict)
    single_fit_terms: dict[str, float] | None = None

    @property
    def single_fit_support(self) -> list[str] | None:
        """Terms of the single BIC fit (None when it is not known)."""
        return None if self.single_fit_terms is None else list(self.single_fit_terms)

    @property
    def n_models(self) -> int:
        return int(self.draws.shape[0])

    def support_at(self, threshold: float) -> list[str]:
        """Free terms with inclusion probability ≥ ``threshold`` (library order)."""
        return [k for k in self.free if self.inclusion_probability[k] >= threshold - 1e-12]

    def to_dict(self) -> dict:
        """A JSON-ready summary (no per-draw arrays)."""
        return {"n_models": self.n_models, "n_groups": self.n_groups, "seed": self.seed,
                "threshold": self.threshold, "stable_support": self.stable_support,
                "single_fit_support": self.single_fit_support,
                "inclusion_probability": self.inclusion_probability,
                "median": self.median, "std": self.std, "timings": self.timings}


def ensemble_fit(data: "Trajectories | Sequence[Trajectories]", lagrangian: Library,
                 rayleigh: Library | None = None, known: Mapping[str, float] | None = None,
                 config: FitConfig | None = None, unpenalized: tuple[str, ...] = (),
                 forces: ForceLibrary | None = None, n_models: int | None = None,
                 seed: int | None = None, threshold: float | None = None,
                 anchor=None, cleaned: HygieneReport | None = None) -> EnsembleResult:
    """Bag the staged selection of :func:`~lsindy_torch.identification.fit.fit` over bootstrap
    draws of groups of rows (see the module doc).

    Args:
        data, lagrangian, rayleigh, known, unpenalized, forces, anchor, cleaned: as for
            ``fit`` (the libraries are cleaned here when ``config.regression.hygiene`` is on and
            ``cleaned`` does not say they already are; a mass anchor's constraint row is
            the mean over all the data, in every draw).
        config: the fit's settings; every draw runs the selection ``fit`` would run.
        n_models: number of draws B ≥ 2 (default ``config.ensemble.models``, or 50 when that is 0).
        seed: resampling seed (default ``config.seed``); same seed, same result.
        threshold: stability-selection threshold π_thr (default
            ``config.ensemble.threshold``).

    Returns:
        :class:`EnsembleResult`.
    """
    config = config or FitConfig()
    known = dict(known or {})
    n_models = int(n_models if n_models is not None else (config.ensemble.models or DEFAULT_MODELS))
    if n_models < 2:
        raise ValueError(f"n_models must be at least 2 (an ensemble), got {n_models}")
    seed = int(config.seed if seed is None else seed)
    threshold = float(config.ensemble.threshold if threshold is None else threshold)
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if config.regression.hygiene and cleaned is None:
        lagrangian, rayleigh, _ = clean_library(lagrangian, rayleigh,
                                                n_states=config.regression.hygiene_states,
                                                seed=config.seed)
    segments, forces, known_idx, unpen = problem_inputs(data, lagrangian, rayleigh, known,
                                                        config, unpenalized, forces, anchor)
    stats = group_statistics(segments, lagrangian, rayleigh, forces, config)
    m = stats.gram.shape[1]
    transform, known_idx = anchor_transform(anchor, segments, lagrangian, m, known_idx, config)
    if config.regression.formulation == "weak" and int(stats.n_rows.sum()) < m:
        raise ValueError(f"fewer weak-form rows than candidate terms: {int(stats.n_rows.sum())} "
                         f"rows (windows × coordinates) for {m} terms; shorten weak_window")
    if stats.n_groups < 2:
        raise ValueError(f"the ensemble needs at least 2 groups of rows, the data give "
                         f"{stats.n_groups}")
    timings["groups"] = time.perf_counter() - t0

    admissibility = []  # one constraint for every draw: the samples are the same

    def problem(ne: NormalEquations):
        prob = scale_problem(ne, lagrangian, rayleigh, forces, known_idx, unpen, config,
                             warn=False, transform=transform)
        if config.selection.admissible:
            if not admissibility:
                admissibility.append(admissibility_for(segments, prob, anchor, config))
            prob.admissibility = admissibility[0]
        return prob

    t0 = time.perf_counter()
    counts = bootstrap_counts(stats.n_groups, n_models, seed)
    draws = []
    for w in counts:
        prob = problem(stats.weighted(torch.as_tensor(w)))
        x, _, _ = select_support(prob, candidate_supports(prob, config, None, []), config)
        draws.append(prob.coefficients(x))
    draws_t = torch.stack(draws)  # (B, m)
    timings["draws"] = time.perf_counter() - t0

    full = problem(stats.total())
    names = full.names
    free_names = [names[k] for k in full.free_idx]
    selected = (draws_t[:, full.free_idx] != 0).to(torch.float64)  # (B, f)
    n_sel = selected.sum(0)
    pi = (n_sel / n_models).tolist()
    free_draws = draws_t[:, full.free_idx].to(torch.float64)
    median = torch.quantile(free_draws, 0.5, dim=0).tolist() if free_draws.numel() else []
    std = free_draws.std(dim=0).tolist() if free_draws.numel() else []

    # Stability selection: π_k ≥ π_thr (counted, to avoid rounding of the fraction), and
    # the unpenalised terms, which every draw keeps by decision; refit on all the data.
    keep = (n_sel >= threshold * n_models - 1e-9).to(full.excited.device)
    keep = (keep & full.excited) | ((full.weights == 0) & full.excited)
    x = refit(full, keep, config.selection.refit_ridge)
    if x is None:
        raise InadmissibleError(
            f"the stability-selected support ({int(keep.sum())} terms at inclusion "
            f"probability {threshold}) has no physically admissible refit on all the data; "
            f"keep the BIC-selected fit (ensemble.support=false)")
    x = torch.where(keep, x, torch.zeros_like(x))
    coef = full.coefficients(x)
    model = model_from_coefficients(full, coef)
    stable = [free_names[j] for j in range(len(free_names)) if bool(keep[j])]
    return EnsembleResult(
        names=names, free=free_names, draws=draws_t.cpu(), counts=counts,
        inclusion_probability=dict(zip(free_names, pi)), median=dict(zip(free_names, median)),
        std=dict(zip(free_names, std)), threshold=threshold, stable_support=stable,
        coefficients=coef, model=model, n_groups=stats.n_groups, seed=seed, timings=timings)
