"""The default fit's cost per run (issue 22, point 2: median ≤ 3 s and worst ≤ 30 s per cold
run over the robustness grid; the Table 1 sweep, 24 runs serial, ≤ 2 min).

    python scripts/bench_default.py --json docs/benchmarks.json                 # the default
    python scripts/bench_default.py --key default_regression \\
        --json docs/benchmarks.json cv_rollout=none eiv=none output_error=none  # the regression

* cold runs: one ``lsindy-train`` process per setting of the robustness grid (four systems,
  noise on q and q̇ or on q only, six levels: 48 settings) at one seed (``--seed``), one after
  another, each with ``logger=none rollout_after_train=false threads=1`` and its own run
  directory; the wall time of the process (interpreter start, imports, config, the run,
  the outputs) and the run's own ``timings.total`` from its result.json. Each package's
  bytecode is compiled first (``_report.compile_package``: what a user's second run has).
* the Table 1 sweep (``--sweep``): ``lsindy-train -m`` over the four systems and six levels,
  noise on q and q̇, one seed, Hydra's basic launcher (serial, one process), wall time.

Extra arguments are overrides for every run (e.g. the previous default's). ``--src DIR``
runs the package found in DIR instead (on PYTHONPATH, ``python -m``), e.g. a ``git archive``
of an earlier commit. ``--baseline DIR`` times such a package beside this one, interleaved:
each setting's run of the baseline, then this one's, and the baseline's sweep, then this
one's; its record goes under ``--baseline-key`` (``--baseline-label`` names it there, e.g.
its commit). On a shared machine whose speed drifts over minutes, only interleaved timings
compare two commits. The load average is recorded before and after, and the commit.

    git archive 565a358 | tar -x -C /tmp/base
    python scripts/bench_default.py --sweep --baseline /tmp/base --baseline-label 565a358 \
        --json docs/benchmarks.json --key K --baseline-key K_565a358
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

from _report import compile_package, merge_json, package_env

SYSTEMS = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")
SIGMAS = ("0", "1e-4", "1e-3", "2e-2", "6e-2", "1e-1")
COMMON = ["logger=none", "rollout_after_train=false", "threads=1", "anchor=mass"]
TARGETS = {"median_s": 3.0, "worst_s": 30.0, "sweep_s": 120.0}


ROOT = Path(__file__).resolve().parents[1]


def _exe(src: Path | None) -> list[str]:
    exe = Path(sys.executable).parent / "lsindy-train"
    if src is None and exe.exists():
        return [str(exe)]
    return [sys.executable, "-m", "lsindy_torch.cli.train"]


def _run(cmd: list[str], src: Path | None) -> subprocess.CompletedProcess:
    """``cmd`` with the package of ``src`` (None: the installed one)."""
    env = package_env(src)
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=src or ROOT)


def _commit(where: Path) -> str | None:
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, cwd=where)
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def cold_runs(seed: int, extra: list[str], only: list[str] | None,
              srcs: list[Path | None]) -> list[list[dict]]:
    """One process per setting and package (``srcs``, in turn at each setting); per package
    its records {system, on, sigma, wall_s, total_s, exact}."""
    out: list[list[dict]] = [[] for _ in srcs]
    with tempfile.TemporaryDirectory() as tmp:
        for system in only or SYSTEMS:
            for on in ("q_qd", "q"):
                for sigma in SIGMAS:
                    for k, src in enumerate(srcs):
                        out[k].append(_cold_run(Path(tmp) / f"{k}_{system}_{on}_{sigma}",
                                                src, system, on, sigma, seed, extra))
    return out


def _cold_run(run_dir: Path, src: Path | None, system: str, on: str, sigma: str, seed: int,
              extra: list[str]) -> dict:
    cmd = _exe(src) + [f"system={system}", f"noise.on={on}", f"noise.sigma={sigma}",
                       f"seed={seed}", *COMMON, *extra, f"hydra.run.dir={run_dir}"]
    t0 = time.perf_counter()
    proc = _run(cmd, src)
    wall = time.perf_counter() - t0
    rec = {"system": system, "on": on, "sigma": float(sigma), "wall_s": wall,
           "returncode": proc.returncode}
    result = run_dir / "result.json"
    if proc.returncode == 0 and result.exists():
        r = json.loads(result.read_text())
        rec.update(total_s=r["timings"]["total"], exact=bool(r["exact_support"]))
    else:
        rec["error"] = proc.stderr.strip().splitlines()[-1:] or ["?"]
    print(f"{str(src or 'this'):>18}  {system:18s} {on:4s} σ={sigma:5s} {wall:7.2f} s", flush=True)
    return rec


def sweep(seed: int, extra: list[str], src: Path | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = _exe(src) + ["-m", f"system={','.join(SYSTEMS)}",
                           f"noise.sigma={','.join(SIGMAS)}", f"seed={seed}", *COMMON, *extra,
                           f"hydra.sweep.dir={tmp}", "resume=false"]
        t0 = time.perf_counter()
        proc = _run(cmd, src)
        wall = time.perf_counter() - t0
        runs = len(list(Path(tmp).rglob("result.json")))
    return {"wall_s": wall, "runs": runs, "returncode": proc.returncode}


def _summary(runs: list[dict]) -> dict:
    walls = sorted(r["wall_s"] for r in runs)
    cold = {"median_s": statistics.median(walls), "worst_s": walls[-1],
            "failed": sum(r["returncode"] != 0 for r in runs),
            "exact": sum(bool(r.get("exact")) for r in runs), "n": len(runs)}
    cold["pass"] = cold["median_s"] <= TARGETS["median_s"] and cold["worst_s"] <= TARGETS["worst_s"]
    return cold


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("overrides", nargs="*", help="lsindy-train overrides for every run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--systems", nargs="+", default=None, choices=SYSTEMS)
    ap.add_argument("--sweep", action="store_true", help="also time the Table 1 sweep")
    ap.add_argument("--json", default=None, help="merge the record into this JSON file")
    ap.add_argument("--key", default="default", help="its key there")
    ap.add_argument("--src", type=Path, default=None,
                    help="run the package in this directory (e.g. a git archive)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="also time the package in this directory, interleaved")
    ap.add_argument("--baseline-key", default=None,
                    help="the baseline's key in --json (default: KEY_baseline)")
    ap.add_argument("--baseline-label", default=None,
                    help="what the baseline is, for its record (e.g. its commit)")
    args = ap.parse_args(argv)
    src = args.src.resolve() if args.src else None
    srcs = ([args.baseline.resolve()] if args.baseline else []) + [src]
    command = "python scripts/bench_default.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    bytecode = [compile_package(where) for where in srcs]
    load_before = os.getloadavg()
    runs = cold_runs(args.seed, args.overrides, args.systems, srcs)
    recs = [{"command": command, "overrides": args.overrides, "seed": args.seed,
             "load_before": load_before, "src": str(where) if where else None,
             "commit": None if where else _commit(ROOT), "bytecode": code, "runs": got,
             "cold": _summary(got)} for where, got, code in zip(srcs, runs, bytecode)]
    if args.baseline:
        recs[0]["commit"] = args.baseline_label
        recs[0]["baseline_of"] = args.key
    if args.sweep:
        for where, rec in zip(srcs, recs):
            rec["sweep"] = sweep(args.seed, args.overrides, where)
            rec["sweep"]["pass"] = rec["sweep"]["wall_s"] <= TARGETS["sweep_s"]
    keys = ([args.baseline_key or f"{args.key}_baseline"] if args.baseline else []) + [args.key]
    for key, rec in zip(keys, recs):
        rec["load_after"] = os.getloadavg()
        print(key, json.dumps({k: v for k, v in rec.items() if k != "runs"}, indent=1))
        merge_json(args.json, key, rec)


if __name__ == "__main__":
    main()
