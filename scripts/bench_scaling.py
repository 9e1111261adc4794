"""Scaling of every stage with samples, library size and degrees of freedom; peak memory.

    python scripts/bench_scaling.py --json docs/benchmarks.json --markdown /tmp/bench_scaling.md
    python scripts/bench_scaling.py --only samples --max-samples 1e5      # a part, smaller

Each point runs in a fresh subprocess (``--worker``), so its memory is its own. Per point:

* data: ``simulate`` (trajectories of 5 s at 50 Hz; more trajectories for more samples),
  Gaussian noise σ on q and q̇ (default 1e-3), cached under ``--cache`` between points;
* stages, timed (median of ``--repeat`` after one warm-up fit on a small part of the data,
  which loads torch's jvp decompositions): derivatives (Savitzky–Golay, order 3; in the
  samples sweep with the fixed window ``--window``, a cost per sample, elsewhere with the
  window chosen by GCV per trajectory, as the pipeline does),
  hygiene (null / dependent terms), Θ as normal equations, sparse solve (λ path), refits,
  bootstrap uncertainty (200 draws, its own stage), rollout of the identified model (5 s);
  "identification" = hygiene + ``fit`` (Θ, solve, refits, selection), no bootstrap;
* memory: the peak resident set size (``VmHWM`` from ``/proc/self/status``, reset before each
  stage by writing 5 to ``/proc/self/clear_refs``; Linux only) of the fit (including Θ) and
  of the bootstrap, and the process's peak (the largest of those and ``ru_maxrss``, which
  the reset clears too).
  RSS counts everything the process holds: NumPy arrays, torch's CPU tensors (the CPU
  allocator returns large blocks to the OS, so a stage's peak is real), the data and about
  0.3–0.4 GB of imported libraries. (tracemalloc would miss torch's allocations.) A worker's
  address space is capped at ``--mem-cap-gb`` (RLIMIT_AS) so a runaway point fails alone.

``--bootstrap-max-samples`` skips the bootstrap above that many samples (its rows are
materialised; see BENCHMARKS.md for what it needs at 1e6 samples).

Sweeps: ``samples`` (double pendulum, 97 candidates, strong and weak form, 1e3 … 1e6 samples
of 5 s trajectories at 50 Hz); ``long`` (the same at 1 kHz: 1 × 100 s and 4 × 250 s, so
1e5 and 1e6 samples in few, long recordings);
``library`` (5 000 samples; single, cart, double and a three-link pendulum built with
SympySystem, library orders up: 21 … 291 candidates); ``dof`` (n-link pendulums, n = 1 … 4,
library poly 2 / trig 2). ``--devices cpu,cuda`` adds CUDA points where
``torch.cuda.is_available()`` (skipped, and recorded as skipped, otherwise).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


# ----------------------------------------------------------------------------- systems
def n_link_pendulum(n: int, damping: float = 0.5):
    """A planar n-link pendulum (unit point masses at the ends of unit rods, absolute angles
    from the downward vertical, viscous damping on the absolute rates), as a SympySystem."""
    import sympy as sp

    from lsindy_torch.library.symbols import coordinate_symbols
    from lsindy_torch.systems import SympySystem, rayleigh_dissipation
    names = [f"theta{i + 1}" for i in range(n)]
    q, qd = coordinate_symbols(names)
    g = sp.Float(9.81)
    x = y = vx = vy = sp.Integer(0)
    T = V = sp.Integer(0)
    for i in range(n):
        x, y = x + sp.sin(q[i]), y - sp.cos(q[i])
        vx, vy = vx + sp.cos(q[i]) * qd[i], vy + sp.sin(q[i]) * qd[i]
        T += (vx**2 + vy**2) / 2
        V += g * y
    L = sp.expand(T - V)  # θ̇iθ̇j cos(θi − θj) written as cos cos + sin sin, as in Table 1
    D = rayleigh_dissipation(list(qd), damping)
    # released from rest at angles U[-π, π], as the reference double pendulum
    return SympySystem(f"pendulum_{n}link", names, L, D, angles=[True] * n,
                       initial_conditions={"q": [[-math.pi, math.pi]] * n,
                                           "qd": [[0.0, 0.0]] * n})


def make_system(name: str):
    if name.startswith("n_link:"):
        return n_link_pendulum(int(name.split(":")[1]))
    import yaml

    from lsindy_torch.systems import make_system as make
    cfg = yaml.safe_load((HERE.parent / "conf" / "system" / f"{name}.yaml").read_text())
    return make(name, **(cfg.get("params") or {}))


# ----------------------------------------------------------------------------- memory
def _status(key: str) -> float:
    """``VmHWM`` / ``VmRSS`` of this process [MB] (NaN where /proc is missing)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _reset_peak() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


