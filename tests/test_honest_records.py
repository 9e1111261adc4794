"""Honest records (issue 20, point 3): a rollout that stops early carries its status and no
RMSE as if complete; lsindy-summary lists it as a failed rollout; resume reruns a run
whose rollout was interrupted (no completion marker)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from helpers import run_config
from lsindy_torch.dynamics.checkpoint import load_checkpoint, save_checkpoint
from lsindy_torch.runs.validation import format_summary, run_rollout
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.runs.result import write_outputs
from lsindy_torch.runs.summary import COMPLETE_MARKER, collect

FAST = {"rtol": 1e-6, "atol": 1e-8, "horizon": 1.0}


@pytest.fixture(scope="module")
def singular(tmp_path_factory):
    """A pendulum checkpoint whose kinetic term is negative: its mass matrix is not
    positive definite, so every rollout stops at t = 0."""
    cfg = run_config("single_pendulum", data={"n_trajectories": 3, "duration": 2.0})
    run_dir = tmp_path_factory.mktemp("run")
    write_outputs(identify(cfg), run_dir)
    model, meta = load_checkpoint(run_dir)
    k = model.lagrangian_names.index("theta_dot**2")
    with torch.no_grad():
        model.C[k] = -abs(float(model.C[k]))
    save_checkpoint(run_dir / "model.pt", model, meta["angles"], meta["known"],
                    config=meta["config"], extra=meta["extra"])
    return run_dir


def test_stopped_rollout_reports_no_rmse(singular, tmp_path):
    payload = run_rollout({"checkpoint": str(singular), "rollout": FAST,
                           "output_dir": str(tmp_path)})
    assert payload["status"].startswith("stopped: singular_mass_matrix at t = 0")
    assert payload["rmse"] is None and payload["rmse_train"] is None
    assert set(payload["rmse_until_stop"]) == {"theta"}
    assert payload["t_reached"] == 0.0 and payload["energy_drift"] is None
    written = json.loads((tmp_path / "rollout.json").read_text())
    assert written["rmse"] is None and written["status"] == payload["status"]
    assert "rollout stopped" in format_summary(payload)


def test_train_warns_when_its_rollout_stopped(singular, capsys):
    from lsindy_torch.cli.train import rollout_after_train
    rollout_after_train({"rollout": FAST}, {"model": singular / "model.pt",
                                            "result": singular / "result.json"})
    err = capsys.readouterr().err
    assert err.startswith("warning: the validation rollout stopped: singular_mass_matrix")
    record = json.loads((singular / "result.json").read_text())["rollout"]
    assert record["rmse"] is None and "theta" in record["rmse_until_stop"]


def _result(run_dir: Path, rollout=None, config=None) -> None:
    run_dir.mkdir(parents=True)
    result = {"system": "single_pendulum", "seed": 0, "config": config or {}}
    if rollout is not None:
        result["rollout"] = rollout
    (run_dir / "result.json").write_text(json.dumps(result))


def test_summary_lists_failed_and_interrupted_rollouts(tmp_path):
    _result(tmp_path / "0_ok", {"status": "ok", "rmse": {"theta": 0.1}})
    _result(tmp_path / "1_stopped", {"status": "stopped: blow_up at t = 0.3 s",
                                     "message": "blow-up", "rmse": None})
    _result(tmp_path / "2_cut", config={"rollout_after_train": True})  # killed in the rollout
    rows, failures = collect(tmp_path)
    assert sorted(r["run_dir"] for r in rows) == ["0_ok", "1_stopped"]
    status = {f["run_dir"]: f["status"] for f in failures}
    assert status == {"1_stopped": "rollout failed", "2_cut": "incomplete"}


def test_resume_reruns_a_run_interrupted_in_its_rollout(tmp_path):
    """A run killed during its after-training rollout holds result.json and model.pt but
    no completion marker: started again, it is run again, not skipped."""
    exe = Path(sys.executable).parent / "lsindy-train"
    cmd = [str(exe), "system=single_pendulum", "data.n_trajectories=3", "data.duration=2.0",
           "logger=none", "threads=1", "rollout.horizon=1.0", f"hydra.run.dir={tmp_path}"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    assert (tmp_path / COMPLETE_MARKER).exists()
    # the state a kill during the rollout leaves: no rollout record, no marker
    result = json.loads((tmp_path / "result.json").read_text())
    del result["rollout"]
    (tmp_path / "result.json").write_text(json.dumps(result))
    (tmp_path / COMPLETE_MARKER).unlink()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "skipping" not in again.stdout
    assert json.loads((tmp_path / "result.json").read_text())["rollout"]["status"] == "ok"
    assert (tmp_path / COMPLETE_MARKER).exists()
    # now finished: a third start skips it
    third = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "skipping" in third.stdout
