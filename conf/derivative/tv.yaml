# Total-variation regularised differentiation (lsindy_torch/differentiation/tv.py): u ≈ dx/dt
# minimises ½‖c + A u − x‖² + α TV(u) with A the trapezoid integral on the time stamps.
name: tv
order: 2          # 1: TV of u (piecewise-constant derivative); 2: TV of u' (piecewise-linear)
alpha: null       # null: chosen per trajectory and channel by `rule`; else α (physical units)
rule: gcv         # gcv: first GCV minimum from the smooth side; discrepancy: RMS residual = σ̂
discrepancy: 1.0  # rule=discrepancy: the residual RMS must equal this factor × σ̂
second: direct    # direct: ẍ = nodal slope of u; tv: differentiate u again by the same method
eps: 0.01         # smoothing of |·| in the TV, relative to the RMS of D u
n_iter: 10        # lagged-diffusivity (IRLS) iterations at the chosen α
smooth: true      # false: the measured q (and q̇) enter the regression raw, only what is missing is estimated
