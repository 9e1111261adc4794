# Ensemble-SINDy (FitConfig.ensemble, identification/ensemble.py; docs/ensemble.md).
models: 0                # bagged fits for inclusion probabilities (0: off)
threshold: 0.8           # stability selection: keep terms selected in at least this fraction
support: false           # true: the final support is the stability-selected one
