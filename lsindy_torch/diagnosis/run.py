"""One diagnosis run from a plain config mapping (what ``lsindy-diagnose`` composes).

    data:      measured (``kind: measured``, see :mod:`lsindy_torch.data.measured`) or the
               simulated protocol of ``lsindy-train`` (system, data, noise), plus
               ``data.n_validation`` extra simulated trajectories held out
    library:   the *declared* model's library (Lagrangian orders, Rayleigh powers)
    inputs:    {input column: {coordinate: <name>, gain: learn | <value>}}: a measured
               command acting on a coordinate through a gain (learned, or known)
    anchor, known, derivative, optimizer, eiv, seed, dtype: as for ``lsindy-train``
    diagnose:  :class:`~lsindy_torch.diagnosis.loop.DiagnoseConfig` fields
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import Any, Callable, Mapping

import numpy as np

from ..runs.config_checks import check_config
from ..data.trajectories import Trajectories
from ..differentiation import from_config as derivative_from_config
from ..identification.eiv import EIVConfig, simex_copies
from ..errors import DataError, UserError
from ..regression.hygiene import clean_library
from ..runs.measured_fit import (check_long_enough, differentiate, input_forces,
                            measured_segments, missing_anchor_error)
from ..runs.metrics import express_in_library
from ..data.noise import add_noise
from ..regression.anchor import mass_anchors_from
from ..runs.setup import kinetic_anchor, run_seeds, build_libraries, build_system
from ..data.simulate import simulate
from .rest import split_at_rest
from .loop import DiagnoseConfig, Diagnosis, Libraries, add_input_delays, diagnose

__all__ = ["run_diagnosis", "DiagnosisRun", "diagnose_config_from"]


@dataclass
class DiagnosisRun:
    """A finished run: the diagnosis, its config, data description and (simulated) truth."""

    diagnosis: Diagnosis
    config: dict
    coordinates: tuple[str, ...]
    angles: tuple[bool, ...]
    known: dict[str, float]
    source: dict
    truth: dict | None
    train: list[Trajectories]
    validation: list[Trajectories]


def diagnose_config_from(cfg: Mapping) -> DiagnoseConfig:
    d = dict(cfg.get("diagnose") or {})
    fields = DiagnoseConfig.__dataclass_fields__
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise UserError(f"unknown diagnose option(s) {unknown}; known: {sorted(fields)}")
    if "delays" in d:
        d["delays"] = tuple(int(x) for x in d["delays"] or ())
    if "saturation_levels" in d:
        d["saturation_levels"] = tuple(float(x) for x in d["saturation_levels"] or ())
    return DiagnoseConfig(**d)


def _simulated(cfg: Mapping):
    system = build_system(cfg)
    d = cfg.get("data") or {}
    seeds = run_seeds(int(cfg.get("seed", 0)))
    n_val = int(d.get("n_validation", 4))
    n_train = int(d.get("n_trajectories", 20))
    data = simulate(system, n_trajectories=n_train + n_val, duration=float(d.get("duration", 5.0)),
                    rate=float(d.get("rate", 50.0)), seed=seeds["simulate"])
    noise = cfg.get("noise") or {}
    data = add_noise(data, float(noise.get("sigma", 0.0)), noise.get("on", "q_qd"),
                     seed=seeds["noise"])
    train, val = data.select(slice(0, n_train)), data.select(slice(n_train, n_train + n_val))
    source = {"simulated": system.name, "n_train": n_train, "n_validation": n_val}
    return system, [train], [val], system.coordinates, tuple(system.angles), (), source


def _check_pieces(train: list[Trajectories], val: list[Trajectories], need: float) -> None:
    """Name the two causes that would otherwise surface as "nothing moving is left after
    cutting out the rest": no validation data at all, and segments all shorter than the
    weak form's window (``need`` s: the rest detector keeps pieces of two windows)."""
    if not val:
        raise DataError("no validation data: the diagnosis screens each effect against "
                        "held-out data; set data.split (e.g. data.split.by=time "
                        "data.split.validation='{fraction: 0.25}'), or give several "
                        "trajectories (the last ones are held out)")
    for part, group in (("training", train), ("validation", val)):
        check_long_enough(group, need, part, "twice regression.weak_window")


