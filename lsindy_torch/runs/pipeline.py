"""One identification run from a plain config mapping: simulate (or load) → noise →
derivatives → libraries → fit → compare with the truth → outputs.

The config is a nested mapping (what Hydra composes from ``conf/``, turned into plain
containers by the entry point; this module never imports Hydra)::

    system:     {name, params, initial_conditions, library: {poly_order, trig_order}}
    data:       {n_trajectories, duration, rate, forcing}, or measured data ({kind:
                measured, path, ...}, conf/data/measured.yaml: identified by
                lsindy_torch.runs.measured_fit, without truth)
    mode:       passive | active
    anchor:     auto | mass | masses | {term: coefficient}
                | {mass: {coordinate: value, ...}, pivot: term or {coordinate: term}} | null
                (auto: the first true kinetic term fixed at its value; mass: the true mean
                ∂²L/∂q̇_i² over the data for that term's coordinate; masses: for every
                coordinate; see anchor.py)
    known:      {term: coefficient}          (partial prior knowledge, Eq. 15)
    library:    {poly_order, trig_order, total_order, include_positions, include_constant,
                 rayleigh: {powers, rates}}
    noise:      {sigma, on}
    derivative: {name, window, order, smooth}   (smooth false: measured q, q̇ kept raw)
    eiv:        {draws, sigma_q, sigma_qd, signals}   (errors-in-variables refit, eiv.py)
    optimizer:  {name, ...FitConfig fields}
    seed, device, dtype
"""
from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import sympy as sp
import torch

from ..version import __version__
from ..regression.anchor import MassAnchor, mass_anchors_from, mass_row
from ..dynamics.checkpoint import atomic_write_bytes, save_checkpoint
from .config_checks import check_config
from ..data.trajectories import Trajectories
from ..differentiation import estimate_derivatives
from ..differentiation import from_config as derivative_from_config
from ..identification.eiv import EIVConfig, simex_normal_equations
from ..errors import UserError
from ..identification.fit import FitConfig, FitResult, fit, normal_equations
from ..data.forcing import Multisine
from ..library import PolynomialTrigLibrary, RayleighLibrary
from ..regression.hygiene import clean_library
from .metrics import (TruthInLibrary, coefficient_accuracy, coefficient_errors,
                      express_in_library, support_metrics)
from ..data.noise import add_noise
from .provenance import provenance
from ..data.simulate import simulate
from ..systems import MechanicalSystem, make_system

__all__ = ["identify", "RunResult", "build_system", "build_libraries", "write_outputs",
           "format_comparison", "fit_config_from"]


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


def build_system(cfg: Mapping) -> MechanicalSystem:
    s = cfg["system"]
    params = dict(s.get("params") or {})
    if s.get("initial_conditions"):
        params["initial_conditions"] = s["initial_conditions"]
    return make_system(s["name"], **params)


def _library_setting(cfg: Mapping, key: str, default):
    """``library.<key>`` when set, else the system's suggestion, else ``default``."""
    value = (cfg.get("library") or {}).get(key)
    if value is None:
        value = ((cfg["system"].get("library") or {}).get(key))
    return default if value is None else value


def build_libraries(cfg: Mapping, system: MechanicalSystem):
    lib_cfg = cfg.get("library") or {}
    lagrangian = PolynomialTrigLibrary(
        system.coordinates, system.angles,
        poly_order=int(_library_setting(cfg, "poly_order", 2)),
        trig_order=int(_library_setting(cfg, "trig_order", 2)),
        total_order=_library_setting(cfg, "total_order", None),
        include_positions=bool(_library_setting(cfg, "include_positions", True)),
        include_constant=bool(_library_setting(cfg, "include_constant", False)))
    ray_cfg = lib_cfg.get("rayleigh") or {}
    rayleigh = RayleighLibrary(system.coordinates, powers=tuple(ray_cfg.get("powers", (0, 1, 2, 3))),
                               rates=ray_cfg.get("rates", "absolute"))
    return lagrangian, rayleigh


