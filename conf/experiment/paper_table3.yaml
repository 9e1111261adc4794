# @package _global_
# Paper Table 3: double pendulum with viscous or constant (Coulomb) joint friction,
# b1, b2 in {0.05, 0.1, 0.5}, noise sigma = 1e-3.
#   lsindy-train -m +experiment=paper_table3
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

grid: {b1: 0.1, b2: 0.1}
system:
  params: {damping: ["${grid.b1}", "${grid.b2}"], damping_kind: viscous}
noise: {sigma: 1.0e-3}

rollout_after_train: false

hydra:
  sweep:
    dir: outputs/multirun/paper_table3/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      system.params.damping_kind: viscous,coulomb
      grid.b1: 0.05,0.1,0.5
      grid.b2: 0.05,0.1,0.5
