# Kalman filter + RTS smoother per channel (lsindy_torch/differentiation/kalman.py): state
# (x, ẋ, ẍ[, x⃛]) driven by white noise of spectral density q, measurement noise variance r.
name: kalman
model: acceleration  # acceleration: 3 states, ẍ a random walk; jerk: 4 states, x⃛ a random walk
q: null           # null: maximum likelihood per trajectory and channel (signal²/s^(2d−1))
r: null           # null: maximum likelihood (restricted, diffuse initial state) (signal²)
solver: banded    # banded: one banded solve of the whole trajectory; rts: the recursions
smooth: true      # false: the measured q (and q̇) enter the regression raw, only what is missing is estimated
