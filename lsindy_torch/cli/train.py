"""``lsindy-train``: one identification run (or a sweep with ``-m``), configured by ``conf/``.

In a sweep (``-m``) a failing run writes ``error.json`` (the error, its traceback and the
run's overrides) into its run directory and the sweep goes on; a single run re-raises. A run
whose directory already holds its outputs for the same config is skipped, so an interrupted
sweep resumes when started again with the same ``hydra.sweep.dir`` (``resume=false``
reruns everything).
"""
from __future__ import annotations

import json
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from . import apply_threads
from ..checkpoint import atomic_write_bytes
from ..pipeline import format_comparison, identify, write_outputs
from .rollout import run_rollout
from ..tensorboard_logger import make_logger

# Configs live at the project root (conf/), next to the package in a source checkout.
CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def finished_run(run_dir: Path, container: dict) -> bool:
    """True when ``run_dir`` already holds this very run's outputs (same composed config),
    so a resumed sweep (same ``hydra.sweep.dir``) can skip it."""
    result, model = run_dir / "result.json", run_dir / "model.pt"
    if not (result.exists() and model.exists()):
        return False
    try:
        from ..checkpoint import load_checkpoint
        _, meta = load_checkpoint(model)
    except Exception:  # noqa: BLE001 -- an unreadable checkpoint means: run it again
        return False
    return meta.get("config") == container


def write_error(run_dir: Path, exc: BaseException, overrides: list[str]) -> Path:
    """``error.json`` in ``run_dir``: what failed, so a sweep summary can list it."""
    path = Path(run_dir) / "error.json"
    payload = {"error": f"{type(exc).__name__}: {exc}", "overrides": list(overrides),
               "traceback": traceback.format_exc()}
    atomic_write_bytes(path, lambda fh: fh.write(json.dumps(payload, indent=2).encode()))
    return path


def rollout_after_train(container: dict, paths: dict) -> Path | None:
    """Validation rollout of the fresh checkpoint; its summary goes into result.json.

    A rollout that fails (or raises) is recorded there, not fatal: the identification itself
    succeeded and its outputs stay."""
    result_path = paths["result"]
    try:
        payload = run_rollout({"checkpoint": str(paths["model"]), "source": "validation",
                               "rollout": container.get("rollout") or {},
                               "output_dir": str(result_path.parent)})
        summary = {k: payload.get(k) for k in ("status", "message", "t_reached", "rmse",
                                                "rmse_train", "time_in_band", "energy_drift")}
        figure = result_path.parent / "rollout.png"
    except Exception as exc:  # noqa: BLE001
        summary, figure = {"status": "error", "message": f"{type(exc).__name__}: {exc}"}, None
        print(f"rollout failed: {summary['message']}")
    result = json.loads(result_path.read_text())
    result["rollout"] = summary
    text = json.dumps(result, indent=2)
    atomic_write_bytes(result_path, lambda fh: fh.write(text.encode()))
    return figure if figure is not None and figure.exists() else None


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float | None:
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    container = OmegaConf.to_container(cfg, resolve=True)
    apply_threads(container)
    if container.get("resume", True) and finished_run(run_dir, container):
        print(f"skipping {run_dir}: already finished with this config (resume=false reruns)")
        return None
    logger = None
    try:
        logger = make_logger(container.get("logger"), run_dir)
        run = identify(container, callback=logger)
        print(format_comparison(run))
        paths = write_outputs(run, run_dir)
        figure = None
        if container.get("rollout_after_train", False):
            figure = rollout_after_train(container, paths)
        if logger is not None:
            logger.log_run(run, figure=figure)
    except Exception as exc:  # noqa: BLE001 -- recorded for the sweep summary
        path = write_error(run_dir, exc, list(hc.overrides.task))
        if hc.mode != RunMode.MULTIRUN:
            raise
        print(f"run failed ({type(exc).__name__}: {exc}); details in {path}")
        return None
    finally:
        if logger is not None:
            logger.close()
    print(f"wrote {paths['model']} and {paths['result']}")
    return run.fit.residual_rms


if __name__ == "__main__":
    main()
