system:
  name: single_pendulum
  params:
    m: 1.0
    l: 1.0
    g: 9.81
    damping: 0.18
    damping_kind: viscous
  initial_conditions: null
  library:
    poly_order: 2
    trig_order: 2
data:
  kind: measured
  path: ../shared/data/multiarm_pendulum/double_freeswing_concat.csv
  time: t
  coordinates:
  - th1
  - th2
  velocities: null
  inputs: []
  trajectory: null
  angles:
  - th1
  - th2
  offset:
    th1: -3.141592653589793
    th2: -3.141592653589793
  scale: {}
  names:
  - th1
  - th2
  windows: null
  resample: null
  downsample: 10
  split:
    by: time
    validation: 69.342
  min_duration: 0.0
  derivative_window: null
  n_validation: 4
library:
  poly_order: null
  trig_order: null
  total_order: null
  include_positions: true
  include_constant: false
  rayleigh:
    powers:
    - 1
    rates: absolute
noise:
  sigma: 0.0
  'on': q_qd
derivative:
  name: savgol
  window: null
  order: 3
  smooth: true
optimizer:
  name: apgd
  penalty: path
  lam: null
  path_length: 10
  lambda_floor: 0.0001
  support_threshold: 0.001
  t_min: 10.0
  t_test: iid
  formulation: weak
  weak_window: 0.6
  weak_stride: null
  weak_power: 4
  refit_ridge: 0.0
  max_iter: 5000
  polish: true
  tol: 1.0e-06
  hygiene: true
  admissible: true
  condition_limit: 10000000000.0
  bootstrap: 200
  ensemble: 0
  ensemble_threshold: 0.8
  ensemble_support: false
  cv_rollout: false
  cv_folds: 5
  cv_horizon: 2.0
  cv_edge: 0.3
  cv_t_min: 3.0
  cv_candidates: 5
  cv_gain: 0.05
  cv_agree: 0.6
  cv_max_add: 3
  output_error: true
  output_error_horizon: 0.5
  output_error_horizon_max: null
  output_error_iters: 30
  output_error_substeps: 1
  output_error_swaps: false
  output_error_swap_margin: 10.0
  output_error_add: false
  output_error_add_margin: 10.0
  output_error_add_lagrangian: false
  output_error_add_lagrangian_misfit: 1.1
  output_error_prune: false
  output_error_prune_margin: 10.0
seed: 0
mode: passive
anchor:
  th2_dot**2: 0.0015726
known: {}
device: cpu
threads: 1
dtype: float64
debug: false
inputs: {}
eiv:
  draws: 0
  sigma_q: null
  sigma_qd: null
  signals: auto
diagnose:
  max_steps: 4
  min_gain: 0.1
  effects: null
  user_effects: []
  delays:
  - 1
  - 2
  - 3
  saturation_levels:
  - 0.5
  - 0.8
  horizon: 5.0
  rollout_edge: 0.3
  rollout_start: smoothed
  rollout_start_window: 0.5
  band: null
  rollout_method: rk4
  n_boot: 200
  seed: 0
  spectrum_peaks: true
  drop_rest: true
  rest_k: 6.0
  max_tries: 3
  rollout_tolerance: 0.02
  residual_tolerance: 0.1
  residual_floor: 0.001
