name: savgol
window: null   # null: chosen per trajectory by generalised cross-validation
order: 3
