"""Speed of every stage on the paper's double pendulum (20 × 5 s at 50 Hz, 97 candidates),
the simulator, and (``--sweep``) the serial Table 1 sweep; the issue's targets, pass or fail.

    python scripts/bench_speed.py --repeat 7 --sweep --json docs/benchmarks.json

Times are medians of ``--repeat`` runs after one warm-up run (the first forward-mode AD call
of a process loads torch's jvp decompositions, about a second, once; reported separately).
The data are those of a Table 1 run with seed 0 (the pipeline's child seeds for simulation
and noise). Stages:

* simulate: ``simulate`` of each Table 1 system, batched (default) and per trajectory;
* derivatives: Savitzky–Golay with the window chosen by GCV (the pipeline's default), on
  data with noise σ = 1e-3 and 2e-2 on q and q̇;
* Θ: the strong-form regression matrix of the full library (89 Lagrangian + 8 Rayleigh
  terms) and of the cleaned one (71), 5 000 samples × 2 coordinates; and Θ as normal
  equations (ΘᵀΘ, Θᵀτ), strong and weak form;
* hygiene: removal of null and dependent terms;
* identification: ``fit`` from trajectories to the model (hygiene, Θ as normal equations,
  sparse phase on the λ path, refits, selection), default weak form and strong form, on
  exact and on noisy data; without the bootstrap, which is timed as its own stage
  (``coefficient_std``, 200 draws, the default of ``FitConfig.bootstrap``);
* rollout: the identified model integrated for 5 s from a new initial condition;
* ``--sweep``: ``lsindy-train -m +experiment=paper_table1 seed=0`` (four systems × six noise
  levels, 24 runs, serial, no rollout, no logger) in a subprocess: wall and CPU time, the
  process start-up, and each stage summed over the runs (from their result.json).

``--threads k``: torch's intra-op threads for this process and the sweep (OMP_NUM_THREADS);
default torch's own choice (one per core, here 2).

``--devices cpu,cuda``: the Θ, identification and bootstrap stages also on CUDA where
``torch.cuda.is_available()``; skipped (and recorded as skipped) otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
from lsindy_torch.regression.euler_lagrange import accumulate_normal_equations, regression_matrix
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.fit import fit
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.data.noise import add_noise
from lsindy_torch.runs.setup import run_seeds
from lsindy_torch.dynamics.rollout import rollout
from lsindy_torch.regression.rows import coefficient_std
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system
from lsindy_torch.regression.weak_form import WeakForm, accumulate_weak_normal_equations

ROOT = Path(__file__).resolve().parent.parent
TABLE1 = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")
TARGETS = {"theta_full_s": 0.050, "identification_s": 0.5, "table1_sweep_s": 120.0}


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _system(name: str):
    import yaml
    cfg = yaml.safe_load((ROOT / "conf" / "system" / f"{name}.yaml").read_text())
    return make_system(name, **(cfg.get("params") or {}))


CPU_TIMES: dict[str, float] = {}  # median process CPU time per measured key (all threads)


def timed(fn, repeat: int, sync=None, warmup: bool = True, key: str | None = None) -> float:
    """Median wall time of ``repeat`` calls (after one warm-up call); with ``key``, the
    median process CPU time (user + system, all threads) goes into ``CPU_TIMES[key]``."""
    if warmup:
        fn()
    times, cpu = [], []
    for _ in range(max(1, repeat)):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        if sync is not None:
            sync()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    if key is not None:
        CPU_TIMES[key] = statistics.median(cpu)
    return statistics.median(times)


def bench_simulate(repeat: int) -> dict:
    seed = run_seeds(0)["simulate"]
    out = {}
    for name in TABLE1:
        system = _system(name)
        simulate(system, n_trajectories=1, duration=0.1, seed=seed)  # compile the equations
        out[name] = {
            "batched_s": timed(lambda: simulate(system, seed=seed), repeat, warmup=False),
            "per_trajectory_s": timed(lambda: simulate(system, seed=seed, batch=False),
                                      repeat, warmup=False)}
    return out


def bench_device(device: str, repeat: int, data: dict, lag, ray, lag_c, ray_c, known) -> dict:
    """Θ, identification, bootstrap and rollout on one device."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float64, device=device)
    exact = data["exact"]
    q, qd, qdd = (as_t(exact.flat(k)) for k in ("q", "qd", "qdd"))
    res: dict = {}
    cpu: dict = {}

    def measure(key, fn, reps=repeat, **kw):
        res[key] = timed(fn, reps, sync, key=key, **kw)
        cpu[key] = CPU_TIMES[key]

    few = max(1, repeat // 2)
    measure("theta_full_s", lambda: regression_matrix(lag, ray, q, qd, qdd))
    measure("theta_clean_s", lambda: regression_matrix(lag_c, ray_c, q, qd, qdd))
    measure("normal_equations_strong_s",
            lambda: accumulate_normal_equations(lag_c, ray_c, q, qd, qdd))
    measure("normal_equations_weak_s",
            lambda: accumulate_weak_normal_equations(lag_c, ray_c, exact, WeakForm(),
                                                     torch.float64, device))
    cfg = lambda **regression: FitConfig(uncertainty={"bootstrap": 0}, regression=regression,
                                         device=device)
    measure("identification_s", lambda: fit(exact, lag, ray, known=known, config=cfg()))
    measure("identification_strong_form_s",
            lambda: fit(exact, lag, ray, known=known, config=cfg(formulation="strong")))
    r = fit(exact, lag, ray, known=known, config=cfg())
    res["identification_stages_s"] = r.timings
    res["identification_support"] = sorted(r.support)
    fits = {"exact": r}
    for key, noisy in data["noisy"].items():
        measure(f"identification_{key}_s", lambda: fit(noisy, lag, ray, known=known,
                                                       config=cfg()))
        fits[key] = fit(noisy, lag, ray, known=known, config=cfg())
        res[f"identification_{key}_stages_s"] = fits[key].timings
    boot = FitConfig(device=device)  # bootstrap=200, the default
    measure("bootstrap_s", lambda: coefficient_std([exact], r.model, known, boot,
                                                   boot.uncertainty.bootstrap, 0), few)
    noisy = data["noisy"]["sigma_0.02"]
    measure("bootstrap_sigma_0.02_s", lambda: coefficient_std(
        [noisy], fits["sigma_0.02"].model, known, boot, boot.uncertainty.bootstrap, 0), few)
    measure("identification_with_bootstrap_s",
            lambda: fit(exact, lag, ray, known=known, config=FitConfig(device=device)), few)
    q0, qd0 = data["system"].sample_initial_state(np.random.default_rng(12345))
    t = np.arange(250) / 50.0
    measure("rollout_5s_s", lambda: rollout(r.model, q0, qd0, t), few)
    measure("rollout_5s_sigma_0.02_s", lambda: rollout(fits["sigma_0.02"].model, q0, qd0, t),
            few)
    res["cpu_s"] = cpu
    return res


def bench_sweep(out_dir: str, threads: int | None = None) -> dict:
    """The serial Table 1 sweep in a subprocess (24 runs); ``threads``: its torch threads
    (OMP_NUM_THREADS), else torch's default (one per core)."""
    shutil.rmtree(out_dir, ignore_errors=True)
    exe = Path(sys.executable).with_name("lsindy-train")
    cmd = [str(exe), "-m", "+experiment=paper_table1", "seed=0", f"hydra.sweep.dir={out_dir}",
           "logger=none", "rollout_after_train=false", "resume=false"]
    # start-up: importing the entry point (torch, hydra, the package) in a fresh process
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import lsindy_torch.cli.train"], check=True)
    startup = time.perf_counter() - t0
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()
    t0 = time.perf_counter()
    env = dict(os.environ)
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    results = sorted(Path(out_dir).glob("*/result.json"))
    stages: dict[str, float] = {}
    for path in results:
        for k, v in json.loads(path.read_text())["timings"].items():
            stages[k] = stages.get(k, 0.0) + v
    runs_total = stages.get("total", 0.0)
    prefix = [f"OMP_NUM_THREADS={threads}"] if threads else []
    return {"command": " ".join(prefix + ["lsindy-train"] + cmd[1:]),
            "returncode": proc.returncode,
            "runs": len(results), "wall_s": wall,
            "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "max_rss_mb": after.ru_maxrss / 1024.0, "startup_import_s": startup,
            "runs_total_s": runs_total,
            "overhead_outside_identify_s": wall - runs_total,
            "stages_summed_s": stages, "load_average_before": load,
            "load_average_after": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--devices", default="cpu,cuda")
    ap.add_argument("--sweep", action="store_true", help="also time the Table 1 sweep")
    ap.add_argument("--sweep-dir", default="/tmp/bench_t1")
    ap.add_argument("--no-simulate", action="store_true")
    ap.add_argument("--json", default=None, help="merge into this JSON file (key 'speed', or "
                                                 "'speed_threads_<k>' with --threads k)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    started, load0 = time.time(), os.getloadavg()

    system = _system("double_pendulum")
    seeds = run_seeds(0)
    exact = simulate(system, seed=seeds["simulate"])
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    ray = RayleighLibrary(system.coordinates)
    t0 = time.perf_counter()
    lag_c, ray_c, _ = clean_library(lag, ray)
    first_call = time.perf_counter() - t0
    known = {"theta1_dot**2": 1.0}
    noisy, deriv = {}, {}
    for sigma in (1e-3, 2e-2):
        raw = add_noise(exact, sigma, "q_qd", seed=seeds["noise"])
        key = f"sigma_{sigma:g}"
        deriv[f"derivatives_{key}_s"] = timed(lambda: estimate_derivatives(raw, SavitzkyGolay()),
                                              max(1, args.repeat // 2),
                                              key=f"derivatives_{key}_s")
        noisy[key] = estimate_derivatives(raw, SavitzkyGolay())
    data = {"exact": exact, "noisy": noisy, "system": system}

    res: dict = {"problem": "double_pendulum, 20 x 5 s at 50 Hz, poly 2 / trig 2",
                 "samples": int(exact.n_trajectories * exact.n_samples),
                 "candidates": len(lag) + len(ray),
                 "candidates_after_hygiene": len(lag_c) + len(ray_c),
                 "first_call_s": first_call,
                 "hygiene_s": timed(lambda: clean_library(lag, ray), args.repeat,
                                    key="hygiene_s"), **deriv}
    res["cpu_s"] = {k: v for k, v in CPU_TIMES.items()}
    skipped, devices = [], {}
    for dev in (d.strip() for d in args.devices.split(",")):
        if dev.startswith("cuda") and not torch.cuda.is_available():
            skipped.append(f"{dev}: torch.cuda.is_available() is False")
            continue
        try:
            devices[dev] = bench_device(dev, args.repeat, data, lag, ray, lag_c, ray_c, known)
        except Exception as err:  # a device that cannot run a stage: recorded, not fatal
            if dev == "cpu":
                raise
            devices[dev] = {"error": f"{type(err).__name__}: {err}"[:300]}
        print(f"{dev}: done", flush=True)
    res["devices"] = devices
    res["devices_skipped"] = skipped
    if not args.no_simulate:
        res["simulate"] = bench_simulate(max(1, args.repeat // 2))
    if args.sweep:
        res["table1_sweep"] = bench_sweep(args.sweep_dir, args.threads)
    cpu = devices.get("cpu", {})
    measured = {"theta_full_s": cpu.get("theta_full_s"),
                "identification_s": cpu.get("identification_s"),
                "table1_sweep_s": res.get("table1_sweep", {}).get("wall_s")}
    res["targets"] = {k: {"target": v, "measured": measured[k],
                          "pass": None if measured[k] is None else measured[k] <= v}
                      for k, v in TARGETS.items()}
    res.update({"command": "python scripts/bench_speed.py " + " ".join(sys.argv[1:]),
                "date": time.strftime("%Y-%m-%d %H:%M", time.localtime(started)),
                "load_average_start": load0, "load_average_end": os.getloadavg(),
                "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                "numpy": np.__version__, "machine": _cpu_name(), "cpus": os.cpu_count(),
                "python": platform.python_version(), "runtime_s": time.time() - started})
    print(json.dumps(res, indent=2, default=str))
    if args.json:
        path = Path(args.json)
        doc = json.loads(path.read_text()) if path.exists() else {}
        if not isinstance(doc, dict) or not any(k.startswith(("speed", "scaling")) for k in doc):
            doc = {}  # an old flat file: replaced
        doc["speed" if not args.threads else f"speed_threads_{args.threads}"] = res
        path.write_text(json.dumps(doc, indent=1, default=str))


if __name__ == "__main__":
    main()
