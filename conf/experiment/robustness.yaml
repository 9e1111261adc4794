# @package _global_
defaults:
  - override /logger: none

# Issue 4's robustness grid: the four Table 1 systems at the paper's noise levels, in both
# noise settings, ten seeds, with the scale anchored by the mean mass (anchor=mass).
#   lsindy-train -m +experiment=robustness                  # 480 runs, ~15 min on one core
#   lsindy-train -m +experiment=robustness anchor=auto      # the same with a known term
#   lsindy-train -m +experiment=robustness anchor=masses eiv.draws=10   # and so on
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
