"""Identification from measured data: what ``lsindy-train data.path=rig.csv ...`` runs.

The steps are those ``lsindy-diagnose`` takes before its loop, shared from here: load the
segments (:func:`~lsindy_torch.data.measured.load_measured`), estimate the derivatives per
segment, build and clean the libraries on the data's coordinates, declare the measured
inputs (:func:`input_forces`) and fix the scale of L (:func:`measured_anchor`). There is no
truth, so the result carries no truth fields.
"""
from __future__ import annotations

import time
from dataclasses import replace
from types import SimpleNamespace
from typing import Mapping, Sequence

from ..data.measured import MeasuredData, load_measured
from ..data.trajectories import Trajectories
from ..differentiation import estimate_derivatives
from ..differentiation import from_config as derivative_from_config
from ..errors import DataError, UserError
from ..identification.eiv import EIVConfig, simex_normal_equations
from ..identification.fit import fit
from ..regression.normal_equations import normal_equations
from ..library.forces import ForceLibrary
from ..regression.anchor import MassAnchor, mass_anchors_from
from .result import RunResult
from ..identification.config import FitConfig
from .setup import add_fit_timings, cleaned_libraries, run_seeds

__all__ = ["measured_segments", "differentiate", "input_forces", "measured_anchor",
           "missing_anchor_error", "identify_measured", "measured_system"]


def measured_segments(cfg: Mapping) -> MeasuredData:
    """The ``data`` config's segments. Keys of the simulated protocol that an entry point's
    config adds on top (``n_validation`` in diagnose.yaml) are not the loader's business."""
    data_cfg = {k: v for k, v in dict(cfg.get("data") or {}).items() if k != "n_validation"}
    return load_measured(data_cfg)


def differentiate(segments: Sequence[Trajectories], diff, smooth: bool) -> list[Trajectories]:
    """q̈ (and q̇ where it was not measured) estimated per segment; measured q̇ is kept."""
    return [estimate_derivatives(replace(s, qdd=None), diff, smooth_positions=smooth,
                                 smooth_velocities=smooth) if s.qdd is None or s.qd is None
            else s for s in segments]


def _duration(seg: Trajectories) -> float:
    return float((seg.t[:, -1] - seg.t[:, 0]).max()) if seg.t.shape[1] > 1 else 0.0


def check_long_enough(segments: Sequence[Trajectories], need: float, part: str,
                      what: str = "regression.weak_window") -> None:
    """Name segments all too short for the weak form's window (``need`` s) instead of
    letting the fit fail on too few rows, or the rest detector call them "at rest"."""
    longest = max((_duration(s) for s in segments), default=0.0)
    if longest < need:
        raise DataError(f"every {part} segment is too short for the window: the longest lasts "
                        f"{longest:.4g} s, the fit needs {need:.4g} s ({what}); record longer "
                        f"trajectories, shorten regression.weak_window, or change data.split")


def measured_system(md: MeasuredData) -> SimpleNamespace:
    """What the library builders and the checkpoint need of a "system": coordinates,
    angle flags and a name."""
    return SimpleNamespace(name="measured", coordinates=tuple(md.coordinates),
                           angles=tuple(md.angles))


def input_forces(cfg: Mapping, coordinates, inputs) -> tuple[ForceLibrary | None, dict, dict]:
    """The declared input terms of ``cfg["inputs"]`` (``{column: {coordinate: <name>, gain:
    learn | <value>}}``): the ForceLibrary, the known gains, and ``{input: coordinate}``."""
    spec = dict(cfg.get("inputs") or {})
    if not spec:
        return None, {}, {}
    terms, known, drives = [], {}, {}
    for name, s in spec.items():
        if name not in inputs:
            raise UserError(f"inputs.{name}: the data have no input {name!r}; inputs: "
                            f"{list(inputs)} (list the column in data.inputs)")
        s = dict(s or {})
        coordinate = s.get("coordinate")
        if coordinate not in coordinates:
            raise UserError(f"inputs.{name}.coordinate must be one of {list(coordinates)}, "
                            f"got {coordinate!r}")
        terms.append((coordinate, name))
        gain = s.get("gain", "learn")
        if gain != "learn":
            known[f"{name} @ {coordinate}"] = float(gain)
        drives[name] = coordinate
    return ForceLibrary(coordinates, terms, inputs), known, drives


