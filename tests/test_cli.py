"""The Hydra entry point: every config composes and runs (tiny), overrides work, and a run
writes model.pt and result.json with the documented fields; the checkpoint round-trips."""
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from lsindy_torch.dynamics.checkpoint import CheckpointError, load_checkpoint
from lsindy_torch.cli.train import CONF_DIR
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.runs.result import write_outputs

TINY = ["data.n_trajectories=5", "data.duration=3.0"]
PROGRESS = re.compile(r"^\[ *(\d+\.\d) s\] (.+)$")  # a progress line of lsindy-train
RESULT_FIELDS = {"system", "noise_sigma", "seed", "lagrangian", "dissipation", "true_lagrangian",
                 "true_dissipation", "true_positives", "false_positives", "false_negatives",
                 "max_rel_coef_error", "residual_rms", "timings"}


def group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml"))


def compose_run(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose(config_name="train", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


def test_every_group_has_options():
    for group in ("system", "optimizer", "noise", "data", "library", "derivative"):
        assert group_options(group), group
    assert group_options("system") == ["cart_pendulum", "double_pendulum", "single_pendulum",
                                       "spherical_pendulum"]


@pytest.mark.parametrize("system", group_options("system"))
def test_every_system_config_runs(system):
    run = identify(compose_run([f"system={system}", *TINY]))
    assert run.fit.model.lagrangian_terms()
    assert run.config["system"]["name"] == system


@pytest.mark.parametrize("optimizer", group_options("optimizer"))
def test_every_optimizer_config_runs(optimizer):
    run = identify(compose_run([f"optimizer={optimizer}", "system=single_pendulum", *TINY]))
    assert run.metrics()["exact_support"]


def test_overrides_reach_the_run():
    cfg = compose_run(["system=cart_pendulum", "noise.sigma=1e-3", "seed=3",
                       "system.params.m=0.7", "mode=active"])
    assert cfg["noise"]["sigma"] == 1e-3 and cfg["seed"] == 3 and cfg["mode"] == "active"
    run = identify({**cfg, "data": {**cfg["data"], "n_trajectories": 5, "duration": 3.0}})
    assert run.system.params["m"] == 0.7
    # the physical parameter is really used: the true cos θ coefficient is m g l
    assert run.truth.lagrangian["cos(theta)"] == pytest.approx(0.7 * 9.81)


def test_noisy_run_uses_estimated_derivatives():
    run = identify(compose_run(["system=single_pendulum", "noise.sigma=1e-2", *TINY]))
    assert run.data.qdd is not None and run.timings["derivatives"] > 0


def test_outputs_and_checkpoint_round_trip(tmp_path):
    run = identify(compose_run(["system=double_pendulum", *TINY]))
    paths = write_outputs(run, tmp_path)
    result = json.loads(paths["result"].read_text())
    assert RESULT_FIELDS <= set(result)
    assert {"data", "derivatives", "library", "solve", "refit", "total"} <= set(result["timings"])
    model, meta = load_checkpoint(paths["model"])
    assert model.lagrangian_terms() == run.fit.model.lagrangian_terms()
    assert model.dissipation_terms() == run.fit.model.dissipation_terms()
    assert meta["known"] == run.known and meta["config"]["system"]["name"] == "double_pendulum"
    q = torch.tensor([[0.3, -0.2], [1.0, 2.0]], dtype=torch.float64)
    qd = torch.tensor([[0.1, 0.5], [-1.0, 0.2]], dtype=torch.float64)
    assert torch.allclose(model(q, qd), run.fit.model(q, qd), rtol=0, atol=1e-12)
    model_dir, _ = load_checkpoint(tmp_path)  # a run directory works too
    assert model_dir.lagrangian_terms() == model.lagrangian_terms()


def test_bad_checkpoints(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"\x80\x02 truncated")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(bad)
    torch.save({"format_version": 999}, bad)
    with pytest.raises(CheckpointError, match="format version 999"):
        load_checkpoint(bad)


def test_console_script_default_run(tmp_path):
    """`lsindy-train` itself (the installed console script), with Hydra's run dir redirected."""
    exe = Path(sys.executable).parent / "lsindy-train"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "lsindy_torch.cli.train"]
    out = subprocess.run(cmd + [f"hydra.run.dir={tmp_path}", *TINY], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "learned L =" in out.stdout and "true    L =" in out.stdout
    assert (tmp_path / "model.pt").exists() and (tmp_path / "result.json").exists()
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["system"] == "double_pendulum"
    # the validation rollout after training: its summary in result.json, figure and TB log
    assert result["rollout"]["status"] == "ok", result["rollout"]
    assert set(result["rollout"]["rmse"]) == {"theta1", "theta2"}
    assert (tmp_path / "rollout.png").exists() and list((tmp_path / "tb").glob("events.*"))
    # where the run was, on stderr as it went: the slow stages in order, the time so far
    said = [PROGRESS.match(line) for line in out.stderr.splitlines()]
    said = [(float(m[1]), m[2]) for m in said if m]
    stages = [text.split(":")[0] for _, text in said]
    # (exact data: no errors-in-variables draws)
    assert [s for s in stages if s in ("eiv", "selection", "cv_rollout", "output_error")][:3] \
        == ["selection", "cv_rollout", "output_error"], out.stderr[-2000:]
    assert [t for t, _ in said] == sorted(t for t, _ in said)
    assert not any(PROGRESS.match(line) for line in out.stdout.splitlines())


def test_progress_false_says_nothing_nor_does_a_sweep(tmp_path):
    exe = Path(sys.executable).parent / "lsindy-train"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "lsindy_torch.cli.train"]
    quiet = [*TINY, "system=single_pendulum", "logger=none", "rollout_after_train=false"]
    out = subprocess.run(cmd + [f"hydra.run.dir={tmp_path / 'one'}", "progress=false", *quiet],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "learned L =" in out.stdout
    assert not any(PROGRESS.match(line) for line in out.stderr.splitlines()), out.stderr
    # progress changes only what is shown: run again with it on, the run is finished
    out = subprocess.run(cmd + [f"hydra.run.dir={tmp_path / 'one'}", *quiet],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.startswith("skipping"), out.stdout
    out = subprocess.run(cmd + ["-m", f"hydra.sweep.dir={tmp_path / 'sweep'}", *quiet],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert not any(PROGRESS.match(line) for line in out.stderr.splitlines()), out.stderr


def test_interrupted_sweep_resumes_and_skips_finished_runs(tmp_path):
    exe = Path(sys.executable).parent / "lsindy-train"
    cmd = [str(exe), "-m", "system=single_pendulum", "seed=0,1", *TINY, "logger=none",
           "rollout_after_train=false", f"hydra.sweep.dir={tmp_path}"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    results = sorted(tmp_path.glob("*/result.json"))
    assert len(results) == 2
    # "interrupt": lose one run's outputs, then start the same sweep again
    (results[1].parent / "result.json").unlink()
    stamp = results[0].stat().st_mtime_ns
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.count("skipping") == 1
    assert results[0].stat().st_mtime_ns == stamp  # the finished run was not redone
    assert (results[1].parent / "result.json").exists()
