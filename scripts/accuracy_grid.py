"""Tables 2 and 3 of the paper from `+experiment=paper_table2` / `paper_table3` sweeps.

    lsindy-train -m +experiment=paper_table2 hydra.sweep.dir=outputs/multirun/table2
    python scripts/accuracy_grid.py outputs/multirun/table2 --table 2 --out docs/paper_table2.md
    lsindy-train -m +experiment=paper_table3 hydra.sweep.dir=outputs/multirun/table3
    python scripts/accuracy_grid.py outputs/multirun/table3 --table 3 --out docs/paper_table3.md

Accuracy (``coefficient_accuracy`` in result.json) is 1 − ‖ĉ − c‖₂ / ‖c‖₂ over all L and D
terms, true and learned (a term missing on one side counts as 0): the root of the
coefficients' mean square error relative to the true coefficients', as a percentage. Each
cell also says whether the exact support was found.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from _report import emit

# The paper's accuracies (%), keyed like our grid cells.
PAPER_T2 = {  # (b, m, l): accuracy
    (0.2, 1.5, 0.5): 94.57, (0.2, 1.5, 1.0): 93.12, (0.2, 1.5, 1.5): 96.72,
    (0.2, 1.0, 0.5): 93.74, (0.2, 1.0, 1.0): 93.97, (0.2, 1.0, 1.5): 93.38,
    (0.2, 0.5, 0.5): 94.19, (0.2, 0.5, 1.0): 94.53, (0.2, 0.5, 1.5): 94.32,
    (0.05, 1.5, 0.5): 93.64, (0.05, 1.5, 1.0): 91.03, (0.05, 1.5, 1.5): 92.41,
    (0.05, 1.0, 0.5): 94.37, (0.05, 1.0, 1.0): 92.35, (0.05, 1.0, 1.5): 94.06,
    (0.05, 0.5, 0.5): 94.82, (0.05, 0.5, 1.0): 93.85, (0.05, 0.5, 1.5): 92.44,
}
PAPER_T3 = {  # (kind, b2, b1): accuracy
    ("viscous", 0.05, 0.05): 92.35, ("viscous", 0.05, 0.1): 95.57, ("viscous", 0.05, 0.5): 92.53,
    ("viscous", 0.1, 0.05): 95.70, ("viscous", 0.1, 0.1): 95.57, ("viscous", 0.1, 0.5): 93.57,
    ("viscous", 0.5, 0.05): 96.20, ("viscous", 0.5, 0.1): 94.52, ("viscous", 0.5, 0.5): 94.20,
    ("coulomb", 0.05, 0.05): 98.91, ("coulomb", 0.05, 0.1): 95.92, ("coulomb", 0.05, 0.5): 98.59,
    ("coulomb", 0.1, 0.05): 98.12, ("coulomb", 0.1, 0.1): 98.33, ("coulomb", 0.1, 0.5): 98.18,
    ("coulomb", 0.5, 0.05): 96.02, ("coulomb", 0.5, 0.1): 95.16, ("coulomb", 0.5, 0.5): 96.58,
}


def load(sweep_dir: str) -> list[tuple[dict, Path]]:
    return [(json.loads(p.read_text()), p.parent)
            for p in sorted(Path(sweep_dir).rglob("result.json"))]


def params_of(run_dir: Path) -> dict:
    """The run's composed config (Hydra's .hydra/config.yaml)."""
    from omegaconf import OmegaConf
    return OmegaConf.to_container(OmegaConf.load(run_dir / ".hydra" / "config.yaml"),
                                  resolve=True)


def cell(r: dict) -> str:
    mark = "" if r["exact_support"] else " (support wrong)"
    return f"{100 * r['coefficient_accuracy']:.2f}%{mark}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("--table", type=int, choices=(2, 3), required=True)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    results = {}
    for r, run_dir in load(args.sweep_dir):
        cfg = params_of(run_dir)
        g = cfg["grid"]
        if args.table == 2:
            key = (g["b"], g["m"], g["l"])
        else:
            key = (cfg["system"]["params"]["damping_kind"], g["b2"], g["b1"])
        results[key] = r
    lines = [f"# Table {args.table} of the paper, reproduced", "",
             f"Made by `lsindy-train -m +experiment=paper_table{args.table} hydra.sweep.dir=<dir>` "
             f"and `python scripts/accuracy_grid.py <dir> --table {args.table}`. Double "
             "pendulum, passive, σ = 1e-3 on q and q̇ (derivatives estimated), weak form, seed 0. "
             "Accuracy = 1 − ‖ĉ − c‖₂ / ‖c‖₂ over all L and D terms, true and learned "
             "(`coefficient_accuracy` in result.json). Each cell: ours / the paper's.", ""]
    if args.table == 2:
        blocks = [(f"**b1 = b2 = {b}**", "m1 = m2 \\ l1 = l2", (1.5, 1.0, 0.5), (0.5, 1.0, 1.5),
                   lambda m, l, b=b: (b, m, l)) for b in (0.2, 0.05)]
        paper_grid = PAPER_T2
    else:
        blocks = [(f"**{kind} joint friction**", "b2 \\ b1", (0.05, 0.1, 0.5), (0.05, 0.1, 0.5),
                   lambda b2, b1, kind=kind: (kind, b2, b1)) for kind in ("viscous", "coulomb")]
        paper_grid = PAPER_T3
    for title, corner, row_values, col_values, key_of in blocks:
        lines += [f"{title} (σ = 1e-3): ours / paper", "",
                  f"| {corner} | " + " | ".join(f"{c}" for c in col_values) + " |",
                  "|---|" + "---|" * len(col_values)]
        for row in row_values:
            keys = [key_of(row, col) for col in col_values]
            cells = [f"{cell(results[k])} / {paper_grid[k]:.2f}%" if k in results else "missing"
                     for k in keys]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        lines.append("")
    ours = [r["coefficient_accuracy"] for r in results.values()]
    exact = sum(bool(r["exact_support"]) for r in results.values())
    paper = list(paper_grid.values())
    lines.append(f"Mean accuracy: ours {100 * sum(ours) / max(len(ours), 1):.2f}% over "
                 f"{len(ours)} runs (exact support in {exact}); paper "
                 f"{sum(paper) / len(paper):.2f}%.")
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
