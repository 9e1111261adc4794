# Forward selection by cross-validated rollout error (FitConfig.cv_rollout,
# identification/cv_rollout.py): dropped terms offered back, kept when they lower it. On by default; cv_rollout=none: off.
enabled: true
folds: 5                 # folds of trajectories for that rollout error
horizon: 2.0             # [s] rollout windows, back to back from `edge` s into each trajectory
edge: 0.3
t_min: 3.0               # only terms with |t| >= t_min (the `candidates` largest) are tried
candidates: 5
gain: 0.05               # a term is kept when the rollout error falls by more than this fraction
agree: 0.6               # ... and in at least this fraction of the held-out rollout windows
max_add: 3
