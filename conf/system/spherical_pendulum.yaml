# Paper Table 1: L = 0.5 θ̇² + 0.5 φ̇² sin²θ + 9.81 cos θ, D = 0.05 θ̇² + 0.05 φ̇².
# θ polar angle from the downward vertical, φ azimuth (a polynomial variable in the library).
name: spherical_pendulum
params: {m: 1.0, l: 1.0, g: 9.81, damping: [0.1, 0.1], damping_kind: viscous}
# null: θ ~ U[π/3, π/2], φ = 0, θ̇ = 0, φ̇ = π (from rest in φ it would never move in φ)
initial_conditions: null
library: {poly_order: 2, trig_order: 2}
