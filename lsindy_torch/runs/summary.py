"""Summarise a sweep: every run's ``result.json`` into a Markdown table, a CSV and plots.

A sweep directory (``lsindy-train -m ...``) holds one run directory per job; each finished
run wrote ``result.json``, a failed one ``error.json`` (see ``lsindy_torch.cli.train``), and
one that was killed, timed out or is still running only has Hydra's ``.hydra/`` folder::

    rows, failures = collect("outputs/multirun/2026-01-01_12-00-00")
    groups = summarize(rows)          # one entry per (system, mode, noise_on, noise_sigma)
    summary = write_summary(sweep_dir)  # summary.md, summary.csv, support_recovery.png, ...

Only the standard library is needed to collect and tabulate; matplotlib is imported when
plotting. Hydra is not imported (the package keeps Hydra to ``lsindy_torch.cli``).
"""
from __future__ import annotations

import csv
import json
import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from ..errors import UserError

__all__ = ["RUN_FIELDS", "GROUP_KEYS", "NoRunsError", "SweepSummary", "collect", "summarize",
           "format_table", "format_failures", "format_markdown", "write_csv",
           "plot_support_recovery", "plot_coefficient_error", "write_summary"]

# One CSV row per run, in this column order.
RUN_FIELDS = ("system", "mode", "noise_on", "noise_sigma", "seed", "exact_support",
              "true_positives", "false_positives", "false_negatives", "max_rel_coef_error",
              "median_rel_coef_error", "residual_rms", "total_time_s", "rollout_status",
              "run_dir")
#: written by lsindy-train into a run directory after its last stage (see
#: lsindy_torch.cli.train.finished_run): a run without it did not finish every stage
COMPLETE_MARKER = "complete.json"
GROUP_KEYS = ("system", "mode", "noise_on", "noise_sigma")
OUTPUT_NAMES = {"markdown": "summary.md", "csv": "summary.csv",
                "support_plot": "support_recovery.png", "error_plot": "coefficient_error.png"}


class NoRunsError(UserError):
    """The directory holds no run at all (no result.json, error.json or .hydra/ run dir)."""


@dataclass
class SweepSummary:
    """What :func:`write_summary` produced: the data and where the files went."""

    sweep_dir: Path
    rows: list[dict[str, Any]]
    failures: list[dict[str, Any]]
    groups: list[dict[str, Any]]
    markdown: str
    paths: dict[str, Path] = field(default_factory=dict)


# --------------------------------------------------------------------------- collecting

def _number(value) -> float | None:
    """A float, or None where the field is missing; non-finite values survive as nan/inf
    (``result.json`` may hold them as strings, e.g. "inf", from its JSON fallback)."""
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _int(value) -> int | None:
    number = _number(value)
    return None if number is None or not math.isfinite(number) else int(number)


def _row(result: dict, run_dir: str) -> dict[str, Any]:
    exact = result.get("exact_support")
    return {
        "system": str(result.get("system", "?")),
        "mode": str(result.get("mode", "passive")),
        "noise_on": str(result.get("noise_on", "q_qd")),
        "noise_sigma": _number(result.get("noise_sigma")) or 0.0,
        "seed": _int(result.get("seed")),
        "exact_support": None if exact is None else bool(exact),
        "true_positives": _int(result.get("true_positives")),
        "false_positives": _int(result.get("false_positives")),
        "false_negatives": _int(result.get("false_negatives")),
        "max_rel_coef_error": _number(result.get("max_rel_coef_error")),
        "median_rel_coef_error": _number(result.get("median_rel_coef_error")),
        "residual_rms": _number(result.get("residual_rms")),
        "total_time_s": _number((result.get("timings") or {}).get("total")),
        "rollout_status": _rollout_status(result),
        "run_dir": run_dir,
    }


def _rollout_status(result: dict) -> str | None:
    """The after-training rollout's status ("ok", "stopped: ... at t = ...", "error"), or
    None when the run had none."""
    rollout = result.get("rollout")
    return None if not isinstance(rollout, dict) else str(rollout.get("status", "?"))


