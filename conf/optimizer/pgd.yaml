# Proximal solver for the sparse phase; the L1 weight is chosen from the data.
name: pgd
penalty: path            # path (λ grid + BIC on refits) | scaled_lasso | fixed
lam: null                # λ on the column-scaled problem when penalty=fixed
path_length: 10
lambda_floor: 1.0e-4
support_threshold: 1.0e-3
t_min: 10.0              # backward elimination of refit terms with |t| < t_min (null: off)
t_test: cluster          # standard errors of those t: cluster (sandwich over trajectories) | iid rows
formulation: weak        # weak: integrated over test-function windows (no q̈); strong: per sample
weak_window: 0.6         # [s] window of the test functions (1 - s²)^weak_power
weak_stride: null        # [s] between windows; null: half a window
weak_power: 4
refit_ridge: 0.0
max_iter: 5000
polish: true             # end each lasso solve with the exact active-set minimiser
tol: 1.0e-6
hygiene: true
admissible: true         # every refit constrained to a positive definite mass matrix and dissipative D on the data (identification/admissibility.py)
condition_limit: 1.0e10   # warn (IllConditionedWarning) above this condition number of the scaled Gram
bootstrap: 200           # block-bootstrap draws over trajectories for coefficient_std (0: off)
ensemble: 0              # bagged fits for inclusion probabilities (0: off; see docs/ensemble.md)
ensemble_threshold: 0.8  # stability selection: keep terms selected in at least this fraction
ensemble_support: false  # true: the final support is the stability-selected one
cv_rollout: false        # true: offer dropped terms back, kept when they lower the cross-validated rollout error (identification/cv_rollout.py)
cv_folds: 5              # folds of trajectories for that rollout error
cv_horizon: 2.0          # [s] rollout windows, back to back from cv_edge s into each trajectory
cv_edge: 0.3
cv_t_min: 3.0            # only terms with |t| >= cv_t_min (the cv_candidates largest) are tried
cv_candidates: 5
cv_gain: 0.05            # a term is kept when the rollout error falls by more than this fraction
cv_agree: 0.6             # ... and in at least this fraction of the held-out rollout windows
cv_max_add: 3
output_error: false      # true: refine the selected coefficients by fitting the model's trajectories to the measured samples (identification/output_error.py)
output_error_horizon: 0.5  # [s] first windows, each with its own initial state; then doubled
output_error_horizon_max: null  # [s] up to this (null: whole trajectories)
output_error_iters: 30     # Levenberg–Marquardt iterations at most
output_error_substeps: 1   # RK4 steps per sample interval
output_error_swaps: false  # true: test each selected damping law against the other powers of its rate by output error
output_error_swap_margin: 10.0  # ... kept when the cost (noise units) falls by more than this
output_error_add: false    # true: on a rate with no damping law, add the law that lowers the output-error cost most
output_error_add_margin: 10.0  # ... when it falls by more than this
output_error_add_lagrangian: false  # true: add the excluded Lagrangian term that lowers the output-error cost most (margin as above), repeatedly
output_error_add_lagrangian_misfit: 1.1  # ... only when the cost per sample (noise units) is above this; a right model has about 1
output_error_prune: false  # true: drop selected terms whose removal raises the output-error cost by less than the margin
output_error_prune_margin: 10.0
