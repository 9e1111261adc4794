"""Wall time of the strongest refinement stack (issue 22, point 2: "the default is fast").

    python scripts/bench_stack.py --out /tmp/stack_before.json
    ... change the code ...
    python scripts/bench_stack.py --out /tmp/stack_after.json
    python scripts/bench_stack.py --compare /tmp/stack_before.json /tmp/stack_after.json

Each case is one cold ``lsindy-train`` process (``logger=none rollout_after_train=false
threads=1``, its own ``hydra.run.dir`` under a temporary folder) with the stack

    anchor=mass eiv.draws=10 cv_rollout.enabled=true output_error.enabled=true
    output_error.add=true output_error.add_lagrangian=true output_error.swaps=true
    output_error.prune=true

The record of a run: its wall time, the stage timings of result.json (``timings``), the
learned coefficients, the supports, the cross-validated rollout's steps and the output-error
report (its stages, added / swaps / added_lagrangian / pruned, cost), and the machine's load
(``os.getloadavg``) before and after. With ``--repeats k`` each case runs k times
(interleaved: case 1, case 2, ..., case 1, ...), and the comparison takes medians.

``--compare BEFORE AFTER`` prints per case the speed-up of the median wall time and of the
median output_error and cv_rollout stage times, the largest relative coefficient difference
(|a - b| / max(|a|, |b|, 1e-300) over both libraries) and whether the supports, the
cross-validated rollout's accepted steps and the output-error report's decisions (the
terms added, the swap trials and their outcome, the Lagrangian terms added, the pruned
terms) are identical. ``--pythonpath DIR`` runs the processes on another checkout of the
package (e.g. an unpacked ``git archive`` of the base commit), so a baseline can be
re-measured beside the new code in the same conditions.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

STACK = ["anchor=mass", "eiv.draws=10", "cv_rollout.enabled=true",
         "output_error.enabled=true", "output_error.add=true",
         "output_error.add_lagrangian=true", "output_error.swaps=true",
         "output_error.prune=true"]
COMMON = ["logger=none", "rollout_after_train=false", "threads=1"]

CASES: dict[str, list[str]] = {
    "double_pendulum": ["system=double_pendulum", "noise.on=q", "noise.sigma=0.06", "seed=0"],
    "cart_pendulum": ["system=cart_pendulum", "noise.on=q", "noise.sigma=0.06", "seed=0"],
    "spherical_pendulum": ["system=spherical_pendulum", "noise.on=q_qd", "noise.sigma=0.02",
                           "seed=0"],
    "single_pendulum": ["system=single_pendulum", "noise.on=q", "noise.sigma=0.1", "seed=0"],
}

DECISIONS = ("added", "swaps", "added_lagrangian", "pruned")


def record(result: dict, wall: float, load: tuple[float, float]) -> dict:
    """What is kept of one run."""
    oe = result.get("output_error") or {}
    cv = result.get("cv_rollout") or {}
    return {
        "wall": wall,
        "load": list(load),
        "timings": result.get("timings", {}),
        "lagrangian": result.get("lagrangian", {}),
        "dissipation": result.get("dissipation", {}),
        "output_error": {k: oe.get(k) for k in (*DECISIONS, "stages", "cost", "applied",
                                                "cost_start", "misfit")},
        "cv_rollout": {k: cv.get(k) for k in ("steps", "tried", "error", "error_start")},
    }


def run_one(name: str, run_dir: Path, pythonpath: str | None) -> dict:
    cmd = [str(Path(sys.executable).with_name("lsindy-train")), *CASES[name], *STACK,
           *COMMON, f"hydra.run.dir={run_dir}"]
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=pythonpath or ROOT, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{name}: {' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    rec = record(json.loads((run_dir / "result.json").read_text()), wall,
                 (load0, os.getloadavg()[0]))
    t = rec["timings"]
    print(f"{name}: {wall:.1f} s (output_error {t.get('output_error', 0):.1f} s, cv_rollout "
          f"{t.get('cv_rollout', 0):.1f} s; load {load0:.2f})", flush=True)
    return rec


# --- comparison ---------------------------------------------------------------------------

def support(rec: dict) -> tuple[list[str], list[str]]:
    return (sorted(k for k, v in rec["lagrangian"].items() if v != 0),
            sorted(k for k, v in rec["dissipation"].items() if v != 0))


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def coef_diff(a: dict, b: dict) -> tuple[float, str]:
    worst, where = 0.0, ""
    for lib in ("lagrangian", "dissipation"):
        for k in set(a[lib]) | set(b[lib]):
            if k not in a[lib] or k not in b[lib]:
                return float("inf"), f"{lib}/{k} in one only"
            d = rel(a[lib][k], b[lib][k])
            if d > worst:
                worst, where = d, f"{lib}/{k}"
    return worst, where


def skeleton(value):
    """A report with its numbers taken out (the decisions: names, order, lengths)."""
    if isinstance(value, dict):
        return {k: skeleton(v) for k, v in value.items()}
    if isinstance(value, list):
        return [skeleton(v) for v in value]
    if isinstance(value, float):
        return "#"
    return value


def numbers(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from numbers(v)
    elif isinstance(value, list):
        for v in value:
            yield from numbers(v)
    elif isinstance(value, float):
        yield value


def max_rel_numbers(a, b) -> float:
    xs, ys = list(numbers(a)), list(numbers(b))
    if len(xs) != len(ys):
        return float("inf")
    return max((rel(x, y) for x, y in zip(xs, ys)), default=0.0)


def decisions(rec: dict) -> dict:
    oe = rec["output_error"]
    out = {k: skeleton(oe.get(k)) for k in DECISIONS}
    out["oe_stages_kept"] = [(s.get("windows"), s.get("kept")) for s in oe.get("stages") or []]
    out["cv_steps"] = skeleton(rec["cv_rollout"].get("steps"))
    out["cv_tried"] = skeleton(rec["cv_rollout"].get("tried"))
    return out


def median(runs: list[dict], key) -> float:
    return statistics.median(key(r) for r in runs)


def compare(before: dict, after: dict) -> int:
    bad = 0
    print(f"{'case':20s} {'wall before':>11s} {'after':>7s} {'×':>6s} | {'OE before':>9s} "
          f"{'after':>7s} {'×':>6s} | {'CV before':>9s} {'after':>7s} {'×':>6s} | "
          f"max rel Δcoef | same decisions")
    for name in CASES:
        if not before.get(name) or not after.get(name):
            continue  # not run (yet) on one side
        b, a = before[name], after[name]
        cols = []
        for key in (lambda r: r["wall"], lambda r: r["timings"].get("output_error", 0.0),
                    lambda r: r["timings"].get("cv_rollout", 0.0)):
            mb, ma = median(b, key), median(a, key)
            cols.append(f"{mb:9.1f} {ma:7.1f} {mb / max(ma, 1e-9):6.1f}")
        worst, where = max((coef_diff(x, y) for x in b for y in a), key=lambda p: p[0])
        same = all(support(x) == support(y) and decisions(x) == decisions(y)
                   for x in b for y in a)
        cost = max(max_rel_numbers(x["output_error"], y["output_error"]) for x in b for y in a)
        print(f"{name:20s} {cols[0]:>26s} | {cols[1]} | {cols[2]} | {worst:9.2g} "
              f"({where}) | {'yes' if same else 'NO'} (max rel Δ of the report's numbers "
              f"{cost:.2g})")
        if not same:
            bad += 1
            for x, y in zip(b, a):
                if support(x) != support(y):
                    print(f"   supports: {support(x)} != {support(y)}")
                dx, dy = decisions(x), decisions(y)
                for k in dx:
                    if dx[k] != dy[k]:
                        print(f"   {k}: {dx[k]} != {dy[k]}")
    for tag, data in (("before", before), ("after", after)):
        loads = [r["load"][0] for runs in data.values() for r in runs]
        if loads:
            print(f"load average ({tag}): median {statistics.median(loads):.2f}, "
                  f"range {min(loads):.2f}–{max(loads):.2f}")
    return 1 if bad else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", help="the JSON to write")
    ap.add_argument("--only", nargs="*", choices=list(CASES), help="these cases only")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--pythonpath", help="run the package from this checkout")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args()
    if args.compare:
        before, after = (json.loads(Path(p).read_text()) for p in args.compare)
        raise SystemExit(compare(before, after))
    if not args.out:
        ap.error("--out or --compare is needed")
    names = [n for n in CASES if not args.only or n in args.only]
    out: dict[str, list[dict]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory(prefix="bench_stack_") as tmp:
        for k in range(args.repeats):
            for name in names:
                out[name].append(run_one(name, Path(tmp) / f"{name}_{k}", args.pythonpath))
                Path(args.out).write_text(json.dumps(out, indent=1, sort_keys=True))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
