"""Runs: one identification as configured, and everything around it.

* :mod:`.pipeline` — :func:`~.pipeline.identify`: config → data → fit → comparison with
  the truth; :mod:`.measured_fit` the same for measured data;
* :mod:`.setup` — the pieces both build from a config (system, libraries, FitConfig,
  anchors, seeds); :mod:`.result` — :class:`~.result.RunResult` and the files written;
* :mod:`.validation` — the rollouts after training (``lsindy-rollout``), and
  :mod:`.measured_rollout` for measured data;
* :mod:`.config_checks` — the config validated before anything slow runs;
* :mod:`.metrics` — learned against true coefficients; :mod:`.paper` — the paper's numbers;
* :mod:`.summary` (sweeps), :mod:`.tensorboard_logger`, :mod:`.plots`,
  :mod:`.provenance` — reporting.
"""
