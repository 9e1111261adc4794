# lsindy-train: simulate a system, identify L and D, compare with the truth.
# Overrides: system=<name> noise.sigma=<s> seed=<k> mode=active optimizer=fista ...
# The default fit is the whole stack: the regression, then cv_rollout, eiv and output_error
# with its likelihood tests (docs/robustness.md); cv_rollout=none eiv=none output_error=none is
# the regression fit alone (the paper_* presets' protocol).
defaults:
  - system: double_pendulum
  - data: paper
  - library: paper
  - noise: gaussian
  - derivative: savgol
  - optimizer: apgd          # the solver; the fit's stages have a group each (FitConfig's
  - regression: default      # parts, lsindy_torch/identification/config.py), e.g.
  - selection: default       # output_error.enabled=true selection.t_test=iid
  - cv_rollout: default      # on (cv_rollout=none: off)
  - output_error: default    # on, every test (output_error=none: off)
  - ensemble: default
  - uncertainty: default
  - eiv: default             # on, 10 draws (eiv=none: off)
  - logger: tensorboard
  - rollout: default
  - _self_

seed: 0
# passive: no input, the scale of L is fixed by `anchor`; active: a known multisine torque
# on every coordinate fixes it (Eqs. 13 and 14 of the paper).
mode: passive
# mass (default): the true mean ∂²L/∂q̇_i² over the data for the coordinate of the first
# true kinetic term (one number, as a known coefficient, but not imitable by other terms;
# see lsindy_torch/regression/anchor.py); masses: one per coordinate (more prior knowledge); auto: the
# first true kinetic term at its true value (the paper's protocol); or {term name: value};
# or {mass: {coordinate: value}}; null
anchor: mass
# partial prior knowledge (Eq. 15): {term name: known coefficient}, moved to the right side
known: {}
# measured data only: inputs acting on a coordinate, {column: {coordinate: <name>, gain:
# learn | value}} (as for lsindy-diagnose); e.g. '+inputs.u={coordinate: x, gain: 1.0}'
inputs: {}
device: cpu
# torch intra-op threads (null: torch's default, one per core); 1 is as fast on these small
# problems and steadier on a shared machine (BENCHMARKS.md)
threads: null
dtype: float64
# after the fit: roll the learned model out on the training window and from a new initial
# condition (as lsindy-rollout does); writes rollout.json/png, adds the figure to TensorBoard
# and the validation RMSE to result.json
rollout_after_train: true
# skip a run whose directory already holds its outputs for this same config (so a sweep
# restarted with the same hydra.sweep.dir resumes); false reruns everything
resume: true
# a single run prints on stderr where it is, as it goes: its slow stages and the likelihood
# tests of output error, with the time so far (a sweep does not); false: nothing
progress: true
# true: a user error (bad config, data or checkpoint) shows its traceback too (as does
# HYDRA_FULL_ERROR=1); by default it is one line, error: <message>, with exit code 2
debug: false

hydra:
  run:
    dir: outputs/train/${system.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    # the overrides, cut to 200 bytes with a hash when longer (a name may have 255)
    subdir: ${hydra.job.num}_${capped_dirname:${hydra.job.override_dirname}}
  job:
    chdir: false
