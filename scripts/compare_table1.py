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

from _report import emit

from lsindy_torch.runs.paper import TABLE1, paper_relative_errors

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
    header = ["# Table 1 of the paper, reproduced", "",
              "Made by `lsindy-train -m +experiment=paper_table1 hydra.sweep.dir=<dir>` (noise on q "
              "and q̇), the same with `noise.on=q hydra.sweep.dir=<dir>/q_only` (noise on q only), "
              f"and `python scripts/compare_table1.py <dir> --out docs/paper_table1.md` "
              f"({len(runs)} settings). Protocol: passive, the default library, noise independent "
              "per channel and sample, derivatives estimated (Savitzky–Golay), weak form, three "
              "seeds. `lsindy-summary <dir>` made [table1_summary/](table1_summary/). The paper's errors come from its printed coefficients (it "
              "read exact derivatives from the simulator). Verdict: *beat* when the support is "
              "exact in every seed and our worst error is below the paper's worst.", ""]
    lines = ["| system | noise on | σ | exact support (seeds) | ours: median / worst rel. error"
             " | paper: median / worst rel. error | verdict |",
             "|---|---|---|---|---|---|---|"]
    models = ["", "| system | σ | ours (seed 0): L ; D | paper: L ; D |", "|---|---|---|---|"]
    for system in TABLE1:
        for (sysname, on, sigma), rs in sorted(runs.items()):
            if sysname != system:
                continue
            rs.sort(key=lambda r: r["seed"])
            exact = sum(bool(r["exact_support"]) for r in rs)
            med = statistics.median(r["median_rel_coef_error"] for r in rs)
            worst = max(r["max_rel_coef_error"] for r in rs)
            perr = paper_relative_errors(system, sigma)
            if perr is None:
                paper, pworst, verdict = None, None, "paper: no result"
            else:
                paper, pworst = statistics.median(perr.values()), max(perr.values())
                tol = 1e-6  # the paper prints 3-4 digits: differences below are ties
                if exact < len(rs):
                    verdict = f"short: support missed in {len(rs) - exact}/{len(rs)} seeds"
                elif worst <= pworst + tol:
                    verdict = "beat" if worst < pworst - tol else "tie"
                else:
                    verdict = f"short: worst error {worst:.2g} vs {pworst:.2g}"
            ptxt = "—" if paper is None else f"{paper:.2e} / {pworst:.2e}"
            lines.append(f"| {system} | {on} | {sigma:g} | {exact}/{len(rs)} | {med:.2e} / "
                         f"{worst:.2e} | {ptxt} | {verdict} |")
            r0 = rs[0]
            prow = TABLE1[system].get(sigma)
            ours = f"{fmt_terms(r0['lagrangian'])} ; {fmt_terms(r0['dissipation'])}"
            models.append(f"| {system} | {sigma:g} | {ours} | "
                          f"{fmt_terms(prow) if prow else 'not reported'} |")
    emit("\n".join(header + lines + models) + "\n", args.out)


if __name__ == "__main__":
    main()
