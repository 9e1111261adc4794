# @package _global_
defaults:
  - override /logger: none

# Issue 4's robustness grid: the four Table 1 systems at the paper's noise levels, in both
# noise settings, ten seeds, with the scale anchored by the mean mass (anchor=mass), the
# default fit.
#   lsindy-train -m +experiment=robustness hydra/launcher=joblib   # 480 runs, ~1 h on 2 cores
#   lsindy-train -m +experiment=robustness anchor=masses ...       # one mean mass per coordinate
#   lsindy-train -m +experiment=robustness cv_rollout=none eiv=none output_error=none  # the regression alone
#   python scripts/robustness_report.py label=<sweep dir> ... --out docs/robustness.md
rollout_after_train: false
threads: 1
anchor: mass

hydra:
  sweep:
    dir: outputs/multirun/robustness/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      system: single_pendulum,cart_pendulum,double_pendulum,spherical_pendulum
      noise.on: q_qd,q
      noise.sigma: 0,1e-4,1e-3,2e-2,6e-2,1e-1
      seed: 0,1,2,3,4,5,6,7,8,9
