"""``lsindy-train``: one identification run (or a sweep with ``-m``), configured by ``conf/``."""
from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from ..pipeline import format_comparison, identify, write_outputs

# Configs live at the project root (conf/), next to the package in a source checkout.
CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float:
    run = identify(OmegaConf.to_container(cfg, resolve=True))
    print(format_comparison(run))
    paths = write_outputs(run, HydraConfig.get().runtime.output_dir)
    print(f"wrote {paths['model']} and {paths['result']}")
    return run.fit.residual_rms


if __name__ == "__main__":
    main()
