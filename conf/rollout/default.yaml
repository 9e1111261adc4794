# Rollout settings: torchdiffeq solver, horizon and sampling of the validation window, band.
method: dopri5        # any torchdiffeq RK method (dopri5, dopri8, bosh3, rk4, ...)
rtol: 1.0e-8
atol: 1.0e-10
horizon: 5.0          # [s] validation window (the paper: 5 s from a new initial condition)
rate: 50.0            # [Hz] output samples (the paper's sampling rate)
tolerance: 0.1        # band |learned - true| per coordinate [rad or m]; one value or a list
n_validation: 1       # validation initial conditions, rolled out as one batch
max_state: 1.0e6      # |q|, |q_dot| at or above this count as a blow-up
max_steps: 100000     # solver steps before giving up (status step_limit)
max_seconds: 600.0    # wall-clock budget per rollout, null for none
edge: 0.3            # [s] measured data: rollouts start this far into each segment
