# The regression rows (FitConfig.regression): their form, the library cleaning before them.
formulation: weak        # weak: integrated over test-function windows (no q̈); strong: per sample
weak_window: 0.6         # [s] window of the test functions (1 - s²)^weak_power
weak_stride: null        # [s] between windows; null: half a window
weak_power: 4
hygiene: true            # remove the library's exact null directions first (regression/hygiene.py)
hygiene_states: 256
chunk_size: 100000       # samples per chunk of rows: memory flat in the data
condition_limit: 1.0e10  # warn (IllConditionedWarning) above this condition number of the scaled Gram
