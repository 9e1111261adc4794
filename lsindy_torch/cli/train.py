"""``lsindy-train``: one identification run (or a sweep with ``-m``), configured by ``conf/``.

In a sweep (``-m``) a failing run writes ``error.json`` (the error, its traceback and the
run's overrides) into its run directory and the sweep goes on; a single run re-raises.
"""
from __future__ import annotations

import json
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from ..checkpoint import atomic_write_bytes
from ..pipeline import format_comparison, identify, write_outputs
from ..tensorboard_logger import make_logger

# Configs live at the project root (conf/), next to the package in a source checkout.
CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def write_error(run_dir: Path, exc: BaseException, overrides: list[str]) -> Path:
    """``error.json`` in ``run_dir``: what failed, so a sweep summary can list it."""
    path = Path(run_dir) / "error.json"
    payload = {"error": f"{type(exc).__name__}: {exc}", "overrides": list(overrides),
               "traceback": traceback.format_exc()}
    atomic_write_bytes(path, lambda fh: fh.write(json.dumps(payload, indent=2).encode()))
    return path


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float | None:
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    container = OmegaConf.to_container(cfg, resolve=True)
    logger = None
    try:
        logger = make_logger(container.get("logger"), run_dir)
        run = identify(container, callback=logger)
        print(format_comparison(run))
        paths = write_outputs(run, run_dir)
        if logger is not None:
            logger.log_run(run)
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