def add_fit_timings(timings: dict, result: FitResult, t_all: float) -> None:
    """The fit's stage timings (Θ, solve, refits, refinements) into a run's ``timings``,
    and the run's total since ``t_all`` (a perf_counter reading)."""
    for key in ("theta", "solve", "refit", "cv_rollout", "output_error"):
        if key in result.timings:
            timings[key] = result.timings[key]
    timings["total"] = time.perf_counter() - t_all


def cleaned_libraries(cfg: Mapping, system, config: FitConfig):
    """``(lagrangian, rayleigh, hygiene report or None)``: the configured libraries of
    ``system``, cleaned when ``config.hygiene``."""
    lagrangian, rayleigh = build_libraries(cfg, system)
    if not config.hygiene:
        return lagrangian, rayleigh, None
    return clean_library(lagrangian, rayleigh, n_states=config.hygiene_states,
                         seed=config.seed)


def fit_config_from(cfg: Mapping) -> FitConfig:
    opt = dict(cfg.get("optimizer") or {})
    name = opt.pop("name", "apgd")
    fields = FitConfig.__dataclass_fields__
    unknown = sorted(set(opt) - set(fields))
    if unknown:
        raise UserError(f"unknown optimizer option(s) {unknown}; known: {sorted(fields)}")
    return FitConfig(optimizer=name, seed=int(cfg.get("seed", 0)),
                     device=cfg.get("device", "cpu"), dtype=cfg.get("dtype", "float64"), **opt)


def _kinetic_anchor(truth: TruthInLibrary, lagrangian: PolynomialTrigLibrary) -> dict[str, float]:
    """The first library term that is quadratic in velocities and in the true L."""
    for name, degree in zip(lagrangian.names, lagrangian.velocity_degree()):
        if name in truth.lagrangian and degree == 2:
            return {name: truth.lagrangian[name]}
    raise UserError("anchor=auto found no kinetic term of the true Lagrangian in the library; "
                    "give anchor={term: value}")


def _true_mass_anchors(truth: TruthInLibrary, lagrangian, data, config: FitConfig,
                       every: bool = False) -> list[MassAnchor]:
    """``anchor=mass``: the mean over the data of ∂²L/∂q̇_i² of the true L for the
    coordinate of the kinetic term ``anchor=auto`` would fix, with that term as pivot;
    ``anchor=masses`` (``every``): the same for every coordinate, each pivoting on a true
    velocity-quadratic term of its own."""
    dtype = getattr(torch, config.dtype)
    c = torch.tensor([truth.lagrangian.get(n, 0.0) for n in lagrangian.names], dtype=dtype)
    rows = [mass_row(lagrangian, [data], i, config.chunk_size, dtype)
            for i in range(len(data.coordinates))]
    kinetic = [k for k, (n, deg) in enumerate(zip(lagrangian.names,
                                                   lagrangian.velocity_degree()))
               if n in truth.lagrangian and deg == 2]
    if not every:
        (term, _), = _kinetic_anchor(truth, lagrangian).items()
        k = lagrangian.names.index(term)
        i = next((i for i, row in enumerate(rows) if abs(float(row[k])) > 0), None)
        if i is None:
            raise ValueError(f"anchor=mass: the kinetic term {term!r} has no second velocity "
                             f"derivative on the data")
        return [MassAnchor(data.coordinates[i], float(rows[i] @ c), term)]
    anchors, used = [], set()
    for i, coord in enumerate(data.coordinates):
        k = next((k for k in kinetic if k not in used and abs(float(rows[i][k])) > 0), None)
        if k is None:
            raise ValueError(f"anchor=masses: no true kinetic term of the library carries the "
                             f"mass of {coord!r}")
        used.add(k)
        anchors.append(MassAnchor(coord, float(rows[i] @ c), lagrangian.names[k]))
    return anchors


def _seeds(seed: int) -> dict[str, int]:
    """Independent child seeds per random stage, all derived from the run's ``seed``."""
    # spawn(n)'s i-th child does not depend on n: a new stage appended keeps the old seeds
    children = np.random.SeedSequence(int(seed)).spawn(4)
    return {k: int(c.generate_state(1)[0])
            for k, c in zip(("simulate", "noise", "validate", "eiv"), children)}


