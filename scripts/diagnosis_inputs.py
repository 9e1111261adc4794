"""The input effects and the weak-input bias over simulation/noise seeds.

Runs the forced-pendulum cases of tests/test_diagnose.py (through the CSV path, eiv.draws
= 10 where σ > 0, as the tests): the command acting 2 samples late, an actuator saturating
at 2.5, the undeclared bias 0.4 under a multisine of amplitude 1, and the control (the
command acting at once, nothing undeclared), on exact data and at σ = 1e-2 on q, for
several seeds. For each run: the steps, what the first step says about the truth (the
delay k·d in samples; the saturation's learned input map against the true one; the bias),
and the effect's coordinate's rollout RMSE before and after the first step.

    python scripts/diagnosis_inputs.py --out docs/diagnosis/inputs.md
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the cases are the tests' own

import test_diagnose as cases  # noqa: E402


def _delay(step, run) -> str:
    found = cases.delay_of(step)
    if found is None:
        return ""
    d, k = found
    return (f"k·d = {k:.3g}·{d} = {k * d:.3g} samples "
            f"({100 * (k * d / cases.COMMAND_DELAY - 1):+.1f} %)")


def _saturation(step, run) -> str:
    if step["effect"] != "input_saturation":
        return ""
    ell, k, err = cases.saturation_of(step, run.train)
    return f"ℓ = {ell:.3g}, k = {k:.3g}: input map {100 * err:.1f} % off"


def _bias(step, run) -> str:
    if step["effect"] != "bias":
        return ""
    (value,) = step["coefficient"].values()
    return f"{value:.4g} ({100 * (value / 0.4 - 1):+.1f} %)"


def _control(step, run) -> str:
    return ""


def _delayed():
    return cases.delayed()


def _saturated():
    return cases.saturated()


def _biased():
    system, anchor, _, kw = cases.biased(1.0)
    return system, anchor, kw


def _forced_control():
    system, anchor, kw = cases.delayed()
    return system, anchor, {**kw, "command_delay": 0}


# label: (case, what the first step is expected to be, how to read it)
CASES = {"command 2 samples late": (_delayed, "input_delay", _delay),
         "actuator saturating at 2.5": (_saturated, "input_saturation", _saturation),
         "bias 0.4, multisine amplitude 1": (_biased, "bias", _bias),
         "control (nothing undeclared)": (_forced_control, None, _control)}


def one(make, sigma: float, seed: int):
    system, anchor, kw = make()
    with tempfile.TemporaryDirectory() as tmp:
        return cases.run_case(Path(tmp), system, sigma, anchor, seed=seed, **kw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,3,5,7,9")
    ap.add_argument("--sigmas", default="0,0.01")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    sigmas = [float(s) for s in args.sigmas.split(",")]
    lines = ["# Input effects and a weak-input bias over seeds", "",
             "Made by `python scripts/diagnosis_inputs.py --out docs/diagnosis/inputs.md` "
             "(the script's docstring gives the cases; 11 simulated trajectories of 5 s at "
             "50 Hz, 8 to train and 3 to validate, through the CSV path, `eiv.draws=10` where "
             "σ > 0). \"First right\": the first step is the undeclared effect (for the "
             "control: nothing is added). Rollout RMSE on θ, validation trajectories, before "
             "→ after the first step.", "",
             "| case | σ | seed | steps | first step | rollout RMSE |",
             "|---|---|---|---|---|---|"]
    summary = []
    for label, (make, expected, read) in CASES.items():
        for sigma in sigmas:
            right = 0
            for seed in seeds:
                d = one(make, sigma, seed)
                steps = d.diagnosis.steps
                names = "; ".join(f"{s['effect']} on {s['coordinate']}" for s in steps) or "none"
                ok = (not steps if expected is None
                      else bool(steps) and steps[0]["effect"] == expected)
                right += ok
                first = read(steps[0], d) if steps else ""
                rollout = (f"{steps[0]['rollout_rmse_before']['theta']:.3g} → "
                           f"{steps[0]['rollout_rmse_after']['theta']:.3g}" if steps else "")
                line = f"| {label} | {sigma:g} | {seed} | {names} | {first} | {rollout} |"
                lines.append(line)
                print(line, flush=True)
            summary.append(f"- {label}, σ = {sigma:g}: first right in {right} of "
                           f"{len(seeds)} seeds.")
    text = "\n".join(lines + ["", *summary]) + "\n"
    print("\n".join(summary))
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
