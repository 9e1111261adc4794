"""Effect of the derivative estimator on the identification: every differentiator × system ×
noise level × noise setting × seed through ``lsindy_torch.runs.pipeline.identify``, recording exact
support, the median relative coefficient error and the RMS errors of the estimated q, q̇, q̈
against the exact simulated values.

    python scripts/compare_derivatives.py [--seeds 3] [--systems ...] [--differentiators ...]
        [--sigmas 1e-2 6e-2 1e-1] [--on q_qd q] [--out docs/derivatives.md]

docs/derivatives.md was made with the variants added:

    python scripts/compare_derivatives.py --differentiators savgol spline tv tv:order=1 \
        kalman kalman:model=acceleration

The default protocol is that of ``tests/helpers.py::run_config`` (20 trajectories of 5 s at
50 Hz, passive (unforced) data, library poly 2 / trig 2, APGD). Each (system, seed)
simulation is computed once and reused by all runs that share it (``identify`` would
regenerate exactly the same data); results are appended to ``--partial`` (default
``<out>.partial.json``) as they come, so an interrupted run resumes where it stopped.
"""
from __future__ import annotations

import argparse
import copy
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from lsindy_torch.runs import pipeline
from lsindy_torch.runs.setup import build_system, run_seeds
from lsindy_torch.differentiation import from_config as derivative_from_config
from lsindy_torch.data.simulate import simulate as _simulate

SYSTEMS = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")
# Differentiator specs: a registry name, or ``name:key=value,...`` for a variant of it
# (e.g. tv:order=1, kalman:model=acceleration). The default, 288 identifications, takes
# ~20 min on 2 shared cores.
DIFFS = ("savgol", "spline", "tv", "kalman")
# The configuration of each differentiator: its conf/derivative/<name>.yaml defaults.
DERIVATIVE_CFG = {"savgol": {"name": "savgol", "window": None, "order": 3},
                  "spline": {"name": "spline", "lam": None},
                  "tv": {"name": "tv"},
                  "kalman": {"name": "kalman"}}
BASE = {
    "mode": "passive", "anchor": "auto", "known": {},
    "data": {"n_trajectories": 20, "duration": 5.0, "rate": 50.0,
             "forcing": {"kind": "multisine", "amplitude": 1.0, "n_components": 5,
                         "f_min": 0.1, "f_max": 2.0}},
    "library": {"rayleigh": {"powers": [0, 1, 2, 3], "rates": "absolute"}},
    # iid t-statistics, as docs/derivatives.md was made (the default is now cluster)
    "optimizer": {"name": "apgd", "t_test": "iid"},
}

_SIM_CACHE: dict = {}


def _cached_simulate(system, *args, **kwargs):
    """``simulate`` memoised on the system's name, its parameters and the arguments."""
    key = (system.name if hasattr(system, "name") else repr(system), repr(args),
           repr(sorted(kwargs.items())))
    if key not in _SIM_CACHE:
        _SIM_CACHE[key] = _simulate(system, *args, **kwargs)
    return _SIM_CACHE[key]


def derivative_cfg(spec: str) -> dict:
    """``name`` or ``name:key=value,key=value`` → the ``derivative`` config mapping."""
    name, _, opts = spec.partition(":")
    if name not in DERIVATIVE_CFG:
        raise SystemExit(f"unknown differentiator {name!r}; known: {sorted(DERIVATIVE_CFG)}")
    cfg = copy.deepcopy(DERIVATIVE_CFG[name])
    for item in filter(None, opts.split(",")):
        key, _, value = item.partition("=")
        cfg[key] = yaml.safe_load(value)
    derivative_from_config(cfg)  # validate
    return cfg


def config(system: str, diff: str, sigma: float, on: str, seed: int) -> dict:
    cfg = copy.deepcopy(BASE)
    cfg["system"] = {"name": system, "params": {}, "library": {"poly_order": 2, "trig_order": 2}}
    cfg.update(seed=seed, noise={"sigma": sigma, "on": on}, derivative=derivative_cfg(diff))
    return cfg


def rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def one_run(system: str, diff: str, sigma: float, on: str, seed: int) -> dict:
    cfg = config(system, diff, sigma, on, seed)
    t0 = time.perf_counter()
    run = pipeline.identify(cfg)
    wall = time.perf_counter() - t0
    out = run.to_json()
    # The exact data: the same (cached) simulation identify used, before the noise.
    sim_seed = run_seeds(seed)["simulate"]
    d = cfg["data"]
    exact = pipeline.simulate(build_system(cfg), n_trajectories=d["n_trajectories"],
                              duration=d["duration"], rate=d["rate"], seed=sim_seed,
                              forcing=None)
    est = run.data
    return {"system": system, "differentiator": diff, "sigma": sigma, "on": on, "seed": seed,
            "exact_support": bool(out["exact_support"]),
            "median_rel_coef_error": float(out["median_rel_coef_error"]),
            "max_rel_coef_error": float(out["max_rel_coef_error"]),
            "true_positives": out["true_positives"], "false_positives": out["false_positives"],
            "false_negatives": out["false_negatives"],
            "rms_q": rms(est.q, exact.q), "rms_qd": rms(est.qd, exact.qd),
            "rms_qdd": rms(est.qdd, exact.qdd),
            "scale_qd": rms(exact.qd, 0.0), "scale_qdd": rms(exact.qdd, 0.0),
            "t_derivatives": run.timings["derivatives"], "t_run": wall}


def command() -> str:
    argv, skip = [], False
    for a in sys.argv[1:]:
        if skip:
            skip = False
            continue
        if a in ("--partial", "--conclusion"):
            skip = True
            continue
        argv.append(a)
    return " ".join(["python scripts/compare_derivatives.py", *argv])


def fmt(v: float) -> str:
    return f"{v:.2g}" if v < 0.01 else f"{v:.3f}" if v < 1 else f"{v:.3g}"


