# Gaussian, independent per channel and sample; sigma absolute (rad, m, rad/s).
sigma: 0.0
"on": q_qd    # q_qd: noise on q and q̇ (q̈ estimated) | q: noise on q only (q̇, q̈ estimated)
