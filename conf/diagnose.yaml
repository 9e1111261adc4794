# lsindy-diagnose: fit the declared model, screen the catalogue of missing effects against
# the held-out residual, add the best significant one, refit; repeat until nothing is left.
# Simulated:  lsindy-diagnose system=single_pendulum system.params.damping_kind=coulomb
# Measured:   lsindy-diagnose data=multiarm_single anchor='{th1_dot**2: 0.0016654}'
defaults:
  - system: single_pendulum   # simulated data (ignored when data is measured)
  - data: paper               # or a measured option: multiarm_single, cartpole_real, measured
  - library: paper
  - noise: gaussian
  - derivative: savgol
  - optimizer: apgd
  - regression: default
  - selection: default
  - cv_rollout: none          # the loop's fits are regression fits (output_error.enabled=true:
  - output_error: none        # the final model refined by output error, see below)
  - ensemble: default
  - uncertainty: default
  - eiv: none
  - _self_

seed: 0
mode: passive
anchor: auto   # auto: the true kinetic term (simulated) / the first input gain = 1 (measured)
known: {}
device: cpu
# torch intra-op threads (null: one, unless OMP_NUM_THREADS says otherwise; the loop's many
# small ops wait on each other across threads, see BENCHMARKS.md, "Diagnosis")
threads: null
dtype: float64
# true: a user error (bad config, data or checkpoint) shows its traceback too (as does
# HYDRA_FULL_ERROR=1); by default it is one line, error: <message>, with exit code 2
debug: false
# measured inputs acting on a coordinate: {column: {coordinate: <name>, gain: learn | value}}
inputs: {}
# the declared model: viscous damping only (the diagnosis looks for the rest)
library:
  rayleigh:
    powers: [1]
    rates: absolute
# iid t-statistics in the backward elimination: the screen and its held-out rules were
# built on them (with cluster, a pendulum's undeclared cubic stiffness hides behind library
# terms the declared fit keeps; see lsindy_torch/diagnosis/run.py)
selection:
  t_test: iid
# errors-in-variables correction of every fit in the loop (lsindy_torch/identification/eiv.py), as for
# lsindy-train: draws re-noised copies of the training signals (0: off); sigma_q / sigma_qd
# null: the noise level estimated from the data. On the simulated single pendulum with
# Coulomb friction at σ = 1e-2 on q it moves the coefficient towards the truth (mean error
# over five seeds −5.8 % → −3.7 %; tests/test_diagnose.py)
# (off here: eiv=none in the defaults above; eiv.draws=10 turns it on)
data:
  n_validation: 4   # simulated: extra trajectories held out for the screening and rollouts
diagnose:
  max_steps: 4
  min_gain: 0.1       # an effect must explain this fraction of the held-out residual
  effects: null       # null: the whole catalogue (see lsindy_torch.diagnosis.EFFECT_NAMES)
  user_effects: []    # [{name, coordinate, kind: force|lagrangian|rayleigh, expr, dissipative}]
  delays: [1, 2, 3]   # input delays tried, in samples
  saturation_levels: [0.5, 0.8]  # input saturation levels tried, as fractions of the input's largest |u|
  horizon: 2.0        # validation rollout horizon [s]
  rollout_edge: 0.3   # rollouts start this far [s] into each validation segment (q̇ at an end point is the smoother's worst)
  rollout_start: smoothed  # smoothed: from the smoother's state; fitted: the state whose rollout fits the first rollout_start_window s of q best
  rollout_start_window: 0.5
  band: null          # rollout tolerance; null: 10 % of each coordinate's range
  rollout_method: rk4
  n_boot: 200
  seed: 0
  spectrum_peaks: true
  drop_rest: true     # cut out intervals at rest (stuck): see lsindy_torch/diagnosis/rest.py
  rest_k: 6.0
  max_tries: 3        # significant candidates refitted per step until one improves the held-out residual
  rollout_tolerance: 0.02  # a refit may raise the held-out rollout error by at most this fraction
  residual_tolerance: 0.1  # ... and no coordinate's held-out residual by more than this fraction
  residual_floor: 1.0e-3  # held-out residual RMS / model force RMS below which nothing is screened

hydra:
  run:
    dir: outputs/diagnose/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
