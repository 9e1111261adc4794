"""The four systems on exact simulated data (default protocol), passive and active, in the
weak (default) and the strong form: learned L and D next to the truth, support and largest
relative coefficient error (the tolerances of tests/test_fit_exact.py rest on these).
No times: they depend on the machine's load; speed is in BENCHMARKS.md.

    python scripts/exact_data.py [--out docs/exact_data.md]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from lsindy_torch.runs.pipeline import identify

SYSTEMS = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")


def config(system: str, mode: str, formulation: str = "weak") -> dict:
    return {"system": {"name": system, "params": {}, "library": {"poly_order": 2, "trig_order": 2}},
            "data": {"n_trajectories": 20, "duration": 5.0, "rate": 50.0,
                     "forcing": {"kind": "multisine", "amplitude": 1.0}},
            "library": {"rayleigh": {"powers": [0, 1, 2, 3], "rates": "absolute"}},
            "noise": {"sigma": 0.0}, "optimizer": {"name": "apgd", "formulation": formulation},
            "mode": mode, "anchor": "auto", "seed": 0}


def terms(d: dict) -> str:
    return " + ".join(f"{v:.6g}·{k}" for k, v in d.items()).replace("+ -", "− ") or "0"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lines = ["| system | mode | form | learned L | learned D | TP / FP / FN | max rel. error |",
             "|---|---|---|---|---|---|---|"]
    rows = []
    for formulation in ("weak", "strong"):
        for system in SYSTEMS:
            for mode in ("passive", "active"):
                run = identify(config(system, mode, formulation))
                m = run.metrics()
                rows.append(run.to_json())
                lines.append(
                    f"| {system} | {mode} | {formulation} | "
                    f"{terms(run.fit.model.lagrangian_terms())} | "
                    f"{terms(run.fit.model.dissipation_terms())} | {m['true_positives']} / "
                    f"{m['false_positives']} / {m['false_negatives']} | "
                    f"{m['max_rel_coef_error']:.1e} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        out.with_suffix(".json").write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
