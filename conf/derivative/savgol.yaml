name: savgol
window: null   # null: chosen per trajectory by generalised cross-validation
order: 3
smooth: true      # false: the measured q (and q̇) enter the regression raw, only what is missing is estimated