def _unfinished(result: dict, here: Path) -> bool:
    """A run that has ``result.json`` but did not finish every stage: no completion marker,
    and configured for a rollout that never wrote its record (interrupted during it). Runs
    of older versions wrote no marker; their complete records still count as finished."""
    if (here / COMPLETE_MARKER).exists():
        return False
    config = result.get("config") if isinstance(result.get("config"), dict) else {}
    return bool(config.get("rollout_after_train")) and "rollout" not in result


def _rollout_failure(row: dict, result: dict, here: Path, rel: str) -> dict | None:
    """A finished identification whose rollout stopped or failed: listed with the failures
    (its RMSE is not an RMSE of a complete rollout), its row stays in the table."""
    status = row["rollout_status"]
    if status is None or status == "ok":
        return None
    message = str((result.get("rollout") or {}).get("message", ""))
    return _failure(here, rel, "rollout failed", f"{status}: {message}")


def _hydra_overrides(run_dir: Path) -> list[str]:
    """The run's overrides from Hydra's ``.hydra/overrides.yaml`` (a YAML list), if readable."""
    path = run_dir / ".hydra" / "overrides.yaml"
    try:
        import yaml  # PyYAML comes with omegaconf, a dependency; lazy: only incomplete runs

        value = yaml.safe_load(path.read_text())
    except Exception:  # noqa: BLE001 -- the overrides are a courtesy, never fatal
        return []
    return [str(v) for v in value] if isinstance(value, list) else []


def _failure(run_dir: Path, rel: str, status: str, error: str, overrides=None) -> dict:
    if overrides is None:
        overrides = _hydra_overrides(run_dir)
    return {"run_dir": rel, "status": status, "error": error, "overrides": list(overrides)}


def collect(sweep_dir: str | Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Walk ``sweep_dir`` recursively: one row per ``result.json``, one failure per
    ``error.json`` without a ``result.json`` (status "failed"), per run directory with
    ``.hydra/`` but neither file (status "incomplete"), per ``result.json`` of a run
    interrupted during its rollout (no completion marker, no rollout record: "incomplete"),
    per unreadable ``result.json``, and per finished run whose rollout stopped early or
    failed (status "rollout failed"; its row stays in the table, its coefficients are valid).

    ``run_dir`` is relative to ``sweep_dir`` ("." for the directory itself), so the summary
    stays valid when a sweep is moved. Raises ``NotADirectoryError`` for a missing directory.
    """
    root = Path(sweep_dir)
    if not root.is_dir():
        raise NotADirectoryError(f"{root} is not a directory")
    rows, failures = [], []
    for dirpath, dirnames, filenames in os.walk(root):
        # Hidden folders are Hydra's and submitit's bookkeeping (.hydra, .submitit), never runs.
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        here = Path(dirpath)
        rel = here.relative_to(root).as_posix()
        if "result.json" in filenames:
            try:
                result = json.loads((here / "result.json").read_text())
                row = _row(result, rel)
            except (OSError, ValueError, AttributeError) as exc:
                failures.append(_failure(here, rel, "unreadable",
                                         f"result.json: {type(exc).__name__}: {exc}"))
                continue
            if _unfinished(result, here):
                failures.append(_failure(here, rel, "incomplete", "result.json without its "
                                         "rollout record (interrupted during the rollout)"))
                continue
            rows.append(row)
            failed = _rollout_failure(row, result, here, rel)
            if failed is not None:
                failures.append(failed)
        elif "error.json" in filenames:
            try:
                err = json.loads((here / "error.json").read_text())
                failures.append(_failure(here, rel, "failed", str(err.get("error", "?")),
                                         err.get("overrides")))
            except (OSError, ValueError, AttributeError) as exc:
                failures.append(_failure(here, rel, "failed",
                                         f"error.json unreadable: {type(exc).__name__}: {exc}"))
        elif (here / ".hydra").is_dir():
            failures.append(_failure(here, rel, "incomplete",
                                     "no result.json or error.json (still running, killed or "
                                     "timed out)"))
    rows.sort(key=lambda r: (*(r[k] for k in GROUP_KEYS), r["seed"] is None, r["seed"] or 0,
                             r["run_dir"]))
    failures.sort(key=lambda f: f["run_dir"])
    return rows, failures


# --------------------------------------------------------------------------- grouping

def _finite(values: Iterable) -> list[float]:
    return [float(v) for v in values if v is not None and not math.isnan(float(v))]


def _median(values) -> float | None:
    values = _finite(values)
    return statistics.median(values) if values else None


def _mean(values) -> float | None:
    values = _finite(values)
    return statistics.fmean(values) if values else None


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (system, mode, noise_on, noise_sigma), sorted by those keys.

    Runs without truth metrics (a field None) are left out of that field's statistic;
    ``n_runs`` counts every run of the group.
    """
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in GROUP_KEYS), []).append(row)
    out = []
    for key in sorted(groups):
        runs = groups[key]
        exact = [r["exact_support"] for r in runs if r["exact_support"] is not None]
        out.append({
            **dict(zip(GROUP_KEYS, key)),
            "n_runs": len(runs),
            "exact_support_rate": sum(exact) / len(exact) if exact else None,
            "mean_true_positives": _mean(r["true_positives"] for r in runs),
            "mean_false_positives": _mean(r["false_positives"] for r in runs),
            "mean_false_negatives": _mean(r["false_negatives"] for r in runs),
            "median_max_rel_coef_error": _median(r["max_rel_coef_error"] for r in runs),
            "max_max_rel_coef_error": max(_finite(r["max_rel_coef_error"] for r in runs),
                                          default=None),
            "median_median_rel_coef_error": _median(r["median_rel_coef_error"] for r in runs),
        })
    return out


