"""Outputs of a diagnosis run: ``diagnosis.json``, ``report.md`` and its figures.

Figures (validation data, before = declared model, after = final model):
``residual_vs_velocity.png`` / ``residual_vs_position.png`` (residual binned by q̇ or q,
per coordinate), ``residual_spectrum.png`` (periodogram of the residual), ``rollout.png``
(data, before and after, first validation segment).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..dynamics.checkpoint import atomic_write_bytes, save_checkpoint  # noqa: E402
from ..runs.provenance import provenance  # noqa: E402
from .evaluate import residual_periodogram, residual_series  # noqa: E402

__all__ = ["write_diagnosis", "format_steps"]


def _binned(x: np.ndarray, r: np.ndarray, bins: int = 24) -> tuple[np.ndarray, np.ndarray]:
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    edges = np.unique(edges)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres = np.array([x[idx == k].mean() if (idx == k).any() else np.nan
                        for k in range(len(edges) - 1)])
    means = np.array([r[idx == k].mean() if (idx == k).any() else np.nan
                      for k in range(len(edges) - 1)])
    return centres, means


def _series(run) -> dict[str, list[np.ndarray]]:
    """The residuals ``(T, S, n)`` of every validation segment under the models before and
    after, computed once for all the figures."""
    d = run.diagnosis
    return {label: [residual_series(model, seg, None) for seg in run.validation]
            for label, model in (("before", d.initial), ("after", d.final))}


def _residuals(series: list[np.ndarray], segments):
    rs, qs, qds = [], [], []
    for seg_series, seg in zip(series, segments):
        rs += list(seg_series)
        qs += list(seg.q)
        qds += list(seg.qd)
    return np.concatenate(rs), np.concatenate(qs), np.concatenate(qds)


def _figure_binned(run, series, which: str, path: Path) -> None:
    n = len(run.coordinates)
    fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 3.4), squeeze=False)
    for label, style in (("before", "o-"), ("after", "s-")):
        r, q, qd = _residuals(series[label], run.validation)
        x = qd if which == "velocity" else q
        for i, c in enumerate(run.coordinates):
            cx, m = _binned(x[:, i], r[:, i])
            axes[0, i].plot(cx, m, style, ms=3, label=label)
    for i, c in enumerate(run.coordinates):
        ax = axes[0, i]
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel(f"{c}_dot" if which == "velocity" else c)
        ax.set_ylabel(f"mean residual force on {c}")
        ax.legend(fontsize=8)
    fig.suptitle(f"residual binned by {which} (validation data)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _figure_spectrum(run, series, path: Path) -> None:
    d = run.diagnosis
    n = len(run.coordinates)
    fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 3.4), squeeze=False)
    for label, model in (("before", d.initial), ("after", d.final)):
        for i, c in enumerate(run.coordinates):
            spectrum = residual_periodogram(model, run.validation, i, series[label])
            if spectrum is not None:
                axes[0, i].semilogy(spectrum[0][1:], spectrum[1][1:], label=label, lw=0.9)
    for i, c in enumerate(run.coordinates):
        axes[0, i].set_xlabel("frequency [Hz]")
        axes[0, i].set_ylabel(f"residual power on {c}")
        axes[0, i].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _figure_rollout(run, path: Path) -> None:
    d = run.diagnosis
    before, after = d.initial_eval.rollouts, d.final_eval.rollouts
    if not before:
        return
    n = len(run.coordinates)
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 2.4 * n), squeeze=False, sharex=True)
    t, q, qb = before[0]
    _, _, qa = after[0]
    for i, c in enumerate(run.coordinates):
        ax = axes[i, 0]
        ax.plot(t, q[:, i], "k", lw=1.2, label="data")
        ax.plot(t[: qb.shape[0]], qb[:, i], "--", label="declared model")
        ax.plot(t[: qa.shape[0]], qa[:, i], "-", lw=0.9, label="after diagnosis")
        ax.set_ylabel(c)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("validation rollout")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: Any) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _tracking(oe: dict) -> str:
    """What the refinement's stages say of the final model: over how long windows its
    trajectories follow the training data to within the noise (cost per sample about 1),
    and where they stop following (a longer stage not kept: an effect still missing)."""
    stages = oe.get("stages") or []
    kept = [s for s in stages if s.get("kept")]
    lost = [s for s in stages if not s.get("kept")]
    if not kept:
        return ""
    text = (f" Its trajectories follow the training data over windows of "
            f"{kept[-1]['horizon']:.3g} s (cost per sample {kept[-1]['cost_per_sample']:.3g}; "
            f"about 1 for a model right up to the noise)")
    if lost:
        text += (f", not over {lost[0]['horizon']:.3g} s ({lost[0]['cost_per_sample']:.3g}): "
                 f"the model still misses something")
    return text + "."


def format_steps(payload: dict) -> str:
    """The steps as a Markdown table."""
    rows = ["| step | effect | coordinate | coefficient (± bootstrap std) | in the final model | "
            "held-out gain | "
            "weak-form residual RMS before → after | per-sample residual RMS before → after | "
            "rollout RMSE before → after | band time [s] |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for k, s in enumerate(payload["steps"], 1):
        coef = ", ".join(f"{n} = {v:.4g} ± {s['coefficient_std'].get(n, float('nan')):.2g}"
                         for n, v in s["coefficient"].items())
        final_std = s.get("coefficient_std_final", {})
        final = ", ".join(f"{v:.4g}" + (f" ± {final_std[n]:.2g}" if n in final_std else "")
                          for n, v in s.get("coefficient_final", {}).items())
        rows.append(f"| {k} | {s['effect']} | {s['coordinate']} | {coef} | {final} | "
                    f"{s['held_out_gain']:.3f} | {_fmt(s['weak_residual_rms_before'])} → "
                    f"{_fmt(s['weak_residual_rms_after'])} | {_fmt(s['residual_rms_before'])} → "
                    f"{_fmt(s['residual_rms_after'])} | {_fmt(s['rollout_rmse_before'])} → "
                    f"{_fmt(s['rollout_rmse_after'])} | {s['band_time_before']:.3g} → "
                    f"{s['band_time_after']:.3g} |")
    return "\n".join(rows)


def _admissibility_line(adm: dict | None) -> str:
    """One line on the mass matrix and D over the fitted data (identification/admissibility.py)."""
    if not adm:
        return "- admissibility: not checked (selection.admissible=false)"
    verdict = "admissible" if adm["admissible"] else "**not admissible**"
    line = (f"- {verdict}: least eigenvalue of M(q) = ∂²L/∂q̇² over the data "
            f"{adm['min_mass_eigenvalue']:.4g} (margin {adm['mass_margin']:.3g}); least "
            f"dissipated power q̇ᵀ∂D/∂q̇ {adm['min_power']:.3g}")
    if adm.get("on_bound"):
        line += (". **The mass-matrix constraint is active**: least squares alone would "
                 "take a singular or indefinite mass matrix here, so the data do not hold "
                 "the kinetic energy up by themselves (an undeclared effect pulls towards a "
                 "degenerate L, or the data excite it too little); this model's terms are "
                 "not to be trusted until an effect is added or more anchors are given")
    return line


def _report_md(run, payload: dict, command: str | None) -> str:
    d = payload
    lines = ["# Residual diagnosis", ""]
    if command:
        lines += ["Made by:", "", f"    {command}", ""]
    anchor = run.config.get("anchor")
    masses = (f"; mass anchors (mean ∂²L/∂q̇²): {dict(anchor['mass'])}"
              if isinstance(anchor, dict) and "mass" in anchor else "")
    lines += [f"Data: `{json.dumps(run.source.get('files', run.source.get('simulated', '')))}`; "
              f"coordinates {list(run.coordinates)}; anchor / known terms: {run.known}"
              f"{masses}.", "",
              "## Declared model (fitted)", "",
              f"- L = `{d['initial_lagrangian']}`", f"- D = `{d['initial_dissipation']}`",
              _admissibility_line(d.get("admissibility_initial"))]
    if d["initial_forces"]:
        lines.append(f"- forces: `{d['initial_forces']}`")
    rp = d.get("repair") or {}
    if rp:
        # said first: nothing screened against a degenerate model means anything
        lines.insert(lines.index("## Declared model (fitted)"),
                     f"**The declared model is degenerate:** {rp['problem']}. "
                     + _repair_sentence(rp) + "\n")
    lines += ["", "## Steps", "", format_steps(d) if d["steps"] else "No effect was added.", "",
              f"**Stopped because:** {d['stopped_because']}", "", "## Final model", "",
              f"- L = `{d['final_lagrangian']}`", f"- D = `{d['final_dissipation']}`",
              _admissibility_line(d.get("admissibility_final"))]
    if d["final_forces"]:
        lines.append(f"- forces: `{d['final_forces']}`")
    oe = d.get("output_error") or {}
    if oe:
        verdict = ("kept" if oe.get("kept") else
                   f"not kept: {oe.get('reason', 'not applied')}")
        lines += ["", f"Output-error refinement of the final model (Gauss–Newton std in the "
                  f"steps' final column): {verdict}"
                  + (f"; held-out rollout RMSE {_fmt(dict(zip(run.coordinates, oe['rollout_rmse_before'])))}"
                     f" → {_fmt(dict(zip(run.coordinates, oe['rollout_rmse_after'])))}"
                     if "rollout_rmse_after" in oe else "") + "." + _tracking(oe)]
    lines += ["", f"Weak-form residual RMS per coordinate (validation rows): "
              f"{_fmt(d['weak_residual_rms_initial'])} → {_fmt(d['weak_residual_rms_final'])}; "
              f"per-sample residual RMS: {_fmt(d['residual_rms_initial'])} "
              f"→ {_fmt(d['residual_rms_final'])}; rollout RMSE over {run.config.get('diagnose', {}).get('horizon', 2.0)} s: "
              f"{_fmt(d['rollout_rmse_initial'])} → {_fmt(d['rollout_rmse_final'])}; time in "
              f"band {d['band_time_initial']:.3g} s → {d['band_time_final']:.3g} s.", ""]
    for k, screen in enumerate(d["screens"], 1):
        lines += [f"### Candidates at step {k} (best 10 by held-out gain)", "",
                  "| effect | coordinate | held-out gain | ΔBIC | coefficient (screen; refit) "
                  "| verdict |", "|---|---|---|---|---|---|"]
        for c in screen[:10]:
            dbic = c.get("delta_bic")
            coef = ", ".join(f"{v:.4g}" for v in (c.get("coefficients") or {}).values())
            if "refit" in c:
                coef += "; " + ", ".join(f"{v:.4g}" for v in c["refit"]["coefficients"].values())
            lines.append(f"| {c['label']} | {c['coordinate']} | {c['gain']:.3f} | "
                         f"{'' if dbic is None else f'{dbic:.3g}'} | {coef} | {c['reason']}"
                         f"{'; ' + c['after_refit'] if 'after_refit' in c else ''} |")
        lines.append("")
    lines += ["## Figures", "", "![residual vs velocity](residual_vs_velocity.png)",
              "![residual vs position](residual_vs_position.png)",
              "![residual spectrum](residual_spectrum.png)", "![rollout](rollout.png)", ""]
    return "\n".join(lines)


def write_diagnosis(run, run_dir: str | Path, command: str | None = None) -> dict[str, Path]:
    """Write diagnosis.json, report.md, the figures and the final model.pt into ``run_dir``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    payload = run.diagnosis.to_json()
    payload.update({"coordinates": list(run.coordinates), "known": run.known,
                    "data": run.source, "truth": run.truth, "config": run.config,
                    "provenance": provenance()})
    paths = {"diagnosis": run_dir / "diagnosis.json", "report": run_dir / "report.md",
             "model": run_dir / "model.pt"}
    text = json.dumps(payload, indent=2, default=_default)
    atomic_write_bytes(paths["diagnosis"], lambda fh: fh.write(text.encode()))
    series = _series(run)
    _figure_binned(run, series, "velocity", run_dir / "residual_vs_velocity.png")
    _figure_binned(run, series, "position", run_dir / "residual_vs_position.png")
    _figure_spectrum(run, series, run_dir / "residual_spectrum.png")
    _figure_rollout(run, run_dir / "rollout.png")
    md = _report_md(run, payload, command)
    atomic_write_bytes(paths["report"], lambda fh: fh.write(md.encode()))
    save_checkpoint(paths["model"], run.diagnosis.final, run.angles, run.known, config=run.config,
                    extra={"diagnosis": payload["added_effects"]})
    return paths


def _default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _repair_sentence(rp: dict) -> str:
    """What the loop did about a degenerate declared model, in a few sentences."""
    tried = rp.get("tried") or []
    out = []
    for t in tried:
        if t["lifted"]:
            out.append(f"Repair: {t['what']}: done; the loop screened against the repaired "
                       f"model L = `{t['lagrangian']}`, D = `{t['dissipation']}`.")
        else:
            out.append(f"Repair tried: {t['what']}: it did not lift the degeneracy "
                       f"({t['left']}).")
    if not tried:
        out.append("No widening of the declared dissipation applies to these libraries.")
    by = rp.get("by", "")
    if rp.get("kept"):
        out.append(f"The screen went on with {rp['kept'].split('widened to ')[-1]} among "
                   f"the dissipation candidates.")
    if not any(t["lifted"] for t in tried):
        out.append("The screen then scored each effect on the full refit with it"
                   + (f"; the degeneracy was lifted at {by}." if by else
                      "; no accepted effect lifted the degeneracy."))
    return " ".join(out)
