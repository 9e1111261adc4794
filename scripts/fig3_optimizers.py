"""The paper's Fig. 3 comparison: PGD, PGD with line search, FISTA and APGD on one problem.

The problem is the column-scaled lasso of the damped double pendulum (default protocol,
noise σ on q and q̇, derivatives estimated), at the λ that the default identification
selects. Each solver runs from zero for a fixed budget; F* is the best objective any of
them reached. Reported per solver: iterations, closure evaluations and wall time to reach a
relative suboptimality (F − F*)/|F*| ≤ 1e-6, and the curves against iterations and time.

    python scripts/fig3_optimizers.py [--sigma 1e-3] [--iters 20000] [--out docs/fig3]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from torch import nn

from lsindy_torch import FitConfig
from lsindy_torch.identification.problem import build_problem
from lsindy_torch.optim import OPTIMIZERS
from lsindy_torch.runs.pipeline import identify

CFG = {"system": {"name": "double_pendulum", "params": {}, "library": {}},
       "data": {"n_trajectories": 20, "duration": 5.0, "rate": 50.0},
       "library": {"rayleigh": {"powers": [0, 1, 2, 3], "rates": "absolute"}},
       "noise": {"sigma": 1e-3, "on": "q_qd"}, "derivative": {"name": "savgol"},
       "optimizer": {"name": "apgd"}, "mode": "passive", "anchor": "auto", "seed": 0}


def run_solver(name: str, problem, lam: float, iters: int):
    x = nn.Parameter(torch.zeros_like(problem.b))
    opt = OPTIMIZERS[name]([{"params": [x], "l1": lam * problem.weights}], lr=1.0 / problem.L)
    G, b, c = problem.G, problem.b, problem.c

    def closure():
        with torch.no_grad():
            Gx = G @ x
            x.grad = Gx - b
            return 0.5 * (x @ Gx) - b @ x + 0.5 * c

    def objective() -> float:
        with torch.no_grad():
            return float(0.5 * x @ (G @ x) - b @ x + 0.5 * c
                         + lam * (problem.weights * x.abs()).sum())

    # Time counts the solver's steps only, not the monitoring of F between them.
    F, T, E = [objective()], [0.0], [0]
    elapsed = 0.0
    for _ in range(iters):
        t0 = time.perf_counter()
        opt.step(closure)
        elapsed += time.perf_counter() - t0
        T.append(elapsed)
        F.append(objective())
        E.append(opt.n_evals)
    return F, T, E


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sigma", type=float, default=1e-3)
    ap.add_argument("--iters", type=int, default=20000)
    ap.add_argument("--tol", type=float, nargs="+", default=[1e-6, 1e-10])
    ap.add_argument("--out", default="docs/fig3")
    args = ap.parse_args()
    tol_text = " ".join(f"{t:g}" for t in args.tol)
    cfg = {**CFG, "noise": {**CFG["noise"], "sigma": args.sigma}}
    run = identify(cfg)
    lam = run.fit.lam if run.fit.lam > 0 else 1e-3
    config = FitConfig.from_mapping(cfg)
    problem = build_problem(run.data, run.fit.model.lagrangian_library,
                            run.fit.model.rayleigh_library, run.known, config)
    curves = {name: run_solver(name, problem, lam, args.iters) for name in OPTIMIZERS}
    f_star = min(min(F) for F, _, _ in curves.values())
    rows = []
    for name, (F, T, E) in curves.items():
        gaps = [(f - f_star) / abs(f_star) for f in F]
        for tol in args.tol:
            k = next((i for i, g in enumerate(gaps) if g <= tol), None)
            rows.append({"solver": name, "tolerance": tol, "iterations": k,
                         "closure_evals": E[k] if k is not None else None,
                         "time_s": T[k] if k is not None else None, "final_gap": gaps[-1]})
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    summary = {"problem": "double pendulum, scaled lasso at the selected λ",
               "sigma": args.sigma, "lambda": lam, "n_terms": int(problem.b.numel()),
               "rows": problem.rows, "tolerances": args.tol, "F_star": f_star,
               "results": rows, "command": f"python scripts/fig3_optimizers.py --sigma {args.sigma} "
                                           f"--iters {args.iters} --tol {tol_text} --out {args.out}"}
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    lines = ["| solver | relative gap | iterations | closure evaluations | time [s] |",
             "|---|---|---|---|---|"]
    for r in rows:
        fmt = lambda v, f: "not reached" if v is None else f.format(v)
        lines.append(f"| {r['solver']} | {r['tolerance']:g} | {fmt(r['iterations'], '{}')} | "
                     f"{fmt(r['closure_evals'], '{}')} | {fmt(r['time_s'], '{:.3f}')} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for name, (F, T, _) in curves.items():
            gaps = [max((f - f_star) / abs(f_star), 1e-16) for f in F]
            axes[0].semilogy(gaps, label=name)
            axes[1].semilogy(T, gaps, label=name)
        axes[0].set_xlabel("iteration")
        axes[1].set_xlabel("time [s]")
        for ax in axes:
            ax.set_ylabel("(F − F*) / |F*|")
            ax.legend()
            ax.grid(True, which="both", alpha=0.3)
        fig.suptitle(f"Proximal solvers on the double pendulum lasso (σ = {args.sigma:g})")
        fig.tight_layout()
        fig.savefig(out.with_suffix(".png"), dpi=120)
    except ImportError:
        pass


if __name__ == "__main__":
    main()