# --------------------------------------------------------------------------- Markdown, CSV

_COLUMNS = (("system", "system", "{}"), ("mode", "mode", "{}"), ("noise on", "noise_on", "{}"),
            ("σ", "noise_sigma", "{:g}"), ("runs", "n_runs", "{}"),
            ("exact support", "exact_support_rate", "{:.2f}"),
            ("TP", "mean_true_positives", "{:.1f}"), ("FP", "mean_false_positives", "{:.1f}"),
            ("FN", "mean_false_negatives", "{:.1f}"),
            ("max rel. err. (median)", "median_max_rel_coef_error", "{:.3g}"),
            ("max rel. err. (max)", "max_max_rel_coef_error", "{:.3g}"),
            ("median rel. err. (median)", "median_median_rel_coef_error", "{:.3g}"))


def _cell(fmt: str, value) -> str:
    return "–" if value is None else fmt.format(value)


def format_table(groups: list[dict[str, Any]]) -> str:
    """The grouped table as Markdown (TP/FP/FN are means over the group's runs)."""
    lines = ["| " + " | ".join(h for h, _, _ in _COLUMNS) + " |",
             "|" + "|".join("---" for _ in _COLUMNS) + "|"]
    for g in groups:
        lines.append("| " + " | ".join(_cell(f, g[k]) for _, k, f in _COLUMNS) + " |")
    return "\n".join(lines)


def format_failures(failures: list[dict[str, Any]]) -> str:
    """A Markdown list: run directory, status, error and overrides of each failed run."""
    lines = []
    for f in failures:
        # Backticks in an error message would end the code span early; quote it plainly.
        error = " ".join(str(f["error"]).split()).replace("`", "'")
        overrides = " ".join(f["overrides"]) or "?"
        lines.append(f"- `{f['run_dir']}` ({f['status']}): {error}  \n  overrides: `{overrides}`")
    return "\n".join(lines)


