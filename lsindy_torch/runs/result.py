"""What a run produced (:class:`RunResult`), as text and as the files it writes
(``model.pt``, ``result.json``)."""
from __future__ import annotations

import json
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import sympy as sp
import torch

from ..data.trajectories import Trajectories
from ..dynamics.checkpoint import atomic_write_bytes, save_checkpoint
from ..identification.fit import FitResult
from ..systems import MechanicalSystem
from ..version import __version__
from .metrics import (TruthInLibrary, coefficient_accuracy, coefficient_errors,
                      support_metrics)
from .provenance import provenance

__all__ = ["RunResult", "format_comparison", "write_outputs"]


@dataclass
class RunResult:
    """Everything one run produced; :meth:`to_json` is the ``result.json`` payload."""

    config: dict
    system: MechanicalSystem
    data: Trajectories
    fit: FitResult
    truth: TruthInLibrary | None
    known: dict[str, float]
    timings: dict[str, float] = field(default_factory=dict)
    # the errors-in-variables refit: {draws, sigma_q, sigma_qd, applied, change | reason}
    # ({} when eiv.draws = 0 or the data are exact)
    eiv: dict = field(default_factory=dict)
    # measured data: what was read (lsindy_torch.data.measured.MeasuredData.source); None: simulated
    source: dict | None = None

    @property
    def name(self) -> str:
        """The system's name; "measured" for measured data (the config's ``system`` is then
        only the source of library settings)."""
        return "measured" if self.source is not None else self.config["system"]["name"]

    def metrics(self) -> dict[str, Any]:
        learned = {**self.fit.model.lagrangian_terms(), **self.fit.model.dissipation_terms()}
        if self.truth is None:
            return {}
        truth = {**self.truth.lagrangian, **self.truth.dissipation}
        errs = coefficient_errors(learned, truth)
        return {**support_metrics(learned, truth),
                "max_rel_coef_error": max(errs.values()) if errs else 0.0,
                "median_rel_coef_error": float(np.median(list(errs.values()))) if errs else 0.0,
                "rel_coef_errors": errs,
                "coefficient_accuracy": coefficient_accuracy(learned, truth),
                "exact_support": set(k for k, v in learned.items() if v) == set(truth)}

    def to_json(self) -> dict[str, Any]:
        m = self.fit.model
        out = {
            "system": self.name,
            "mode": self.config.get("mode", "passive"),
            "noise_sigma": float(self.config.get("noise", {}).get("sigma", 0.0)),
            "noise_on": self.config.get("noise", {}).get("on", "q_qd"),
            "seed": int(self.config.get("seed", 0)),
            "lagrangian": m.lagrangian_terms(),
            "dissipation": m.dissipation_terms(),
            "lagrangian_expr": sp.sstr(m.lagrangian_expr(4), full_prec=False),
            "dissipation_expr": sp.sstr(m.dissipation_expr(4), full_prec=False),
            "latex": m.latex(4),
            "known": self.known,
            "eiv": self.eiv,
            "cv_rollout": self.fit.cv_rollout,
            "output_error": self.fit.output_error,
        }
        if self.fit.anchor:
            out["anchor"] = {"mass": {a.coordinate: a.value for a in self.fit.anchor},
                             "pivot": dict(self.fit.anchor_pivot)}
        if self.source is not None:
            out["data"] = self.source
        if self.truth is not None:
            out["true_lagrangian"] = self.truth.lagrangian
            out["true_dissipation"] = self.truth.dissipation
            out["truth_in_library_residual"] = self.truth.relative_residual
        out.update(self.metrics())
        out.update({
            "coefficient_std": self.fit.coefficient_std,
            "inclusion_probability": self.fit.inclusion_probability,
            "ensemble_std": self.fit.ensemble_std,
            "residual_rms": self.fit.residual_rms,
            # M(q) = ∂²L/∂q̇² positive definite (with margin) and D dissipative on the data
            "min_mass_eigenvalue": self.fit.admissibility.get("min_mass_eigenvalue"),
            "admissible": self.fit.admissibility.get("admissible"),
            "admissibility": self.fit.admissibility,
            "condition_number": self.fit.condition,
            "lambda": self.fit.lam,
            "sigma_hat": self.fit.sigma_hat,
            "hygiene": self.fit.hygiene.to_dict() if self.fit.hygiene else None,
            "library_size": {"lagrangian": len(m.lagrangian_library),
                             "rayleigh": len(m.rayleigh_library) if m.rayleigh_library else 0},
            "candidates": [{k: v for k, v in c.items() if k != "info"}
                           for c in self.fit.candidates],
            "solver": {"name": self.config.get("optimizer", {}).get("name", "apgd"),
                       "iterations": sum(h["iterations"] for h in self.fit.history),
                       "path": self.fit.history},
            "timings": self.timings,
            "versions": {"lsindy_torch": __version__, "torch": torch.__version__,
                         "numpy": np.__version__, "sympy": sp.__version__,
                         "python": platform.python_version()},
            "provenance": provenance(),
            "config": self.config,
        })
        return out


