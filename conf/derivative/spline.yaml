# Cubic smoothing spline per channel; lam: null chooses the smoothing by GCV.
name: spline
lam: null
smooth: true      # false: the measured q (and q̇) enter the regression raw, only what is missing is estimated
