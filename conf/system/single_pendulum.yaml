# Paper Table 1: L = 0.5 θ̇² + 9.81 cos θ, D = 0.09 θ̇² (viscous, b = 0.18).
name: single_pendulum
params: {m: 1.0, l: 1.0, g: 9.81, damping: 0.18, damping_kind: viscous}
# null: the paper's protocol (θ ~ U[-π, π], at rest)
initial_conditions: null
library: {poly_order: 2, trig_order: 2}
