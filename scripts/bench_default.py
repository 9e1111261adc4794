"""The default fit's cost per run (issue 22, point 2: median ≤ 3 s and worst ≤ 30 s per cold
run over the robustness grid; the Table 1 sweep, 24 runs serial, ≤ 2 min).

    python scripts/bench_default.py --json docs/benchmarks.json                 # the default
    python scripts/bench_default.py --key default_regression \\
        --json docs/benchmarks.json cv_rollout=none eiv=none output_error=none  # the regression

* cold runs: one ``lsindy-train`` process per setting of the robustness grid (four systems,
  noise on q and q̇ or on q only, six levels: 48 settings) at one seed (``--seed``), one after
  another, each with ``logger=none rollout_after_train=false threads=1`` and its own run
  directory; the wall time of the process (interpreter start, imports, config, the run,
  the outputs) and the run's own ``timings.total`` from its result.json.
* the Table 1 sweep (``--sweep``): ``lsindy-train -m`` over the four systems and six levels,
  noise on q and q̇, one seed, Hydra's basic launcher (serial, one process), wall time.

Extra arguments are overrides for every run (e.g. the previous default's). ``--src DIR``
runs the package found in DIR instead (on PYTHONPATH, ``python -m``), e.g. a ``git archive``
of an earlier commit, for a comparison in the same sitting. The load average is recorded
before and after, and the commit: timings on a shared machine are only comparable at low
load.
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

from _report import merge_json

SYSTEMS = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")
SIGMAS = ("0", "1e-4", "1e-3", "2e-2", "6e-2", "1e-1")
COMMON = ["logger=none", "rollout_after_train=false", "threads=1", "anchor=mass"]
TARGETS = {"median_s": 3.0, "worst_s": 30.0, "sweep_s": 120.0}


ROOT = Path(__file__).resolve().parents[1]
SRC: Path | None = None  # --src


def _exe() -> list[str]:
    exe = Path(sys.executable).parent / "lsindy-train"
    if SRC is None and exe.exists():
        return [str(exe)]
    return [sys.executable, "-m", "lsindy_torch.cli.train"]


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if SRC is not None:
        env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=SRC or ROOT)


def _commit(where: Path) -> str | None:
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, cwd=where)
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def cold_runs(seed: int, extra: list[str], only: list[str] | None) -> list[dict]:
    """One process per setting; each record {system, on, sigma, wall_s, total_s, exact}."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for system in only or SYSTEMS:
            for on in ("q_qd", "q"):
                for sigma in SIGMAS:
                    run_dir = Path(tmp) / f"{system}_{on}_{sigma}"
                    cmd = _exe() + [f"system={system}", f"noise.on={on}",
                                    f"noise.sigma={sigma}", f"seed={seed}", *COMMON, *extra,
                                    f"hydra.run.dir={run_dir}"]
                    t0 = time.perf_counter()
                    proc = _run(cmd)
                    wall = time.perf_counter() - t0
                    rec = {"system": system, "on": on, "sigma": float(sigma), "wall_s": wall,
                           "returncode": proc.returncode}
                    result = run_dir / "result.json"
                    if proc.returncode == 0 and result.exists():
                        r = json.loads(result.read_text())
                        rec.update(total_s=r["timings"]["total"],
                                   exact=bool(r["exact_support"]))
                    else:
                        rec["error"] = proc.stderr.strip().splitlines()[-1:] or ["?"]
                    print(f"{system:18s} {on:4s} σ={sigma:5s} {wall:7.2f} s", flush=True)
                    out.append(rec)
    return out


def sweep(seed: int, extra: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = _exe() + ["-m", f"system={','.join(SYSTEMS)}", f"noise.sigma={','.join(SIGMAS)}",
                        f"seed={seed}", *COMMON, *extra, f"hydra.sweep.dir={tmp}",
                        "resume=false"]
        t0 = time.perf_counter()
        proc = _run(cmd)
        wall = time.perf_counter() - t0
        runs = len(list(Path(tmp).rglob("result.json")))
    return {"wall_s": wall, "runs": runs, "returncode": proc.returncode}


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
    args = ap.parse_args(argv)
    global SRC
    SRC = args.src.resolve() if args.src else None
    rec: dict = {"command": "python scripts/bench_default.py " + " ".join(
        (argv if argv is not None else sys.argv[1:])), "overrides": args.overrides,
        "seed": args.seed, "load_before": os.getloadavg(),
        "src": str(SRC) if SRC else None, "commit": None if SRC else _commit(ROOT)}
    runs = cold_runs(args.seed, args.overrides, args.systems)
    walls = sorted(r["wall_s"] for r in runs)
    rec["runs"] = runs
    rec["cold"] = {"median_s": statistics.median(walls), "worst_s": walls[-1],
                   "failed": sum(r["returncode"] != 0 for r in runs),
                   "exact": sum(bool(r.get("exact")) for r in runs), "n": len(runs)}
    rec["cold"]["pass"] = (rec["cold"]["median_s"] <= TARGETS["median_s"]
                           and rec["cold"]["worst_s"] <= TARGETS["worst_s"])
    if args.sweep:
        rec["sweep"] = sweep(args.seed, args.overrides)
        rec["sweep"]["pass"] = rec["sweep"]["wall_s"] <= TARGETS["sweep_s"]
    rec["load_after"] = os.getloadavg()
    print(json.dumps({k: v for k, v in rec.items() if k != "runs"}, indent=1))
    merge_json(args.json, args.key, rec)


if __name__ == "__main__":
    main()
