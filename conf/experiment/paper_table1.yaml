# @package _global_
defaults:
  # the paper's protocol: the regression fit alone (the default's refinements off)
  - override /cv_rollout: none
  - override /eiv: none
  - override /output_error: none
# Paper Table 1: the four systems at the paper's noise levels, three seeds.
#   lsindy-train -m +experiment=paper_table1
#   lsindy-summary outputs/multirun/<time>
# the paper's protocol: one kinetic coefficient fixed at its true value
anchor: auto
# iid t-statistics: the committed docs/paper_*.md were made with them (the default is now
# cluster; see docs/robustness.md)
selection:
  t_test: iid
rollout_after_train: false
# a serial sweep of small problems: one thread each (BENCHMARKS.md, "Variation and threads")
threads: 1

hydra:
  sweep:
    dir: outputs/multirun/paper_table1/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      system: single_pendulum,cart_pendulum,double_pendulum,spherical_pendulum
      noise.sigma: 0,1e-4,1e-3,2e-2,6e-2,1e-1
      seed: 0,1,2
