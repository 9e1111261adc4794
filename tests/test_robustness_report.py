"""scripts/robustness_report.py: the per-stage counts of support changes it reports."""
from __future__ import annotations

from helpers import load_script


def _run(exact, cv=(), added=(), pruned=()):
    return {"exact_support": exact, "cv_rollout": {"steps": [{"term": t} for t in cv]},
            "output_error": {"added": [{"term": t, "kept": k} for t, k in added],
                             "pruned": [{"term": t, "kept_out": k} for t, k in pruned]}}


def test_stage_changes_count_runs_where_a_stage_kept_something():
    report = load_script("robustness_report")
    runs = {("cart_pendulum", "q", 0.1): [
        _run(True, cv=["cos(theta)"], added=[("x_dot**2/2", True)]),
        _run(False, added=[("Abs(x_dot)", False)], pruned=[("x*sin(theta)", True)]),
        _run(True)]}
    rows = {r.split(" | ")[0].lstrip("| "): r for r in report.stage_changes(runs)[2:]}
    assert rows["cv_rollout: a term kept back"].endswith("| 1 (1) | 1 (1) |")
    # a trial that was not kept is no change
    assert rows["output_error: damping added on a bare rate"].endswith("| 1 (1) | 1 (1) |")
    assert rows["output_error: terms pruned"].endswith("| 1 (0) | 1 (0) |")
    assert rows["output_error: a damping law swapped"].endswith("| 0 (0) | 0 (0) |")
