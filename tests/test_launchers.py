"""Hydra launchers (conf/hydra/launcher/): each composes with ``lsindy-train``'s config, the
joblib and submitit-local ones run a tiny 2-run sweep, and the Slurm one renders the sbatch
script it would submit (no cluster needed)."""
import importlib.util
import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from lsindy_torch.cli.train import CONF_DIR


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # the hydra_plugins namespace itself is absent
        return False


needs_joblib = pytest.mark.skipif(
    not _installed("hydra_plugins.hydra_joblib_launcher"),
    reason="hydra-joblib-launcher is not installed (pip install hydra-joblib-launcher)")
needs_submitit = pytest.mark.skipif(
    not _installed("hydra_plugins.hydra_submitit_launcher"),
    reason="hydra-submitit-launcher is not installed (pip install hydra-submitit-launcher)")

# Our launcher files share their names with the plugins' ConfigStore schemas (so that
# `hydra/launcher=joblib` picks them); Hydra validates them against the schema and warns.
same_name_schema = pytest.mark.filterwarnings(
    r"ignore:\s*'hydra/launcher/.*' is validated against ConfigStore schema:UserWarning")

TINY_SWEEP = ["system=single_pendulum", "noise.sigma=0,1e-3", "data.n_trajectories=2",
              "data.duration=1.0", "regression.formulation=strong", "rollout_after_train=false",
              "logger=none"]


def launcher_cfg(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose(config_name="train", overrides=list(overrides),
                      return_hydra_config=True)
    return cfg.hydra.launcher


def test_basic_launcher_is_hydras_default_and_quiet():
    """No basic.yaml here on purpose: a file shadowing Hydra's built-in `basic` (the default
    launcher of every run) would make every run print the same-name-schema warning."""
    assert not (Path(CONF_DIR) / "hydra" / "launcher" / "basic.yaml").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for overrides in ([], ["hydra/launcher=basic"]):
            cfg = launcher_cfg(*overrides)
            assert cfg._target_ == "hydra._internal.core_plugins.basic_launcher.BasicLauncher"


@needs_joblib
@same_name_schema
def test_joblib_config():
    cfg = launcher_cfg("hydra/launcher=joblib")
    assert cfg._target_.endswith("JoblibLauncher") and cfg.n_jobs == 2 and cfg.backend == "loky"
    assert type(instantiate(cfg)).__name__ == "JoblibLauncher"


@needs_submitit
@same_name_schema
def test_submitit_local_config(tmp_path):
    cfg = launcher_cfg("hydra/launcher=submitit_local", f"hydra.sweep.dir={tmp_path}")
    assert cfg._target_.endswith("LocalLauncher") and cfg.timeout_min >= 10
    assert cfg.submitit_folder == f"{tmp_path}/.submitit/%j"


@needs_submitit
@same_name_schema
def test_submitit_slurm_renders_an_sbatch_script(tmp_path, monkeypatch):
    """The plugin's own launch() maps our config onto submitit's Slurm executor; we stop it
    at submission and read the sbatch script instead (srun's presence faked)."""
    import submitit
    from submitit.slurm.slurm import SlurmExecutor

    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        full = compose(config_name="train", return_hydra_config=True,
                       overrides=["hydra/launcher=submitit_slurm", "hydra.launcher.partition=cpu",
                                  f"hydra.sweep.dir={tmp_path}"])
    cfg = full.hydra.launcher
    assert cfg.partition == "cpu" and cfg.cpus_per_task and cfg.mem_gb and cfg.timeout_min

    class Rendered(Exception):
        pass

    class StopAtSubmission(submitit.AutoExecutor):
        def map_array(self, fn, *args):
            raise Rendered(self._executor._make_submission_file_text("<command>", "<uid>"))

    monkeypatch.setattr(SlurmExecutor, "affinity", classmethod(lambda cls: 2))
    monkeypatch.setattr(submitit, "AutoExecutor", StopAtSubmission)
    launcher = instantiate(full.hydra.launcher)
    launcher.setup(hydra_context=None, task_function=lambda cfg: None, config=full)
    with pytest.raises(Rendered) as sbatch:
        launcher.launch([["seed=0"], ["seed=1"]], initial_job_idx=0)
    text = str(sbatch.value)
    for line in ("#SBATCH --partition=cpu", f"#SBATCH --cpus-per-task={cfg.cpus_per_task}",
                 f"#SBATCH --mem={cfg.mem_gb}GB", f"#SBATCH --time={cfg.timeout_min}",
                 f"export OMP_NUM_THREADS={cfg.cpus_per_task}"):
        assert line in text, f"{line!r} not in the sbatch script:\n{text}"


def _sweep(sweep_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "lsindy-train"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "lsindy_torch.cli.train"]
    out = subprocess.run([*cmd, "-m", *overrides, *TINY_SWEEP, f"hydra.sweep.dir={sweep_dir}"],
                         capture_output=True, text=True, timeout=180, cwd=sweep_dir.parent)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    results = sorted(sweep_dir.glob("*/result.json"))
    assert len(results) == 2, out.stdout[-3000:]
    assert sorted(json.loads(p.read_text())["noise_sigma"] for p in results) == [0.0, 1e-3]
    return out


@needs_joblib
def test_joblib_sweep(tmp_path):
    out = _sweep(tmp_path / "sweep", "hydra/launcher=joblib")
    # Hydra's log line from the joblib launcher: our settings reached joblib.Parallel
    assert "n_jobs=2" in out.stdout and "backend=loky" in out.stdout


@needs_submitit
def test_submitit_local_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    _sweep(sweep, "hydra/launcher=submitit_local")
    # each run was a submitit job: a job folder with its pickled result and logs
    results = list((sweep / ".submitit").glob("*/*_result.pkl"))
    assert len(results) == 2
