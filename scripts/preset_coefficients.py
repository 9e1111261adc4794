"""The coefficients of one run of each experiment preset (and of the plain default), run
twice: a check that a refactoring leaves behaviour unchanged (issue 21, point 7).

    python scripts/preset_coefficients.py --out /tmp/preset_before.json
    ... change the code ...
    python scripts/preset_coefficients.py --out /tmp/preset_after.json
    python scripts/preset_coefficients.py --compare /tmp/preset_before.json /tmp/preset_after.json

Each preset of ``conf/experiment/`` is one ``lsindy-train +experiment=<name>`` run, without
``-m``: Hydra's RUN mode ignores the preset's sweeper parameters, so the run has the
preset's settings at the default system and the default point of its grid (double pendulum,
seed 0, the default optimizer). ``default`` is a plain ``lsindy-train`` (its validation
rollout included). The ``extra:*`` runs are not presets: they switch on the stages no
preset uses (measured data; errors-in-variables, cross-validated rollout, output error and
ensemble on a small noisy problem), so that a change there shows too. Every run takes
seconds to a minute on one core; none needs a smaller override.

The JSON written is ``{name: {"1": record, "2": record}}``, each record holding the
result.json's ``lagrangian`` and ``dissipation`` coefficients (and, compared as well,
``coefficient_std``, ``residual_rms``, ``inclusion_probability``, which refinements were
applied, and the rollout's RMSE where there is one).
``--compare`` prints the largest difference per preset and exits 1 above ``--tol``.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RUNS: dict[str, list[str]] = {
    "default": [],
    "paper_fig3": ["+experiment=paper_fig3"],
    "paper_table1": ["+experiment=paper_table1"],
    "paper_table2": ["+experiment=paper_table2"],
    "paper_table3": ["+experiment=paper_table3"],
    "robustness": ["+experiment=robustness"],
    # not presets: the stages the presets leave off
    "extra:measured": ["data=multiarm_single", "anchor={th1_dot**2: 0.5}", "logger=none", "rollout_after_train=false"],
    "extra:refinements": ["noise.sigma=1e-3", "data.n_trajectories=6", "logger=none",
                          "rollout_after_train=false", "eiv.draws=3", "ensemble.models=4",
                          "cv_rollout.enabled=true", "output_error.enabled=true",
                          "uncertainty.bootstrap=20"],
}

KEYS = ("lagrangian", "dissipation", "coefficient_std", "residual_rms",
        "inclusion_probability")


def record(result: dict) -> dict:
    """What is compared of one result.json."""
    out = {k: result.get(k) for k in KEYS}
    # which refinements ran (their outcome is in the coefficients)
    out["refined"] = {k: (result.get(k) or {}).get("applied")
                      for k in ("eiv", "output_error") if result.get(k)}
    if result.get("cv_rollout"):
        out["refined"]["cv_rollout_steps"] = len(result["cv_rollout"].get("steps", []))
    rollout = result.get("rollout") or {}
    if "rmse" in rollout:
        out["rollout_rmse"] = rollout["rmse"]
    return out


def run_one(name: str, overrides: list[str], run_dir: Path) -> dict:
    cmd = [str(Path(sys.executable).with_name("lsindy-train")), *overrides,
           f"hydra.run.dir={run_dir}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: {' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return record(json.loads((run_dir / "result.json").read_text()))


def numbers(a, b, path=""):
    """Pairs (path, difference) of the numbers in two nested records (inf: shapes differ)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            yield path, math.inf, f"keys differ: {sorted(set(a) ^ set(b))}"
        for k in set(a) & set(b):
            yield from numbers(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)):
        d = abs(a - b) if math.isfinite(a) and math.isfinite(b) else (0.0 if a == b or (
            math.isnan(a) and math.isnan(b)) else math.inf)
        yield path, d, ""
    elif a != b:
        yield path, math.inf, f"{a!r} != {b!r}"


def compare(before: dict, after: dict, tol: float) -> int:
    worst_all, bad = 0.0, 0
    for name in sorted(set(before) | set(after)):
        if name not in before or name not in after:
            print(f"{name}: only in {'after' if name not in before else 'before'}")
            bad += 1
            continue
        worst, where = 0.0, ""
        for run in sorted(set(before[name]) | set(after[name])):
            for key in ("lagrangian", "dissipation"):
                for path, d, why in numbers(before[name].get(run, {}).get(key),
                                            after[name].get(run, {}).get(key), key):
                    if d > worst:
                        worst, where = d, f"run {run} {path} {why}".strip()
        other = max((d for run in before[name] if run in after[name]
                     for _, d, _ in numbers(before[name][run], after[name][run])), default=0.0)
        print(f"{name}: max |Δ coefficient| = {worst:.3g}{' at ' + where if where else ''}; "
              f"max Δ over the rest of the record = {other:.3g}")
        worst_all = max(worst_all, worst)
        bad += worst > tol
    print(f"all: max |Δ coefficient| = {worst_all:.3g} (tolerance {tol:g})")
    return 1 if bad else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", help="the JSON to write")
    ap.add_argument("--only", nargs="*", help="these runs only (names as in RUNS)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--tol", type=float, default=1e-12)
    args = ap.parse_args()
    if args.compare:
        before, after = (json.loads(Path(p).read_text()) for p in args.compare)
        raise SystemExit(compare(before, after, args.tol))
    if not args.out:
        ap.error("--out or --compare is needed")
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="preset_coefficients_") as tmp:
        for name, overrides in RUNS.items():
            if args.only and name not in args.only:
                continue
            out[name] = {str(k): run_one(f"{name} #{k}", overrides,
                                         Path(tmp) / name.replace(":", "_") / str(k))
                         for k in range(1, args.repeats + 1)}
    Path(args.out).write_text(json.dumps(out, indent=1, sort_keys=True))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
