"""Validation rollouts from smoothed or fitted initial states, on the cart pendulum with
Coulomb friction on both coordinates (the case of tests/test_diagnose.py) at σ = 1e-2 on q.

Runs the diagnosis with ``diagnose.rollout_start=smoothed`` and ``=fitted`` (eiv.draws=10,
as the test), prints each run's steps and, on the held-out segments, the rollout RMSE per
coordinate of the exact model and of the smoothed run's final model (viscous on x) from
both kinds of start, and writes a Markdown table.

    python scripts/rollout_starts.py --out docs/diagnosis/rollout_starts.md
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import sympy as sp
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the case is the tests' own

import test_diagnose as cases  # noqa: E402
from lsindy_torch.diagnosis.evaluate import evaluate_model  # noqa: E402
from lsindy_torch.library.base import ExpressionLibrary  # noqa: E402
from lsindy_torch.dynamics.model import LagrangianModel  # noqa: E402


def exact_model(system) -> LagrangianModel:
    """The simulator's L and D as a model: one library term per monomial."""
    coords = list(system.coordinates)
    lag = sp.expand(system.lagrangian).as_coefficients_dict()
    ray = sp.expand(system.dissipation).as_coefficients_dict()
    return LagrangianModel(ExpressionLibrary(coords, list(lag)), ExpressionLibrary(coords, list(ray)),
                           C=[float(v) for v in lag.values()], E=[float(v) for v in ray.values()])


def start_errors(model, segments, clean, angles, band, edge=0.3, window=0.5):
    """Per segment: (smoothed q̇ − true q̇, fitted q̇ − true q̇) at the rollout start, the
    true state from the noise-free trajectory that passes through the segment's start."""
    from lsindy_torch.dynamics.initial_state import fit_initial_state
    out = []
    for seg in segments:
        t = seg.t[0]
        i0 = int(np.searchsorted(t, t[0] + edge))
        near = [int(np.argmin(np.abs(clean.t[j] - t[i0]))) for j in range(clean.n_trajectories)]
        j = int(np.argmin([np.abs(clean.q[j, k] - seg.q[0, i0]).sum() for j, k in enumerate(near)]))
        true_qd = clean.qd[j, near[j]]
        m = (t >= t[i0]) & (t <= t[i0] + window + 1e-12)
        _, qd_fit, _ = fit_initial_state(model, t[m], seg.q[0][m], seg.q[0, i0], seg.qd[0, i0],
                                         band, angles, options={"step_size": float(np.median(np.diff(t))) / 2})
        out.append((seg.qd[0, i0] - true_qd, qd_fit - true_qd))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sigma", type=float, default=1e-2)
    ap.add_argument("--out", default=None, help="Markdown file to write")
    args = ap.parse_args()
    torch.set_num_threads(1)
    system, anchor, truth, kw = cases.coulomb_cart()
    runs, seconds = {}, {}
    for start in ("smoothed", "fitted"):
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            runs[start] = cases.run_case(Path(tmp), system, args.sigma, anchor, rollout_start=start, **kw)
        seconds[start] = time.perf_counter() - t0
    lines = ["# Validation rollouts from smoothed or fitted starts\n",
             f"Made by `python scripts/rollout_starts.py --out docs/diagnosis/rollout_starts.md`: "
             f"the cart pendulum with Coulomb friction 0.5 on x and on θ (declared: viscous only), "
             f"σ = {args.sigma:g} on q, the case and settings of "
             f"`tests/test_diagnose.py::test_cart_pendulum_coulomb_found` (eiv.draws=10, 8 "
             f"training and 3 validation trajectories of 5 s at 50 Hz). Rollouts: 2 s from 0.3 s "
             f"into each held-out segment, RK4 at half the sample step.\n",
             "## The diagnosis\n", "| rollout_start | steps (coefficient, truth 0.5) | stopped because | time |",
             "|---|---|---|---|"]
    for start, run in runs.items():
        d = run.diagnosis
        steps = "; ".join(f"{s['effect']} on {s['coordinate']} ({next(iter(s['coefficient'].values())):.4g})"
                          for s in d.steps)
        lines.append(f"| {start} | {steps} | {d.stopped_because} | {seconds[start]:.0f} s |")
    val = runs["smoothed"].validation
    q_all = np.concatenate([s.q.reshape(-1, s.n_dof) for s in val])
    band = np.maximum(0.1 * (q_all.max(axis=0) - q_all.min(axis=0)), 1e-9)
    models = {"exact (Coulomb on x and θ)": exact_model(system),
              "smoothed run's final (viscous on x)": runs["smoothed"].diagnosis.final}
    lines += ["", "## Held-out rollout RMSE of two models from both kinds of start\n",
              "| model | start | RMSE x | RMSE θ | evaluation time (one thread) |",
              "|---|---|---|---|---|"]
    for name, model in models.items():
        for start in ("smoothed", "fitted"):
            t0 = time.perf_counter()
            ev = evaluate_model(model, val, list(system.angles), 2.0, band, "rk4", start=start)
            lines.append(f"| {name} | {start} | {ev.rollout_rmse[0]:.3g} | {ev.rollout_rmse[1]:.3g} "
                         f"| {time.perf_counter() - t0:.2f} s |")
    lines += ["", "## The start states' velocity errors (against the noise-free simulation)\n",
              "| segment | ẋ error, smoothed | ẋ error, fitted (exact model) | θ̇ error, smoothed | θ̇ error, fitted |",
              "|---|---|---|---|---|"]
    clean = cases.simulate_case(system, 0.0, seed=1)
    for i, (seg, err) in enumerate(zip(val, start_errors(models["exact (Coulomb on x and θ)"],
                                                         val, clean, list(system.angles), band))):
        lines.append(f"| {i} | {err[0][0]:+.3f} | {err[1][0]:+.3f} | {err[0][1]:+.3f} | {err[1][1]:+.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
