"""The diagnosis baseline on the MuJoCo test sets: ``lsindy-diagnose`` on every case and σ.

Builds the sets of scripts/mujoco_sets.py (16 trajectories × 10 s at 50 Hz, seed 0, at
σ = 0 and 1e-2 by default) into ``--out``, runs the installed ``lsindy-diagnose`` console
script on each (one process at a time, ``threads=1``), and writes a JSON summary and a
markdown report: per case the exact command, the declared fit, the steps (effect,
coordinate, coefficient against the truth), and min over the data of λ_min of the mass
matrix M(q) = ∂²L/∂q̇² of the declared and the final model (evaluated from the L the run
wrote: the declared L as printed in diagnosis.json, 4 significant digits; the final L from
its full-precision terms; on every sample of the set that was fitted, train and validation).

Each case has anchor variants, run in order. A variant that crashes is recorded (its exit
status and the last line of its error) and the next one is run; every variant that runs is
reported, the first one being the case's baseline.

    python scripts/mujoco_diagnose.py --out outputs/mujoco_baseline \
        --report docs/diagnosis/mujoco_baseline.md          # about 15 minutes on one core

Smaller, for a quick look: ``--n-traj 8 --duration 5 --cases pendulum_bias --sigmas 0``.
"""
from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import sympy as sp

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mujoco_sets", ROOT / "scripts" / "mujoco_sets.py")
ms = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = ms
_spec.loader.exec_module(ms)


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def variants(name: str) -> list[tuple[str, list[str]]]:
    """(label, extra overrides) per anchor variant of case ``name``, in the order run."""
    case = ms.CASES[name]
    t = ms.truth(case)
    kin, mass = t["kinetic"], t["mass_diagonal_constant"]
    first, second = case.coordinates[0], case.coordinates[-1]
    if case.system == "pendulum":
        return [("known input gain 1", [])]
    k1, k2 = f"{first}_dot**2", f"{second}_dot**2"
    return [
        (f"mass anchor on {first}", [f"anchor={{mass: {{{first}: {_fmt(mass[first])}}}}}"]),
        (f"kinetic anchor {k1}", [f"anchor={{{k1}: {_fmt(kin[k1])}}}"]),
        (f"kinetic anchors {k1}, {k2}",
         [f"anchor={{{k1}: {_fmt(kin[k1])}, {k2}: {_fmt(kin[k2])}}}"]),
    ]


def base_overrides(name: str, path: Path) -> list[str]:
    case = ms.CASES[name]
    cols = ms.columns(case)
    lst = lambda xs: "[" + ",".join(xs) + "]"
    out = ["data=measured", f"data.path={os.path.relpath(path, ROOT)}", f"data.coordinates={lst(cols['coordinates'])}",
           f"data.velocities={lst(cols['velocities'])}", "data.trajectory=traj",
           f"data.angles={lst(cols['angles'])}", "data.split.by=trajectory",
           "data.split.validation=0.25"]
    if cols["inputs"]:
        out += [f"data.inputs={lst(cols['inputs'])}",
                f"+inputs.tau={{coordinate: {case.coordinates[0]}, gain: 1.0}}"]
    if case.system == "double":
        # a chain: the declared viscous damping on the joint rates θ̇1, θ̇2 − θ̇1 (the truth's)
        out.append("library.rayleigh.rates=relative")
    return out + ["threads=1"]


def _quote(arg: str) -> str:
    return f"'{arg}'" if re.search(r"[\s{}\[\]*]", arg) else arg


def _read_csv(path: Path, coords: list[str]) -> tuple[np.ndarray, np.ndarray]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    q = np.array([[float(r[c]) for c in coords] for r in rows])
    qd = np.array([[float(r[f"{c}_dot"]) for c in coords] for r in rows])
    return q, qd


def lambda_min(lagrangian: str | dict, coords: list[str], q: np.ndarray, qd: np.ndarray
               ) -> float:
    """min over the samples of the smallest eigenvalue of ∂²L/∂q̇²."""
    qs = [sp.Symbol(c, real=True) for c in coords]
    vs = [sp.Symbol(f"{c}_dot", real=True) for c in coords]
    local = {str(s): s for s in qs + vs}
    if isinstance(lagrangian, dict):
        L = sum(sp.Float(v) * sp.sympify(k, locals=local) for k, v in lagrangian.items())
    else:
        L = sp.sympify(lagrangian, locals=local)
    n = len(coords)
    H = sp.hessian(L, vs)
    args = [q[:, i] for i in range(n)] + [qd[:, i] for i in range(n)]
    M = np.empty((q.shape[0], n, n))
    for i in range(n):
        for j in range(n):
            f = sp.lambdify(qs + vs, H[i, j], "numpy")
            M[:, i, j] = np.broadcast_to(np.asarray(f(*args), dtype=float), q.shape[0])
    return float(np.linalg.eigvalsh(M)[:, 0].min())


