# Output-error refinement (FitConfig.output_error, identification/output_error.py): the
# selected coefficients refined by fitting the model's trajectories to the measured samples,
# and the likelihood tests of the support on top of it. On by default, with every test and
# the score screen (docs/robustness.md); output_error=none: none of it (the regression fit alone).
enabled: true
horizon: 0.5             # [s] first windows, each with its own initial state; then doubled
horizon_max: null        # [s] up to this (null: whole trajectories)
iters: 30                # Levenberg–Marquardt iterations at most
substeps: 1              # RK4 steps per sample interval
swaps: true              # test each selected damping law against the other powers of its rate
swap_margin: 10.0        # ... kept when the cost (noise units) falls by more than this
add: true                # on a rate with no damping law, add the law that lowers the cost most
add_margin: 10.0         # ... when it falls by more than this
add_lagrangian: true     # add the excluded Lagrangian term that lowers the cost most (margin as above), repeatedly
add_lagrangian_misfit: 1.0  # ... only when the cost per sample (noise units) is above this; a right model has about 1
prune: true              # drop selected terms whose removal raises the cost by less than the margin
prune_margin: 10.0
screen: 0.5              # a number s: a swap or addition trial runs only where its score (the Gauss–Newton cost decrease from adding its term(s)) is at least s margins, and a swap only where that model does not predict its cost to double; 0: every trial, score and prediction recorded
