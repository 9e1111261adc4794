# @package _global_
# Paper Table 2: double pendulum accuracy over masses m1 = m2, lengths l1 = l2 and joint
# damping b1 = b2, at noise sigma = 1e-3 (Section 3.6). `coefficient_accuracy` in result.json
# is the metric: 1 − ‖ĉ − c‖₂ / ‖c‖₂ over all L and D terms (true and learned).
#   lsindy-train -m +experiment=paper_table2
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

grid: {m: 1.0, l: 1.0, b: 0.2}
system:
  params: {m1: "${grid.m}", m2: "${grid.m}", l1: "${grid.l}", l2: "${grid.l}",
           damping: ["${grid.b}", "${grid.b}"]}
noise: {sigma: 1.0e-3}

rollout_after_train: false

hydra:
  sweep:
    dir: outputs/multirun/paper_table2/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      grid.m: 0.5,1.0,1.5
      grid.l: 0.5,1.0,1.5
      grid.b: 0.2,0.05