def rollout_status(run_dir: Path, path: Path, case, start: float = 0.3,
                   horizon: float = 2.0) -> dict[str, int] | None:
    """Passive cases: the final model (run_dir/model.pt) rolled out from the validation
    trajectories' recorded state at ``start`` s for ``horizon`` s; {status: count}."""
    if case.system == "pendulum":
        return None  # its forces read the recorded (and delayed) inputs
    from lsindy_torch.dynamics.checkpoint import load_checkpoint
    from lsindy_torch.dynamics.rollout import rollout

    model, _ = load_checkpoint(run_dir)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    traj = np.array([int(float(r["traj"])) for r in rows])
    t = np.array([float(r["t"]) for r in rows])
    q, qd = _read_csv(path, list(case.coordinates))
    ids = np.unique(traj)
    counts: dict[str, int] = {}
    for k in ids[len(ids) - max(1, round(0.25 * len(ids))):]:
        i = int(np.nonzero((traj == k) & (t >= start - 1e-9))[0][0])
        grid = np.arange(0.0, horizon + 1e-9, 0.02)
        # fixed steps, as the diagnosis rolls out: a friction law's sign makes the right-hand
        # side discontinuous at rest, where an adaptive solver shrinks its step without end
        res = rollout(model, q[i], qd[i], grid, method="rk4", options={"step_size": 0.01},
                      max_seconds=60.0)
        counts[res.status] = counts.get(res.status, 0) + 1
    return counts


def _first_step_vs_truth(step: dict | None, case) -> str:
    if step is None:
        return "nothing added" + (" (right: a control)" if case.effect is None else "")
    (key, value), = list(step["coefficient"].items())[:1] or [("", float("nan"))]
    label = f"{step['effect']} on {step['coordinate']}: {key} = {value:.4g}"
    if case.effect is None:
        return label + " (wrong: the control has nothing undeclared)"
    right = step["effect"] == case.effect and step["coordinate"] == case.effect_coordinate
    if step["effect"] == "input_delay":
        lag = re.search(r"tau_lag(\d+)", key)
        d = int(lag.group(1)) if lag else 0
        implied = value * d
        return (label + f" → delay k·d = {implied:.3g} samples vs truth "
                f"{case.delay_samples} ({100 * (implied / case.delay_samples - 1):+.1f} %)")
    verdict = "right effect" if right else f"wrong (truth: {case.effect} on {case.effect_coordinate})"
    if right:
        return label + (f" vs truth {case.effect_value:g} "
                        f"({100 * (value / case.effect_value - 1):+.1f} %), {verdict}")
    return label + f", {verdict}"


