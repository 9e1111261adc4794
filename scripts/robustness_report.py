"""Issue 4's robustness target, checked on sweeps of `+experiment=robustness`.

    lsindy-train -m +experiment=robustness hydra/launcher=joblib \\
        hydra.sweep.dir=outputs/multirun/robust_default               # the default fit
    lsindy-train -m +experiment=robustness hydra/launcher=joblib anchor=masses \\
        hydra.sweep.dir=outputs/multirun/robust_masses                # one mass per coordinate
    lsindy-train -m +experiment=robustness hydra/launcher=joblib cv_rollout=none eiv=none \\
        output_error=none hydra.sweep.dir=outputs/multirun/robust_regression  # the regression alone
    python scripts/robustness_report.py default=outputs/multirun/robust_default \\
        masses=outputs/multirun/robust_masses regression=outputs/multirun/robust_regression \\
        --out docs/robustness.md --json docs/robustness.json
    python scripts/robustness_report.py --from-json docs/robustness.json \\
        --out docs/robustness.md                  # the page again from its record
    python scripts/robustness_report.py default=outputs/multirun/robust_default_5a7d97c \\
        masses=outputs/multirun/robust_masses_5a7d97c --carry docs/robustness.json \\
        --note "..." --out docs/robustness.md --json docs/robustness.json
        # the page as it is: default and masses swept again at 5a7d97c (from a git archive
        # of it), regression carried over from the earlier record

The options removed from the fit (``REMOVED_SECTION``), against the regression alone, at
commit 0b403fd, the last that has them (``git archive 0b403fd``; run from that tree):

    lsindy-train -m +experiment=robustness hydra/launcher=joblib cv_rollout=none eiv=none \\
        output_error=none hydra.sweep.dir=outputs/multirun/removed_regression \\
        [optimizer.penalty=scaled_lasso | optimizer.path_patience=2]  # removed_<option>
    python scripts/robustness_report.py regression=outputs/multirun/removed_regression \\
        scaled_lasso=outputs/multirun/removed_scaled_lasso \\
        path_patience=outputs/multirun/removed_path_patience --no-removed \\
        --title "The options removed from the fit, on the regression alone" \\
        --note "..." --out docs/options_removed.md --json docs/options_removed.json

Target, per system, noise setting (on q and q̇; on q only) and paper noise level σ ≤ 1e-1:
the exact support in at least 9 of 10 seeds, and a median relative coefficient error (the
median over seeds of each run's median over the true terms) at most half the paper's
Table 1 median error at that level. Where the paper reports no model (or an exact one, at
σ = 0), only the support part applies. A setting that misses says by how much.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import emit  # noqa: E402

from lsindy_torch.identification.config import stage_groups
from lsindy_torch.runs.paper import TABLE1, paper_median_error

TITLE = "Robustness: issue 4's target on the four Table 1 systems"
SIGMAS = (0.0, 1e-4, 1e-3, 2e-2, 6e-2, 1e-1)
SUPPORT_FRACTION = 0.9


def load(sweep_dir: str) -> dict[tuple[str, str, float], list[dict]]:
    """The runs of a sweep per setting. A run that failed (``error.json``: its stage stopped
    with an error) counts as a run without the exact support and with an infinite error,
    never with the result.json an earlier run may have left in its directory."""
    runs = defaultdict(list)
    for path in sorted(Path(sweep_dir).rglob("result.json")):
        if (path.parent / "error.json").exists():
            continue
        r = json.loads(path.read_text())
        runs[(r["system"], r.get("noise_on", "q_qd"), float(r["noise_sigma"]))].append(r)
    for path in sorted(Path(sweep_dir).rglob("error.json")):
        err = json.loads(path.read_text())
        over = dict(o.lstrip("+").split("=", 1) for o in err.get("overrides", []) if "=" in o)
        if "system" not in over:
            continue
        runs[(over["system"], over.get("noise.on", "q_qd"), float(over.get("noise.sigma", 0)))
             ].append({"exact_support": False, "median_rel_coef_error": float("inf"),
                       "failed": err.get("error", "?")})
    return runs


def verdict(rs: list[dict], system: str, sigma: float) -> dict:
    """The target's two parts for one setting's runs ``rs``."""
    n = len(rs)
    exact = sum(bool(r["exact_support"]) for r in rs)
    med = statistics.median(r["median_rel_coef_error"] for r in rs)
    paper = paper_median_error(system, sigma)
    limit = None if paper is None or paper == 0 else 0.5 * paper
    need = -(-SUPPORT_FRACTION * n // 1)  # ceil(0.9 n)
    misses = []
    failed = sum("failed" in r for r in rs)
    if exact < need:
        misses.append(f"support {exact}/{n} (needs {int(need)}"
                      + (f"; {failed} run{'s' if failed > 1 else ''} failed)" if failed else ")"))
    if limit is not None and med > limit:
        misses.append(f"error {med / limit:.2g}× the limit")
    return {"runs": n, "failed": failed, "exact_support": exact, "median_error": med,
            "paper_median_error": paper, "error_limit": limit,
            "pass": not misses, "misses": misses}


def describe(runs: dict) -> str:
    """The settings a sweep varied from the defaults that matter here, read from one run's
    config: anchor, t-test, errors-in-variables draws, smoothing of measured signals, the
    rollout forward step."""
    every = [r["config"] for rs in runs.values() for r in rs if "config" in r]
    cfg = every[0]
    # runs of an older release keep these keys flat under optimizer: read them where they are
    groups, eiv = stage_groups(cfg, warn=False), cfg.get("eiv") or {}
    sel, cv, oe = groups["selection"], groups["cv_rollout"], groups["output_error"]
    # a sweep whose runs the option cannot change were carried over from one without it
    # (see the intro) names the option where any of its runs has it
    oe["add_lagrangian"] = any(stage_groups(c, warn=False)["output_error"].get("add_lagrangian")
                               for c in every)
    parts = [f"anchor={cfg.get('anchor')}", f"selection.t_test={sel.get('t_test', 'iid')}"]
    opt = groups["optimizer"]
    # options since removed (REMOVED), named where a sweep of an earlier commit set them
    if opt.get("penalty", "path") != "path":
        parts.append(f"optimizer.penalty={opt['penalty']}")
    if opt.get("path_patience"):
        parts.append(f"optimizer.path_patience={opt['path_patience']}")
    if eiv.get("draws"):
        parts.append(f"eiv.draws={eiv['draws']}")
    der = cfg.get("derivative") or {}
    if der.get("name", "savgol") != "savgol":
        parts.append(f"derivative={der['name']}")
    if der.get("smooth", True) is False:
        parts.append("derivative.smooth=false")
    if cv.get("enabled"):
        parts.append("cv_rollout.enabled=true")
        if cv.get("agree", 0.6) != 0.6:
            parts.append(f"cv_rollout.agree={cv['agree']}")
    if oe.get("enabled"):
        parts.append("output_error.enabled=true")
        if oe.get("horizon", 0.5) != 0.5:
            parts.append(f"output_error.horizon={oe['horizon']:g}")
    for key in ("add", "add_lagrangian", "swaps", "prune"):
        if oe.get(key):
            parts.append(f"output_error.{key}=true")
    if oe.get("enabled") and oe.get("screen") is not None:
        parts.append(f"output_error.screen={oe['screen']:g}")
    systems = sorted({key[0] for key in runs})
    if len(systems) < len(TABLE1):
        parts.append("system=" + ",".join(systems))
    ons = sorted({key[1] for key in runs})
    if ons != ["q", "q_qd"]:
        parts.append("noise.on=" + ",".join(ons))
    sigmas = sorted({key[2] for key in runs})
    if sigmas != sorted(SIGMAS):
        parts.append("noise.sigma=" + ",".join(f"{x:g}" for x in sigmas))
    return " ".join(parts)


def run_times(runs: dict) -> dict:
    """Median, 90th percentile and largest ``timings.total`` of a sweep's runs (the run
    inside its process: data, derivatives, library, fit; no interpreter start)."""
    ts = sorted(r["timings"]["total"] for rs in runs.values() for r in rs if "timings" in r)
    return {"median": statistics.median(ts), "p90": ts[min(len(ts) - 1, int(0.9 * len(ts)))],
            "max": ts[-1], "runs": len(ts)}


# what a stage changed in a run's support, read from its report in result.json
STAGE_CHANGES = {
    "cv_rollout: a term kept back": lambda r: bool((r.get("cv_rollout") or {}).get("steps")),
    "output_error: damping added on a bare rate": lambda r: _kept(r, "added"),
    "output_error: a damping law swapped": lambda r: _kept(r, "swaps")
    or _kept(r, "pair_swaps"),
    "output_error: a Lagrangian term added": lambda r: _kept(r, "added_lagrangian"),
    "output_error: terms pruned": lambda r: any(
        e.get("kept_out") for e in (r.get("output_error") or {}).get("pruned") or []),
}


# the options removed from the fit after commit 0b403fd (the last that has them), and why;
# lsindy_torch.identification.config.REMOVED turns each into a one-line error naming this
REMOVED_SECTION = [
    "", "## Options removed", "",
    "Three options of the fit were removed after commit 0b403fd, the last that has them. "
    "None of the sweeps above sets them, so no number on this page depends on them; a run "
    "config that sets one stops with a one-line error naming it and this section.", "",
    "- `optimizer.penalty=scaled_lasso` (with `optimizer.scaled_lasso_iters`): one λ from "
    "the scaled lasso of Sun & Zhang (2012) instead of the λ path with the BIC on its "
    "refits. It was never the default and no result used it. On the regression alone over "
    "this grid it meets 18 of 48 settings against the path's 31, and 28 of its 480 runs "
    "stop with no admissible model, its one support being inadmissible where the path has "
    "others ([options_removed.md](options_removed.md), swept at 0b403fd).",
    "- `optimizer.path_patience`: stopped the λ path after that many consecutive candidates "
    "refit to one support. It was off by default. It drops candidates from the path, so "
    "the BIC chooses among fewer: set to 2, the regression alone meets 12 of 48 settings "
    "against 31, with the exact support more often in 2 settings and less often in 22 "
    "(the single pendulum in none; [options_removed.md](options_removed.md)). What it "
    "saves is small: the regression is "
    "a small part of a default run (the regression alone: {regression:.2f} s median, "
    "against {default:.2f} s for the default, in the table above).",
    "- `output_error.screen=null`: a second way to say `output_error.screen=0` (every trial "
    "runs; 0 also records each trial's score) with the same decisions "
    "(`tests/test_output_error.py`).", "",
    "Kept: the flat `optimizer.<key>` spellings of keys now in their groups (`RENAMED` in "
    "`lsindy_torch/identification/config.py`: read with a deprecation warning for one "
    "release; the commands of `docs/diagnosis/output_error/*/report.md` and "
    "`docs/ensemble_table1.md` use them), and `ensemble.support` (the stability-selected "
    "support as the final one: no gain in exact support, but 28 % fewer spurious terms for "
    "13 % more missed ones, [docs/ensemble.md](ensemble.md); a trade a user may want).",
]


def _kept(r: dict, key: str) -> bool:
    entries = (r.get("output_error") or {}).get(key) or []
    return any(isinstance(e, dict) and e.get("kept") for e in entries)


def stage_changes(runs: dict) -> dict:
    """Per stage and system, [runs where the stage changed the support, of those the runs
    that ended with the exact support]: what each stage of the fit does over the grid."""
    systems = [s for s in TABLE1 if any(k[0] == s for k in runs)]
    table = {}
    for what, changed in STAGE_CHANGES.items():
        table[what] = {}
        for system in systems:
            rs = [r for k, v in runs.items() if k[0] == system for r in v if changed(r)]
            table[what][system] = [len(rs), sum(bool(r["exact_support"]) for r in rs)]
    return table


def stage_rows(table: dict) -> list[str]:
    """:func:`stage_changes` as a markdown table, one row per stage, a total column."""
    systems = list(next(iter(table.values())))
    rows = ["| stage: what it changed | " + " | ".join(systems) + " | all |",
            "|---|" + "---|" * (len(systems) + 1)]
    for what, per in table.items():
        n, exact = sum(c[0] for c in per.values()), sum(c[1] for c in per.values())
        rows.append(f"| {what} | " + " | ".join(f"{c[0]} ({c[1]})" for c in per.values())
                    + f" | {n} ({exact}) |")
    return rows


def time_cell(t: dict) -> str:
    return f"{t['median']:.3g}, {t['p90']:.3g}, {t['max']:.3g}"


def cell(v: dict) -> str:
    mark = "**pass**" if v["pass"] else "miss: " + "; ".join(v["misses"])
    return f" {v['exact_support']}/{v['runs']}, {v['median_error']:.2g}, {mark} |"


def summarise(data: dict, command: str, note: str | None) -> dict:
    """The record of the page (``--json``): per setting and variant the target's verdict,
    per variant the counts, run times and stage changes; all :func:`render` needs."""
    labels = list(data)
    settings = sorted({k for runs in data.values() for k in runs},
                      key=lambda k: (list(TABLE1).index(k[0]) if k[0] in TABLE1 else 99,
                                     k[1] != "q_qd", k[2]))
    out: dict = {"command": command, "note": note,
                 "variants": {lab: describe(data[lab]) for lab in labels}, "settings": []}
    passed = {lab: 0 for lab in labels}
    covered = {lab: 0 for lab in labels}
    for key in settings:
        system, on, sigma = key
        row = {"system": system, "noise_on": on, "sigma": sigma}
        for lab in labels:
            if data[lab].get(key):
                v = row[lab] = verdict(data[lab][key], system, sigma)
                covered[lab] += 1
                passed[lab] += v["pass"]
        out["settings"].append(row)
    out.update(passed=passed, covered=covered, best=best_per_setting(out["settings"], labels),
               run_time={lab: run_times(data[lab]) for lab in labels})
    for lab in labels:  # a variant where some stage changed a support: its table, totals
        table = stage_changes(data[lab])
        if any(c[0] for per in table.values() for c in per.values()):
            out.setdefault("stage_changes", {})[lab] = {
                what: sum(c[0] for c in per.values()) for what, per in table.items()}
            out.setdefault("stage_changes_by_system", {})[lab] = table
    return out


def carry(out: dict, record: dict) -> dict:
    """``out`` (:func:`summarise` of the sweeps given) with the variants of ``record`` (an
    earlier record) that it lacks, their cells, counts, run times and stage changes as
    recorded, and the best per setting over all: a variant swept again beside the others
    as they were."""
    rows = {(r["system"], r["noise_on"], r["sigma"]): r for r in record["settings"]}
    for lab in record["variants"]:
        if lab in out["variants"]:
            continue
        out["variants"][lab] = record["variants"][lab]
        for key in ("passed", "covered", "run_time"):
            out[key][lab] = record[key][lab]
        for key in ("stage_changes", "stage_changes_by_system"):
            if lab in record.get(key, {}):
                out.setdefault(key, {})[lab] = record[key][lab]
        for row in out["settings"]:
            old = rows.get((row["system"], row["noise_on"], row["sigma"]), {})
            if lab in old:
                row[lab] = old[lab]
    out["best"] = best_per_setting(out["settings"], list(out["variants"]))
    return out


def best_per_setting(settings: list[dict], labels: list[str]) -> dict:
    """The settings where any variant of ``labels`` meets the target, or its support part."""
    best = {"pass": 0, "support": 0, "settings": len(settings)}
    for row in settings:
        verdicts = [row[lab] for lab in labels if lab in row]
        best["pass"] += any(v["pass"] for v in verdicts)
        best["support"] += any(_support_met(v) for v in verdicts)
    return best


def _support_met(v: dict) -> bool:
    return not any(m.startswith("support") for m in v["misses"])


def render(out: dict, made_by: str, title: str = TITLE, removed: bool = True) -> str:
    """The page from a :func:`summarise` record; ``made_by`` is the command named first;
    ``removed``: end with the options removed from the fit (:data:`REMOVED_SECTION`)."""
    labels = list(out["variants"])
    head = ["| system | noise on | σ | paper median error (limit: half) |"
            + "".join(f" {lab} |" for lab in labels),
            "|---|---|---|---|" + "---|" * len(labels)]
    exact = {lab: sum(_support_met(row[lab]) for row in out["settings"] if lab in row)
             for lab in labels}
    for row in out["settings"]:
        paper = paper_median_error(row["system"], row["sigma"])
        ptxt = "—" if paper is None else (
            "0 (exact)" if paper == 0 else f"{paper:.2g} ({0.5 * paper:.2g})")
        head.append(f"| {row['system']} | {row['noise_on']} | {row['sigma']:g} | {ptxt} |"
                    + "".join(cell(row[lab]) if lab in row else " — |" for lab in labels))
    passed, covered, best = out["passed"], out["covered"], out["best"]
    variants = ["| variant | settings | meet the target | exact support in ≥ 9/10 seeds "
                "| run time [s]: median, 90 %, max |",
                "|---|---|---|---|---|"]
    variants += [f"| {lab} | `{out['variants'][lab]}` | {passed[lab]}/{covered[lab]} | "
                 f"{exact[lab]}/{covered[lab]} | {time_cell(out['run_time'][lab])} |"
                 for lab in labels]
    if len(labels) > 1:
        variants += [f"| best per setting | the best variant of each setting | "
                     f"{best['pass']}/{best['settings']} | {best['support']}/{best['settings']} "
                     "| |"]
    intro = [
        f"# {title}", "",
        f"Made by {made_by} from the sweeps named there: "
        "`lsindy-train -m +experiment=robustness hydra/launcher=joblib "
        "hydra.sweep.dir=<dir>` with the overrides of each variant (480 runs each, two at a "
        "time on 2 cores; the sweeps' commands are in `scripts/robustness_report.py`). "
        "Protocol: passive, the default library and settings (weak form, Savitzky–Golay "
        "derivatives with the window chosen by GCV), Gaussian noise independent per channel "
        "and sample, on q and q̇ (`q_qd`) or on q only (`q`, q̇ estimated too), ten seeds "
        "per setting.", "",
        "The variants."
        + (" `default` is what `lsindy-train` runs with no flags: the scale "
        "anchored by one number (`anchor=mass`: the true mean ∂²L/∂q̇_i² over the data for "
        "the coordinate of the first kinetic term, as much prior knowledge as the paper's "
        "one known coefficient; `lsindy_torch/regression/anchor.py`), the regression with "
        "its backward elimination on cluster t-statistics, then the forward selection by "
        "cross-validated rollout error (`cv_rollout`), the errors-in-variables correction "
        "(`eiv`, 10 draws) and the output-error refinement with its likelihood tests of the "
        "support (`output_error`: damping added on bare rates, damping laws swapped, "
        "Lagrangian terms added where the fit still misfits, pruning; each trial screened "
        "by its score statistic, `output_error.screen=0.5`). "
        "[docs/guide/method.md](guide/method.md) describes each stage."
           if "default" in labels else "")
        + (" `masses` anchors one mean mass per coordinate (more prior knowledge: one number "
           "per coordinate); the pivot terms (θ̇², ẋ², …) then follow from the constraints, "
           "so where a coordinate's mass is constant its coefficient is exact by "
           "construction and counts as such in the errors." if "masses" in labels else "")
        + (" `regression` is the regression alone (`cv_rollout=none eiv=none "
           "output_error=none`), the default before the refinements became it."
           if "regression" in labels else ""), "",
        "Run time: `timings.total` of each run's `result.json` (the run inside its process; "
        "no interpreter start), two runs at a time on the 2 cores of a machine shared with "
        "other jobs (a measure of the cost, not a benchmark: those are in "
        "[BENCHMARKS.md](../BENCHMARKS.md)).", "",
        "Target per setting: the exact support in at least 9 of 10 seeds and a median "
        "relative coefficient error (median over seeds of each run's median over the true "
        "terms) at most half the paper's Table 1 median error. The paper's errors come from "
        "its printed coefficients; where it prints the true values (\"0 (exact)\") or "
        "reports nothing at that level (\"—\": not in its Table 1; at 1e-1 the paper finds no "
        "correct spherical-pendulum model), only the support part applies. A miss says by how "
        "much: the support count, and the error as a multiple of the limit. Each cell: exact "
        "support (seeds), median error, verdict. The last summary row counts a setting as met "
        "when any variant meets it there.", ""] + ([out["note"], ""] if out.get("note") else []) \
        + variants + [""]
    tail = []
    for lab, table in (out.get("stage_changes_by_system") or {}).items():
        tail += ["", f"## What each stage changed ({lab})", "",
                 f"Runs of the `{lab}` sweep (per system, of 120) in which a stage changed the "
                 "support, read from each run's stage reports in `result.json`; in brackets "
                 "those that ended with the exact support. A run counts once per stage "
                 "(whatever the number of terms); the errors-in-variables correction "
                 "changes coefficients only and has no row.", ""] + stage_rows(table)
    medians = {lab: out["run_time"].get(lab, {}).get("median", float("nan"))
               for lab in ("default", "regression")}
    section = [line.format(**medians) for line in REMOVED_SECTION] if removed else []
    return "\n".join(intro + head + tail + section) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="*", help="label=sweep_dir (the first label is the target)")
    ap.add_argument("--from-json", default=None,
                    help="render the page from a record this script wrote (--json) instead")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--note", default=None, help="a paragraph on how the sweeps were run")
    ap.add_argument("--carry", default=None, metavar="JSON",
                    help="with label=sweep_dir arguments: the variants of this earlier record "
                         "that they do not give, as recorded")
    ap.add_argument("--title", default=TITLE)
    ap.add_argument("--no-removed", action="store_true",
                    help="leave out the section on the options removed from the fit")
    args = ap.parse_args()
    if bool(args.runs) == bool(args.from_json):
        ap.error("give label=sweep_dir arguments or --from-json, not both")
    if args.from_json:
        out = json.loads(Path(args.from_json).read_text())
        made_by = (f"`python scripts/robustness_report.py --from-json {args.from_json}`, the "
                   f"record written by `{out['command']}`,")
    else:
        labelled = [tuple(a.split("=", 1)) if "=" in a else (Path(a).name, a)
                    for a in args.runs]
        command = "python scripts/robustness_report.py " + " ".join(args.runs)
        if args.carry:
            command += f" --carry {args.carry}"
        out = summarise({label: load(d) for label, d in labelled}, command, args.note)
        if args.carry:
            out = carry(out, json.loads(Path(args.carry).read_text()))
        made_by = f"`{out['command']}`"
    emit(render(out, made_by, args.title, not args.no_removed), args.out)
    if args.json and not args.from_json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