def count_failures(failures: list[dict[str, Any]]) -> dict[str, int]:
    """``{"failed", "incomplete", "rollout failed"}`` counts; a run whose identification
    finished but whose rollout failed counts as finished (its row is in the table) and under
    "rollout failed", not as failed."""
    n = {"incomplete": 0, "rollout failed": 0}
    for f in failures:
        if f["status"] in n:
            n[f["status"]] += 1
    return {**n, "failed": len(failures) - sum(n.values())}


def rollout_note(counts: dict[str, int]) -> str:
    k = counts["rollout failed"]
    return f" ({k} with a failed rollout)" if k else ""


def format_markdown(sweep_dir, rows, failures, groups) -> str:
    """``summary.md``: counts, the grouped table, then the failed runs with their error."""
    counts = count_failures(failures)
    parts = [f"# Sweep summary: `{sweep_dir}`", "",
             f"{len(rows)} finished runs{rollout_note(counts)}, {counts['failed']} failed, "
             f"{counts['incomplete']} incomplete.", "",
             "Per (system, mode, noise on, σ): the fraction of runs with exactly the true "
             "support, the mean true/false positive/negative counts, and the relative "
             "coefficient errors over the true terms.", ""]
    parts.append(format_table(groups) if groups else "_No finished runs._")
    parts += ["", f"## Failed runs ({len(failures)})", ""]
    parts.append(format_failures(failures) if failures else "None.")
    return "\n".join(parts) + "\n"


def write_csv(path: str | Path, rows: list[dict[str, Any]]) -> Path:
    """One row per finished run, columns :data:`RUN_FIELDS` (empty cell for a missing value)."""
    path = Path(path)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=RUN_FIELDS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row[k] is None else row[k] for k in RUN_FIELDS})
    return path


# --------------------------------------------------------------------------- plots

def sigma_positions(sigmas: Iterable[float]) -> tuple[dict[float, float], bool]:
    """x positions for σ on a log axis: σ > 0 at itself, σ = 0 one decade below the smallest
    positive σ (labelled "0"); returns (positions, log_axis). Only zeros: a linear axis."""
    sigmas = sorted(set(sigmas))
    positive = [s for s in sigmas if s > 0]
    if not positive:
        return {s: float(i) for i, s in enumerate(sigmas)}, False
    zero_at = positive[0] / 10.0
    return {s: (s if s > 0 else zero_at) for s in sigmas}, True


def _series(groups):
    """{label: [(σ, group), ...]}: one line per system (and per mode / noise_on when the
    sweep has several), each sorted by σ."""
    variants = {(g["mode"], g["noise_on"]) for g in groups}
    series: dict[str, list] = {}
    for g in groups:
        label = g["system"] if len(variants) == 1 else f"{g['system']} ({g['mode']}, " \
                                                        f"noise on {g['noise_on']})"
        series.setdefault(label, []).append((g["noise_sigma"], g))
    return {k: sorted(v, key=lambda t: t[0]) for k, v in series.items()}


def _new_figure():
    # A bare Figure with an Agg canvas: no pyplot, so no global backend switch and no GUI
    # window in whatever process (a notebook, a test run) calls us.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


# Systems often coincide (every one at rate 1 on clean data): distinct markers of decreasing
# size keep the lines underneath visible.
_MARKERS = (("o", 9), ("s", 7), ("^", 6), ("D", 4.5), ("v", 4), ("P", 3.5))


def _style(i: int) -> dict:
    marker, size = _MARKERS[i % len(_MARKERS)]
    return {"marker": marker, "markersize": size, "color": f"C{i % 10}"}


def _sigma_axis(ax, positions, log_axis) -> None:
    if log_axis:
        ax.set_xscale("log")
    ax.set_xticks(sorted(positions.values()))
    # slanted labels: close σ values (0.06, 0.1) would otherwise run into each other
    ax.set_xticklabels([f"{s:g}" for s in sorted(positions, key=positions.get)],
                       rotation=30, ha="right")
    ax.minorticks_off()  # minor log ticks would suggest σ values that were not run
    note = " (0 drawn one decade below the smallest σ > 0)" if 0.0 in positions and log_axis \
        else ""
    ax.set_xlabel("noise σ" + note)
    ax.grid(True, alpha=0.3)