def run_one(name: str, sigma: float, path: Path, out: Path, label: str, extra: list[str]
            ) -> dict:
    case = ms.CASES[name]
    slug = re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_")
    run_dir = out / "runs" / f"{name}_s{sigma:g}" / slug
    overrides = base_overrides(name, path) + extra + [
        f"hydra.run.dir={os.path.relpath(run_dir, ROOT)}"]
    exe = Path(sys.executable).parent / "lsindy-diagnose"
    command = "lsindy-diagnose " + " ".join(_quote(a) for a in overrides[:-1])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    start = time.perf_counter()
    proc = subprocess.run([str(exe), *overrides], capture_output=True, text=True, env=env,
                          cwd=ROOT)
    rec = {"case": name, "sigma": sigma, "variant": label, "command": command,
           "run_dir": str(run_dir), "returncode": proc.returncode,
           "seconds": round(time.perf_counter() - start, 1)}
    if proc.returncode != 0:
        err = [line for line in proc.stderr.strip().splitlines() if line.strip()]
        where = [line.strip() for line in err if line.strip().startswith("File ")]
        rec["error"] = err[-1] if err else "(no message)"
        rec["raised_at"] = where[-1].replace(f"{ROOT}/", "") if where else None
        return rec
    d = json.loads((run_dir / "diagnosis.json").read_text())
    q, qd = _read_csv(path, list(case.coordinates))
    coords = list(case.coordinates)
    lam0 = lambda_min(d["initial_lagrangian"], coords, q, qd)
    lam1 = lambda_min(d["final_terms"]["lagrangian"], coords, q, qd)
    anchor_mass = max(ms.truth(case)["mass_diagonal_constant"].values())
    steps = d["steps"]
    rec.update(
        declared={"L": d["initial_lagrangian"], "D": d["initial_dissipation"],
                  "forces": d["initial_forces"]},
        final={"L": d["final_lagrangian"], "D": d["final_dissipation"],
               "forces": d["final_forces"]},
        steps=[{k: s[k] for k in ("effect", "coordinate", "coefficient", "held_out_gain",
                                  "rollout_rmse_before", "rollout_rmse_after")}
               for s in steps],
        first=_first_step_vs_truth(steps[0] if steps else None, case),
        stopped_because=d["stopped_because"],
        rollout_rmse_initial=d["rollout_rmse_initial"], rollout_rmse_final=d["rollout_rmse_final"],
        band_time_initial=d["band_time_initial"], band_time_final=d["band_time_final"],
        lambda_min_declared=lam0, lambda_min_final=lam1,
        admissible_final=bool(lam1 >= 1e-3 * anchor_mass),
        final_rollouts=rollout_status(run_dir, path, case),
        rest=d["data"].get("rest"))
    return rec


def verdict(rec: dict) -> str:
    """Issue 19's point 6 for one run: the right effect first, on the right coordinate,
    within 10 %, the final model admissible, the held-out rollout error falling; nothing
    added to a control. "meets" or the failed criteria."""
    if rec["returncode"] != 0:
        return "crashed"
    case = ms.CASES[rec["case"]]
    fails = []
    steps = rec["steps"]
    if case.effect is None:
        if steps:
            fails.append(f"added {steps[0]['effect']} on {steps[0]['coordinate']}")
    elif not steps:
        fails.append("nothing added")
    else:
        s = steps[0]
        if (s["effect"], s["coordinate"]) != (case.effect, case.effect_coordinate):
            fails.append("wrong first effect")
        else:
            key, value = next(iter(s["coefficient"].items()))
            if case.effect == "input_delay":
                lag = re.search(r"tau_lag(\d+)", key)
                value = value * (int(lag.group(1)) if lag else 0)
            if abs(value / case.effect_value - 1) > 0.1:
                fails.append("coefficient off by > 10 %")
        if not sum(rec["rollout_rmse_final"].values()) < sum(rec["rollout_rmse_initial"].values()):
            fails.append("rollout error not falling")
    if not rec["admissible_final"]:
        fails.append("final M not positive definite" if rec["lambda_min_final"] <= 0
                     else "final λ_min below the margin")
    return "meets" if not fails else "; ".join(fails)


NOTES_BEGIN, NOTES_END = "<!-- notes: kept when the report is rewritten -->", "<!-- /notes -->"


def _short(expr: str, limit: int = 400) -> str:
    return expr if len(expr) <= limit else expr[:limit] + " …"


