"""``lsindy_torch.runs.summary`` and ``lsindy-summary``: a hand-written sweep whose table numbers
are computed by hand, and one real tiny sweep (with a failing run) through the console
scripts."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from lsindy_torch.cli.summary import main as summary_main
from lsindy_torch.runs.summary import (RUN_FIELDS, NoRunsError, sigma_positions, collect,
                                  summarize, write_summary)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# (run dir, system, σ, seed, exact, TP, FP, FN, max rel err, median rel err)
FAKE_RUNS = [
    ("a/0_s", "single_pendulum", 0.0, 0, True, 3, 0, 0, 0.01, 0.001),
    ("a/1_s", "single_pendulum", 0.0, 1, True, 3, 1, 0, 0.03, 0.002),
    ("a/2_s", "single_pendulum", 0.0, 2, False, 2, 2, 1, 0.5, 0.1),
    ("a/3_s", "single_pendulum", 1e-3, 0, False, 3, 4, 0, 0.2, 0.05),
    ("a/4_s", "single_pendulum", 1e-3, 1, True, 3, 0, 0, 0.1, 0.03),
    ("b/0_d", "double_pendulum", 1e-3, 0, True, 8, 0, 0, 0.04, 0.01),
]


def _run_dir(root: Path, rel: str) -> Path:
    """A run directory as Hydra leaves it: with its .hydra/ bookkeeping folder."""
    d = root / rel
    (d / ".hydra").mkdir(parents=True)
    return d


@pytest.fixture
def fake_sweep(tmp_path):
    """Two sub-sweeps under one parent: six finished runs, one failed, one incomplete."""
    root = tmp_path / "sweep"
    for rel, system, sigma, seed, exact, tp, fp, fn, max_err, med_err in FAKE_RUNS:
        result = {"system": system, "mode": "passive", "noise_sigma": sigma, "noise_on": "q_qd",
                  "seed": seed, "exact_support": exact, "true_positives": tp,
                  "false_positives": fp, "false_negatives": fn, "max_rel_coef_error": max_err,
                  "median_rel_coef_error": med_err, "residual_rms": 1e-3,
                  "timings": {"total": 1.5}, "lagrangian": {"theta_dot**2": 0.5}}
        (_run_dir(root, rel) / "result.json").write_text(json.dumps(result))
    error = {"error": "ValueError: boom", "overrides": ["system=double_pendulum", "seed=1"],
             "traceback": "Traceback ...\nValueError: boom\n"}
    (_run_dir(root, "b/1_d") / "error.json").write_text(json.dumps(error))
    incomplete = _run_dir(root, "b/2_d")
    (incomplete / ".hydra" / "overrides.yaml").write_text("- system=double_pendulum\n- seed=2\n")
    (root / "a" / "multirun.yaml").write_text("hydra: {}\n")  # sweep-level file: not a run
    return root


def test_collect_rows_and_failures(fake_sweep):
    rows, failures = collect(fake_sweep)
    assert len(rows) == 6
    assert {r["run_dir"] for r in rows} == {r[0] for r in FAKE_RUNS}
    row = next(r for r in rows if r["run_dir"] == "a/2_s")
    assert row == {"system": "single_pendulum", "mode": "passive", "noise_on": "q_qd",
                   "noise_sigma": 0.0, "seed": 2, "exact_support": False, "true_positives": 2,
                   "false_positives": 2, "false_negatives": 1, "max_rel_coef_error": 0.5,
                   "median_rel_coef_error": 0.1, "residual_rms": 1e-3, "total_time_s": 1.5,
                   "rollout_status": None, "run_dir": "a/2_s"}
    assert [(f["run_dir"], f["status"]) for f in failures] == [("b/1_d", "failed"),
                                                               ("b/2_d", "incomplete")]
    assert failures[0]["error"] == "ValueError: boom"
    assert failures[0]["overrides"] == ["system=double_pendulum", "seed=1"]
    assert failures[1]["overrides"] == ["system=double_pendulum", "seed=2"]
    assert "no result.json" in failures[1]["error"]


def test_summarize_numbers_by_hand(fake_sweep):
    groups = summarize(collect(fake_sweep)[0])
    keys = [(g["system"], g["noise_sigma"]) for g in groups]
    assert keys == [("double_pendulum", 1e-3), ("single_pendulum", 0.0),
                    ("single_pendulum", 1e-3)]
    double, clean, noisy = groups
    # σ = 0: exact support in 2 of 3; TP (3+3+2)/3, FP (0+1+2)/3, FN 1/3;
    # max errors {0.01, 0.03, 0.5}: median 0.03, max 0.5; median errors: median 0.002
    assert clean["n_runs"] == 3 and clean["mode"] == "passive" and clean["noise_on"] == "q_qd"
    assert clean["exact_support_rate"] == pytest.approx(2 / 3)
    assert clean["mean_true_positives"] == pytest.approx(8 / 3)
    assert clean["mean_false_positives"] == pytest.approx(1.0)
    assert clean["mean_false_negatives"] == pytest.approx(1 / 3)
    assert clean["median_max_rel_coef_error"] == pytest.approx(0.03)
    assert clean["max_max_rel_coef_error"] == pytest.approx(0.5)
    assert clean["median_median_rel_coef_error"] == pytest.approx(0.002)
    # σ = 1e-3: two runs, so medians are means of the pair
    assert noisy["n_runs"] == 2 and noisy["exact_support_rate"] == pytest.approx(0.5)
    assert noisy["mean_false_positives"] == pytest.approx(2.0)
    assert noisy["median_max_rel_coef_error"] == pytest.approx(0.15)
    assert noisy["max_max_rel_coef_error"] == pytest.approx(0.2)
    assert noisy["median_median_rel_coef_error"] == pytest.approx(0.04)
    assert double["n_runs"] == 1 and double["exact_support_rate"] == 1.0
    assert double["median_max_rel_coef_error"] == pytest.approx(0.04)


def test_missing_metrics_are_left_out_not_zero():
    """A run without truth metrics counts in n_runs but not in the rates and medians."""
    base = {"system": "s", "mode": "passive", "noise_on": "q_qd", "noise_sigma": 0.0}
    rows = [{**base, "exact_support": True, "true_positives": 3, "false_positives": 0,
             "false_negatives": 0, "max_rel_coef_error": 0.2, "median_rel_coef_error": 0.1},
            {**base, "exact_support": None, "true_positives": None, "false_positives": None,
             "false_negatives": None, "max_rel_coef_error": None,
             "median_rel_coef_error": float("nan")}]
    (g,) = summarize(rows)
    assert g["n_runs"] == 2 and g["exact_support_rate"] == 1.0
    assert g["mean_true_positives"] == 3 and g["median_median_rel_coef_error"] == 0.1


def test_sigma_zero_sits_a_decade_below_the_smallest_sigma():
    positions, log_axis = sigma_positions([0.0, 1e-4, 1e-3, 0.1])
    assert log_axis and positions == {0.0: pytest.approx(1e-5), 1e-4: 1e-4, 1e-3: 1e-3,
                                      0.1: 0.1}
    assert sigma_positions([0.0]) == ({0.0: 0.0}, False)


def test_write_summary_files(fake_sweep, tmp_path):
    out = tmp_path / "report"
    summary = write_summary(fake_sweep, out)
    assert set(summary.paths) == {"markdown", "csv", "support_plot", "error_plot"}
    assert all(p.parent == out for p in summary.paths.values())

    md = (out / "summary.md").read_text()
    assert md == summary.markdown
    assert "6 finished runs, 1 failed, 1 incomplete." in md
    assert ("| single_pendulum | passive | q_qd | 0 | 3 | 0.67 | 2.7 | 1.0 | 0.3 | 0.03 | 0.5 "
            "| 0.002 |") in md
    assert "| single_pendulum | passive | q_qd | 0.001 | 2 | 0.50 |" in md
    # the failed runs come after the table, each with its error and overrides
    failed = md[md.index("## Failed runs (2)"):]
    assert "`b/1_d` (failed): ValueError: boom" in failed
    assert "`system=double_pendulum seed=1`" in failed and "`b/2_d` (incomplete)" in failed
    assert md.index("| double_pendulum |") < md.index("## Failed runs")

    with (out / "summary.csv").open() as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == RUN_FIELDS
        rows = list(reader)
    assert len(rows) == 6
    by_dir = {r["run_dir"]: r for r in rows}
    assert by_dir["a/2_s"]["exact_support"] == "False" and by_dir["a/2_s"]["seed"] == "2"
    assert float(by_dir["a/3_s"]["noise_sigma"]) == 1e-3
    assert float(by_dir["b/0_d"]["max_rel_coef_error"]) == 0.04
    assert by_dir["b/0_d"]["system"] == "double_pendulum"

    for name in ("support_recovery.png", "coefficient_error.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name


def test_summary_defaults_to_the_sweep_dir_and_handles_only_failures(tmp_path):
    root = tmp_path / "sweep"
    (_run_dir(root, "0_x") / "error.json").write_text(json.dumps({"error": "E: x"}))
    summary = write_summary(root)
    assert summary.paths["markdown"] == root / "summary.md" and not summary.rows
    assert "_No finished runs._" in summary.markdown and "E: x" in summary.markdown
    assert (root / "support_recovery.png").read_bytes().startswith(PNG_MAGIC)
    assert collect(root)[0] == []  # the summary's own files are not mistaken for runs


def test_no_runs_is_an_error(tmp_path):
    with pytest.raises(NoRunsError, match="no runs found"):
        write_summary(tmp_path)
    with pytest.raises(NotADirectoryError):
        collect(tmp_path / "missing")


def test_cli_exit_codes(fake_sweep, tmp_path, capsys):
    assert summary_main([str(fake_sweep), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "| system | mode |" in out and "Failed runs (2)" in out and "ValueError: boom" in out
    assert str(tmp_path / "o" / "summary.csv") in out
    (tmp_path / "empty").mkdir()
    assert summary_main([str(tmp_path / "empty")]) == 2
    assert "no runs found" in capsys.readouterr().err
    assert summary_main([str(tmp_path / "missing")]) == 2
    assert "not a directory" in capsys.readouterr().err


def _script(name: str, module: str) -> list[str]:
    exe = Path(sys.executable).parent / name
    return [str(exe)] if exe.exists() else [sys.executable, "-m", module]


TINY = ["data.n_trajectories=2", "data.duration=1.0", "regression.formulation=strong",
        "rollout_after_train=false", "logger=none"]


def test_real_sweep_with_failing_runs(tmp_path):
    """The 2 × 2 sweep plus σ = -1, which fails (after simulating) for both systems: the
    failures do not stop the sweep (the double pendulum's runs come after the single
    pendulum's failure), and lsindy-summary lists them and exits 0."""
    sweep = tmp_path / "sweep"
    out = subprocess.run([*_script("lsindy-train", "lsindy_torch.cli.train"), "-m",
                          "system=single_pendulum,double_pendulum", "noise.sigma=0,1e-3,-1",
                          *TINY, f"hydra.sweep.dir={sweep}"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert len(list(sweep.glob("*/result.json"))) == 4
    errors = [json.loads(p.read_text()) for p in sweep.glob("*/error.json")]
    assert len(errors) == 2 and all("noise.sigma must be" in e["error"] for e in errors)

    out = subprocess.run([*_script("lsindy-summary", "lsindy_torch.cli.summary"), str(sweep)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "4 finished runs, 2 failed" in out.stdout
    assert "Error: noise.sigma must be a finite number >= 0" in out.stdout
    assert "noise.sigma=-1" in out.stdout  # the failed run's overrides
    with (sweep / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["system"], float(r["noise_sigma"])) for r in rows) == [
        ("double_pendulum", 0.0), ("double_pendulum", 1e-3),
        ("single_pendulum", 0.0), ("single_pendulum", 1e-3)]
    assert all(r["true_positives"] and r["max_rel_coef_error"] for r in rows)
    assert "## Failed runs (2)" in (sweep / "summary.md").read_text()
    assert (sweep / "coefficient_error.png").read_bytes().startswith(PNG_MAGIC)
