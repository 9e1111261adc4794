"""scripts/robustness_report.py: the per-stage counts of support changes it reports, and
the page rendered again from its JSON record."""
from __future__ import annotations

import json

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
    rows = {r.split(" | ")[0].lstrip("| "): r for r in report.stage_rows(report.stage_changes(runs))[2:]}
    assert rows["cv_rollout: a term kept back"].endswith("| 1 (1) | 1 (1) |")
    # a trial that was not kept is no change
    assert rows["output_error: damping added on a bare rate"].endswith("| 1 (1) | 1 (1) |")
    assert rows["output_error: terms pruned"].endswith("| 1 (0) | 1 (0) |")
    assert rows["output_error: a damping law swapped"].endswith("| 0 (0) | 0 (0) |")


def _setting_runs(exact, errors, cv=()):
    return [{**_run(e, cv=cv), "median_rel_coef_error": err, "timings": {"total": 1.0},
             "config": {"anchor": "mass", "optimizer": {"name": "apgd"}}}
            for e, err in zip(exact, errors)]


def test_the_page_from_its_json_record_is_the_page_from_the_sweeps():
    """``--from-json``: what the page needs is in the record (``--json``), so the page made
    again from it, after a JSON round trip, is the same text."""
    report = load_script("robustness_report")
    data = {"default": {("cart_pendulum", "q", 0.1): _setting_runs([True] * 10, [0.01] * 10,
                                                                     cv=["cos(theta)"])},
            "regression": {("cart_pendulum", "q", 0.1): _setting_runs([False] * 10, [0.9] * 10),
                           ("cart_pendulum", "q_qd", 0.0): _setting_runs([True] * 10,
                                                                         [1e-5] * 10)}}
    record = report.summarise(data, "python scripts/robustness_report.py ...", "a note")
    page = report.render(record, "`made`")
    assert report.render(json.loads(json.dumps(record)), "`made`") == page
    assert "a note" in page and "## What each stage changed (default)" in page
    assert "## What each stage changed (regression)" not in page  # no stage acted there
    assert "| default | " in page and " 1/1 |" in page and " 1/2 |" in page
    # the options removed from the fit are each named, with the reason
    from lsindy_torch.identification.config import REMOVED
    for key in REMOVED:
        assert f"`{key}`" in page, key
    assert "## Options removed" not in report.render(record, "`made`", removed=False)


def test_a_variant_swept_again_carries_the_others_from_the_record():
    """``--carry``: the default swept again beside the other variants as recorded gives the
    page of all the sweeps together: the same cells, counts and best per setting."""
    report = load_script("robustness_report")
    key, other = ("cart_pendulum", "q", 0.1), ("cart_pendulum", "q_qd", 0.0)
    default = {key: _setting_runs([True] * 10, [0.01] * 10), other: _setting_runs(
        [False] * 10, [0.9] * 10)}
    regression = {key: _setting_runs([False] * 10, [0.9] * 10),
                  other: _setting_runs([True] * 10, [1e-5] * 10)}
    whole = report.summarise({"default": default, "regression": regression}, "c", None)
    old = report.summarise({"default": {key: _setting_runs([False] * 10, [0.9] * 10)},
                            "regression": regression}, "old", None)
    again = report.carry(report.summarise({"default": default}, "c", None),
                         json.loads(json.dumps(old)))
    assert again["best"] == whole["best"] == {"pass": 2, "support": 2, "settings": 2}
    assert again["settings"] == whole["settings"]
    assert report.render(again, "`m`") == report.render(whole, "`m`")
