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
                coordinate; see regression/anchor.py)
    known:      {term: coefficient}          (partial prior knowledge, Eq. 15)
    library:    {poly_order, trig_order, total_order, include_positions, include_constant,
                 rayleigh: {powers, rates}}
    noise:      {sigma, on}
    derivative: {name, window, order, smooth}   (smooth false: measured q, q̇ kept raw)
    eiv:        {draws, sigma_q, sigma_qd, signals}   (errors-in-variables refit,
                identification/eiv.py)
    optimizer, regression, selection, cv_rollout, output_error, ensemble, uncertainty:
                the fit's parts, {key: value} each (FitConfig.from_mapping)
    seed, device, dtype
"""
from __future__ import annotations

import time
from typing import Mapping

import torch

from ..data.forcing import Multisine
from ..data.noise import add_noise
from ..data.simulate import simulate
from ..differentiation import estimate_derivatives
from ..differentiation import from_config as derivative_from_config
from ..errors import UserError
from ..identification.config import FitConfig
from ..identification.eiv import EIVConfig, simex_normal_equations
from ..identification.fit import fit
from ..regression.anchor import MassAnchor, mass_anchors_from, mass_row
from ..regression.normal_equations import normal_equations
from .config_checks import check_config
from .measured_fit import identify_measured
from .metrics import TruthInLibrary, express_in_library
from .result import RunResult
from .setup import (add_fit_timings, build_system, cleaned_libraries,
                    kinetic_anchor, run_seeds)

__all__ = ["identify"]


def _true_mass_anchors(truth: TruthInLibrary, lagrangian, data, config: FitConfig,
                       every: bool = False) -> list[MassAnchor]:
    """``anchor=mass``: the mean over the data of ∂²L/∂q̇_i² of the true L for the
    coordinate of the kinetic term ``anchor=auto`` would fix, with that term as pivot;
    ``anchor=masses`` (``every``): the same for every coordinate, each pivoting on a true
    velocity-quadratic term of its own."""
    dtype = getattr(torch, config.dtype)
    c = torch.tensor([truth.lagrangian.get(n, 0.0) for n in lagrangian.names], dtype=dtype)
    rows = [mass_row(lagrangian, [data], i, config.regression.chunk_size, dtype)
            for i in range(len(data.coordinates))]
    kinetic = [k for k, (n, deg) in enumerate(zip(lagrangian.names,
                                                   lagrangian.velocity_degree()))
               if n in truth.lagrangian and deg == 2]
    if not every:
        (term, _), = kinetic_anchor(truth, lagrangian).items()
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


def identify(cfg: Mapping, callback=None, progress=None) -> RunResult:
    """Run one identification as configured (see the module docstring).

    ``callback(phase, info)`` is passed to :func:`~lsindy_torch.identification.fit.fit` for
    monitoring (a :class:`~.tensorboard_logger.TensorBoardLogger`, say); ``progress``, a
    ``line ↦ None``, is told where a long run is: the errors-in-variables draws, then the
    fit's slow stages and tests (:func:`~lsindy_torch.identification.fit.fit`).
    """
    config = check_config(cfg)
    if (cfg.get("data") or {}).get("kind") == "measured":
        return identify_measured(cfg, config, callback=callback, progress=progress)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    seeds = run_seeds(int(cfg.get("seed", 0)))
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
    # Hygiene runs here (not inside fit) so the truth and the anchor refer to the same terms.
    lagrangian, rayleigh, report = cleaned_libraries(cfg, system, config)
    truth = express_in_library(system.lagrangian, system.dissipation, lagrangian, rayleigh,
                               system.angles)
    known = dict(cfg.get("known") or {})
    anchor_cfg = cfg.get("anchor", "auto")
    mass_anchor = None
    if mode == "passive" and anchor_cfg == "auto":
        known.update(kinetic_anchor(truth, lagrangian))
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
            seeds["eiv"], progress)
        timings["eiv"] = time.perf_counter() - t0
    # the libraries are cleaned already: fit records the report and does not clean again
    result = fit(data, lagrangian, rayleigh, known=known, config=config, callback=callback,
                 anchor=mass_anchor, corrected=corrected,
                 measured=raw if raw is not data else None, cleaned=report, progress=progress)
    eiv.update(result.eiv)
    add_fit_timings(timings, result, t_all)
    return RunResult(config=dict(cfg), system=system, data=data, fit=result, truth=truth,
                     known=known, timings=timings, eiv=eiv)