def identify(cfg: Mapping, callback=None) -> RunResult:
    """Run one identification as configured (see the module docstring).

    ``callback(phase, info)`` is passed to :func:`~lsindy_torch.identification.fit.fit` for monitoring
    (a :class:`~lsindy_torch.runs.tensorboard_logger.TensorBoardLogger`, say).
    """
    check_config(cfg)
    if (cfg.get("data") or {}).get("kind") == "measured":
        from .measured_fit import identify_measured  # it builds on this module
        return identify_measured(cfg, callback=callback)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    seeds = _seeds(int(cfg.get("seed", 0)))
    mode = cfg.get("mode", "passive")
    if mode not in ("passive", "active"):
        raise UserError(f"mode must be 'passive' or 'active', got {mode!r}")

    t0 = time.perf_counter()
    system = build_system(cfg)
    d = cfg.get("data") or {}
    forcing = None
    if mode == "active":
        f = dict(d.get("forcing") or {"kind": "multisine"})
        kind = f.pop("kind", "multisine")
        if kind != "multisine":
            raise UserError(f"data.forcing.kind must be 'multisine', got {kind!r}")
        forcing = Multisine(**f)
    data = simulate(system, n_trajectories=int(d.get("n_trajectories", 20)),
                    duration=float(d.get("duration", 5.0)), rate=float(d.get("rate", 50.0)),
                    seed=seeds["simulate"], forcing=forcing)
    noise = cfg.get("noise") or {}
    data = add_noise(data, float(noise.get("sigma", 0.0)), noise.get("on", "q_qd"),
                     seed=seeds["noise"])
    timings["data"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    raw, differentiator = data, None
    if data.qdd is None:
        differentiator, smooth = derivative_from_config(cfg.get("derivative"))
        data = estimate_derivatives(data, differentiator, smooth_positions=smooth,
                                    smooth_velocities=smooth)
    timings["derivatives"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    config = fit_config_from(cfg)
    # Hygiene runs here (not inside fit) so the truth and the anchor refer to the same terms.
    lagrangian, rayleigh, report = cleaned_libraries(cfg, system, config)
    truth = express_in_library(system.lagrangian, system.dissipation, lagrangian, rayleigh,
                               system.angles)
    known = dict(cfg.get("known") or {})
    anchor_cfg = cfg.get("anchor", "auto")
    mass_anchor = None
    if mode == "passive" and anchor_cfg == "auto":
        known.update(_kinetic_anchor(truth, lagrangian))
    elif mode == "passive" and anchor_cfg in ("mass", "masses"):
        mass_anchor = _true_mass_anchors(truth, lagrangian, data, config,
                                         every=anchor_cfg == "masses")
    elif isinstance(anchor_cfg, Mapping) and "mass" in anchor_cfg:
        mass_anchor = mass_anchors_from(anchor_cfg)
    elif isinstance(anchor_cfg, Mapping):
        known.update({str(k): float(v) for k, v in anchor_cfg.items()})
    timings["library"] = time.perf_counter() - t0

    eiv_cfg = EIVConfig(**(cfg.get("eiv") or {}))
    corrected, eiv = None, {}
    if eiv_cfg.draws and differentiator is not None:
        t0 = time.perf_counter()
        corrected, eiv = simex_normal_equations(
            raw, differentiator,
            lambda d: normal_equations([d], lagrangian, rayleigh, None, config), eiv_cfg,
            seeds["eiv"])
        timings["eiv"] = time.perf_counter() - t0
    config.hygiene = False
    result = fit(data, lagrangian, rayleigh, known=known, config=config, callback=callback,
                 anchor=mass_anchor, corrected=corrected,
                 measured=raw if raw is not data else None)
    eiv.update(result.eiv)
    result.hygiene = report
    add_fit_timings(timings, result, t_all)
    return RunResult(config=dict(cfg), system=system, data=data, fit=result, truth=truth,
                     known=known, timings=timings, eiv=eiv)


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
