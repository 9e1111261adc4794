"""The settings of every identification stage, :class:`FitConfig` (flat; none is tuned per
system). ``lsindy-train``'s ``optimizer.*`` keys are its fields
(:func:`lsindy_torch.runs.setup.fit_config_from`)."""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import UserError
from ..optim import OPTIMIZERS

__all__ = ["FitConfig"]


@dataclass
class FitConfig:
    """Settings of :func:`~lsindy_torch.identification.fit.fit`; none of them is tuned per
    system."""

    optimizer: str = "apgd"
    max_iter: int = 5000
    tol: float = 1e-6
    # finish each lasso solve with the exact active-set minimiser once the proximal
    # iterations have found its active set (see selection.kkt_solution); False: iterate to tol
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
    # t-statistic |x̂_k| / se_k is below t_min (None: off). See selection.prune_refit.
    t_min: float | None = 10.0
    # the standard errors behind those t-statistics: "iid" (rows independent: optimistic,
    # since windows overlap and derivative errors are smooth) or "cluster" (a sandwich
    # estimate over groups of rows, trajectories or blocks of them, see selection.t_statistics)
    t_test: str = "cluster"
    refit_ridge: float = 0.0
    max_refit_passes: int = 10
    # clean the candidate libraries first (regression/hygiene.py); a caller that cleaned
    # them already passes fit its report (``cleaned``) instead of turning this off
    hygiene: bool = True
    # "strong": Θ from (q, q̇, q̈) sample by sample; "weak": integrated against test functions
    # over windows (q̈ never used; see regression/weak_form.py)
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
