"""Every config composes, and every experiment preset runs in a tiny form."""
import json
import subprocess
import sys
from itertools import product
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from lsindy_torch.cli.train import CONF_DIR
from lsindy_torch.runs.pipeline import identify

TINY = ["data.n_trajectories=5", "data.duration=3.0"]
GROUPS = ("system", "data", "library", "noise", "derivative", "optimizer", "regression", "selection",
          "cv_rollout", "output_error", "ensemble", "uncertainty", "eiv", "logger", "rollout")


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml"))


def compose_cfg(overrides, return_hydra=False):
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose(config_name="train", overrides=overrides, return_hydra_config=return_hydra)
    return cfg


@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in options(g)])
def test_every_group_option_composes(group, option):
    cfg = OmegaConf.to_container(compose_cfg([f"{group}={option}"]), resolve=True)
    assert cfg[group]


def test_every_derivative_runs_on_noisy_data():
    for option in options("derivative"):
        run = identify(OmegaConf.to_container(compose_cfg(
            [f"derivative={option}", "system=single_pendulum", "noise.sigma=1e-3", *TINY]),
            resolve=True))
        assert run.data.qdd is not None and run.fit.model.lagrangian_terms(), option


@pytest.mark.parametrize("preset", options("experiment"))
def test_experiment_preset_runs_tiny(preset):
    cfg = compose_cfg([f"+experiment={preset}"], return_hydra=True)
    params = cfg.hydra.sweeper.params
    assert params, f"{preset} sweeps nothing"
    # Every value of every swept key composes (the whole grid when it is small, else each
    # value once, the other keys at their first value); the first point runs.
    grid = {k: str(v).split(",") for k, v in params.items()}
    points = list(product(*grid.values()))
    if len(points) > 100:
        first_point = [vals[0] for vals in grid.values()]
        points = [tuple(first_point[:i] + [v] + first_point[i + 1:])
                  for i, vals in enumerate(grid.values()) for v in vals]
    for point in points:
        compose_cfg([f"+experiment={preset}", *(f"{k}={v}" for k, v in zip(grid, point))])
    first = [f"{k}={v}" for k, v in zip(grid, points[0])]
    run = identify(OmegaConf.to_container(
        compose_cfg([f"+experiment={preset}", *first, *TINY]), resolve=True))
    assert run.fit.model.lagrangian_terms()
    assert 0.0 <= run.metrics()["coefficient_accuracy"] <= 1.0


def test_table2_grid_ties_masses_lengths_and_damping():
    cfg = OmegaConf.to_container(compose_cfg(
        ["+experiment=paper_table2", "grid.m=1.5", "grid.l=0.5", "grid.b=0.05"]), resolve=True)
    p = cfg["system"]["params"]
    assert (p["m1"], p["m2"], p["l1"], p["l2"], p["damping"]) == (1.5, 1.5, 0.5, 0.5, [0.05, 0.05])


def test_preset_multirun_end_to_end(tmp_path):
    exe = Path(sys.executable).parent / "lsindy-train"
    out = subprocess.run([str(exe), "-m", "+experiment=paper_fig3", *TINY,
                          f"hydra.sweep.dir={tmp_path}"], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    results = sorted(tmp_path.glob("*/result.json"))
    assert len(results) == 4
    names = {json.loads(p.read_text())["solver"]["name"] for p in results}
    assert names == {"apgd", "fista", "pgd", "pgd_ls"}


def test_noise_on_q_only_reaches_the_run():
    """`noise.on=q` (a YAML 1.1 trap: a bare `on` key parses as True) corrupts q only."""
    cfg = OmegaConf.to_container(compose_cfg(["noise.on=q", "noise.sigma=1e-2",
                                              "system=single_pendulum", *TINY]), resolve=True)
    assert cfg["noise"]["on"] == "q"
    run = identify(cfg)
    assert run.to_json()["noise_on"] == "q"
