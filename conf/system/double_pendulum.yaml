# Paper Table 1: L = θ̇1² + 0.5 θ̇2² + θ̇1θ̇2 (sin θ1 sin θ2 + cos θ1 cos θ2) + 19.62 cos θ1
# + 9.81 cos θ2, D = 0.25 θ̇1² + 0.25 θ̇2² (absolute angles from the vertical).
name: double_pendulum
params: {m1: 1.0, m2: 1.0, l1: 1.0, l2: 1.0, g: 9.81, damping: [0.5, 0.5],
         damping_kind: viscous, damping_rates: absolute}
initial_conditions: null
library: {poly_order: 2, trig_order: 2}
