"""Wall time and peak memory of ``lsindy-diagnose`` on the targets of issue 22 point 3, each
run in a fresh process (a cold start, as a user runs it); pass or fail, a markdown table.

    python scripts/bench_diagnose.py --repeat 3 --json docs/benchmarks.json

Cases (``--cases``):

* ``1dof``: the simulated single pendulum with undeclared Coulomb friction, σ = 0.01 on q
  and q̇, 16 training trajectories × 10 s at 50 Hz (plus the 4 held out): target ≤ 10 s;
* ``2dof``: the MuJoCo double pendulum with undeclared Coulomb friction in the elbow,
  σ = 0.01 (scripts/mujoco_sets.py, 16 × 10 s at 50 Hz; the command of
  docs/diagnosis/mujoco.md): target ≤ 30 s;
* ``long``: one recording of a forced Duffing oscillator (ẍ + 2ζω₀ẋ + ω₀²x + βx³ = u,
  ω₀ = 2π·1.5 rad/s, ζ = 0.02, β = ω₀², u a 5-tone multisine logged as an input, x with
  noise 1e-3 of its spread) at 610 Hz, at ``--sizes`` samples (default 1.6e4, 3.2e4,
  6.5e4, 1.3e5): target ≤ 60 s at 1.3e5 and peak memory flat in the samples. The declared
  library (``library.poly_order=2``) has no x⁴ term: the cubic stiffness is the undeclared
  effect.

Each run's wall time is measured around the subprocess, its CPU time (user + system) and
peak RSS from ``os.wait4`` (that child's own rusage); the CPU time is the figure least
moved by other jobs on a shared machine. The load average is recorded at the start and end of
every run. ``--src DIR`` runs the package found in DIR (on PYTHONPATH) instead, e.g. a
``git archive`` of an earlier commit, for before / after figures; ``--timeout`` stops a
run (recorded as such). Data sets are written once under ``--cache``. The JSON key
(``--key``, default ``diagnose``) is replaced in ``--json``; other keys are kept.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _report import compile_package, merge_json, package_env

ROOT = Path(__file__).resolve().parent.parent
TARGETS = {"1dof": 10.0, "2dof": 30.0, "long": 60.0}
ONE_DOF = ["system=single_pendulum", "system.params.damping_kind=coulomb", "noise.sigma=0.01",
           "data.n_trajectories=16", "data.duration=10", "data.rate=50"]
# the command of docs/diagnosis/mujoco.md (σ = 0.01, mass anchor on theta1), threads=1 as there
TWO_DOF = ["data=measured", "data.coordinates=[theta1,theta2]",
           "data.velocities=[theta1_dot,theta2_dot]", "data.trajectory=traj",
           "data.angles=[theta1,theta2]", "data.split.by=trajectory", "data.split.validation=0.25",
           "library.rayleigh.rates=relative", "threads=1", "anchor={mass: {theta1: 1.13333}}"]
LONG = ["data=measured", "data.coordinates=[x]", "data.inputs=[u]",
        "+inputs={u: {coordinate: x, gain: learn}}", "library.poly_order=2"]
RATE = 610.0


def duffing_csv(path: Path, n_samples: int, rate: float = RATE, seed: int = 0) -> Path:
    """One record of the forced Duffing oscillator (see the module docstring)."""
    from scipy.integrate import solve_ivp
    if path.exists():
        return path
    w0, zeta = 2 * np.pi * 1.5, 0.02
    beta = w0**2
    rng = np.random.default_rng(seed)
    f, ph = rng.uniform(0.3, 2.5, 5), rng.uniform(0, 2 * np.pi, 5)
    amp = 0.6 * w0**2 / np.sqrt(5)
    u = lambda t: amp * np.sum(np.sin(2 * np.pi * np.multiply.outer(t, f) + ph), axis=-1)
    rhs = lambda t, y: [y[1], u(t) - 2 * zeta * w0 * y[1] - w0**2 * y[0] - beta * y[0] ** 3]
    t = np.arange(n_samples) / rate
    sol = solve_ivp(rhs, (0, t[-1]), [0.3, 0.0], t_eval=t, rtol=1e-10, atol=1e-10,
                    method="DOP853")
    x = sol.y[0] + 1e-3 * np.std(sol.y[0]) * rng.standard_normal(t.size)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.column_stack([t, x, u(t)]), delimiter=",", header="t,x,u",
               comments="", fmt="%.10g")
    return path


def mujoco_csv(cache: Path) -> Path:
    path = cache / "mujoco" / "double_coulomb_s0.01.csv"
    if not path.exists():
        subprocess.run([sys.executable, str(ROOT / "scripts" / "mujoco_sets.py"), "--out",
                        str(path.parent), "--cases", "double_coulomb", "--sigmas", "0.01"],
                       check=True, cwd=ROOT)
    return path


def run_once(args: list[str], src: Path | None, timeout: float) -> dict:
    """One cold ``lsindy-diagnose`` process: wall time, its peak RSS, loads, outcome."""
    env = package_env(src)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "lsindy_torch.cli.diagnose", *args,
               f"hydra.run.dir={tmp}/run"]
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        err_file = open(Path(tmp) / "stderr.txt", "w+")
        proc = subprocess.Popen(cmd, cwd=src or ROOT, env=env, stdout=subprocess.DEVNULL,
                                stderr=err_file, text=True)
        status, timed_out = None, False
        while status is None:
            pid, st, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                status = st
                break
            if time.perf_counter() - t0 > timeout:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
                timed_out = True
                break
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        err_file.seek(0)
        err = err_file.read()
        err_file.close()
        out = {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
               "peak_rss_mb": usage.ru_maxrss / 1024, "exit": proc.returncode,
               "timed_out": timed_out, "load_start": load0[0], "load_end": os.getloadavg()[0]}
        progress = [ln for ln in err.splitlines() if ln.startswith("[")]
        out["last_progress"] = progress[-1] if progress else None
        js = Path(tmp) / "run" / "diagnosis.json"
        if js.exists():
            d = json.loads(js.read_text())
            out["steps"] = [{"effect": s["effect"], "coordinate": s["coordinate"],
                             "coefficient": s["coefficient"]} for s in d["steps"]]
            out["stopped_because"] = d["stopped_because"]
            out["loop_s"] = d.get("timings", {}).get("total")
        elif not timed_out:
            out["error"] = err[-2000:]
    return out


def summarise(runs: list[dict]) -> dict:
    ok = [r for r in runs if r["exit"] == 0 and not r["timed_out"]]
    med = lambda k: statistics.median(r[k] for r in ok) if ok else None
    return {"wall_s": med("wall_s"), "cpu_s": med("cpu_s"), "peak_rss_mb": med("peak_rss_mb"),
            "loop_s": statistics.median(r["loop_s"] for r in ok if r.get("loop_s") is not None)
            if ok else None,
            "load": [min(min(r["load_start"], r["load_end"]) for r in runs),
                     max(max(r["load_start"], r["load_end"]) for r in runs)],
            "n_ok": len(ok), "runs": runs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="1dof,2dof,long")
    ap.add_argument("--sizes", default="16000,32000,65000,130000")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--repeat-long", type=int, default=1,
                    help="repeats of each long-record size (at most --repeat)")
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--src", type=Path, default=None)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bench_diagnose"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--key", default="diagnose")
    a = ap.parse_args()
    plan: list[tuple[str, str, list[str], int | None]] = []
    for case in a.cases.split(","):
        if case == "1dof":
            plan.append(("1dof", "single pendulum, Coulomb, σ = 0.01, 16 × 10 s at 50 Hz",
                         ONE_DOF, None))
        elif case == "2dof":
            path = mujoco_csv(a.cache)
            plan.append(("2dof", "MuJoCo double pendulum, elbow Coulomb, σ = 0.01, 16 × 10 s "
                         "at 50 Hz", [*TWO_DOF, f"data.path={path}"], None))
        elif case == "long":
            for n in (int(float(s)) for s in a.sizes.split(",")):
                path = duffing_csv(a.cache / f"duffing_{n}.csv", n)
                plan.append((f"long_{n}", f"Duffing oscillator, one record of {n} samples at "
                             f"{RATE:g} Hz", [*LONG, f"data.path={path}"], n))
        else:
            raise SystemExit(f"unknown case {case!r}")
    bytecode = compile_package(a.src)
    results = {}
    for name, what, args, n in plan:
        runs = []
        for i in range(a.repeat if n is None else min(a.repeat, a.repeat_long)):
            r = run_once(args, a.src, a.timeout)
            runs.append(r)
            print(f"{name} #{i + 1}: {r['wall_s']:.1f} s (CPU {r['cpu_s']:.1f} s), "
                  f"{r['peak_rss_mb']:.0f} MB, exit "
                  f"{r['exit']}{' (timed out)' if r['timed_out'] else ''}, load "
                  f"{r['load_start']:.2f}-{r['load_end']:.2f}", file=sys.stderr, flush=True)
            if r["timed_out"]:
                break  # a timed-out case is not repeated
        res = {"what": what, "command": "lsindy-diagnose " + " ".join(args), **summarise(runs)}
        if n is not None:
            res["samples"] = n
            res["raw_data_mb"] = n * 5 * 8 / 2**20  # t, q, q̇, q̈, u as float64
        base = name.split("_")[0]
        target = TARGETS[base] if base != "long" or n == max(
            p[3] for p in plan if p[3] is not None) else None
        if target is not None:
            res["target_s"] = target
            res["pass"] = res["wall_s"] is not None and res["wall_s"] <= target
        results[name] = res
    payload = {"created": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": {
        "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
        "python": platform.python_version()},
        "src": str(a.src) if a.src else None, "bytecode": bytecode, "repeat": a.repeat,
        "cases": results}
    merge_json(a.json, a.key, payload)
    print("| case | wall time (median) | CPU time | peak RSS | loop | load | target | result "
          "| outcome |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        fmt = lambda v, u: "—" if v is None else f"{v:.1f} {u}" if u == "s" else f"{v:.0f} {u}"
        steps = "; ".join(f"{s['effect']} on {s['coordinate']} "
                          f"{', '.join(f'{v:.4g}' for v in s['coefficient'].values())}"
                          for s in r["runs"][0].get("steps", [])) or (
            "timed out" if r["runs"][0]["timed_out"] else "nothing added")
        target = f"≤ {r['target_s']:g} s" if "target_s" in r else "—"
        result = ("pass" if r.get("pass") else "fail") if "pass" in r else "—"
        print(f"| {name} | {fmt(r['wall_s'], 's')} | {fmt(r['cpu_s'], 's')} | "
              f"{fmt(r['peak_rss_mb'], 'MB')} | "
              f"{fmt(r['loop_s'], 's')} | {r['load'][0]:.1f}–{r['load'][1]:.1f} | {target} | "
              f"{result} | {steps} |")


if __name__ == "__main__":
    main()
