"""The staged identification: validate → clean → build → scale → sparse phase → support →
refit → unscale.

Problem (paper Eqs. 13–15). With Θ = [EL(φ_k) | P_j] ``(N·n, m)`` (per sample, the strong
form; or its integrals against test functions over windows, the weak form of
:mod:`lsindy_torch.regression.weak_form`, which needs no q̈ and is the default), known terms K with
coefficients c_K moved to the right-hand side, and free terms F::

    y = τ − Θ_K c_K,      min_x  ½ ‖Θ_F x − y‖² / R  +  λ ‖W x‖₁          (R = N·n rows)

The data enter only through G = Θᵀ Θ / R, b = Θᵀ τ / R and τᵀτ / R (accumulated in chunks),
so the solver works on an m×m matrix whatever the number of samples.

* **Scaling.** Columns are normalised to unit RMS, s_k = ‖Θ_k‖ / √R, x̃ = s ⊙ x, so the L1
  weight treats all terms alike and |x̃_k| is the RMS generalised force term k contributes.
* **Phase 1 (support).** APGD on the scaled lasso gives candidate supports; the L1 weight
  is chosen from the data, never tuned per system. ``penalty="path"`` (default): a geometric
  λ grid from λ_max down to ``lambda_floor``·λ_max, warm-started, plus the λ = 0 end (least
  squares on every term). ``penalty="scaled_lasso"``: the scaled lasso of Sun & Zhang (2012),
  alternating λ = σ̂ λ₀ (λ₀ = √(2 log m / R)) and σ̂ = RMS residual. ``penalty="fixed"``.
* **Phase 2 (refit, selection).** On each candidate support: least squares in physical
  units (optionally a light ridge), dropping terms whose contribution |x̃_k| is below
  ``support_threshold``·max(RMS(y), largest contribution) until the support is stable, then
  eliminating the least significant term while its t-statistic is below ``t_min``. The refit
  with the lowest BIC, R log(RSS/R) + k log R, wins. (A path rather than one λ because data can have directions
  along which the lasso trades a tiny misfit for a smaller L1 norm: on exact data only the
  least-squares end of the path lands on the true support for some systems.)
* **Rollout forward step** (optional, ``cv_rollout``): terms the t-test dropped are offered
  back, one at a time, and kept when they lower the cross-validated rollout error on
  held-out trajectories by a margin (:mod:`lsindy_torch.identification.cv_rollout`).
* **Unscale.** x = x̃ / s, known coefficients put back.
* **Ensemble** (optional, ``ensemble`` > 0): the selection repeated on block-bootstrap
  draws of the rows, giving inclusion probabilities and a stability-selected support
  (:mod:`lsindy_torch.identification.ensemble`).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from .admissibility import Admissibility
from ..regression.anchor import AnchorTransform, MassAnchor, as_anchors
from ..data.trajectories import Trajectories
from ..errors import DataError, UserError
from ..regression.euler_lagrange import NormalEquations, accumulate_normal_equations
from ..library.base import Library
from ..library.forces import ForceLibrary
from ..regression.hygiene import HygieneReport, clean_library
from ..dynamics.model import LagrangianModel
from ..optim import OPTIMIZERS, SolveInfo, lipschitz_constant, minimize
from ..regression.weak_form import WeakForm, accumulate_weak_normal_equations

if TYPE_CHECKING:
    from .ensemble import EnsembleResult

__all__ = ["FitConfig", "FitResult", "fit", "resolve_known_terms", "IllConditionedWarning",
           "build_problem", "scale_problem", "ScaledProblem", "refit", "InadmissibleError", "t_statistics",
           "admissibility_for"]


class IllConditionedWarning(UserWarning):
    """The data leave (nearly) null directions in the scaled regression: several term
    combinations explain them equally well, and the selected model is one of many."""


def _condition_check(G: torch.Tensor, names: list[str], limit: float,
                     stacklevel: int = 3) -> float:
    """Condition number of the scaled Gram matrix; warns above ``limit`` and names the terms
    of the weakest direction (the eigenvector of the smallest eigenvalue)."""
    if G.numel() == 0:
        return 1.0
    evals, evecs = torch.linalg.eigh(0.5 * (G + G.T))
    top = float(evals[-1])
    low = float(evals[0])
    cond = math.inf if low <= 0 else top / low
    if cond > limit:
        v = evecs[:, 0]
        order = torch.argsort(v.abs(), descending=True)[:5]
        combo = " ".join(f"{float(v[i]):+.2f}·{names[i]}" for i in order.tolist())
        warnings.warn(IllConditionedWarning(
            f"the regression is ill-conditioned on these data (condition number {cond:.2e}): "
            f"the combination {combo} (scaled columns) is nearly invisible, so terms along it "
            f"cannot be told apart; more varied data (other initial conditions, an input) fix "
            f"this"), stacklevel=stacklevel)
    return cond


@dataclass
class FitConfig:
    """Settings of :func:`fit`; none of them is tuned per system."""

    optimizer: str = "apgd"
    max_iter: int = 5000
    tol: float = 1e-6
    # finish each lasso solve with the exact active-set minimiser once the proximal
    # iterations have found its active set (see _kkt_solution); False: iterate to tol
    polish: bool = True
    penalty: str = "path"  # "path" (λ grid + BIC), "scaled_lasso", or "fixed" (λ = ``lam``)
    lam: float | None = None
    lambda_floor: float = 1e-4
    scaled_lasso_iters: int = 8
    path_length: int = 10
    # stop the λ path once this many consecutive candidates refit to the same support (0: off)
    path_patience: int = 0
    # warn (IllConditionedWarning) when the scaled Gram matrix is worse conditioned than this
    condition_limit: float = 1e10
    support_threshold: float = 1e-3
    # Backward elimination on the refit: drop the least significant term while its
    # t-statistic |x̂_k| / se_k is below t_min (None: off). See _prune_refit.
    t_min: float | None = 10.0
    # the standard errors behind those t-statistics: "iid" (rows independent: optimistic,
    # since windows overlap and derivative errors are smooth) or "cluster" (a sandwich
    # estimate over groups of rows, trajectories or blocks of them, see _t_statistics)
    t_test: str = "cluster"
    refit_ridge: float = 0.0
    max_refit_passes: int = 10
    hygiene: bool = True
    # "strong": Θ from (q, q̇, q̈) sample by sample; "weak": integrated against test functions
    # over windows (q̈ never used; see weak_form.py)
    formulation: str = "weak"
    weak_window: float = 0.6
    weak_stride: float | None = None
    weak_power: int = 4
    hygiene_states: int = 256
    chunk_size: int = 100_000
    # block-bootstrap draws for the coefficient uncertainties (0: none); groups of rows
    # are trajectories (or blocks of windows when there are fewer than 10)
    bootstrap: int = 200
    # Ensemble-SINDy (see ensemble.py): the whole staged selection repeated on this many
    # block-bootstrap draws of the rows (0: off), giving each term an inclusion probability
    # (the fraction of draws that select it) and each coefficient an ensemble spread
    ensemble: int = 0
    # stability selection: the terms selected in at least this fraction of the draws
    # (0.8: above the ≈ 1 − 1/e = 0.63 at which a term carried by one group is drawn)
    ensemble_threshold: float = 0.8
    # True: the final model is the stability-selected support refit on all data, instead
    # of the single BIC-selected fit
    ensemble_support: bool = False
    # Forward selection by cross-validated rollout error (cv_rollout.py): after the BIC/t
    # selection, terms with |t| >= cv_t_min are offered back (the cv_candidates largest),
    # each kept when it lowers the rollout error on held-out trajectories (cv_folds folds,
    # windows of cv_horizon s from cv_edge s in) by more than the fraction cv_gain; at most
    # cv_max_add terms
    cv_rollout: bool = False
    cv_folds: int = 5
    cv_horizon: float = 2.0
    cv_edge: float = 0.3
    cv_t_min: float = 3.0
    cv_candidates: int = 5
    cv_gain: float = 0.05
    # ... and lowers it in at least this fraction of the held-out windows
    cv_agree: float = 0.6
    cv_max_add: int = 3
    # Output-error refinement (output_error.py): the selected support's coefficients
    # re-estimated by fitting the model's own trajectories to the measured samples, over
    # windows of output_error_horizon s (an initial state each), by Levenberg–Marquardt
    output_error: bool = False
    output_error_horizon: float = 0.5
    # the windows double from output_error_horizon up to this (None: whole trajectories)
    output_error_horizon_max: float | None = None
    output_error_iters: int = 30
    output_error_substeps: int = 1
    # the damping-law test (output_error.py): each selected Rayleigh term swapped for the
    # other powers of its rate, kept when the output-error cost falls by more than the margin
    output_error_swaps: bool = False
    output_error_swap_margin: float = 10.0
    # forward selection of damping by output error: on a rate with no damping law, the
    # best law is added when the cost falls by more than the margin
    output_error_add: bool = False
    output_error_add_margin: float = 10.0
    # forward selection of Lagrangian terms by output error: each excluded L term in turn,
    # the best added when the cost falls by more than output_error_add_margin
    output_error_add_lagrangian: bool = False
    # ... only when the fit's cost per sample is above this (a right model's is about one;
    # a misfit says the L is wrong): the trials refit whole trajectories and cost minutes
    output_error_add_lagrangian_misfit: float = 1.1
    # backward elimination by output error: a selected term is dropped when its removal
    # raises the cost (noise units) by less than the margin
    output_error_prune: bool = False
    output_error_prune_margin: float = 10.0
    # every refit constrained to admissible models: M(q) = ∂²L/∂q̇² ⪰ 1e-3·m_ref·I and
    # q̇ᵀ∂D/∂q̇ ≥ 0 at every sample (see admissibility.py); False: plain least squares
    admissible: bool = True
    device: str = "cpu"
    dtype: str = "float64"
    seed: int = 0

    def validate(self) -> None:
        if self.optimizer not in OPTIMIZERS:
            raise UserError(f"optimizer.name must be one of {sorted(OPTIMIZERS)}, got "
                            f"{self.optimizer!r}")
        if self.penalty not in ("path", "scaled_lasso", "fixed"):
            raise UserError(f"optimizer.penalty must be 'path', 'scaled_lasso' or 'fixed', got "
                            f"{self.penalty!r}")
        if self.penalty == "fixed" and (self.lam is None or self.lam < 0):
            raise UserError("optimizer.lam must be a non-negative number when penalty='fixed'")
        for key in ("support_threshold", "refit_ridge", "lambda_floor"):
            if getattr(self, key) < 0:
                raise UserError(f"optimizer.{key} must be non-negative, got {getattr(self, key)}")
        if self.formulation not in ("strong", "weak"):
            raise UserError(f"optimizer.formulation must be 'strong' or 'weak', got "
                            f"{self.formulation!r}")
        if self.max_iter < 1:
            raise UserError(f"optimizer.max_iter must be at least 1, got {self.max_iter}")
        if self.bootstrap < 0:
            raise UserError(f"optimizer.bootstrap must be >= 0, got {self.bootstrap}")
        if isinstance(self.ensemble, bool) or not isinstance(self.ensemble, int) \
                or self.ensemble < 0 or self.ensemble == 1:
            raise UserError(f"optimizer.ensemble must be 0 (off) or an integer of at least 2 "
                            f"(the number of bagged models), got {self.ensemble!r}")
        if isinstance(self.ensemble_threshold, bool) or not isinstance(
                self.ensemble_threshold, (int, float)) or not 0 < self.ensemble_threshold <= 1:
            raise UserError(f"optimizer.ensemble_threshold must be a number in (0, 1] (an "
                            f"inclusion probability), got {self.ensemble_threshold!r}")
        if self.t_test not in ("iid", "cluster"):
            raise UserError(f"optimizer.t_test must be 'iid' or 'cluster', got {self.t_test!r}")
        if not isinstance(self.admissible, bool):
            raise UserError(f"optimizer.admissible must be true or false, got "
                            f"{self.admissible!r}")
        if not isinstance(self.polish, bool):
            raise UserError(f"optimizer.polish must be true or false, got {self.polish!r}")
        if not isinstance(self.ensemble_support, bool):
            raise UserError(f"optimizer.ensemble_support must be true or false, got "
                            f"{self.ensemble_support!r}")
        if not isinstance(self.cv_rollout, bool):
            raise UserError(f"optimizer.cv_rollout must be true or false, got "
                            f"{self.cv_rollout!r}")
        for key in ("cv_folds", "cv_candidates", "cv_max_add"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < (2 if key == "cv_folds" else 1):
                raise UserError(f"optimizer.{key} must be an integer of at least "
                                 f"{2 if key == 'cv_folds' else 1}, got {v!r}")
        if not self.cv_horizon > 0 or self.cv_edge < 0 or self.cv_t_min < 0 \
                or not 0 <= self.cv_gain < 1 or not 0 <= self.cv_agree <= 1:
            raise UserError(f"optimizer.cv_horizon must be > 0, cv_edge and cv_t_min >= 0 and "
                            f"cv_gain in [0, 1), cv_agree in [0, 1]; got {self.cv_horizon}, "
                            f"{self.cv_edge}, {self.cv_t_min}, {self.cv_gain}, {self.cv_agree}")
        for key in ("output_error", "output_error_swaps", "output_error_add",
                    "output_error_add_lagrangian", "output_error_prune"):
            if not isinstance(getattr(self, key), bool):
                raise UserError(f"optimizer.{key} must be true or false, got "
                                f"{getattr(self, key)!r}")
        for key in ("output_error_swaps", "output_error_add", "output_error_add_lagrangian",
                    "output_error_prune"):
            if getattr(self, key) and not self.output_error:
                raise UserError(f"optimizer.{key} needs optimizer.output_error=true")
        for key in ("output_error_swap_margin", "output_error_add_margin",
                    "output_error_prune_margin", "output_error_add_lagrangian_misfit"):
            m = getattr(self, key)
            if isinstance(m, bool) or not isinstance(m, (int, float)) or not m >= 0:
                raise UserError(f"optimizer.{key} must be a number >= 0, got {m!r}")
        for key in ("output_error_iters", "output_error_substeps"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise UserError(f"optimizer.{key} must be an integer of at least 1, got {v!r}")
        if isinstance(self.output_error_horizon, bool) or not isinstance(
                self.output_error_horizon, (int, float)) or not self.output_error_horizon > 0:
            raise UserError(f"optimizer.output_error_horizon must be a number > 0 (seconds), "
                            f"got {self.output_error_horizon!r}")
        hm = self.output_error_horizon_max
        if hm is not None and (isinstance(hm, bool) or not isinstance(hm, (int, float))
                               or not hm >= self.output_error_horizon):
            raise UserError(f"optimizer.output_error_horizon_max must be null or a number of "
                            f"at least output_error_horizon, got {hm!r}")
        if self.ensemble_support and not self.ensemble:
            raise UserError("optimizer.ensemble_support needs an ensemble: set "
                            "optimizer.ensemble to at least 2 (it is 0)")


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
    # With config.ensemble > 0 (see ensemble.py), per free term: the fraction of bagged
    # models that select it, and the spread of its coefficient over them (zeros included)
    inclusion_probability: dict[str, float] = field(default_factory=dict)
    ensemble_std: dict[str, float] = field(default_factory=dict)
    ensemble: "EnsembleResult | None" = None  # the whole ensemble outcome
    # the mass anchors (empty when none fixed the scale) and {coordinate: the term each
    # constraint was solved for}
    anchor: tuple = ()
    anchor_pivot: dict[str, str] = field(default_factory=dict)
    # the errors-in-variables re-estimate (fit's ``corrected``): {applied, change: {term:
    # corrected − uncorrected coefficient}} or {applied: False, reason}; empty when off
    eiv: dict = field(default_factory=dict)
    # the forward selection by cross-validated rollout error (config.cv_rollout; see
    # cv_rollout.py): {error_start, error, steps: [{term, t, error_before, error_after}],
    # tried: [{term, t, error}]}; empty when off
    cv_rollout: dict = field(default_factory=dict)
    # the output-error refinement (config.output_error; see output_error.py): {applied,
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


def resolve_known_terms(known: Mapping[str, float], lagrangian: Library,
                        rayleigh: Library | None, forces: ForceLibrary | None = None
                        ) -> dict[int, float]:
    """Map {term name: coefficient} to column indices of [Lagrangian | Rayleigh | forces]."""
    out: dict[int, float] = {}
    parts = [lib for lib in (lagrangian, rayleigh, forces) if lib is not None]
    for name, value in known.items():
        offset = 0
        for lib in parts:
            try:
                out[offset + lib.index(name)] = float(value)
                break
            except ValueError:
                offset += len(lib)
        else:
            raise UserError(
                f"known/anchor term {name!r} is not in the library (after hygiene); "
                f"Lagrangian terms: {', '.join(lagrangian.names)}"
                + (f"; dissipation terms: {', '.join(rayleigh.names)}" if rayleigh else "")
                + (f"; force terms: {', '.join(forces.names)}" if forces else ""))
    return out


def _segments(data: "Trajectories | Sequence[Trajectories]") -> list[Trajectories]:
    """Measured data come as segments of different lengths; simulated as one container."""
    segments = [data] if isinstance(data, Trajectories) else list(data)
    if not segments:
        raise ValueError("fit needs data: got an empty list of trajectories")
    n = segments[0].n_dof
    for k, seg in enumerate(segments):
        if not isinstance(seg, Trajectories):
            raise ValueError(f"data[{k}] is a {type(seg).__name__}, not Trajectories")
        if seg.n_dof != n:
            raise ValueError(f"data[{k}] has {seg.n_dof} coordinates, data[0] has {n}")
    return segments


def _validate(segments: list[Trajectories], n_columns: int, weak: bool = False,
              forces: ForceLibrary | None = None) -> None:
    for data in segments:
        if data.qd is None or (data.qdd is None and not weak):
            raise ValueError("fit needs velocities and accelerations: estimate them first "
                             "(Trajectories.qd / .qdd are None)")
        if forces is not None and forces.uses_inputs and data.u is None:
            raise ValueError(f"force terms use inputs {list(forces.inputs)} but the data "
                             f"have no input signals (Trajectories.u is None)")
    rows = sum(d.n_trajectories * d.n_samples * d.n_dof for d in segments)
    if rows < n_columns:
        raise DataError(f"fewer samples than candidate terms: {rows} equation rows "
                        f"(trajectories × samples × coordinates) for {n_columns} terms")


@dataclass
class ScaledProblem:
    """The column-scaled problem ½xᵀGx − bᵀx + ½c over the free terms (c = RMS(y)²), and
    what it takes to map a scaled solution back to physical coefficients.

    ``G`` ``(f, f)``, ``b`` ``(f,)``: scaled Gram matrix and right-hand side of the free terms;
    ``scale`` ``(f,)``: column RMS s_k (x_phys = x / s); ``free_idx``: positions of the free
    terms in [Lagrangian | Rayleigh]; ``c_known`` ``(m,)``: known coefficients (0 elsewhere);
    ``G_all``, ``b_all``, ``yy``: unscaled statistics of all m columns, for residuals.
    """

    G: torch.Tensor
    b: torch.Tensor
    c: float
    weights: torch.Tensor  # per-term L1 weight (0: unpenalised)
    excited: torch.Tensor  # terms with a nonzero column on the data
    L: float               # Lipschitz constant of the gradient, λ_max(G)
    rows: int
    rms_y: float
    scale: torch.Tensor
    free_idx: list[int]
    c_known: torch.Tensor
    G_all: torch.Tensor
    b_all: torch.Tensor
    yy: float
    lagrangian: Library
    rayleigh: Library | None
    condition: float = 1.0  # condition number of G (see IllConditionedWarning)
    forces: ForceLibrary | None = None
    # a mass anchor's column transform (see anchor.py): G, b are in its coordinates
    transform: "AnchorTransform | None" = None
    # per-group (trajectory or block) pieces of G and b, ``(g, f, f)`` and ``(g, f)``, summing
    # to them: set for cluster-robust t-statistics (FitConfig.t_test = "cluster")
    groups: "tuple[torch.Tensor, torch.Tensor] | None" = None
    # the per-sample admissibility constraint of every refit (None: unconstrained)
    admissibility: "Admissibility | None" = None

    @property
    def names(self) -> list[str]:
        return (self.lagrangian.names + (self.rayleigh.names if self.rayleigh is not None else [])
                + (self.forces.names if self.forces is not None else []))

    def coefficients(self, x: torch.Tensor) -> torch.Tensor:
        """Physical coefficients ``(m,)`` of all terms from a scaled free solution ``x``."""
        coef = self.c_known.clone()
        coef[self.free_idx] = x / self.scale
        return coef if self.transform is None else self.transform.coefficients(coef)

    def residual_rms(self, coef: torch.Tensor) -> float:
        """RMS of Θc − τ over all rows, for physical coefficients ``coef`` ``(m,)``."""
        r = float(coef @ (self.G_all @ coef) - 2 * self.b_all @ coef + self.yy)
        return math.sqrt(max(r, 0.0))

    def sigma(self, x: torch.Tensor) -> float:
        """RMS residual ‖Θx − y‖/√R."""
        return math.sqrt(max(float(x @ (self.G @ x) - 2 * self.b @ x + self.c), 0.0))

    @property
    def exact_rms(self) -> float:
        """Residual RMS below which a fit is exact to rounding: 1e-7 · RMS(y). (The residual
        is computed from the Gram form c − 2bᵀx + xᵀGx, whose cancellation limits it to about
        √ε · RMS(y) ≈ 1e-8 · RMS(y) in float64.)"""
        return 1e-7 * self.rms_y

    def bic(self, x: torch.Tensor) -> float:
        """Bayesian information criterion R log(RSS/R) + k log R of a refit.

        The RSS is floored at ``exact_rms``²: below that it is rounding, and every support
        that fits exactly should tie on the fit, so that the criterion picks the smallest.
        """
        rss = max(self.sigma(x) ** 2, self.exact_rms ** 2, 1e-300)
        return self.rows * math.log(rss) + int((x != 0).sum()) * math.log(self.rows)

    @property
    def lam_max(self) -> float:
        """Smallest λ for which x = 0 solves the lasso."""
        w = torch.where(self.weights > 0, self.weights, torch.ones_like(self.weights))
        return float((self.b.abs() / w).max())


def _kkt_solution(problem: ScaledProblem, lam: float, x: torch.Tensor,
                  max_moves: int | None = None) -> torch.Tensor | None:
    """The exact lasso minimiser, by active-set moves from ``x``, or None.

    On an active set A with signs s the stationarity condition is linear:
    G_AA z_A = b_A − λ w_A s_A. The point z (zero off A) minimises
    ½xᵀGx − bᵀx + λ Σ w_i |x_i| exactly when z keeps the signs s on A and every inactive
    gradient satisfies |(Gz − b)_i| ≤ λ w_i (the KKT conditions of the convex problem).
    From the iterate's own active set, a sign change moves to the first zero crossing on
    the segment towards z and drops that term; a violated inactive condition adds the worst
    term (Osborne, Presnell & Turlach's active-set step). None when that does not settle
    within ``max_moves`` moves (the proximal iterations then go on).
    """
    G, b, w = problem.G, problem.b, problem.weights
    x = x.clone()
    active = x != 0
    sign = torch.sign(x)
    slack = 1e-9 * max(float(b.abs().max()), 1e-300)
    max_moves = max_moves if max_moves is not None else 2 * int(active.sum()) + 10
    for _ in range(max_moves):
        act = torch.nonzero(active).flatten()
        if act.numel():
            try:
                z_a = torch.linalg.solve(G[act][:, act], b[act] - lam * w[act] * sign[act])
            except RuntimeError:  # singular on A: leave it to the proximal iterations
                return None
            if not bool(torch.isfinite(z_a).all()):
                return None
            # unpenalised terms (w = 0) may take either sign
            bad = (w[act] > 0) & (torch.sign(z_a) != sign[act])
            if bool(bad.any()):
                xa = x[act]
                frac = torch.where(bad, xa / (xa - z_a), torch.full_like(xa, math.inf))
                i = int(torch.argmin(frac))
                x[act] = xa + float(frac[i]) * (z_a - xa)
                x[act[i]] = 0.0
                active[act[i]] = False
                continue
            x = torch.zeros_like(x)
            x[act] = z_a
        g = G @ x - b
        viol = torch.where(active, torch.full_like(g, -math.inf), g.abs() - lam * w)
        j = int(torch.argmax(viol))
        if float(viol[j]) <= slack:
            return x
        active[j] = True
        sign[j] = -torch.sign(g[j])
    return None


_POLISH_EVERY = 10  # APGD iterations between attempts at the exact active-set solution


def _lasso(problem: ScaledProblem, lam: float, x0: torch.Tensor, config: FitConfig,
           callback: Callable | None) -> tuple[torch.Tensor, SolveInfo]:
    """A proximal method (APGD by default) on ½xᵀGx − bᵀx + ½c + λ Σ w_i |x_i|, step 1/L.

    Every ``_POLISH_EVERY`` iterations the active set and signs of the iterate are tried
    for the exact minimiser (:func:`_kkt_solution`); once they are right the solve ends
    there. The proximal iterations find the active set quickly, and the last digits of an
    ill-conditioned problem, which they approach slowly, come from one small linear solve.
    """
    G, b, c = problem.G, problem.b, problem.c
    x = nn.Parameter(x0.clone())
    opt = OPTIMIZERS[config.optimizer]([{"params": [x], "l1": lam * problem.weights}],
                                       lr=1.0 / problem.L)

    def closure():
        # The gradient of the quadratic is written out (one matvec) rather than taken by
        # autograd: the closure runs thousands of times and autograd would dominate.
        with torch.no_grad():
            Gx = G @ x
            x.grad = Gx - b
            return 0.5 * (x @ Gx) - b @ x + 0.5 * c

    names = problem.names
    exact: list[torch.Tensor] = []

    def hook(k, o):
        if callback is not None:
            with torch.no_grad():
                xs = x.detach()
                data_loss = float(0.5 * (xs @ (G @ xs)) - b @ xs + 0.5 * c)
                penalty = float(lam * (problem.weights * xs.abs()).sum())
                callback(1, {"iteration": k, "lam": lam, "lr": float(o.param_groups[0]["lr"]),
                             "data_loss": data_loss, "penalty": penalty,
                             "objective": data_loss + penalty, "active": int((xs != 0).sum()),
                             "coefficients": problem.coefficients(xs), "names": names})
        if config.polish and k % _POLISH_EVERY == 0:
            z = _kkt_solution(problem, lam, x.detach())
            if z is not None:
                exact.append(z)
                return True
        return False

    info = minimize(opt, closure, max_iter=config.max_iter, tol=config.tol, callback=hook)
    if exact:
        z = exact[0]
        info.converged = True
        info.objective = float(0.5 * (z @ (G @ z)) - b @ z + 0.5 * c
                               + lam * (problem.weights * z.abs()).sum())
        info.message = (f"exact minimiser on the active set ({int((z != 0).sum())} terms) "
                        f"at iteration {info.iterations}")
        return z.clone(), info
    return x.detach().clone(), info


def _phase1(problem: ScaledProblem, config: FitConfig, callback, history: list[dict]):
    """Candidate supports from the sparse phase, yielded as ``{"support", "lam", "info"}``
    (a generator, so that selection can stop the path early); appends to ``history``."""
    n = problem.b.shape[0]
    x = torch.zeros(n, dtype=problem.b.dtype, device=problem.b.device)
    lam_max = problem.lam_max
    if not lam_max > 0:
        # Θᵀy = 0: nothing to explain (constant signals, or inputs / known terms that are
        # all zero); the λ path would start at 0 and fail with an obscure message.
        raise DataError("the data carry no signal to fit: every library column is "
                        "orthogonal to the right-hand side (constant signals, or an all-zero "
                        "input / known term?); check that the coordinates move")
    floor = config.lambda_floor * lam_max
    if config.penalty == "fixed":
        x, info = _lasso(problem, float(config.lam), x, config, callback)
        history.append({"lam": float(config.lam), "sigma": problem.sigma(x),
                        "iterations": info.iterations, "active": int((x != 0).sum())})
        yield {"support": x != 0, "lam": float(config.lam), "info": info}
    elif config.penalty == "scaled_lasso":
        lam0 = math.sqrt(2 * math.log(max(n, 2)) / problem.rows)
        lam = max(problem.rms_y * lam0, floor)
        for _ in range(config.scaled_lasso_iters):
            x, info = _lasso(problem, lam, x, config, callback)
            sigma = problem.sigma(x)
            history.append({"lam": lam, "sigma": sigma, "iterations": info.iterations,
                            "active": int((x != 0).sum())})
            lam_new = max(sigma * lam0, floor)
            done = abs(lam_new - lam) <= 1e-3 * lam
            lam = lam_new
            if done:
                break
        yield {"support": x != 0, "lam": history[-1]["lam"], "info": info}
    else:  # "path": a geometric λ grid from λ_max down to the floor, warm-started
        n_lam = max(2, config.path_length)
        for lam in np.geomspace(lam_max, max(floor, 1e-300), n_lam)[1:]:
            x, info = _lasso(problem, float(lam), x, config, callback)
            history.append({"lam": float(lam), "sigma": problem.sigma(x),
                            "iterations": info.iterations, "active": int((x != 0).sum())})
            yield {"support": x != 0, "lam": float(lam), "info": info}
        # The λ = 0 end of the path: least squares on every excited term, then pruned.
        yield {"support": problem.excited.clone(), "lam": 0.0, "info": None}


def _refit(G: torch.Tensor, b: torch.Tensor, support: torch.Tensor, ridge: float) -> torch.Tensor:
    """Least squares on ``support`` (bool mask) of the scaled normal equations."""
    x = torch.zeros_like(b)
    idx = torch.nonzero(support).flatten()
    if idx.numel() == 0:
        return x
    A = G[idx][:, idx] + ridge * torch.eye(idx.numel(), dtype=G.dtype, device=G.device)
    try:
        sol = torch.linalg.solve(A, b[idx])
    except RuntimeError:  # singular on the support: minimum-norm least squares instead
        sol = torch.linalg.lstsq(A, b[idx].unsqueeze(-1), driver="gelsd").solution.squeeze(-1)
    x[idx] = sol
    return x


def refit(problem: ScaledProblem, support: torch.Tensor, ridge: float = 0.0,
          G: torch.Tensor | None = None, b: torch.Tensor | None = None
          ) -> torch.Tensor | None:
    """The refit on ``support`` of ``problem`` (or of the statistics ``G``, ``b`` in its
    scaling, e.g. one fold's): least squares under the problem's admissibility
    constraint, None when no admissible coefficients exist on the support."""
    G = problem.G if G is None else G
    b = problem.b if b is None else b
    if problem.admissibility is None:
        return _refit(G, b, support, ridge)
    return problem.admissibility.refit(problem, support, ridge, G=G, b=b)


def t_statistics(problem: ScaledProblem, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """t-statistics x̂_k / se_k of a least-squares refit on ``idx``.

    Without ``problem.groups``: se² = σ̂² (G⁻¹)_kk / R with σ̂² the residual variance on
    R − k degrees of freedom. Rows are not independent (windows overlap, derivative errors
    are smooth), so these are optimistic; t_min is a threshold on them, not a p-value.
    With groups (rows of one trajectory, or one block, are correlated; groups are not):
    the cluster-robust sandwich V = G⁻¹ (g/(g−1) Σ_g u_g u_gᵀ) G⁻¹ with the group scores
    u_g = G_g x − b_g (the pieces of G, b of group g), se² = V_kk.
    """
    G = problem.G[idx][:, idx]
    if problem.groups is not None:
        Gg, bg = problem.groups
        u = torch.einsum("gij,j->gi", Gg[:, idx][:, :, idx], x[idx]) - bg[:, idx]   # (g, k)
        g = u.shape[0]
        meat = u.T @ u * (g / max(g - 1, 1))
        bread = torch.linalg.pinv(G)
        var = torch.diagonal(bread @ meat @ bread).clamp_min(0.0)
    else:
        k = idx.numel()
        s2 = problem.sigma(x) ** 2 * problem.rows / max(problem.rows - k, 1)
        var = torch.diagonal(torch.linalg.pinv(G)).clamp_min(0.0) * s2 / problem.rows
    return x[idx] / torch.sqrt(var).clamp_min(torch.finfo(x.dtype).tiny)


def group_pieces(segments: Sequence[Trajectories], problem: ScaledProblem,
                 config: FitConfig, stats=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-group pieces of the scaled free problem: ``G_g`` ``(g, f, f)`` and ``b_g``
    ``(g, f)`` with Σ_g G_g = G and Σ_g b_g = b (the same transforms as scale_problem:
    anchor, known terms moved right, columns scaled). Groups as in the bootstrap;
    ``stats``: their :class:`~lsindy_torch.identification.ensemble.GroupStatistics`, when already built."""
    if stats is None:
        from .ensemble import group_statistics  # ensemble imports this module
        stats = group_statistics(segments, problem.lagrangian, problem.rayleigh,
                                 problem.forces, config)
    G, b = stats.gram, stats.rhs
    if problem.transform is not None:
        T = problem.transform.T.to(dtype=G.dtype, device=G.device)
        G = torch.einsum("ki,gkl,lj->gij", T, G, T)
        b = b @ T
    free = torch.as_tensor(problem.free_idx, device=G.device)
    R = problem.rows
    b_free = (b - torch.einsum("gij,j->gi", G, problem.c_known))[:, free] / R
    G_free = G[:, free][:, :, free] / R
    s = problem.scale
    return G_free / torch.outer(s, s), b_free / s


def _prune_refit(problem: ScaledProblem, support: torch.Tensor, config: FitConfig,
                 held: list | None = None) -> torch.Tensor | None:
    """Phase 2: least squares on the support, then drop terms contributing less than
    ``support_threshold`` · max(RMS(y), largest contribution) and refit, until the support
    is stable; then, if
    ``t_min`` is set, drop the least significant term while its |t| < t_min. None when the
    support has no admissible refit; ``held`` (a list) receives the free-term indices kept
    with |t| < t_min only because without them no refit is admissible."""
    # Unpenalised terms (a learned input gain, an effect the diagnosis added) are kept:
    # they are in the model by decision, not by selection.
    keep = (problem.weights == 0) & problem.excited
    support = (support & problem.excited) | keep
    x = refit(problem, support, config.refit_ridge)
    if x is None:  # no admissible model on this support: not a candidate
        return None
    threshold = None
    for _ in range(config.max_refit_passes):
        if threshold is None:
            # Relative to the larger of RMS(y) and the largest term's contribution: with a
            # known input, y = τ can be much smaller than the terms that balance each other.
            big = float(x.abs().max()) if x.numel() else 0.0
            threshold = config.support_threshold * max(problem.rms_y, big)
        new_support = ((x.abs() > threshold) & support) | keep
        if bool((new_support == support).all()):
            break
        x_new = refit(problem, new_support, config.refit_ridge)
        if x_new is None:  # the small terms keep the model admissible: they stay
            break
        support, x = new_support, x_new
    if config.t_min is not None:
        # terms whose removal leaves no admissible model are needed, whatever their t
        needed = torch.zeros_like(support)
        while bool(support.any()):
            idx = torch.nonzero(support).flatten()
            t = t_statistics(problem, x, idx).abs()
            t = torch.where(keep[idx] | needed[idx], torch.full_like(t, math.inf), t)
            j = int(torch.argmin(t))
            if (float(t[j]) >= config.t_min or not math.isfinite(float(t[j]))
                    or problem.sigma(x) <= problem.exact_rms):
                break
            trial = support.clone()
            trial[idx[j]] = False
            x_new = refit(problem, trial, config.refit_ridge)
            if x_new is None:
                needed[idx[j]] = True
                continue
            support, x = trial, x_new
        if held is not None:
            held.extend(int(k) for k in torch.nonzero(needed & support).flatten())
    return torch.where(support, x, torch.zeros_like(x))


def _select(problem: ScaledProblem, candidates, config: FitConfig, callback=None
            ) -> tuple[torch.Tensor, dict, list[dict]]:
    """Phase 2 on every candidate support; the refit with the lowest BIC wins (ties go to
    the earlier, sparser end of the path). A refit that fits exactly (to rounding) ends the
    path: every later, larger support can only tie; so do ``path_patience`` consecutive
    candidates that refit to one support (the path has settled)."""
    best, seen, last, repeats = None, [], None, 0
    for cand in candidates:
        t0 = time.perf_counter()
        held: list[int] = []
        x_c = _prune_refit(problem, cand.pop("support"), config, held)
        cand["refit_s"] = time.perf_counter() - t0
        if held:
            cand["held_by_admissibility"] = [problem.names[problem.free_idx[k]] for k in held]
        if x_c is None:
            cand.update(n_terms=None, bic=None, admissible=False)
            seen.append(cand)
            continue
        score = problem.bic(x_c)
        cand.update(n_terms=int((x_c != 0).sum()), bic=score)
        seen.append(cand)
        if callback is not None:
            callback(2, {"candidate": len(seen) - 1, "lam": cand["lam"],
                         "data_loss": 0.5 * problem.sigma(x_c) ** 2, "active": cand["n_terms"],
                         "bic": score, "coefficients": problem.coefficients(x_c),
                         "names": problem.names})
        if best is None or score < best[0] - 1e-9 * abs(best[0]):
            best = (score, x_c, cand)
        if problem.sigma(x_c) <= problem.exact_rms:
            break
        support = tuple(torch.nonzero(x_c).flatten().tolist())
        repeats = repeats + 1 if support == last else 1
        last = support
        if config.path_patience and repeats >= config.path_patience:
            break
    if best is None:
        raise InadmissibleError(
            "no support of the library gives a physically admissible model on these data "
            "(a mass matrix ∂²L/∂q̇² positive definite at every sample, with a margin of "
            "1e-3 of the anchor's mass, and dissipative Rayleigh forces): the library needs "
            "a kinetic term in every coordinate's velocity, and the anchor must fix the "
            "scale (optimizer.admissible=false fits without the constraint)")
    return best[1], best[2], seen


class InadmissibleError(DataError):
    """No coefficients on any candidate support make an admissible model: the library or
    the anchor cannot describe a physical system on these data (a user can fix that)."""


def _support_spread(problem: ScaledProblem, x: torch.Tensor) -> tuple[float, float]:
    """(condition number of G on the support of ``x``, max |x̃_k| / RMS(y)): x̃_k is the
    RMS generalised force of term k (columns are scaled to unit RMS)."""
    idx = torch.nonzero(x).flatten()
    if idx.numel() == 0:
        return 1.0, 0.0
    ev = torch.linalg.eigvalsh(0.5 * (problem.G[idx][:, idx] + problem.G[idx][:, idx].T))
    cond = math.inf if float(ev[0]) <= 0 else float(ev[-1] / ev[0])
    return cond, float(x[idx].abs().max()) / max(problem.rms_y, 1e-300)


def model_from_coefficients(problem: ScaledProblem, coef: torch.Tensor) -> LagrangianModel:
    """The model of physical coefficients ``coef`` ``(m,)`` over ``problem``'s libraries."""
    p = len(problem.lagrangian)
    h = len(problem.rayleigh) if problem.rayleigh is not None else 0
    return LagrangianModel(problem.lagrangian, problem.rayleigh, coef[:p].cpu(),
                           coef[p:p + h].cpu(), dtype=coef.dtype, forces=problem.forces,
                           F=coef[p + h:].cpu() if problem.forces is not None else None)


def _corrected_refit(problem: ScaledProblem, corrected, x: torch.Tensor, config: FitConfig
                     ) -> tuple[torch.Tensor, dict]:
    """The selected support ``x != 0`` re-estimated from ``corrected`` normal equations (the
    errors-in-variables correction of :mod:`lsindy_torch.identification.eiv`), in ``problem``'s scaling;
    ``x`` unchanged where the corrected Gram is not positive definite on the support."""
    m = problem.c_known.numel()
    free = set(problem.free_idx)
    known_idx = {k: float(problem.c_known[k]) for k in range(m) if k not in free}
    pc = scale_problem(corrected, problem.lagrangian, problem.rayleigh, problem.forces,
                       known_idx, [], config, warn=False, transform=problem.transform)
    support = x != 0
    idx = torch.nonzero(support).flatten()
    if idx.numel() == 0:
        return x, {"applied": False, "reason": "empty support"}
    ev = torch.linalg.eigvalsh(pc.G[idx][:, idx])
    if float(ev.min()) <= 1e-10 * float(ev.max().clamp_min(1e-300)):
        return x, {"applied": False, "reason": f"corrected Gram not positive definite on the "
                                               f"support (least eigenvalue {float(ev.min()):.3g})"}
    pc.admissibility = problem.admissibility
    x_c = refit(pc, support, config.refit_ridge)
    if x_c is None:
        return x, {"applied": False, "reason": "no admissible model on the support from the "
                                               "corrected normal equations"}
    x_c = x_c / pc.scale * problem.scale
    names = problem.names
    before, after = problem.coefficients(x), problem.coefficients(x_c)
    change = {names[k]: float(after[k] - before[k]) for k in range(m)
              if float(before[k]) != float(after[k])}
    return x_c, {"applied": True, "change": change}


def normal_equations(segments: list[Trajectories], lagrangian: Library,
                     rayleigh: Library | None, forces: ForceLibrary | None,
                     config: FitConfig):
    """ΘᵀΘ, Θᵀτ, τᵀτ over every segment, in the configured form (weak or strong)."""
    dtype = getattr(torch, config.dtype)
    device = torch.device(config.device)
    total = None
    for data in segments:
        if config.formulation == "weak":
            form = WeakForm(config.weak_window, config.weak_stride, config.weak_power)
            ne = accumulate_weak_normal_equations(lagrangian, rayleigh, data, form, dtype,
                                                  device, forces=forces,
                                                  chunk_size=config.chunk_size)
        else:
            as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
            extra = None
            if forces is not None and len(forces):
                u = as_t(data.flat_inputs()) if data.u is not None else None
                t = as_t(data.flat("t"))
                q, qd = as_t(data.flat("q")), as_t(data.flat("qd"))
                extra = lambda sl: forces.columns(q[sl], qd[sl], None if u is None else u[sl],
                                                  t[sl])
            ne = accumulate_normal_equations(
                lagrangian, rayleigh, as_t(data.flat("q")), as_t(data.flat("qd")),
                as_t(data.flat("qdd")), as_t(data.flat("tau")) if data.tau is not None else None,
                chunk_size=config.chunk_size, forces=extra,
                held=as_t(data.flat("held")) if data.held is not None else None)
        total = ne if total is None else total.merge(ne)
    return total


def _problem_inputs(data: "Trajectories | Sequence[Trajectories]", lagrangian: Library,
                    rayleigh: Library | None, known: Mapping[str, float], config: FitConfig,
                    unpenalized: tuple[str, ...] = (), forces: ForceLibrary | None = None,
                    anchor: MassAnchor | None = None):
    """Validate the data against the libraries and resolve known / unpenalised terms.

    Returns ``(segments, forces, known_idx, unpen_idx)``: the data as a list of
    :class:`Trajectories`, ``forces`` (None when empty), {column: coefficient} of the known
    terms and the columns exempt from the L1 penalty, in [Lagrangian | Rayleigh | forces].
    """
    segments = _segments(data)
    forces = forces if forces is not None and len(forces) else None
    p = len(lagrangian)
    h = len(rayleigh) if rayleigh is not None else 0
    m = p + h + (len(forces) if forces is not None else 0)
    _validate(segments, m, config.formulation == "weak", forces)
    if all(d.tau is None for d in segments) and not known and not as_anchors(anchor):
        raise UserError("passive data fix L only up to a scale: anchor it with a known term "
                        "(known={'theta_dot**2': 0.5}, say), a mean mass "
                        "(anchor=MassAnchor('theta', 1.0)), a known input tau, or the gain "
                        "of a measured input (known={'u @ x': 1.0})")
    known_idx = resolve_known_terms(known, lagrangian, rayleigh, forces)
    unpen = resolve_known_terms({n: 0.0 for n in unpenalized}, lagrangian, rayleigh, forces)
    return segments, forces, known_idx, list(unpen)


def anchor_transform(anchor: "MassAnchor | Sequence[MassAnchor] | None",
                     segments: Sequence[Trajectories],
                     lagrangian: Library, n_columns: int, known_idx: Mapping[int, float],
                     config: FitConfig) -> tuple["AnchorTransform | None", dict[int, float]]:
    """The mass anchors' column transform (None without one) and ``known_idx`` with their
    pivots added (fixed in the transformed coordinates; see anchor.py)."""
    known_idx = dict(known_idx)
    if not as_anchors(anchor):
        return None, known_idx
    coordinates = segments[0].coordinates
    tr = AnchorTransform.build(anchor, lagrangian, n_columns, segments, coordinates,
                               config.chunk_size, getattr(torch, config.dtype),
                               torch.device(config.device))
    for pivot, value in zip(tr.pivots, tr.values.tolist()):
        if pivot in known_idx:
            raise ValueError(f"anchor: the pivot {lagrangian.names[pivot]!r} is also a known "
                             f"term; give the mass anchor another pivot or drop it from known")
        known_idx[pivot] = value
    return tr, known_idx


def scale_problem(ne, lagrangian: Library, rayleigh: Library | None,
                  forces: ForceLibrary | None, known_idx: Mapping[int, float],
                  unpen_idx: Sequence[int], config: FitConfig, warn: bool = True,
                  transform: "AnchorTransform | None" = None) -> ScaledProblem:
    """The column-scaled problem from normal equations ``ne`` (ΘᵀΘ ``(m, m)``, Θᵀτ ``(m,)``,
    τᵀτ over ``ne.n_rows`` rows R): G = ΘᵀΘ/R etc., known terms moved right, columns
    scaled to unit RMS (see the module doc). ``warn``: run the condition check (it warns
    with :class:`IllConditionedWarning`); off, the condition number is not computed.
    ``transform``: a mass anchor's (see :func:`anchor_transform`, whose ``known_idx`` holds
    its pivot); the regression is then over its transformed columns."""
    dtype = getattr(torch, config.dtype)
    device = torch.device(config.device)
    m = ne.gram.shape[0]
    free = torch.tensor([k not in known_idx for k in range(m)], device=device)
    R = ne.n_rows
    raw = (ne.gram / R, ne.rhs / R)  # physical columns, for residuals of physical coefficients
    if transform is not None:
        ne = transform.normal_equations(ne)
    G_all, b_all, yy = ne.gram / R, ne.rhs / R, ne.yy / R
    c_known = torch.zeros(m, dtype=dtype, device=device)
    for k, v in known_idx.items():
        c_known[k] = v
    # Moving known terms to the right: y = τ − Θ_K c_K, expressed through the Gram blocks.
    b_free = (b_all - G_all @ c_known)[free]
    yy_free = yy - 2 * b_all @ c_known + c_known @ (G_all @ c_known)
    G = G_all[free][:, free]
    scale = torch.sqrt(torch.clamp(torch.diagonal(G), min=0.0))
    excited = scale > 1e-12 * max(float(scale.max()), 1e-300)
    scale = torch.where(excited, scale, torch.ones_like(scale))
    Gs = G / torch.outer(scale, scale)
    bs = b_free / scale
    rms_y = math.sqrt(max(float(yy_free), 0.0))
    free_idx = torch.nonzero(free).flatten().tolist()
    weights = torch.ones(len(free_idx), dtype=dtype, device=device)
    for k in unpen_idx:
        if k in free_idx:
            weights[free_idx.index(k)] = 0.0
    weights = torch.where(excited, weights, torch.ones_like(weights))

    L = lipschitz_constant(Gs)
    names = (lagrangian.names + (rayleigh.names if rayleigh is not None else [])
             + (forces.names if forces is not None else []))
    # stacklevel 4: the warning points at the caller of build_problem (fit, say)
    cond = (_condition_check(Gs, [names[k] for k in free_idx], config.condition_limit, 4)
            if warn else math.nan)
    return ScaledProblem(Gs, bs, float(yy_free), weights, excited, L, R, rms_y, scale,
                         free_idx, c_known, raw[0], raw[1], float(yy), lagrangian, rayleigh,
                         cond, forces, transform)


def admissibility_for(segments: Sequence[Trajectories], problem: ScaledProblem,
                      anchor: "MassAnchor | Sequence[MassAnchor] | None", config: FitConfig
                      ) -> Admissibility:
    """The admissibility constraint of ``problem`` on the samples of ``segments``, with
    m_ref the anchor's mass: the least mean mass of the mass anchors, else the mean largest
    eigenvalue of the known terms' mass matrix, else (a known input fixed the scale) that
    of the least squares on every term (see admissibility.py)."""
    adm = Admissibility.build(segments, problem.lagrangian, problem.rayleigh,
                              dtype=getattr(torch, config.dtype),
                              device=torch.device(config.device))
    anchors = as_anchors(anchor)
    if anchors:
        adm.m_known = min(a.value for a in anchors)
    elif len(adm.kinetic):
        known = torch.zeros_like(problem.c_known)
        p = len(problem.lagrangian)
        known[:p] = problem.c_known[:p]
        m_known = float(torch.linalg.eigvalsh(adm.mass(known))[:, -1].mean())
        adm.m_known = m_known if m_known > 0 else None
    adm.set_reference(problem)
    return adm


def build_problem(data: "Trajectories | Sequence[Trajectories]", lagrangian: Library,
                  rayleigh: Library | None, known: Mapping[str, float], config: FitConfig,
                  unpenalized: tuple[str, ...] = (), timings: dict | None = None,
                  forces: ForceLibrary | None = None, anchor: MassAnchor | None = None
                  ) -> ScaledProblem:
    """Stages validate → build Θ (as normal equations) → move known terms right → scale."""
    timings = {} if timings is None else timings
    segments, forces, known_idx, unpen = _problem_inputs(data, lagrangian, rayleigh, known,
                                                         config, unpenalized, forces, anchor)
    m = (len(lagrangian) + (len(rayleigh) if rayleigh is not None else 0)
         + (len(forces) if forces is not None else 0))
    t0 = time.perf_counter()
    stats = None
    if config.t_test == "cluster" and config.t_min is not None:
        # The cluster-robust t-statistics need every group's normal equations: build those
        # and sum them, rather than building Θ twice.
        from .ensemble import group_statistics  # ensemble imports this module
        stats = group_statistics(segments, lagrangian, rayleigh, forces, config)
        ne = NormalEquations(stats.gram.sum(0), stats.rhs.sum(0), stats.yy.sum(),
                             int(stats.n_rows.sum()))
    else:
        ne = normal_equations(segments, lagrangian, rayleigh, forces, config)
    if config.formulation == "weak" and ne.n_rows < m:
        raise DataError(f"fewer weak-form rows than candidate terms: {ne.n_rows} rows "
                        f"(windows × coordinates) for {m} terms; shorten weak_window")
    transform, known_idx = anchor_transform(anchor, segments, lagrangian, m, known_idx, config)
    timings["theta"] = time.perf_counter() - t0
    problem = scale_problem(ne, lagrangian, rayleigh, forces, known_idx, unpen, config,
                            transform=transform)
    if config.admissible:
        t0 = time.perf_counter()
        problem.admissibility = admissibility_for(segments, problem, anchor, config)
        timings["admissibility"] = time.perf_counter() - t0
    if stats is not None:
        t0 = time.perf_counter()
        problem.groups = group_pieces(segments, problem, config, stats)
        timings["groups"] = time.perf_counter() - t0
    return problem


def fit(data: "Trajectories | Sequence[Trajectories]", lagrangian: Library,
        rayleigh: Library | None = None, known: Mapping[str, float] | None = None,
        config: FitConfig | None = None, unpenalized: tuple[str, ...] = (),
        callback: Callable | None = None, forces: ForceLibrary | None = None,
        anchor: MassAnchor | None = None, corrected=None,
        measured: "Trajectories | Sequence[Trajectories] | None" = None) -> FitResult:
    """Identify L and D from trajectories with estimated (or exact) q̇, q̈.

    Args:
        data: trajectories with ``qd`` (and ``qdd`` for the strong form), or a list of them
            (measured segments of different lengths); ``tau`` (known generalised forces)
            makes the problem active (Eq. 14), otherwise it is passive (Eq. 13) and
            ``known`` must anchor the scale (a known force gain does too).
        forces: optional generalised-force candidates (inputs with unknown gain, effects
            that are neither in L nor in D), learned as the model's ``F``.
        lagrangian, rayleigh: candidate libraries (cleaned here unless ``config.hygiene`` is off).
        known: {term name: coefficient} of known terms, moved to the right-hand side (Eq. 15):
            the passive anchor, or any partial prior knowledge.
        unpenalized: free terms that the L1 penalty must not shrink.
        anchor: a :class:`~lsindy_torch.regression.anchor.MassAnchor` (or one per coordinate, a
            sequence): the scale fixed by a mean generalised mass over the data instead of
            (or besides) known terms.
        corrected: noise-corrected normal equations of the same libraries and form
            (:func:`lsindy_torch.identification.eiv.simex_normal_equations`): the support is selected on
            ``data`` as usual, then its coefficients are re-estimated from these
            (``FitResult.eiv`` says whether, and by how much). The bootstrap uncertainties
            and the ensemble stay those of the uncorrected rows.
        measured: the measured signals behind ``data`` (same trajectories, before
            smoothing): the targets of the output-error refinement (``config.output_error``),
            whose q̇ is fitted too when it was measured; None: ``data``'s q.
        callback: ``callback(phase, info)``, for monitoring. Phase 1 calls it after every
            solver iteration with ``info`` = {iteration, lam, lr, data_loss, penalty, objective,
            active, coefficients (physical, all terms, ``(m,)``), names}; phase 2 after each
            candidate refit with {candidate, lam, data_loss, active, bic, coefficients, names}.
    """
    config = config or FitConfig()
    config.validate()
    known = dict(known or {})
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    t0 = t_start
    report = None
    if config.hygiene:
        lagrangian, rayleigh, report = clean_library(lagrangian, rayleigh,
                                                     n_states=config.hygiene_states,
                                                     seed=config.seed)
    timings["library"] = time.perf_counter() - t0
    problem = build_problem(data, lagrangian, rayleigh, known, config, unpenalized, timings,
                            forces, anchor)
    t0 = time.perf_counter()
    history: list[dict] = []
    x, chosen, candidates = _select(problem, _phase1(problem, config, callback, history), config,
                                    callback)
    lam, sigma, info = chosen["lam"], problem.sigma(x), chosen.get("info")
    # The sparse phase and the refits interleave (the path stops at an exact refit); the
    # refits are timed per candidate inside _select.
    timings["refit"] = sum(c.pop("refit_s") for c in candidates)
    timings["solve"] = time.perf_counter() - t0 - timings["refit"]
    cv = {}
    if config.cv_rollout:
        t0 = time.perf_counter()
        from .cv_rollout import rollout_forward  # it imports this module
        x, cv = rollout_forward(problem, x, _segments(data), config)
        sigma = problem.sigma(x)
        timings["cv_rollout"] = time.perf_counter() - t0
    eiv = {}
    if corrected is not None:
        x, eiv = _corrected_refit(problem, corrected, x, config)
        sigma = problem.sigma(x)
    oe = {}
    if config.output_error:
        t0 = time.perf_counter()
        from .output_error import output_error_refit  # it imports cv_rollout, which imports this
        x, oe = output_error_refit(problem, x, _segments(data),
                                   None if measured is None else _segments(measured), config)
        sigma = problem.sigma(x)
        timings["output_error"] = time.perf_counter() - t0

    coef = problem.coefficients(x)
    model = model_from_coefficients(problem, coef)
    names = problem.names
    ens = None
    if config.ensemble:
        t0 = time.perf_counter()
        from .ensemble import ensemble_fit  # ensemble imports this module
        # The libraries are already cleaned; the draws reuse this fit's settings.
        ens = ensemble_fit(data, problem.lagrangian, problem.rayleigh, known,
                           replace(config, hygiene=False), unpenalized, problem.forces,
                           anchor=anchor)
        ens.single_fit_terms = {names[k]: float(coef[k]) for k in range(len(names))
                                if coef[k] != 0}
        if config.ensemble_support:
            # The stability-selected support, refit on all data, replaces the BIC fit.
            coef = ens.coefficients.to(dtype=coef.dtype, device=coef.device)
            x = coef[problem.free_idx] * problem.scale
            sigma = problem.sigma(x)
            model = ens.model
        timings["ensemble"] = time.perf_counter() - t0
    std: dict[str, float] = {}
    if oe.get("applied") and oe.get("std"):
        # the refined coefficients' own (Gauss–Newton) uncertainties stand for the
        # regression's bootstrap, which is then not drawn
        std = dict(oe["std"])
    elif config.bootstrap:
        t0 = time.perf_counter()
        from ..regression.rows import coefficient_std  # rows imports weak_form/euler_lagrange only
        std = coefficient_std(_segments(data), model, known, config, config.bootstrap,
                              config.seed, transform=problem.transform)
        timings["uncertainty"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    tr = problem.transform
    pivots = ({a.coordinate: names[p] for a, p in zip(tr.anchors, tr.pivots)}
              if tr is not None else {})
    admissible = (problem.admissibility.report(coef).as_dict()
                  if problem.admissibility is not None else {})
    if admissible:
        # terms the t-test would drop but admissibility needs: the data alone do not
        # hold the kinetic energy up
        admissible["held_terms"] = [n for n in chosen.get("held_by_admissibility", [])
                                    if coef[names.index(n)] != 0]
    support_condition, contribution = _support_spread(problem, x)
    return FitResult(model=model, hygiene=report, known=known, anchor=as_anchors(anchor),
                     anchor_pivot=pivots, lam=lam, sigma_hat=sigma,
                     residual_rms=problem.residual_rms(coef), phase1=info,
                     support=[names[k] for k in range(len(names)) if coef[k] != 0],
                     timings=timings, history=history, candidates=candidates,
                     condition=problem.condition, coefficient_std=std,
                     inclusion_probability=dict(ens.inclusion_probability) if ens else {},
                     ensemble_std=dict(ens.std) if ens else {}, ensemble=ens, eiv=eiv,
                     cv_rollout=cv, output_error=oe, admissibility=admissible,
                     support_condition=support_condition, contribution_ratio=contribution)
