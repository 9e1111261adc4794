# The support and its refits (FitConfig.selection).
support_threshold: 1.0e-3
t_min: 10.0              # backward elimination of refit terms with |t| < t_min (null: off)
t_test: cluster          # standard errors of those t: cluster (sandwich over trajectories) | iid rows
refit_ridge: 0.0
max_refit_passes: 10
admissible: true         # every refit constrained to a positive definite mass matrix and dissipative D on the data (identification/admissibility.py)