def report(rows: list[dict], args, wall: float) -> str:
    diffs = [d for d in args.differentiators]
    key = lambda r: (r["system"], r["on"], r["sigma"], r["differentiator"])
    groups: dict = {}
    for r in rows:
        groups.setdefault(key(r), []).append(r)
    n_traj = BASE["data"]["n_trajectories"]
    lines = [
        "# Derivative estimators and their effect on the identification",
        "",
        "Generated by",
        "",
        "    " + command(),
        "",
        f"Run: differentiators {', '.join(diffs)}; systems {', '.join(args.systems)}; "
        f"σ ∈ {{{', '.join(f'{s:g}' for s in args.sigmas)}}}; noise on "
        f"{' and '.join(args.on)}; seeds {', '.join(str(s) for s in range(args.seeds))} "
        f"({len(rows)} identifications, {wall / 60:.1f} min of identification time on "
        f"{platform.machine()}, torch threads {torch.get_num_threads()}). Default protocol of `tests/helpers.py::run_config` "
        f"({n_traj} passive trajectories of 5 s at 50 Hz, poly 2 / trig 2 library, APGD, "
        f"anchor = the first true kinetic term); each differentiator with its "
        f"`conf/derivative/<name>.yaml` defaults (data-chosen smoothing throughout), a "
        f"variant `name:key=value` changing only that key.",
        "",
        "Columns: **support** = runs (of the seeds) whose learned support is exactly the true "
        "one; **coef. err.** = median over seeds of the median relative coefficient error "
        "(1 = a true term missed); **RMS q / q̇ / q̈** = root-mean-square error of the "
        "smoothed positions and the estimated velocities and accelerations against the exact "
        "simulated values, over all trajectories, samples and coordinates, averaged over "
        "seeds (with noise on q and q̇, q̇ is the smoothed measured velocity and q̈ its "
        "derivative; with noise on q only both come from q); **ms/traj** = derivative time "
        "per trajectory (all channels).",
        "",
    ]
    # Summary over systems.
    lines += ["## Summary over the systems", "",
              "Exact-support rate over systems × seeds, median of the coefficient errors, and "
              "the q̇ and q̈ errors relative to the RMS of the exact signal (mean over systems "
              "and seeds).", "",
              "| noise on | σ | differentiator | support | coef. err. | rel. RMS q̇ | "
              "rel. RMS q̈ |", "|---|---|---|---|---|---|---|"]
    for on in args.on:
        for s in args.sigmas:
            for d in diffs:
                rs = [r for r in rows if r["on"] == on and r["sigma"] == s
                      and r["differentiator"] == d]
                if not rs:
                    continue
                sup = sum(r["exact_support"] for r in rs)
                ce = float(np.median([r["median_rel_coef_error"] for r in rs]))
                rqd = float(np.mean([r["rms_qd"] / r["scale_qd"] for r in rs]))
                rqdd = float(np.mean([r["rms_qdd"] / r["scale_qdd"] for r in rs]))
                lines.append(f"| {on} | {s:g} | {d} | {sup}/{len(rs)} | {fmt(ce)} | "
                             f"{fmt(rqd)} | {fmt(rqdd)} |")
    lines += ["", "## Per system", "",
              "| system | noise on | σ | differentiator | support | coef. err. | RMS q | "
              "RMS q̇ | RMS q̈ | ms/traj |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for system in args.systems:
        for on in args.on:
            for s in args.sigmas:
                best = {}
                for d in diffs:
                    rs = groups.get((system, on, s, d))
                    if rs:
                        best[d] = float(np.mean([r["rms_qdd"] for r in rs]))
                winner = min(best, key=best.get) if best else None
                for d in diffs:
                    rs = groups.get((system, on, s, d))
                    if not rs:
                        continue
                    sup = sum(r["exact_support"] for r in rs)
                    ce = float(np.median([r["median_rel_coef_error"] for r in rs]))
                    m = {k: float(np.mean([r[k] for r in rs]))
                         for k in ("rms_q", "rms_qd", "rms_qdd", "t_derivatives")}
                    qdd = fmt(m["rms_qdd"])
                    if d == winner and len(best) > 1:
                        qdd = f"**{qdd}**"
                    lines.append(
                        f"| {system} | {on} | {s:g} | {d} | {sup}/{len(rs)} | {fmt(ce)} | "
                        f"{fmt(m['rms_q'])} | {fmt(m['rms_qd'])} | {qdd} | "
                        f"{1000 * m['t_derivatives'] / n_traj:.1f} |")
    lines += ["", "(**bold**: the smallest q̈ error for that system and noise.)", ""]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (default 3)")
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=SYSTEMS)
    ap.add_argument("--differentiators", nargs="+", default=list(DIFFS),
                    help="registry names, or name:key=value,... for variants "
                         f"(default: {' '.join(DIFFS)})")
    ap.add_argument("--sigmas", nargs="+", type=float, default=[1e-2, 6e-2, 1e-1])
    ap.add_argument("--on", nargs="+", default=["q_qd", "q"], choices=["q_qd", "q"])
    ap.add_argument("--out", default="docs/derivatives.md")
    ap.add_argument("--partial", default=None,
                    help="where finished runs are kept for resuming (default <out>.partial.json)")
    ap.add_argument("--conclusion", default=None,
                    help="a Markdown file appended to the report (the written conclusion)")
    args = ap.parse_args()
    for spec in args.differentiators:
        derivative_cfg(spec)
    torch.set_num_threads(1)
    pipeline.simulate = _cached_simulate
    out = Path(args.out)
    partial = Path(args.partial) if args.partial else out.with_suffix(".partial.json")
    done: dict = {}
    if partial.exists():
        for r in json.loads(partial.read_text()):
            done[(r["system"], r["differentiator"], r["sigma"], r["on"], r["seed"])] = r
    t_start = time.perf_counter()
    rows = []
    todo = [(sy, k, d, s, on) for sy in args.systems for k in range(args.seeds)
            for s in args.sigmas for on in args.on for d in args.differentiators]
    for i, (system, seed, diff, sigma, on) in enumerate(todo):
        key = (system, diff, sigma, on, seed)
        if key in done:
            rows.append(done[key])
            continue
        r = one_run(system, diff, sigma, on, seed)
        rows.append(r)
        done[key] = r
        partial.parent.mkdir(parents=True, exist_ok=True)
        partial.write_text(json.dumps(list(done.values()), indent=0))
        print(f"[{i + 1}/{len(todo)} {time.perf_counter() - t_start:.0f}s] {system} {diff} "
              f"σ={sigma:g} on={on} seed={seed}: support {r['exact_support']} coef "
              f"{r['median_rel_coef_error']:.3g} q̈ {r['rms_qdd']:.3g} ({r['t_run']:.1f}s)",
              flush=True)
        if i + 1 == len(todo) or todo[i + 1][:2] != (system, seed):
            _SIM_CACHE.clear()                 # the next runs use another simulation
    text = report(rows, args, sum(r["t_run"] for r in rows))
    if args.conclusion:
        text += "\n" + Path(args.conclusion).read_text()
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps(
        {"command": command(),
         "derivative_configs": {d: derivative_cfg(d) for d in args.differentiators},
         "runs": rows}, indent=1))


if __name__ == "__main__":
    main()
