# Coefficient uncertainties (FitConfig.uncertainty).
bootstrap: 200           # block-bootstrap draws over trajectories for coefficient_std (0: off)
