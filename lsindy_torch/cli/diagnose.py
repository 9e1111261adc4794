"""``lsindy-diagnose``: fit the declared model, find what it misses, add it, report.

    lsindy-diagnose system=single_pendulum system.params.damping_kind=coulomb noise.sigma=0.01
    lsindy-diagnose data=multiarm_single anchor='{th1_dot**2: 0.0016654}'

Writes ``diagnosis.json``, ``report.md`` (with its PNGs) and the final ``model.pt`` into
the run directory (``outputs/diagnose/...``, or ``hydra.run.dir``).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from . import (apply_threads, collector_paused, console_script, note_single_run,
               printed_lines, report_user_errors)

# the libraries imported with the collector paused (lsindy_torch.cli.collector_paused)
with collector_paused(freeze=__name__ == "__main__"):
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import DictConfig, OmegaConf

    from ..diagnosis.report import write_diagnosis
    from ..diagnosis.run import run_diagnosis

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


@hydra.main(config_path=CONF_DIR, config_name="diagnose", version_base=None)
def hydra_main(cfg: DictConfig) -> None:
    note_single_run()
    container = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    if container.get("threads") is None and "OMP_NUM_THREADS" not in os.environ:
        # The diagnosis is thousands of small torch ops (Gram matrices of tens of columns,
        # rollouts of a few states); with one thread per core each op waits for the pool,
        # and on a shared 2-core machine at load 3 that made a 17-term library on 500
        # samples 80 ms instead of 0.2 ms and lsindy-diagnose 52 s instead of 21 s
        # (BENCHMARKS.md, "Diagnosis"). One thread unless threads or OMP_NUM_THREADS say.
        container["threads"] = 1
    apply_threads(container)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    # long runs (a 1e5-sample recording, degenerate screens) say where they are
    run = run_diagnosis(container, progress=printed_lines(sys.stderr))
    command = "lsindy-diagnose " + " ".join(HydraConfig.get().overrides.task)
    paths = write_diagnosis(run, run_dir, command=command)
    d = run.diagnosis
    for k, s in enumerate(d.steps, 1):
        print(f"step {k}: {s['effect']} on {s['coordinate']}: {s['coefficient']} "
              f"(held-out gain {s['held_out_gain']:.3f})")
    print(d.stopped_because)
    print(f"wrote {paths['report']} and {paths['diagnosis']}", file=sys.stderr)


# the console script: user errors as one line (see lsindy_torch.cli.report_user_errors)
main = report_user_errors(hydra_main, measured_by_path=True)

# what ``lsindy-diagnose`` and ``python -m lsindy_torch.cli.diagnose`` run
console = console_script(main)

if __name__ == "__main__":
    console()
