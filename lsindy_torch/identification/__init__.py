"""Identification: from normal equations to a sparse, physically admissible model.

* :mod:`.config` — :class:`~.config.FitConfig`, the settings of every stage;
* :mod:`.problem` — the column-scaled problem (known terms moved right, mass anchors,
  admissibility constraint, per-group pieces);
* :mod:`.selection` — the sparse phase (a lasso path), the refits with backward
  elimination and the BIC choice among them;
* :mod:`.fit` — :func:`~.fit.fit`, the ordered list of stages (``FIT_STAGES``) from data
  to a :class:`~.fit.FitResult`;
* the refinements a stage may run: :mod:`.cv_rollout`, :mod:`.eiv`, :mod:`.output_error`,
  :mod:`.ensemble`; the constraint every refit keeps: :mod:`.admissibility`.
"""