# ----------------------------------------------------------------------------- worker
def _data(spec: dict, system, cache: Path | None):
    """Exact simulated trajectories (cached), then noise; returns (exact, noisy, t_sim)."""
    import numpy as np

    from lsindy_torch.data.trajectories import Trajectories
    from lsindy_torch.data.noise import add_noise
    from lsindy_torch.data.simulate import simulate
    key = json.dumps({**{k: spec[k] for k in ("system", "n_traj", "duration", "rate", "seed")},
                      "L": str(system.lagrangian), "D": str(system.dissipation),
                      "ic": system.initial_conditions}, sort_keys=True)
    path = None
    if cache is not None:
        path = cache / f"bench_data_{hashlib.sha1(key.encode()).hexdigest()[:16]}.npz"
    t_sim = math.nan
    if path is not None and path.exists():
        z = np.load(path)
        exact = Trajectories(t=z["t"], q=z["q"], qd=z["qd"], qdd=z["qdd"],
                             coordinates=system.coordinates)
    else:
        t0 = time.perf_counter()
        exact = simulate(system, n_trajectories=spec["n_traj"], duration=spec["duration"],
                         rate=spec["rate"], seed=spec["seed"])
        t_sim = time.perf_counter() - t0
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, t=exact.t, q=exact.q, qd=exact.qd, qdd=exact.qdd)
    noisy = add_noise(exact, spec["sigma"], "q_qd", seed=spec["seed"] + 1) \
        if spec["sigma"] > 0 else exact
    return exact, noisy, t_sim


