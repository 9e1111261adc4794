# Cubic smoothing spline per channel; lam: null chooses the smoothing by GCV.
name: spline
lam: null
