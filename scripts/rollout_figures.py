"""Rollout figures in the style of the paper's Figs. 6–9: for each system, identify at noise
σ (default protocol, passive), then roll the learned model out over the first training
trajectory and from a new initial condition, against the truth.

    python scripts/rollout_figures.py [--sigma 0.02] [--out docs/figures]

Writes docs/figures/rollout_<system>_sigma<σ>.png and a table of the validation RMSE.
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from lsindy_torch.runs.validation import run_rollout
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.runs.result import write_outputs

SYSTEMS = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sigma", type=float, default=2e-2)
    ap.add_argument("--out", default="docs/figures")
    ap.add_argument("--work", default="outputs/figures")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"Validation rollouts (5 s from a new initial condition) after identification at "
             f"σ = {args.sigma:g} on q and q̇ (`python scripts/rollout_figures.py --sigma "
             f"{args.sigma:g}`):", "",
             "| system | exact support | rollout status | validation RMSE per coordinate | figure |",
             "|---|---|---|---|---|"]
    for system in SYSTEMS:
        cfg = {"system": {"name": system, "params": {}, "library": {}},
               "data": {"n_trajectories": 20, "duration": 5.0, "rate": 50.0},
               "noise": {"sigma": args.sigma, "on": "q_qd"}, "derivative": {"name": "savgol"},
               "optimizer": {"name": "apgd"}, "mode": "passive", "anchor": "auto", "seed": 0}
        run = identify(cfg)
        run_dir = Path(args.work) / system
        paths = write_outputs(run, run_dir)
        payload = run_rollout({"checkpoint": str(paths["model"]), "source": "validation",
                               "rollout": {}, "output_dir": str(run_dir)})
        name = f"rollout_{system}_sigma{args.sigma:g}.png"
        shutil.copy(run_dir / "rollout.png", out / name)
        errors = payload["rmse"] if payload["rmse"] is not None else payload["rmse_until_stop"]
        rmse = ", ".join(f"{k} {v:.2e}" for k, v in errors.items())
        if payload["status"] != "ok":  # the RMSE covers only the part that was reached
            rmse = f"{payload['message']} (RMSE up to there: {rmse})"
        lines.append(f"| {system} | {run.metrics()['exact_support']} | {payload['status']} | "
                     f"{rmse} | [{name}]({name}) |")
    text = "\n".join(lines) + "\n"
    (out / f"rollouts_sigma{args.sigma:g}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