def _fmt(terms: Mapping[str, float], std: Mapping[str, float] | None = None,
         prob: Mapping[str, float] | None = None) -> str:
    """``c*term + ...``; with ``std``, each learned coefficient as ``(c ± s)``; with
    ``prob`` (inclusion probabilities of an ensemble), as ``(c ± s, p=π)``."""
    if not terms:
        return "0"
    std, prob = std or {}, prob or {}

    def one(k, v):
        c = f"{v:.4g}" + (f" ± {std[k]:.2g}" if k in std and np.isfinite(std[k]) else "")
        c += f", p={prob[k]:.2f}" if k in prob else ""
        return f"({c})*{k}" if c != f"{v:.4g}" else f"{v:.4g}*{k}"
    return " + ".join(one(k, v) for k, v in terms.items()).replace("+ -", "- ")


def format_comparison(run: RunResult) -> str:
    """A plain-text report: learned L and D next to the truth, support and errors."""
    m = run.fit.model
    lines = [f"system: {run.name}   mode: {run.config.get('mode', 'passive')}"
             f"   noise sigma: {run.config.get('noise', {}).get('sigma', 0.0)}"
             f"   seed: {run.config.get('seed', 0)}"]
    for a in run.fit.anchor:
        lines.append(f"anchor: {a.describe()} (mass anchor, solved for "
                     f"{run.fit.anchor_pivot.get(a.coordinate)})")
    if run.known:
        lines.append(f"anchor / known terms: {_fmt(run.known)}")
    if run.fit.hygiene is not None:
        h = run.fit.hygiene
        lines.append(f"library: {h.size_before['lagrangian']} + {h.size_before['rayleigh']} "
                     f"candidates, {h.size_after['lagrangian']} + {h.size_after['rayleigh']} "
                     f"after hygiene ({len(h.removed)} removed)")
    std, prob = run.fit.coefficient_std, run.fit.inclusion_probability
    lines.append(f"learned L = {_fmt(m.lagrangian_terms(), std, prob)}")
    if run.truth is not None:
        lines.append(f"true    L = {_fmt(run.truth.lagrangian)}")
    lines.append(f"learned D = {_fmt(m.dissipation_terms(), std, prob)}")
    if run.truth is not None:
        lines.append(f"true    D = {_fmt(run.truth.dissipation)}")
        met = run.metrics()
        lines.append(f"support: {met['true_positives']} true positives, "
                     f"{met['false_positives']} false positives, {met['false_negatives']} false "
                     f"negatives; max relative coefficient error {met['max_rel_coef_error']:.3g}")
    lines.append("timings [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in run.timings.items()))
    return "\n".join(lines)


def write_outputs(run: RunResult, run_dir: str | Path) -> dict[str, Path]:
    """Write ``model.pt`` and ``result.json`` into ``run_dir`` (atomically)."""
    run_dir = Path(run_dir)
    paths = {"model": run_dir / "model.pt", "result": run_dir / "result.json"}
    truth = None
    if run.truth is not None:
        truth = {"lagrangian": run.truth.lagrangian, "dissipation": run.truth.dissipation}
    save_checkpoint(paths["model"], run.fit.model, run.system.angles, run.known,
                    config=run.config, extra={"system": run.name,
                                              "truth": truth})
    payload = json.dumps(run.to_json(), indent=2, sort_keys=False, default=_json_default)
    atomic_write_bytes(paths["result"], lambda fh: fh.write(payload.encode()))
    return paths


def _json_default(obj):
    """What json cannot write itself: NumPy scalars as numbers, sets as lists, else str."""
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, set):
        return sorted(obj)
    return str(obj)