def run_diagnosis(cfg: Mapping, progress: Callable[[str], None] | None = None
                  ) -> DiagnosisRun:
    """Load or simulate the data, fit the declared model and run the diagnosis loop
    (``progress``: see :func:`~lsindy_torch.diagnosis.loop.diagnose`)."""
    cfg = copy.deepcopy(dict(cfg))
    # as lsindy-train does: a bad value fails in milliseconds, named
    fit_config = check_config(cfg)
    data_cfg = dict(cfg.get("data") or {})
    system = None
    if data_cfg.get("kind") == "measured":
        md = measured_segments(cfg)
        train, val = md.train, md.validation
        coordinates, angles, inputs, source = md.coordinates, md.angles, md.inputs, md.source
    else:
        system, train, val, coordinates, angles, inputs, source = _simulated(cfg)
    if not any("t_test" in (cfg.get(group) or {}) for group in ("selection", "optimizer")):
        # The screen and its held-out rules were built on fits with iid t-statistics; with
        # the cluster-robust ones the declared fit of a pendulum with cubic stiffness keeps
        # library terms that stand in for it, and nothing is found (tests/test_diagnose.py).
        fit_config = replace(fit_config, selection=replace(fit_config.selection, t_test="iid"))
    dcfg = diagnose_config_from(cfg)
    _check_pieces(train, val, 2 * fit_config.regression.weak_window)
    if dcfg.drop_rest:
        window = fit_config.regression.weak_window
        train, rest_train = split_at_rest(train, window, 2 * window, dcfg.rest_k, angles)
        val, rest_val = split_at_rest(val, window, 2 * window, dcfg.rest_k, angles)
        source = {**source, "rest": {"train": rest_train, "validation": rest_val}}
        if not train or not val:
            raise DataError("after cutting out the intervals at rest no moving piece of "
                             f"{2 * window:g} s is left in the training or validation data; "
                             "set diagnose.drop_rest=false")
    diff, smooth = derivative_from_config(cfg.get("derivative"))
    eiv_cfg = EIVConfig(**(cfg.get("eiv") or {}))
    copies = None
    if eiv_cfg.draws and all(s.qdd is None for s in train):
        # The re-noised copies come from the training signals as measured, before the
        # derivatives are estimated (see lsindy_torch/identification/eiv.py).
        copies = simex_copies(train, diff, eiv_cfg, run_seeds(int(cfg.get("seed", 0)))["eiv"])
    measured = train if all(s.qdd is None for s in train) else None
    train, val = differentiate(train, diff, smooth), differentiate(val, diff, smooth)

    shim = SimpleNamespace(coordinates=tuple(coordinates), angles=tuple(angles))
    if system is None:
        cfg.setdefault("system", {})
        cfg["system"] = dict(cfg["system"] or {})
    lagrangian, rayleigh = build_libraries(cfg, shim)
    lagrangian, rayleigh, _ = clean_library(lagrangian, rayleigh, n_states=fit_config.regression.hygiene_states,
                                            seed=fit_config.seed)
    forces, known, drives = input_forces(cfg, coordinates, inputs)
    known.update({str(k): float(v) for k, v in (cfg.get("known") or {}).items()})
    anchor = cfg.get("anchor", "auto")
    truth = None
    if system is not None:
        t = express_in_library(system.lagrangian, system.dissipation, lagrangian, rayleigh,
                               system.angles)
        truth = {"lagrangian": t.lagrangian, "dissipation": t.dissipation,
                 "dissipation_expr": str(system.dissipation)}
    masses = []
    if isinstance(anchor, Mapping) and "mass" in anchor:
        masses = mass_anchors_from(anchor)
    elif isinstance(anchor, Mapping):
        known.update({str(k): float(v) for k, v in anchor.items()})
    elif anchor == "auto" and not known and all(s.tau is None for s in train):
        if system is None:
            if forces is not None:
                # A learned gain and an unknown L only fix each other up to a scale: set
                # the first gain to 1, i.e. express L in units of that input.
                first = forces.names[0]
                known[first] = 1.0
            else:
                raise missing_anchor_error(lagrangian, coordinates, inputs)
        else:
            known.update(kinetic_anchor(t, lagrangian))
    libs = Libraries(lagrangian, rayleigh, forces, tuple(coordinates), tuple(inputs))
    unpenalized = tuple(n for n in (forces.names if forces is not None else []) if n not in known)
    if drives:  # the delayed inputs, here too, so the report's residuals can be evaluated
        train, val = add_input_delays(train, dcfg.delays), add_input_delays(val, dcfg.delays)
    diagnosis = diagnose(train, val, libs, known, fit_config, dcfg, angles, drives,
                         unpenalized=unpenalized, eiv=copies,
                         measured=measured if fit_config.output_error.enabled else None,
                         anchor=masses, progress=progress)
    if system is not None:
        m = diagnosis.final
        t = express_in_library(system.lagrangian, system.dissipation, m.lagrangian_library,
                               m.rayleigh_library, system.angles)
        truth["final_library"] = {"lagrangian": t.lagrangian, "dissipation": t.dissipation,
                                  "relative_residual": t.relative_residual}
    return DiagnosisRun(diagnosis, cfg, tuple(coordinates), tuple(angles), known, source,
                        truth, train, val)


def _json_ready(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_ready(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x