def _empty(ax, text="no finished runs") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def plot_support_recovery(groups, path: str | Path) -> Path:
    """Exact-support rate against σ, one line per system."""
    fig, ax = _new_figure()
    positions, log_axis = sigma_positions(g["noise_sigma"] for g in groups)
    for i, (label, points) in enumerate(_series(groups).items()):
        pts = [(positions[s], g["exact_support_rate"]) for s, g in points
               if g["exact_support_rate"] is not None]
        if pts:
            ax.plot(*zip(*pts), label=label, **_style(i))
    if groups:
        _sigma_axis(ax, positions, log_axis)
        ax.legend(fontsize="small")
    else:
        _empty(ax)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("exact-support rate")
    ax.set_title("Support recovery")
    fig.savefig(path, dpi=120)
    return Path(path)


# Exact data gives errors of ~1e-13 or exactly 0; zeros are drawn at this floor on the log axis.
ERROR_FLOOR = 1e-16


def plot_coefficient_error(groups, path: str | Path) -> Path:
    """Relative coefficient error against σ per system, log scale: the median over runs of
    each run's median error (solid) and of each run's largest error (dashed)."""
    fig, ax = _new_figure()
    positions, log_axis = sigma_positions(g["noise_sigma"] for g in groups)
    drawn = clipped = False
    for i, (label, points) in enumerate(_series(groups).items()):
        for key, linestyle in (("median_median_rel_coef_error", "-"),
                               ("median_max_rel_coef_error", "--")):
            values = [(positions[s], g[key]) for s, g in points
                      if g[key] is not None and math.isfinite(g[key])]
            if not values:
                continue
            clipped |= any(v < ERROR_FLOOR for _, v in values)
            x, y = zip(*((p, max(v, ERROR_FLOOR)) for p, v in values))
            ax.plot(x, y, linestyle=linestyle, label=label if linestyle == "-" else None,
                    **_style(i))
            drawn = True
    if groups:
        _sigma_axis(ax, positions, log_axis)
    if drawn:
        ax.set_yscale("log")
        if clipped:
            ax.set_ylabel(f"relative coefficient error (0 drawn at {ERROR_FLOOR:g})")
        ax.plot([], [], "k-", label="median error (median over runs)")
        ax.plot([], [], "k--", label="max error (median over runs)")
        ax.legend(fontsize="small")
    else:
        _empty(ax)
    if not clipped:
        ax.set_ylabel("relative coefficient error")
    ax.set_title("Coefficient error")
    fig.savefig(path, dpi=120)
    return Path(path)


# --------------------------------------------------------------------------- all together

def write_summary(sweep_dir: str | Path, out_dir: str | Path | None = None) -> SweepSummary:
    """Collect ``sweep_dir`` and write summary.md, summary.csv, support_recovery.png and
    coefficient_error.png into ``out_dir`` (default: ``sweep_dir``).

    Failed runs do not stop the summary (they are listed in summary.md); a directory with no
    run at all raises :class:`NoRunsError`.
    """
    sweep_dir = Path(sweep_dir)
    rows, failures = collect(sweep_dir)
    if not rows and not failures:
        raise NoRunsError(f"no runs found under {sweep_dir}: no result.json, error.json or "
                          f"Hydra run directory (.hydra/); is this the sweep directory "
                          f"(hydra.sweep.dir)?")
    groups = summarize(rows)
    out = Path(out_dir) if out_dir is not None else sweep_dir
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / name for k, name in OUTPUT_NAMES.items()}
    markdown = format_markdown(sweep_dir, rows, failures, groups)
    paths["markdown"].write_text(markdown)
    write_csv(paths["csv"], rows)
    plot_support_recovery(groups, paths["support_plot"])
    plot_coefficient_error(groups, paths["error_plot"])
    return SweepSummary(sweep_dir=sweep_dir, rows=rows, failures=failures, groups=groups,
                        markdown=markdown, paths=paths)
