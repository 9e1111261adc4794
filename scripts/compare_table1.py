"""Our Table 1 next to the paper's, from a `+experiment=paper_table1` sweep.

    lsindy-train -m +experiment=paper_table1 hydra.sweep.dir=outputs/multirun/table1
    python scripts/compare_table1.py outputs/multirun/table1 --out docs/paper_table1.md

Per system and noise level: how often (over seeds) the exact support was recovered, our
median relative coefficient error (median over seeds of the median over true terms) and our
worst error, the paper's median error at that level (from its printed coefficients), and
our learned L and D for the first seed beside the paper's.
"""
from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

from lsindy_torch.paper import TABLE1, paper_median_error

SIGMAS = (0.0, 1e-4, 1e-3, 2e-2, 6e-2, 1e-1)


def fmt_terms(d: dict[str, float]) -> str:
    return (" + ".join(f"{v:.4g} {k}" for k, v in d.items()).replace("+ -", "− ")) or "0"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    runs = defaultdict(list)
    for path in sorted(Path(args.sweep_dir).rglob("result.json")):
        r = json.loads(path.read_text())
        runs[(r["system"], r.get("noise_on", "q_qd"), float(r["noise_sigma"]))].append(r)
    lines = ["| system | noise on | σ | exact support (seeds) | our median rel. error | "
             "our worst rel. error | paper median rel. error | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    models = ["", "| system | σ | ours (seed 0): L ; D | paper: L ; D |", "|---|---|---|---|"]
    for system in TABLE1:
        for (sysname, on, sigma), rs in sorted(runs.items()):
            if sysname != system:
                continue
            rs.sort(key=lambda r: r["seed"])
            exact = sum(bool(r["exact_support"]) for r in rs)
            med = statistics.median(r["median_rel_coef_error"] for r in rs)
            worst = max(r["max_rel_coef_error"] for r in rs)
            paper = paper_median_error(system, sigma)
            if paper is None:
                verdict = "paper: no result"
            elif exact < len(rs):
                verdict = f"short: support missed in {len(rs) - exact}/{len(rs)}"
            elif med <= paper:
                verdict = "beat" if med < paper else "tie"
            else:
                verdict = f"short: error ×{med / max(paper, 1e-12):.1f}"
            lines.append(f"| {system} | {on} | {sigma:g} | {exact}/{len(rs)} | {med:.2e} | "
                         f"{worst:.2e} | {'—' if paper is None else f'{paper:.2e}'} | {verdict} |")
            r0 = rs[0]
            prow = TABLE1[system].get(sigma)
            ours = f"{fmt_terms(r0['lagrangian'])} ; {fmt_terms(r0['dissipation'])}"
            models.append(f"| {system} | {sigma:g} | {ours} | "
                          f"{fmt_terms(prow) if prow else 'not reported'} |")
    text = "\n".join(lines + models) + "\n"
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
