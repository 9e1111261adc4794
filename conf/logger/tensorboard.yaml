# TensorBoard event file per run, in <run dir>/<subdir>: phase-1 losses, active terms, λ, step
# size and coefficients, phase-2 refits, the learned L and D as text, figures, and hparams
# with the final metrics (HParams view). `tensorboard --logdir outputs`
name: tensorboard
every: 10          # log every 10th phase-1 step (plus the first and last iteration of each λ)
coefficients: true # coef/<term> and refit_coef/<term>
subdir: tb
