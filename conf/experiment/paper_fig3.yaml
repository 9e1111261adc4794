# @package _global_
# Paper Fig. 3: the four proximal solvers on one problem (double pendulum, sigma = 1e-3).
# Each run's result.json holds the sparse phase's iterations and solve time; the curves
# against iterations and time come from scripts/fig3_optimizers.py.
#   lsindy-train -m +experiment=paper_fig3
# the paper's protocol: one kinetic coefficient fixed at its true value
anchor: auto
# iid t-statistics: the committed docs/paper_*.md were made with them (the default is now
# cluster; see docs/robustness.md)
selection:
  t_test: iid
defaults:
  - override /system: double_pendulum
  # the paper's protocol: the regression fit alone (the default's refinements off)
  - override /cv_rollout: none
  - override /eiv: none
  - override /output_error: none

noise: {sigma: 1.0e-3}

rollout_after_train: false

hydra:
  sweep:
    dir: outputs/multirun/paper_fig3/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      optimizer: apgd,fista,pgd,pgd_ls
