"""Sweep run directories stay within the file-name limit (lsindy_torch/cli: capped_dirname)."""
from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir

from lsindy_torch.cli import DIRNAME_MAX, capped_dirname
from lsindy_torch.cli.train import CONF_DIR


def test_short_names_are_kept_and_long_ones_capped_distinctly():
    assert capped_dirname("seed=1,system=single_pendulum") == "seed=1,system=single_pendulum"
    long_a = ",".join(f"optimizer.option_{i}=True" for i in range(20)) + ",seed=0,system=x"
    long_b = long_a.replace("seed=0", "seed=1")
    a, b = capped_dirname(long_a), capped_dirname(long_b)
    assert len(a.encode()) <= DIRNAME_MAX and len(b.encode()) <= DIRNAME_MAX
    assert a != b and a.endswith("seed=0,system=x") and a.startswith("optimizer.option_0=")
    # multi-byte characters are never cut in half
    wide = capped_dirname("θ̇" * 200)
    assert len(wide.encode()) <= DIRNAME_MAX
    wide.encode().decode()


def test_the_train_config_resolves_a_capped_sweep_subdir():
    overrides = [f"output_error.{k}" for k in
                 ("swaps=true", "add=true", "prune=true", "swap_margin=10.0",
                  "add_margin=10.0", "prune_margin=10.0", "horizon=0.5", "iters=30")]
    with initialize_config_dir(config_dir=str(Path(CONF_DIR)), version_base=None):
        cfg = compose(config_name="train", overrides=["output_error.enabled=true", *overrides],
                      return_hydra_config=True)
    # compose() does not fill hydra.job.num / override_dirname: give them a sweep's values
    cfg.hydra.job.num = 7
    cfg.hydra.job.override_dirname = ",".join(sorted(["output_error.enabled=true",
                                                      *overrides]))
    subdir = cfg.hydra.sweep.subdir
    assert subdir.startswith("7_") and len(subdir.encode()) <= DIRNAME_MAX + 8
    assert len(cfg.hydra.job.override_dirname) > DIRNAME_MAX