def missing_anchor_error(lagrangian, coordinates: Sequence[str],
                         inputs: Sequence[str] = ()) -> UserError:
    """The error for passive measured data without a scale, listing every way to give one
    with an example built from this library and these coordinates."""
    kinetic = next((n for n, d in zip(lagrangian.names, lagrangian.velocity_degree())
                    if d == 2), f"{coordinates[0]}_dot**2")
    u = inputs[0] if inputs else "u"
    return UserError(
        "measured passive data fix L only up to a scale; give one of: a kinetic term's "
        f"coefficient, e.g. anchor='{{{kinetic}: 0.5}}'; a mean generalised mass, e.g. "
        f"anchor='{{mass: {{{coordinates[0]}: 1.5}}}}'; or an input with a known gain, e.g. "
        f"data.inputs=[{u}] '+inputs.{u}={{coordinate: {coordinates[0]}, gain: 1.0}}'")


def measured_anchor(anchor, known: dict, lagrangian, coordinates, forces, inputs,
                    passive: bool) -> list[MassAnchor] | None:
    """Fix the scale of L on measured data (updates ``known``; returns mass anchors).

    ``{term: value}`` and ``{mass: {coordinate: value}}`` are used as given. ``auto``,
    ``mass`` and ``masses`` name the *true* L, which measured data lack: with a learned
    input gain the first gain is set to 1 (L in units of that input); with a known gain or
    known terms nothing more is needed; otherwise :func:`missing_anchor_error`."""
    if isinstance(anchor, Mapping) and "mass" in anchor:
        return mass_anchors_from(anchor)
    if isinstance(anchor, Mapping):
        known.update({str(k): float(v) for k, v in anchor.items()})
        return None
    if known or not passive:
        return None
    if forces is not None:
        # A learned gain and an unknown L only fix each other up to a scale.
        known[forces.names[0]] = 1.0
        return None
    raise missing_anchor_error(lagrangian, coordinates, inputs)


def identify_measured(cfg: Mapping, config: FitConfig, callback=None, progress=None):
    """:func:`lsindy_torch.runs.pipeline.identify` for ``data.kind: measured``: a
    :class:`~lsindy_torch.runs.result.RunResult` without truth, ``source`` describing the
    data; ``config``: the run's fit settings (from :func:`~.config_checks.check_config`);
    ``callback``, ``progress``: as ``identify`` takes them."""
    timings: dict[str, float] = {}
    t_all = t0 = time.perf_counter()
    md = measured_segments(cfg)
    timings["data"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    diff, smooth = derivative_from_config(cfg.get("derivative"))
    raw = list(md.train)
    train = differentiate(raw, diff, smooth)
    timings["derivatives"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if config.regression.formulation == "weak":
        check_long_enough(train, config.regression.weak_window, "training")
    system = measured_system(md)
    with_system = {**dict(cfg), "system": dict(cfg.get("system") or {})}
    lagrangian, rayleigh, report = cleaned_libraries(with_system, system, config)
    forces, known, _ = input_forces(cfg, md.coordinates, md.inputs)
    known.update({str(k): float(v) for k, v in (cfg.get("known") or {}).items()})
    passive = all(s.tau is None for s in train)
    mass_anchor = measured_anchor(cfg.get("anchor", "auto"), known, lagrangian,
                                  md.coordinates, forces, md.inputs, passive)
    unpenalized = tuple(n for n in (forces.names if forces is not None else [])
                        if n not in known)
    timings["library"] = time.perf_counter() - t0
    eiv_cfg = EIVConfig(**(cfg.get("eiv") or {}))
    corrected, eiv = None, {}
    if eiv_cfg.draws and any(s.qdd is not None for s in raw):
        eiv = {"applied": False, "reason": "the data carry measured accelerations: the "
               "correction re-noises q and q̇ and estimates the rest"}
    elif eiv_cfg.draws:
        # the segments' signals re-noised together (one noise level for the recording)
        t0 = time.perf_counter()
        corrected, eiv = simex_normal_equations(
            raw, diff, lambda d: normal_equations([d], lagrangian, rayleigh, forces, config),
            eiv_cfg, run_seeds(int(cfg.get("seed", 0)))["eiv"], progress)
        timings["eiv"] = time.perf_counter() - t0
    result = fit(train, lagrangian, rayleigh, known=known, config=config, callback=callback,
                 forces=forces, anchor=mass_anchor, unpenalized=unpenalized, corrected=corrected,
                 measured=raw if any(s.qdd is None for s in raw) else None, cleaned=report,
                 progress=progress)
    eiv.update(result.eiv)
    add_fit_timings(timings, result, t_all)
    return RunResult(config=dict(cfg), system=system, data=train, fit=result, truth=None,
                     known=known, timings=timings, source=md.source, eiv=eiv)
