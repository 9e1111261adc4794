# lsindy-rollout: integrate a learned model (a checkpoint of lsindy-train) and compare it
# with the truth over the training window and a validation window.
#   lsindy-rollout checkpoint=outputs/train/<system>/<time>/model.pt
#   lsindy-rollout checkpoint=<run dir> source=file data_file=trajectories.npz
defaults:
  - rollout: default
  - _self_

checkpoint: ???       # model.pt or the run directory holding it
# validation: the checkpoint's true system from new initial conditions (seeded by the run's
# seed, "validate" stage); file: the initial states of data_file (npz: t, q, qd, optional tau)
source: validation
data_file: null
output_dir: null      # null: the checkpoint's directory
# true: a user error (bad config, data or checkpoint) shows its traceback too (as does
# HYDRA_FULL_ERROR=1); by default it is one line, error: <message>, with exit code 2
debug: false

hydra:
  run:
    dir: outputs/rollout/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
