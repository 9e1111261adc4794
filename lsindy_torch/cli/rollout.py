"""``lsindy-rollout checkpoint=<run dir>/model.pt``: integrate a learned model and compare it
with the truth, as the paper's Figs. 6–9 do (what it computes and writes:
:mod:`lsindy_torch.runs.validation`). Only this module and the other console scripts import
Hydra.
"""
from __future__ import annotations

from pathlib import Path

from . import collector_paused, console_script, note_single_run, report_user_errors

# the libraries imported with the collector paused (lsindy_torch.cli.collector_paused)
with collector_paused(freeze=__name__ == "__main__"):
    import hydra
    from omegaconf import DictConfig, OmegaConf

    from ..runs.validation import format_summary, run_rollout

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="rollout")
def hydra_main(cfg: DictConfig) -> None:
    note_single_run()
    payload = run_rollout(OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True))
    print(format_summary(payload))


# the console script: user errors as one line (see lsindy_torch.cli.report_user_errors)
main = report_user_errors(hydra_main)

# what ``lsindy-rollout`` and ``python -m lsindy_torch.cli.rollout`` run
console = console_script(main)

if __name__ == "__main__":
    console()
