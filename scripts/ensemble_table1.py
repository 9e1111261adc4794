"""Stability selection (Ensemble-SINDy) against the single BIC fit: exact-support recovery on
the four systems of Table 1 × noise level × noise setting × seed.

    python scripts/ensemble_table1.py [--n-models 20] [--seeds 3] [--systems ...]
        [--sigmas 1e-2 6e-2 1e-1] [--on q_qd q] [--out docs/ensemble_table1.md] [--jobs 2]

Each run is one ``lsindy_torch.runs.pipeline.identify`` with the default protocol of
``tests/helpers.py::run_config`` and ``optimizer={"ensemble": N, "ensemble_support": True}``:
the fit computes the single BIC fit (kept in ``fit.ensemble.single_fit_terms``), then N
bagged fits, and reports the stability-selected support refit on all data as the model.
So both supports come from the same data, the same derivatives and the same library.
Inclusion probabilities are recorded, so the exact-support rate at other thresholds is
read off without refitting (the support at threshold π is {k : π_k ≥ π}).

Each (system, seed) simulation is computed once and reused by its six noise settings
(``identify`` would regenerate exactly the same data). Results are appended to
``--partial`` (default ``<out>.partial.jsonl``) as they come, so an interrupted run resumes;
the JSON of all runs goes to ``<out>`` with the suffix ``.json``.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import platform
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers import SYSTEM_NAMES, run_config  # noqa: E402

from lsindy_torch.runs import pipeline  # noqa: E402
from lsindy_torch.identification.config import FitConfig  # noqa: E402
from lsindy_torch.runs.metrics import coefficient_errors  # noqa: E402
from lsindy_torch.data.simulate import simulate as _simulate  # noqa: E402

THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9)
THRESHOLD = FitConfig().ensemble.threshold  # the stability threshold the runs use
_SIM_CACHE: dict = {}


def _cached_simulate(system, *args, **kwargs):
    """``simulate`` memoised on the system's name and the arguments."""
    key = (getattr(system, "name", repr(system)), repr(args), repr(sorted(kwargs.items())))
    if key not in _SIM_CACHE:
        _SIM_CACHE[key] = _simulate(system, *args, **kwargs)
    return _SIM_CACHE[key]


def _support_stats(terms: set[str], truth: set[str]) -> dict:
    return {"exact": terms == truth, "fp": len(terms - truth), "fn": len(truth - terms)}


def one_run(system: str, sigma: float, on: str, seed: int, n_models: int) -> dict:
    cfg = run_config(system, seed=seed, noise={"sigma": sigma, "on": on},
                     ensemble={"models": n_models, "support": True}, selection={"t_test": "iid"})
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ill-conditioning warnings are recorded in the json
        run = pipeline.identify(cfg)
    wall = time.perf_counter() - t0
    ens = run.fit.ensemble
    truth_terms = {**run.truth.lagrangian, **run.truth.dissipation}
    truth = set(truth_terms)
    known = set(run.known)
    plain_terms = dict(ens.single_fit_terms)
    stable_terms = {**run.fit.model.lagrangian_terms(), **run.fit.model.dissipation_terms()}
    err = lambda t: float(np.median(list(coefficient_errors(t, truth_terms).values())))
    return {
        "system": system, "sigma": sigma, "on": on, "seed": seed, "n_models": n_models,
        "truth": sorted(truth), "known": sorted(known),
        "plain": {**_support_stats(set(plain_terms), truth), "terms": plain_terms,
                  "median_rel_coef_error": err(plain_terms)},
        "stable": {**_support_stats(set(stable_terms), truth), "terms": stable_terms,
                   "median_rel_coef_error": err(stable_terms)},
        "by_threshold": {f"{t:g}": _support_stats(set(ens.support_at(t)) | known, truth)
                         for t in THRESHOLDS},
        "inclusion_probability": ens.inclusion_probability,
        "n_groups": ens.n_groups,
        "condition_number": run.fit.condition,
        "t_single_fit": run.fit.timings["solve"] + run.fit.timings["refit"],
        "t_ensemble": run.fit.timings["ensemble"], "t_groups": ens.timings["groups"],
        "t_draws": ens.timings["draws"], "t_run": wall,
    }


def _task(keys: list[tuple]) -> list[dict]:
    """The runs ``keys`` = [(system, sigma, on, seed, n_models), ...] of one (system, seed)."""
    torch.set_num_threads(1)
    pipeline.simulate = _cached_simulate
    return [one_run(system, s, on, seed, n) for system, s, on, seed, n in keys]


