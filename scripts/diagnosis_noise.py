"""The diagnosis on noisy data, with and without the errors-in-variables correction.

Runs the undeclared-effect cases of tests/test_diagnose.py (simulated, through the CSV path)
at σ = 1e-2 on q, with eiv.draws = 0 and 10 and with eiv.draws = 10 plus the output-error
refinement (output_error.enabled=true), and the single pendulum's Coulomb case over
several simulation/noise seeds; prints the first step of each (effect, coordinate,
coefficient and its error, per-sample and weak-form residual and rollout error before and
after) and writes a Markdown table and JSON.

    python scripts/diagnosis_noise.py --out docs/diagnosis/noise.md --json docs/diagnosis/noise.json
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the cases are the tests' own

import test_diagnose as cases  # noqa: E402

CASES = {"single pendulum, Coulomb": cases.coulomb_single,
         "forced pendulum, bias (multisine amplitude 5)": cases.biased,
         "forced pendulum, bias (multisine amplitude 1)": lambda: cases.biased(1.0),
         "pendulum, cubic stiffness": cases.stiff,
         "double pendulum, Coulomb": cases.coulomb_double,
         "cart pendulum, Coulomb": cases.coulomb_cart}


# (label, eiv draws, output-error refinement: None or the fit's settings)
VARIANTS = (("none", 0, None), ("eiv", 10, None),
            ("eiv + output error", 10, {"output_error": {"enabled": True}}))


def first_step(make, sigma: float, variant: tuple, seed: int) -> dict:
    system, anchor, truth, kw = make()
    label, eiv, oe = variant
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        d = cases.run_case(Path(tmp), system, sigma, anchor, eiv=eiv, seed=seed,
                       fit=oe or {}, **kw).diagnosis
    out = {"variant": label, "eiv": eiv, "output_error": bool(oe), "seed": seed,
           "seconds": time.perf_counter() - t0}
    if not d.steps:
        return {**out, "effect": None, "stopped_because": d.stopped_because}
    s = d.steps[0]
    (value,) = s["coefficient"].values()
    (final,) = s["coefficient_final"].values()
    c = s["coordinate"]
    rel = lambda v: (v - truth[c]) / truth[c] if c in truth else None
    return {**out, "effect": s["effect"], "coordinate": c, "coefficient": value,
            "truth": truth.get(c), "error": rel(value),
            "coefficient_final": final, "error_final": rel(final),
            "steps": [f"{t['effect']} on {t['coordinate']}" for t in d.steps],
            "output_error_kept": d.output_error.get("kept"),
            "output_error_reason": d.output_error.get("reason"),
            "output_error_stages": d.output_error.get("stages"),
            **{k: s[k][c] for k in ("residual_rms_before", "residual_rms_after",
                                    "weak_residual_rms_before", "weak_residual_rms_after",
                                    "rollout_rmse_before", "rollout_rmse_after")}}


def row(label: str, r: dict) -> str:
    if r["effect"] is None:
        return f"| {label} | {r['variant']} | {r['seed']} | nothing added | | | | | | | |"
    pct = lambda e: "" if e is None else f"{100 * e:+.1f} %"
    return (f"| {label} | {r['variant']} | {r['seed']} | {r['effect']} on {r['coordinate']} | "
            f"{r['coefficient']:.4g} ({r['truth']:g}) | {pct(r['error'])} | "
            f"{r['coefficient_final']:.4g}, {pct(r['error_final'])} | {'; '.join(r['steps'])} | "
            f"{r['residual_rms_before']:.3g} → {r['residual_rms_after']:.3g} | "
            f"{r['weak_residual_rms_before']:.3g} → {r['weak_residual_rms_after']:.3g} | "
            f"{r['rollout_rmse_before']:.3g} → {r['rollout_rmse_after']:.3g} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sigma", type=float, default=1e-2)
    ap.add_argument("--seeds", default="1,3,5,7,9", help="for the single-pendulum spread")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    results: dict[str, list[dict]] = {}
    for label, make in CASES.items():
        for variant in VARIANTS:
            r = first_step(make, args.sigma, variant, 1)
            results.setdefault(label, []).append(r)
            print(row(label, r), flush=True)
    spread = []
    for seed in seeds:
        for variant in VARIANTS:
            r = first_step(cases.coulomb_single, args.sigma, variant, seed)
            spread.append(r)
            print(row("single pendulum, Coulomb", r), flush=True)
    head = ["| case | correction | seed | first step | coefficient (truth) | error | "
            "in the final model | steps | "
            "per-sample residual | weak-form residual | rollout RMSE |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    lines = ["# The diagnosis on noisy data", "",
             f"Made by `python scripts/diagnosis_noise.py --out docs/diagnosis/noise.md --json "
             f"docs/diagnosis/noise.json`: the cases of `tests/test_diagnose.py` (11 simulated "
             f"trajectories of 5 s at 50 Hz, 8 to train and 3 to validate, through the CSV "
             f"path), noise σ = {args.sigma:g} on q only, the first step of the diagnosis "
             "with and without corrections for the noise. Residuals "
             "and rollout errors are on the validation trajectories, on the effect's "
             "coordinate, before → after the step. The corrections: none; `eiv.draws=10`; "
             "`eiv.draws=10 output_error.enabled=true` (the loop selects on the regression "
             "fits, then the final model is refit with its coefficients refined by fitting "
             "the model's trajectories to the measured q, "
             "`lsindy_torch/identification/output_error.py`). "
             "\"In the final model\": the first step's coefficient as it stands after the "
             "last step (and, with output error, the refinement), and its error.",
             "", "## The test cases (seed 1)", ""]
    lines += head + [row(label, r) for label, rs in results.items() for r in rs]
    lines += ["", "The output-error refinement of the final model (seed 1): its stages (window "
              "length: cost per sample, about 1 for a model right up to the noise) and whether "
              "it replaced the regression's model.", ""]
    for label, rs in results.items():
        for r in rs:
            if r["output_error"] and r["effect"] is not None:
                stages = ", ".join(f"{st['horizon']:.3g} s: {st['cost_per_sample']:.3g}"
                                   + ("" if st["kept"] else " (not kept)")
                                   for st in r["output_error_stages"] or [])
                verdict = ("kept" if r["output_error_kept"]
                           else f"not kept: {r['output_error_reason']}")
                lines.append(f"- {label}: {stages}; {verdict}.")
    lines += ["", f"## The single pendulum's Coulomb term over seeds {args.seeds}", ""]
    lines += head + [row("single pendulum, Coulomb", r) for r in spread]
    for label, _, _ in VARIANTS:
        found = [r for r in spread if r["variant"] == label and r["effect"] == "coulomb"]
        if found:
            span = lambda key: (f"{100 * min(r[key] for r in found):+.1f} % … "
                                f"{100 * max(r[key] for r in found):+.1f} %, mean "
                                f"{100 * sum(r[key] for r in found) / len(found):+.1f} %")
            lines.append("")
            lines.append(f"{label}: first-step errors {span('error')}; in the final model "
                         f"{span('error_final')} ({len(found)} of {len(seeds)} seeds found "
                         f"Coulomb first).")
    text = "\n".join(lines) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    if args.json:
        Path(args.json).write_text(json.dumps({"sigma": args.sigma, "cases": results,
                                               "spread": spread}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
