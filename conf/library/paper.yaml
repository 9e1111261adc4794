# Products of polynomial monomials (velocities, non-angle positions) up to poly_order and
# sin/cos monomials of the angles up to trig_order; null takes the system's suggestion.
poly_order: null
trig_order: null
total_order: null
include_positions: true
include_constant: false
rayleigh:
  powers: [0, 1, 2, 3]   # ψ = |q̇|^(n+1)/(n+1): Coulomb, viscous, quadratic, quartic
  rates: absolute        # absolute | relative (joint rates of a chain) | both