def report(records: list[dict], args, previous: str = "") -> str:
    """The markdown report; a hand-written block between NOTES_BEGIN and NOTES_END in
    ``previous`` (the report being replaced) is kept."""
    notes = [NOTES_BEGIN, NOTES_END]
    if NOTES_BEGIN in previous and NOTES_END in previous:
        notes = [NOTES_BEGIN + previous.split(NOTES_BEGIN, 1)[1].split(NOTES_END, 1)[0]
                 + NOTES_END]
    made = " ".join(["python scripts/mujoco_diagnose.py", *sys.argv[1:]])
    lines = ["# Diagnosis on MuJoCo data", "",
             f"Made by `{made}` at commit `{_commit()}` (lsindy-diagnose defaults except what "
             "each command states). The sets are simulated by MuJoCo "
             f"(scripts/mujoco_sets.py: the MJCF, parameters, seeds; {args.n_traj} "
             f"trajectories × {args.duration:g} s at {args.rate:g} Hz, seed {args.seed}, the "
             "last 25 % of the trajectories held out; q and q̇ recorded, σ on both), "
             "independent of the package's simulator; tests/test_mujoco_sets.py checks them "
             "against the closed-form L and D.", "",
             "λ_min: min over every sample of the set of the smallest eigenvalue of "
             "M(q) = ∂²L/∂q̇² (declared: from the L printed in diagnosis.json, 4 digits; "
             "final: full precision). Admissible: λ_min ≥ 1e-3 × the largest true diagonal "
             "mass (issue 19's margin). Truth per case: see the sections below.", "",
             "Issue 19 (point 6): the right effect first, on the right coordinate, within "
             "10 %, the final model admissible, the held-out rollout error falling; nothing "
             "added to a control.", "", *notes, "",
             "| case | σ | anchor | declared fit | first added (vs truth) | steps | "
             "λ_min declared → final | issue 19 | stop |", "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r["returncode"] != 0:
            lines.append(f"| {r['case']} | {r['sigma']:g} | {r['variant']} | **crashed** "
                         f"(rc {r['returncode']}): `{r['error'][:160]}` | | | | crashed | |")
            continue
        decl = f"L = {_short(r['declared']['L'], 120)}; D = {r['declared']['D']}"
        lines.append(
            f"| {r['case']} | {r['sigma']:g} | {r['variant']} | {decl} | {r['first']} | "
            f"{len(r['steps'])} | {r['lambda_min_declared']:.3g} → {r['lambda_min_final']:.3g}"
            f" | {verdict(r)} | {r['stopped_because'][:90]} |")
    by_case: dict[str, list[dict]] = {}
    for r in records:
        by_case.setdefault(r["case"], []).append(r)
    for name, recs in by_case.items():
        case = ms.CASES[name]
        t = ms.truth(case)
        lam_true = {}
        for r in recs:
            csv_path = ROOT / r["command"].split("data.path=", 1)[1].split()[0]
            if csv_path.exists() and r["sigma"] not in lam_true:
                q, qd = _read_csv(csv_path, list(case.coordinates))
                lam_true[r["sigma"]] = lambda_min(t["lagrangian"], list(case.coordinates), q, qd)
        lines += ["", f"## {name}: {case.description}", "",
                  f"Truth: L = {t['lagrangian']}; D = {t['dissipation']}"
                  + (f"; bias +{case.bias:g} N·m not in the recorded input" if case.bias else "")
                  + (f"; the command acts {case.delay_samples} samples late"
                     if case.delay_samples else "")
                  + (f"; undeclared: {case.effect} on {case.effect_coordinate}"
                     f" = {case.effect_value:g}" if case.effect else "; a control")
                  + (f". Exact data: {recs[0]['stuck']}" if recs[0].get("stuck") else "")
                  + ". λ_min of the true M over the data: " + ", ".join(
                      f"{v:.4g} (σ = {k:g})" for k, v in lam_true.items()), ""]
        for r in recs:
            lines += [f"### σ = {r['sigma']:g}, {r['variant']}", "", "    " + r["command"], ""]
            if r["returncode"] != 0:
                lines += [f"Crashed (exit status {r['returncode']}): `{r['error']}`"
                          + (f", raised at `{r['raised_at']}`" if r.get("raised_at") else ""), ""]
                continue
            lines += [f"- Declared fit: L = {_short(r['declared']['L'])}; "
                      f"D = {r['declared']['D']}; forces {r['declared']['forces']}",
                      "- Steps: " + ("; ".join(
                          f"{s['effect']} on {s['coordinate']} {s['coefficient']} (held-out "
                          f"gain {s['held_out_gain']:.3g})" for s in r["steps"]) or "none"),
                      f"- First step vs truth: {r['first']}",
                      f"- Final: L = {_short(r['final']['L'])}; D = {r['final']['D']}; "
                      f"forces {r['final']['forces']}",
                      f"- λ_min of M over the data: declared {r['lambda_min_declared']:.4g}, "
                      f"final {r['lambda_min_final']:.4g} "
                      f"({'positive definite' if r['lambda_min_final'] > 0 else 'NOT positive definite'})",
                      f"- Rollout RMSE (validation): declared {_rounded(r['rollout_rmse_initial'])}"
                      f" → final {_rounded(r['rollout_rmse_final'])}; time in band "
                      f"{_band(r, 'initial')} → {_band(r, 'final')} s of "
                      f"{_horizon(r):g} s"
                      + (f"; the final model's rollouts from the validation states at 0.3 s: "
                         f"{r['final_rollouts']}" if r.get("final_rollouts") else ""),
                      f"- Stopped: {r['stopped_because']}",
                      f"- Samples cut at rest: {r['rest']}", ""]
    return "\n".join(lines) + "\n"


def _band(r: dict, which: str) -> str:
    key = f"band_time_{which}"
    if key not in r:  # a summary written before the field was recorded
        r[key] = json.loads((Path(r["run_dir"]) / "diagnosis.json").read_text())[key]
    return f"{r[key]:.2g}"


def _horizon(r: dict) -> float:
    path = Path(r["run_dir"]) / "diagnosis.json"
    return float(json.loads(path.read_text())["config"]["diagnose"]["horizon"])


def _rounded(d: dict) -> str:
    return "{" + ", ".join(f"{k}: {v:.3g}" for k, v in d.items()) + "}"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=ROOT).stdout.strip()
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/mujoco_baseline"))
    ap.add_argument("--report", type=Path, default=None)
    ap.add_argument("--cases", default="cartpole_coulomb,cartpole_clean,double_coulomb,"
                                       "double_clean,pendulum_bias,pendulum_delay")
    ap.add_argument("--sigmas", default="0,0.01")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-traj", type=int, default=16)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--append", action="store_true",
                    help="add to (or replace in) the runs of an existing <out>/summary.json")
    ap.add_argument("--from-summary", action="store_true",
                    help="only rewrite --report from <out>/summary.json (no runs)")
    ap.add_argument("--variants", default=None,
                    help="comma-separated variant indices to run (default: all)")
    args = ap.parse_args()
    shown = args.out
    args.out = args.out.resolve()
    if args.from_summary:
        records = json.loads((args.out / "summary.json").read_text())
        for r in records:  # fields added after the summary was written
            if r["returncode"] == 0 and "final_rollouts" not in r:
                csv_path = ROOT / r["command"].split("data.path=", 1)[1].split()[0]
                r["final_rollouts"] = rollout_status(Path(r["run_dir"]), csv_path,
                                                     ms.CASES[r["case"]])
        (args.out / "summary.json").write_text(json.dumps(records, indent=1) + "\n")
        args.out = shown
        _write_report(records, args)
        return
    records = []
    if args.append and (args.out / "summary.json").exists():
        records = json.loads((args.out / "summary.json").read_text())
    sigmas = [float(s) for s in args.sigmas.split(",")]
    for name in args.cases.split(","):
        exact = ms.simulate_case(name, args.n_traj, args.duration, args.rate, args.seed)
        stuck = None
        if ms.CASES[name].system == "cartpole":
            stuck = f"the cart is stuck (|ẋ| < 5e-3) on {100 * ms.stick_fraction(exact):.1f} % of the samples"
        elif ms.CASES[name].system == "double":
            rel = {"qd": exact["qd"][..., 1:] - exact["qd"][..., :1]}
            stuck = (f"the elbow is stuck (|θ̇2 − θ̇1| < 5e-3) on "
                     f"{100 * ms.stick_fraction(rel):.1f} % of the samples")
        for sigma in sigmas:
            data = ms.add_noise(exact, sigma, args.seed)
            path = ms.write_csv(name, data, args.out / "sets" / f"{name}_s{sigma:g}.csv")
            chosen = variants(name)
            if args.variants:
                keep = {int(i) for i in args.variants.split(",")}
                chosen = [v for i, v in enumerate(chosen) if i in keep]
            for label, extra in chosen:
                rec = run_one(name, sigma, path, args.out, label, extra)
                rec["stuck"] = stuck
                same = lambda r: (r["case"], r["sigma"], r["variant"]) == (name, sigma, label)
                records = [r for r in records if not same(r)] + [rec]
                print(json.dumps({k: rec.get(k) for k in ("case", "sigma", "variant",
                      "returncode", "seconds", "first", "lambda_min_declared",
                      "lambda_min_final", "error")}), flush=True)
                (args.out / "summary.json").write_text(json.dumps(records, indent=1) + "\n")
    args.out = shown
    _write_report(records, args)


def _write_report(records: list[dict], args) -> None:
    if args.report:
        previous = args.report.read_text() if args.report.exists() else ""
        args.report.write_text(report(records, args, previous))
        print(f"wrote {args.report}")


if __name__ == "__main__":
    main()