def _line(r: dict) -> str:
    word = lambda x: f"{'exact' if x['exact'] else 'wrong'} (fp {x['fp']}, fn {x['fn']})"
    return (f"{r['system']:20s} seed {r['seed']} {r['on']:4s} σ={r['sigma']:<5g} single "
            f"{word(r['plain'])}  stable {word(r['stable'])}  ensemble {r['t_ensemble']:.1f} s")


def command(argv: list[str]) -> str:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in ("--partial", "--jobs"):
            skip = True
            continue
        out.append(a)
    return " ".join(["python scripts/ensemble_table1.py", *out])


def fmt(v: float) -> str:
    return f"{v:.2g}" if v < 0.01 else f"{v:.3f}" if v < 1 else f"{v:.3g}"


def _rate(rs: list[dict], key) -> str:
    return f"{sum(bool(key(r)) for r in rs)}/{len(rs)}"


def report(rows: list[dict], args, argv: list[str]) -> str:
    n = len(rows)
    wall = sum(r["t_run"] for r in rows)
    t_ens = np.array([r["t_ensemble"] for r in rows])
    lines = [
        "# Stability selection (Ensemble-SINDy) vs the single BIC fit",
        "",
        "Generated by",
        "",
        "    " + command(argv),
        "",
        f"Run: systems {', '.join(args.systems)}; σ ∈ {{{', '.join(f'{s:g}' for s in args.sigmas)}}};"
        f" noise on {' and '.join(args.on)}; seeds {', '.join(str(s) for s in range(args.seeds))};"
        f" {args.n_models} bagged models per fit, stability threshold "
        f"{THRESHOLD:g} ({n} identifications, {wall / 60:.1f} min of identification time summed over the runs, on "
        f"{platform.machine()}, torch threads {torch.get_num_threads()}). Default protocol of "
        f"`tests/helpers.py::run_config` (20 passive trajectories of 5 s at 50 Hz, poly 2 / "
        f"trig 2 library, weak form, APGD λ path + BIC, Savitzky–Golay derivatives, anchor = "
        f"the first true kinetic term).",
        "",
        "**single** = the single BIC-selected fit on all data (the default model); "
        f"**stable** = the terms selected in ≥ {THRESHOLD:.0%} of the bagged fits, refit on all data "
        "(`ensemble.support=true`). **support** = runs whose support is exactly the "
        "true one; **FP / FN** = spurious / missed terms summed over the runs; **coef. err.** = "
        "median over runs of the median relative coefficient error (1 = a true term missed).",
        "",
        "## Summary over the systems", "",
        "| noise on | σ | support single | support stable | FP single | FP stable | "
        "FN single | FN stable | coef. err. single | coef. err. stable |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for on in args.on:
        for s in args.sigmas:
            rs = [r for r in rows if r["on"] == on and r["sigma"] == s]
            if not rs:
                continue
            tot = lambda w, k: sum(r[w][k] for r in rs)
            ce = lambda w: fmt(float(np.median([r[w]["median_rel_coef_error"] for r in rs])))
            lines.append(f"| {on} | {s:g} | {_rate(rs, lambda r: r['plain']['exact'])} | "
                         f"{_rate(rs, lambda r: r['stable']['exact'])} | {tot('plain', 'fp')} | "
                         f"{tot('stable', 'fp')} | {tot('plain', 'fn')} | {tot('stable', 'fn')} | "
                         f"{ce('plain')} | {ce('stable')} |")
    lines.append(f"| all | all | {_rate(rows, lambda r: r['plain']['exact'])} | "
                 f"{_rate(rows, lambda r: r['stable']['exact'])} | "
                 f"{sum(r['plain']['fp'] for r in rows)} | {sum(r['stable']['fp'] for r in rows)} | "
                 f"{sum(r['plain']['fn'] for r in rows)} | {sum(r['stable']['fn'] for r in rows)} | "
                 f"{fmt(float(np.median([r['plain']['median_rel_coef_error'] for r in rows])))} | "
                 f"{fmt(float(np.median([r['stable']['median_rel_coef_error'] for r in rows])))} |")
    lines += ["", "## Per system", "",
              "| system | noise on | σ | support single | support stable | FP single → stable | "
              "FN single → stable |", "|---|---|---|---|---|---|---|"]
    for system in args.systems:
        for on in args.on:
            for s in args.sigmas:
                rs = [r for r in rows if r["system"] == system and r["on"] == on
                      and r["sigma"] == s]
                if not rs:
                    continue
                tot = lambda w, k: sum(r[w][k] for r in rs)
                lines.append(f"| {system} | {on} | {s:g} | {_rate(rs, lambda r: r['plain']['exact'])}"
                             f" | {_rate(rs, lambda r: r['stable']['exact'])} | "
                             f"{tot('plain', 'fp')} → {tot('stable', 'fp')} | "
                             f"{tot('plain', 'fn')} → {tot('stable', 'fn')} |")
    lines += ["", "## Exact support against the stability threshold", "",
              "Read off the recorded inclusion probabilities (support = {k : π_k ≥ threshold} "
              "plus the anchor); all runs, and per noise level.", "",
              "| threshold | all | " + " | ".join(f"σ = {s:g}" for s in args.sigmas)
              + " | FP (all) | FN (all) |",
              "|---|---|" + "---|" * len(args.sigmas) + "---|---|"]
    for t in THRESHOLDS:
        k = f"{t:g}"
        cells = [_rate([r for r in rows if r["sigma"] == s], lambda r: r["by_threshold"][k]["exact"])
                 for s in args.sigmas]
        lines.append(f"| {k} | {_rate(rows, lambda r: r['by_threshold'][k]['exact'])} | "
                     + " | ".join(cells)
                     + f" | {sum(r['by_threshold'][k]['fp'] for r in rows)} | "
                       f"{sum(r['by_threshold'][k]['fn'] for r in rows)} |")
    cells = [_rate([r for r in rows if r["sigma"] == s], lambda r: r["plain"]["exact"])
             for s in args.sigmas]
    lines.append(f"| single fit | {_rate(rows, lambda r: r['plain']['exact'])} | "
                 + " | ".join(cells) + f" | {sum(r['plain']['fp'] for r in rows)} | "
                                       f"{sum(r['plain']['fn'] for r in rows)} |")
    lines += ["", "## Runtime", "",
              f"Seconds per ensemble of {args.n_models} fits (group normal equations + draws + "
              "stability refit), median [min, max] over the runs of each system, next to the "
              "single fit's sparse phase + refits on the same data.", "",
              "| system | ensemble [s] | per bagged fit [s] | building the groups [s] | "
              "single fit [s] |", "|---|---|---|---|---|"]
    for system in args.systems:
        rs = [r for r in rows if r["system"] == system]
        if not rs:
            continue
        e = np.array([r["t_ensemble"] for r in rs])
        per = np.array([r["t_draws"] / r["n_models"] for r in rs])
        g = np.array([r["t_groups"] for r in rs])
        one = np.array([r["t_single_fit"] for r in rs])
        lines.append(f"| {system} | {np.median(e):.1f} [{e.min():.1f}, {e.max():.1f}] | "
                     f"{np.median(per):.2f} | {np.median(g):.2f} | {np.median(one):.2f} |")
    lines.append(f"| all | {np.median(t_ens):.1f} [{t_ens.min():.1f}, {t_ens.max():.1f}] | | | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-models", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--systems", nargs="+", default=list(SYSTEM_NAMES))
    ap.add_argument("--sigmas", nargs="+", type=float, default=[1e-2, 6e-2, 1e-1])
    ap.add_argument("--on", nargs="+", default=["q_qd", "q"])
    ap.add_argument("--out", default="docs/ensemble_table1.md")
    ap.add_argument("--partial", default=None)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (one torch thread each)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    partial = Path(args.partial or str(out.with_suffix("")) + ".partial.jsonl")
    done = {}
    if partial.exists():
        for line in partial.read_text().splitlines():
            r = json.loads(line)
            done[(r["system"], r["sigma"], r["on"], r["seed"], r["n_models"])] = r
    keys = [(system, s, on, seed, args.n_models) for system in args.systems
            for seed in range(args.seeds) for on in args.on for s in args.sigmas]
    # One task per (system, seed): its simulation is cached inside the worker.
    tasks: dict = {}
    for k in keys:
        if k not in done:
            tasks.setdefault((k[0], k[3]), []).append(k)

    def record(results: list[dict]) -> None:
        partial.parent.mkdir(parents=True, exist_ok=True)
        with partial.open("a") as fh:
            for r in results:
                done[(r["system"], r["sigma"], r["on"], r["seed"], r["n_models"])] = r
                fh.write(json.dumps(r) + "\n")
                print(_line(r), flush=True)

    if args.jobs > 1 and tasks:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(args.jobs, mp_context=ctx) as pool:
            for fut in as_completed([pool.submit(_task, t) for t in tasks.values()]):
                record(fut.result())
    else:
        for t in tasks.values():
            record(_task(t))
    rows = [done[k] for k in keys]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(rows, args, argv))
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print(out.read_text())


if __name__ == "__main__":
    main()
