"""``lsindy-train``: one identification run (or a sweep with ``-m``), configured by ``conf/``.

In a sweep (``-m``) a failing run writes ``error.json`` (the error, its traceback and the
run's overrides) into its run directory and the sweep goes on; a single run re-raises. A run
whose directory already holds its outputs for the same config, and the completion marker
written after its last stage, is skipped, so an interrupted sweep resumes when started
again with the same ``hydra.sweep.dir`` (``resume=false`` reruns everything).
"""
from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path

from . import (apply_threads, collector_paused, console_script, note_single_run,
               printed_lines, report_user_errors, switch)

# the libraries imported with the collector paused (lsindy_torch.cli.collector_paused)
with collector_paused(freeze=__name__ == "__main__"):
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import DictConfig, OmegaConf

    from ..dynamics.checkpoint import atomic_write_bytes
    from ..identification.fit import with_elapsed
    from ..runs.pipeline import identify
    from ..runs.result import RunResult, format_comparison, write_outputs
    from ..runs.summary import COMPLETE_MARKER
    from ..runs.tensorboard_logger import make_logger
    from ..runs.validation import run_rollout

# Configs live at the project root (conf/), next to the package in a source checkout.
CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def finished_run(run_dir: Path, container: dict) -> bool:
    """True when ``run_dir`` already holds this very run's outputs (same composed config)
    and every stage it was configured for finished, so a resumed sweep (same
    ``hydra.sweep.dir``) can skip it. The completion marker is written last (atomically):
    a run killed during its after-training rollout has ``result.json`` and ``model.pt`` but
    no marker, and is run again."""
    result, model = run_dir / "result.json", run_dir / "model.pt"
    if not (result.exists() and model.exists() and (run_dir / COMPLETE_MARKER).exists()):
        return False
    try:
        from ..dynamics.checkpoint import load_checkpoint
        _, meta = load_checkpoint(model)
        marker = json.loads((run_dir / COMPLETE_MARKER).read_text())
    except Exception:  # noqa: BLE001 -- an unreadable checkpoint or marker means: run it again
        return False
    return _same_run(meta.get("config") or {}, container) and set(
        marker.get("stages", ())) >= set(configured_stages(container))


def _same_run(stored: dict, container: dict) -> bool:
    """The same composed config, ``debug`` and ``progress`` aside (they only change what is
    shown)."""
    strip = lambda c: {k: v for k, v in c.items() if k not in ("debug", "progress")}
    return strip(stored) == strip(container)


def configured_stages(container: dict) -> list[str]:
    """The stages a run of ``container`` goes through (recorded in the completion marker)."""
    stages = ["identify"]
    if container.get("rollout_after_train", False):
        stages.append("rollout")
    return stages


def write_complete(run_dir: Path, container: dict) -> Path:
    """The completion marker: written after every other output, so that its presence
    means the run finished all of :func:`configured_stages`."""
    path = Path(run_dir) / COMPLETE_MARKER
    text = json.dumps({"stages": configured_stages(container)}, indent=2)
    atomic_write_bytes(path, lambda fh: fh.write(text.encode()))
    return path


def write_error(run_dir: Path, exc: BaseException, overrides: list[str]) -> Path:
    """``error.json`` in ``run_dir``: what failed, so a sweep summary can list it."""
    path = Path(run_dir) / "error.json"
    payload = {"error": f"{type(exc).__name__}: {exc}", "overrides": list(overrides),
               "traceback": traceback.format_exc()}
    atomic_write_bytes(path, lambda fh: fh.write(json.dumps(payload, indent=2).encode()))
    return path


# the rollout's fields copied into result.json ("rollout"); the *_until_stop ones only
# appear when the rollout stopped early (see lsindy_torch.runs.validation)
ROLLOUT_KEYS = ("status", "message", "t_reached", "rmse", "rmse_until_stop", "rmse_train",
                "rmse_train_until_stop", "train_status", "time_in_band", "energy_drift")


def rollout_after_train(container: dict, paths: dict, run: RunResult | None = None
                        ) -> Path | None:
    """Validation rollout of the run's model (``run.fit.model``, in memory; without ``run``,
    the checkpoint ``paths["model"]``); its summary goes into result.json.

    A rollout that fails (or raises) is recorded there, not fatal: the identification itself
    succeeded and its outputs stay."""
    result_path = paths["result"]
    model = meta = None
    if run is not None:
        model, meta = run.fit.model, {"config": run.config, "angles": list(run.system.angles)}
    try:
        payload = run_rollout({"checkpoint": str(paths["model"]), "source": "validation",
                               "rollout": container.get("rollout") or {},
                               "output_dir": str(result_path.parent)}, model=model, meta=meta)
        summary = {k: payload[k] for k in ROLLOUT_KEYS if k in payload}
        figure = result_path.parent / "rollout.png"
        if summary["status"] != "ok":
            print(f"warning: the validation rollout {summary['status']} "
                  f"({summary['message']}); result.json records rmse = null and the error "
                  f"up to the stop as rmse_until_stop", file=sys.stderr)
    except Exception as exc:  # noqa: BLE001
        summary, figure = {"status": "error", "message": f"{type(exc).__name__}: {exc}"}, None
        print(f"warning: rollout failed: {summary['message']}", file=sys.stderr)
    result = json.loads(result_path.read_text())
    result["rollout"] = summary
    text = json.dumps(result, indent=2)
    atomic_write_bytes(result_path, lambda fh: fh.write(text.encode()))
    return figure if figure is not None and figure.exists() else None


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="train")
def hydra_main(cfg: DictConfig) -> float | None:
    note_single_run()
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    container = OmegaConf.to_container(cfg, resolve=True)
    apply_threads(container)
    resume, progress_on = switch(container, "resume", True), switch(container, "progress", True)
    after_train = switch(container, "rollout_after_train", False)
    if resume and finished_run(run_dir, container):
        print(f"skipping {run_dir}: already finished with this config (resume=false reruns)")
        return None
    # a rerun in place is unfinished until it writes the marker again
    (run_dir / COMPLETE_MARKER).unlink(missing_ok=True)
    logger = None
    try:
        logger = make_logger(container.get("logger"), run_dir)
        # a single run says where it is on stderr; in a sweep Hydra names each job instead
        progress = (with_elapsed(printed_lines(sys.stderr))
                    if progress_on and hc.mode == RunMode.RUN else None)
        run = identify(container, callback=logger, progress=progress)
        print(format_comparison(run))
        paths = write_outputs(run, run_dir)
        figure = None
        if after_train:
            figure = rollout_after_train(container, paths, run)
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
    write_complete(run_dir, container)
    print(f"wrote {paths['model']} and {paths['result']}")
    return run.fit.residual_rms


# the console script: user errors as one line (see lsindy_torch.cli.report_user_errors)
main = report_user_errors(hydra_main, measured_by_path=True)

# what ``lsindy-train`` and ``python -m lsindy_torch.cli.train`` run
console = console_script(main)

if __name__ == "__main__":
    console()
