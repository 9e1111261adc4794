# Paper Table 1: L = 0.75 ẋ² + 0.5 ẋ θ̇ cos θ + 0.25 θ̇² + 4.905 cos θ, D = 0.25 ẋ² + 0.25 θ̇².
name: cart_pendulum
params: {M: 1.0, m: 0.5, l: 1.0, g: 9.81, damping: [0.5, 0.5], damping_kind: viscous}
# null: θ ~ U[-π, π], x = 0, θ̇ = 0, ẋ ~ U[-1, 1] (see the README: starting the cart at rest
# makes horizontal momentum + b·x vanish on every trajectory, a degeneracy of the data)
initial_conditions: null
library: {poly_order: 2, trig_order: 2}