def _median_time(fn, repeat: int, sync=None):
    times, out = [], None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        out = fn()
        if sync is not None:
            sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def worker(spec: dict) -> dict:
    if spec.get("mem_cap_gb"):
        cap = int(spec["mem_cap_gb"] * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    import numpy as np
    import torch

    from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
    from lsindy_torch.identification.config import FitConfig
    from lsindy_torch.identification.fit import fit
    from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
    from lsindy_torch.regression.hygiene import clean_library
    from lsindy_torch.runs.metrics import express_in_library, support_metrics
    from lsindy_torch.dynamics.rollout import rollout
    from lsindy_torch.regression.rows import coefficient_std

    torch.set_num_threads(spec["threads"])
    device = spec["device"]
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    out: dict = {"spec": spec}
    system = make_system(spec["system"])
    exact, noisy, out["simulate_s"] = _data(spec, system, Path(spec["cache"]) if spec.get("cache")
                                            else None)
    n = system.n_dof
    out.update(samples=int(exact.n_trajectories * exact.n_samples), n_dof=n,
               trajectories=exact.n_trajectories)

    # derivatives (fixed window: a per-sample cost)
    if spec["sigma"] > 0:
        diff = SavitzkyGolay(window=spec["window"], order=3)
        reps = spec["repeat"] if out["samples"] <= 200_000 else 1
        out["derivatives_s"], data = _median_time(lambda: estimate_derivatives(noisy, diff), reps)
    else:
        out["derivatives_s"], data = 0.0, exact

    lag = PolynomialTrigLibrary(system.coordinates, system.angles, spec["poly"], spec["trig"])
    ray = RayleighLibrary(system.coordinates)
    out["candidates"] = len(lag) + len(ray)
    # the first call of a process also loads torch's jvp decompositions (about a second)
    out["hygiene_first_call_s"], _ = _median_time(
        lambda: clean_library(lag, ray, n_states=256, seed=0), 1)
    out["hygiene_s"], (lag_c, ray_c, _) = _median_time(
        lambda: clean_library(lag, ray, n_states=256, seed=0), min(spec["repeat"], 3))
    out["candidates_after_hygiene"] = len(lag_c) + len(ray_c)
    truth = express_in_library(system.lagrangian, system.dissipation, lag_c, ray_c, system.angles)
    anchor = next(nm for nm, deg in zip(lag_c.names, lag_c.velocity_degree())
                  if deg == 2 and nm in truth.lagrangian)
    known = {anchor: truth.lagrangian[anchor]}
    config = FitConfig(regression={"formulation": spec["formulation"], "hygiene": False, "chunk_size": spec["chunk_size"]}, uncertainty={"bootstrap": 0}, device=device)

    # warm-up on a small part (jvp decompositions, allocator), then measure; in the strong
    # form, which has rows enough for any library on a few trajectories
    fit(data.select(slice(0, min(4, data.n_trajectories))), lag_c, ray_c, known=known,
        config=FitConfig(regression={"formulation": "strong", "hygiene": False}, uncertainty={"bootstrap": 0}, device=device))
    if sync is not None:
        torch.cuda.reset_peak_memory_stats()
    out["rss_before_fit_mb"] = _status("VmRSS")
    _reset_peak()
    reps = spec["repeat"] if out["samples"] <= 200_000 else 1
    runs = []
    try:
        for _ in range(reps):
            t0 = time.perf_counter()
            res = fit(data, lag_c, ray_c, known=known, config=config)
            if sync is not None:
                sync()
            runs.append((time.perf_counter() - t0, res.timings))
    except (MemoryError, RuntimeError) as err:  # the address-space cap, or CUDA out of memory
        out["peak_fit_mb"] = _status("VmHWM")
        out["error"] = f"fit failed: {type(err).__name__}: {str(err).splitlines()[0][:160]}"
        out["peak_process_mb"] = out["peak_fit_mb"]
        return out
    out["peak_fit_mb"] = _status("VmHWM")
    if sync is not None:
        out["cuda_peak_fit_mb"] = torch.cuda.max_memory_allocated() / 2**20
    med = lambda key: statistics.median(r[1].get(key, 0.0) for r in runs)
    out.update(theta_s=med("theta"), solve_s=med("solve"), refit_s=med("refit"),
               fit_s=statistics.median(r[0] for r in runs))
    out["identification_s"] = out["hygiene_s"] + out["fit_s"]
    learned = {**res.model.lagrangian_terms(), **res.model.dissipation_terms()}
    true = {**truth.lagrangian, **truth.dissipation}
    sm = support_metrics(learned, true)
    out["exact_support"] = set(k for k, v in learned.items() if v) == set(true)
    out["false_positives"], out["false_negatives"] = sm["false_positives"], sm["false_negatives"]
    out["terms"] = len([v for v in learned.values() if v])

    if spec["bootstrap"]:
        _reset_peak()
        cfg_b = FitConfig(regression={"formulation": spec["formulation"], "hygiene": False, "chunk_size": spec["chunk_size"]}, uncertainty={"bootstrap": spec["bootstrap"]}, device=device)
        breps = min(spec["repeat"], 3) if out["samples"] <= 200_000 else 1
        try:
            out["bootstrap_s"], _ = _median_time(
                lambda: coefficient_std([data], res.model, known, cfg_b, spec["bootstrap"], 0),
                breps)
        except (MemoryError, RuntimeError) as err:
            out["bootstrap_error"] = f"{type(err).__name__}: {str(err).splitlines()[0][:160]}"
        out["peak_bootstrap_mb"] = _status("VmHWM")

    if spec["rollout"]:
        rng = np.random.default_rng(12345)
        q0, qd0 = system.sample_initial_state(rng)
        t = np.arange(int(round(5.0 * 50.0))) / 50.0
        out["rollout_s"], rr = _median_time(lambda: rollout(res.model, q0, qd0, t),
                                            min(spec["repeat"], 3))
        out["rollout_status"] = rr.status
    # ru_maxrss alone is not enough: resetting VmHWM (clear_refs) also resets what it reports
    out["peak_process_mb"] = max(
        [resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, _status("VmHWM")]
        + [v for k, v in out.items() if k.startswith("peak_") and isinstance(v, float)])
    return out


# ----------------------------------------------------------------------------- driver
def _spec(args, **kw) -> dict:
    base = {"system": "double_pendulum", "poly": 2, "trig": 2, "n_traj": 20, "duration": 5.0,
            "rate": 50.0, "seed": 0, "sigma": args.sigma, "window": args.window,
            "formulation": "weak", "bootstrap": 200, "rollout": True, "repeat": args.repeat,
            "chunk_size": args.chunk_size, "device": "cpu", "threads": args.threads,
            "cache": args.cache, "mem_cap_gb": args.mem_cap_gb}
    base.update(kw)
    return base


def plan(args) -> list[tuple[str, dict]]:
    points = []
    if "samples" in args.only:
        sizes = [s for s in (1e3, 1e4, 1e5, 1e6) if s <= args.max_samples]
        for form in ("strong", "weak"):
            for s in sizes:
                # 250 samples per 5 s trajectory at 50 Hz: s / 250 trajectories
                boot = 200 if s <= args.bootstrap_max_samples else 0
                points.append(("samples", _spec(args, n_traj=int(s) // 250, formulation=form,
                                                rollout=False, bootstrap=boot)))
    if "long" in args.only:
        # long recordings at 1 kHz (a real rig): 1 × 100 s and 4 × 250 s
        for form in ("strong", "weak"):
            for n_traj, duration in ((1, 100.0), (4, 250.0)):
                s = n_traj * duration * 1000
                boot = 200 if s <= args.bootstrap_max_samples else 0
                points.append(("long", _spec(args, n_traj=n_traj, duration=duration,
                                             rate=1000.0, formulation=form, rollout=False,
                                             bootstrap=boot, window=101)))
    # library and DoF sweeps: the pipeline's derivative estimate (window by GCV)
    if "library" in args.only:
        for system, poly, trig in (("single_pendulum", 2, 2), ("cart_pendulum", 2, 2),
                                   ("double_pendulum", 2, 2), ("double_pendulum", 3, 2),
                                   ("double_pendulum", 2, 3), ("n_link:3", 2, 2)):
            points.append(("library", _spec(args, system=system, poly=poly, trig=trig,
                                            window=None)))
    if "dof" in args.only:
        for k in range(1, args.max_dof + 1):
            points.append(("dof", _spec(args, system=f"n_link:{k}", window=None)))
    out = []
    for dev in args.devices:
        for sweep, spec in points:
            out.append((sweep, {**spec, "device": dev}))
    return out


def _machine() -> dict:
    name = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": name, "cpus": os.cpu_count(), "python": platform.python_version()}


def run_point(spec: dict, timeout: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"spec": spec, "error": f"timed out after {timeout:.0f} s"}
    wall = time.perf_counter() - t0
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return {"spec": spec, "error": f"exit {proc.returncode}: " + " | ".join(tail),
                "worker_wall_s": wall}
    res = json.loads(lines[-1])
    res["worker_wall_s"] = wall
    return res


def _print_point(sweep: str, spec: dict, r: dict) -> None:
    brief = (r.get("error", "") + " ") if "error" in r else ""
    brief += "" if "identification_s" not in r else (
        f"{r['samples']} samples, {r['candidates']} cand.: identification "
        f"{r['identification_s']:.3f} s, peak fit {r['peak_fit_mb']:.0f} MB")
    print(f"[{sweep}] {spec['system']} p{spec['poly']}t{spec['trig']} {spec['formulation']} "
          f"{spec['device']}: {brief}", flush=True)


def _median_point(runs) -> dict:
    """One point over the rounds: the median of every number (times, memory), the first
    round's other fields; ``rounds_ok`` counts the rounds without an error."""
    ok = [r for r in runs if "error" not in r] or list(runs)
    out = dict(ok[0])
    for key, value in ok[0].items():
        if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "round":
            values = [r[key] for r in ok if isinstance(r.get(key), (int, float))
                      and not math.isnan(r[key])]  # NaN: not measured (e.g. cached data)
            out[key] = (math.nan if not values else values[0] if len(set(values)) == 1
                        else statistics.median(values))
    out["rounds_ok"] = sum("error" not in r for r in runs)
    out.pop("round", None)
    return out


def _ms(v):
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{1e3 * v:.0f}"


def markdown(results: list[dict]) -> str:
    cols = [("samples", "samples", str), ("candidates", "cand.", str),
            ("candidates_after_hygiene", "after hyg.", str), ("derivatives_s", "deriv. ms", _ms),
            ("hygiene_s", "hygiene ms", _ms), ("theta_s", "Θ ms", _ms),
            ("solve_s", "solve ms", _ms), ("refit_s", "refit ms", _ms),
            ("identification_s", "identification ms", _ms),
            ("bootstrap_s", "bootstrap ms", _ms), ("rollout_s", "rollout 5 s ms", _ms),
            ("peak_fit_mb", "peak RSS fit MB", lambda v: f"{v:.0f}"),
            ("peak_bootstrap_mb", "peak RSS bootstrap MB", lambda v: f"{v:.0f}"),
            ("exact_support", "exact support", lambda v: "yes" if v else "no")]
    text = []
    for sweep in ("samples", "long", "library", "dof"):
        rows = [r for r in results if r.get("sweep") == sweep]
        if not rows:
            continue
        text.append(f"\n### {sweep}\n")
        text.append("| point | " + " | ".join(c[1] for c in cols) + " | note |")
        text.append("|---" * (len(cols) + 2) + "|")
        for r in rows:
            s = r["spec"]
            label = (f"{s['system']} p{s['poly']}t{s['trig']} {s['formulation']}"
                     + ("" if s["device"] == "cpu" else f" [{s['device']}]"))
            note = "; ".join(r[k].replace("|", "/")[:160] for k in ("error", "bootstrap_error")
                             if k in r)
            if r.get("rollout_status") not in (None, "ok"):
                note = (note + "; " if note else "") + f"rollout: {r['rollout_status']}"
            text.append(f"| {label} | " + " | ".join(
                "" if r.get(k) is None else f(r[k]) for k, _, f in cols) + f" | {note} |")
    return "\n".join(text) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--only", default="samples,long,library,dof")
    ap.add_argument("--max-samples", type=float, default=1e6)
    ap.add_argument("--max-dof", type=int, default=4)
    ap.add_argument("--bootstrap-max-samples", type=float, default=1e6,
                    help="skip the bootstrap stage above this many samples")
    ap.add_argument("--devices", default="cpu,cuda")
    ap.add_argument("--sigma", type=float, default=1e-3)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=3, help="fits per point and round")
    ap.add_argument("--rounds", type=int, default=1,
                    help="run the whole plan this many times; each number is the median over "
                         "the rounds (the load of a shared machine drifts over minutes)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--chunk-size", type=int, default=100_000)
    ap.add_argument("--cache", default="/tmp/bench_scaling_cache")
    ap.add_argument("--mem-cap-gb", type=float, default=8.0)
    ap.add_argument("--timeout", type=float, default=1800.0, help="per point [s]")
    ap.add_argument("--json", default=None, help="merge the results into this JSON file "
                                                 "(under --key)")
    ap.add_argument("--key", default="scaling", help="the JSON key the results go under")
    ap.add_argument("--markdown", default=None)
    args = ap.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    args.only = [s.strip() for s in args.only.split(",")]
    devices, skipped = [], []
    import torch
    for dev in (d.strip() for d in args.devices.split(",")):
        if dev.startswith("cuda") and not torch.cuda.is_available():
            skipped.append(f"{dev}: torch.cuda.is_available() is False")
            continue
        devices.append(dev)
    args.devices = devices
    for s in skipped:
        print(f"skipping device {s}", flush=True)
    started = time.time()
    load0 = os.getloadavg()
    rounds: list[list[dict]] = []
    for k in range(args.rounds):
        rounds.append([])
        for sweep, spec in plan(args):
            r = run_point(spec, args.timeout)
            r["sweep"], r["round"] = sweep, k
            rounds[-1].append(r)
            _print_point(sweep, spec, r)
    results = [_median_point(rs) for rs in zip(*rounds)]
    payload = {"command": "python scripts/bench_scaling.py " + " ".join(sys.argv[1:]),
               "date": time.strftime("%Y-%m-%d %H:%M", time.localtime(started)),
               "load_average_start": load0, "load_average_end": os.getloadavg(),
               "machine": _machine(), "torch": torch.__version__,
               "devices_skipped": skipped, "rounds": args.rounds, "results": results,
               "per_round": rounds,
               "runtime_s": time.time() - started}
    md = markdown(results)
    print(md)
    if args.markdown:
        Path(args.markdown).write_text(md)
    if args.json:
        path = Path(args.json)
        doc = json.loads(path.read_text()) if path.exists() else {}
        if not isinstance(doc, dict) or not any(k.startswith(("speed", "scaling")) for k in doc):
            doc = {}
        doc[args.key] = payload
        path.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
