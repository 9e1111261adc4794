"""The diagnosis loop: fit → screen the catalogue → add the best significant effect → refit.

``diagnose`` repeats until no candidate is significant (see :func:`_screen`) or
``max_steps`` effects were added; every step records the effect, its coefficient with a
bootstrap uncertainty, and the residual RMS and validation rollout error before and after.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import sympy as sp
import torch

from ..data.trajectories import Trajectories
from ..regression.anchor import MassAnchor
from ..identification.eiv import SimexCopies
from ..identification.config import FitConfig
from ..identification.fit import FitResult, fit, with_elapsed
from ..identification.selection import InadmissibleError
from ..regression.normal_equations import normal_equations
from ..library import ExpressionLibrary, RayleighLibrary
from ..library.forces import ForceLibrary
from ..library.lagrangian import ConcatLibrary
from ..dynamics.model import LagrangianModel
from .catalogue import Effect, default_catalogue, user_effect
from .evaluate import Evaluation, evaluate_model, residual_periodogram, residual_series
from ..regression.rows import bootstrap_std, design_rows, least_squares, rss_per_coordinate

__all__ = ["DiagnoseConfig", "Diagnosis", "diagnose", "add_input_delays", "Libraries"]


# why a refit is no candidate where no support of its libraries is physically admissible
NO_ADMISSIBLE_REFIT = "no support of the libraries with it gives an admissible model"

@dataclass
class DiagnoseConfig:
    """Settings of the loop (config group ``diagnose``)."""

    max_steps: int = 4
    min_gain: float = 0.1         # held-out residual fraction an effect must explain
    effects: list[str] | None = None  # catalogue effects to try (None: all)
    user_effects: list[dict] = field(default_factory=list)
    delays: tuple[int, ...] = (1, 2, 3)
    # input saturation levels tried, as fractions of the input's largest |u| (training data)
    saturation_levels: tuple[float, ...] = (0.5, 0.8)
    horizon: float = 2.0          # validation rollout horizon [s]
    # validation rollouts start this far [s] into each segment (when it is longer than
    # rollout_edge + horizon): a smoother's q̇ at a segment's first sample is an end-point
    # estimate, its least accurate, and a rollout's error follows its initial state
    rollout_edge: float = 0.3
    # "fitted": each validation rollout starts from the state whose rollout fits the first
    # rollout_start_window seconds of measured q (lsindy_torch/dynamics/initial_state.py);
    # "smoothed": from the smoother's estimate, whose q̇ error friction does not let decay
    # (the cart pendulum's Coulomb on x at σ = 1e-2 needs "fitted"; on the real double
    # pendulum "fitted" rejects the step that brings the physical L: see README)
    rollout_start: str = "smoothed"
    rollout_start_window: float = 0.5
    band: float | list[float] | None = None  # tolerance; None: 10 % of each coordinate's range
    rollout_method: str = "rk4"
    n_boot: int = 200
    seed: int = 0
    spectrum_peaks: bool = True   # periodic-forcing candidates from the residual spectrum
    # a coordinate whose held-out residual RMS is below this fraction of the RMS force the
    # model's terms carry is explained to rounding: no effect is screened there
    residual_floor: float = 1e-3
    max_tries: int = 3            # significant candidates refitted per step until one improves
    # the held-out rollout error (Σ over coordinates of after/before) may rise by at most
    # this fraction for a refit whose held-out residual fell where the effect acts: the
    # rollout guards against non-physical models, which drift away, and on noisy validation
    # data a right refit can end 1 % higher (the forced pendulum with a bias at σ = 1e-2)
    rollout_tolerance: float = 0.02
    # no coordinate's held-out weak-form residual may rise by more than this fraction in an
    # accepted step (the screen's "makes another coordinate worse" rule, min_gain, after
    # the refit): on the multi-arm double pendulum a velocity coupling on th1 passed the
    # rollout check while it raised th2's eightfold
    residual_tolerance: float = 0.1
    # cut out intervals at rest (stuck by static friction: the Coulomb law says nothing
    # there, and sign(q̇) of estimated velocities is noise); see diagnosis/rest.py
    drop_rest: bool = True
    rest_k: float = 6.0           # at rest: positions within rest_k noise std over a window

    def validate(self) -> None:
        if self.max_steps < 0:
            raise ValueError(f"diagnose.max_steps must be >= 0, got {self.max_steps}")
        if not 0 < self.min_gain < 1:
            raise ValueError(f"diagnose.min_gain must be in (0, 1), got {self.min_gain}")
        if not self.horizon > 0:
            raise ValueError(f"diagnose.horizon must be > 0, got {self.horizon}")
        if self.rollout_start not in ("fitted", "smoothed"):
            raise ValueError("diagnose.rollout_start must be 'fitted' or 'smoothed', got "
                             f"{self.rollout_start!r}")
        if not self.rollout_start_window > 0:
            raise ValueError("diagnose.rollout_start_window must be > 0, got "
                             f"{self.rollout_start_window}")
        if not all(float(f) > 0 for f in self.saturation_levels):
            raise ValueError(f"diagnose.saturation_levels must be > 0, got "
                             f"{list(self.saturation_levels)}")
        if not self.rollout_edge >= 0:
            raise ValueError(f"diagnose.rollout_edge must be >= 0, got {self.rollout_edge}")
        if not self.residual_tolerance >= 0:
            raise ValueError(f"diagnose.residual_tolerance must be >= 0, got "
                             f"{self.residual_tolerance}")
        if not 0 <= self.rollout_tolerance < 1:
            raise ValueError(f"diagnose.rollout_tolerance must be in [0, 1), got "
                             f"{self.rollout_tolerance}")


@dataclass
class Libraries:
    """The model's three libraries; :meth:`extend` adds an effect's terms."""

    lagrangian: Any
    rayleigh: Any
    forces: ForceLibrary | None
    coordinates: tuple[str, ...]
    inputs: tuple[str, ...] = ()

    def extend(self, effect: Effect) -> tuple["Libraries", list[str]]:
        """The libraries with ``effect`` added, and the names of the new terms."""
        lag, ray, forces = self.lagrangian, self.rayleigh, self.forces
        names: list[str] = []
        if effect.rayleigh or effect.dissipation:
            exprs = [RayleighLibrary(self.coordinates, terms=[(w, p)]).exprs[0]
                     for w, p in effect.rayleigh] + list(effect.dissipation)
            extra = ExpressionLibrary(self.coordinates, exprs)
            ray = extra if ray is None or not len(ray) else ConcatLibrary([ray, extra])
            names += extra.names
        if effect.lagrangian:
            extra = ExpressionLibrary(self.coordinates, effect.lagrangian)
            lag = ConcatLibrary([lag, extra])
            names += extra.names
        if effect.forces:
            base = forces if forces is not None else ForceLibrary(self.coordinates, (),
                                                                  self.inputs)
            forces = base.extend(effect.forces)
            names += forces.names[len(base):]
        return replace(self, lagrangian=lag, rayleigh=ray, forces=forces), names

    def sizes(self) -> tuple[int, int, int]:
        return (len(self.lagrangian), len(self.rayleigh) if self.rayleigh is not None else 0,
                len(self.forces) if self.forces is not None else 0)


@dataclass
class Diagnosis:
    """What :func:`diagnose` found: the steps, the models before and after, and why it
    stopped. ``screens``: per step, every candidate with its gain (for the report)."""

    steps: list[dict]
    initial: LagrangianModel
    final: LagrangianModel
    initial_eval: Evaluation
    final_eval: Evaluation
    stopped_because: str
    screens: list[list[dict]]
    added_effects: list[str]
    fits: list[FitResult]
    coordinates: tuple[str, ...]
    timings: dict[str, float] = field(default_factory=dict)
    # the errors-in-variables correction used ({draws, signals, sigma_q, sigma_qd}; empty
    # when off)
    eiv: dict = field(default_factory=dict)
    # the output-error refinement of the final model (see diagnose; empty when off)
    output_error: dict = field(default_factory=dict)
    # a degenerate declared model and its repair: {problem, tried: [{what, lifted, left,
    # lagrangian, dissipation}], repaired, by?} (by: the widening, or "step k: <effect>"
    # where the screen's full refits lifted it); empty when the declared model was sound
    repair: dict = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        m = self.final
        rms = lambda e: {c: float(v) for c, v in zip(self.coordinates, e.residual_rms)}
        rm = lambda e: {c: float(v) for c, v in zip(self.coordinates, e.rollout_rmse)}
        return {
            "steps": self.steps,
            "initial_lagrangian": sp.sstr(self.initial.lagrangian_expr(4), full_prec=False),
            "initial_dissipation": sp.sstr(self.initial.dissipation_expr(4), full_prec=False),
            "initial_forces": _forces_json(self.initial),
            "final_lagrangian": sp.sstr(m.lagrangian_expr(4), full_prec=False),
            "final_dissipation": sp.sstr(m.dissipation_expr(4), full_prec=False),
            "final_forces": _forces_json(m),
            "final_terms": {"lagrangian": m.lagrangian_terms(), "dissipation":
                            m.dissipation_terms(), "forces": m.force_terms()},
            "added_effects": self.added_effects,
            "stopped_because": self.stopped_because,
            "weak_residual_rms_initial": _per(self.coordinates, self.initial_eval.weak_residual_rms),
            "weak_residual_rms_final": _per(self.coordinates, self.final_eval.weak_residual_rms),
            "residual_rms_initial": rms(self.initial_eval),
            "residual_rms_final": rms(self.final_eval),
            "rollout_rmse_initial": rm(self.initial_eval),
            "rollout_rmse_final": rm(self.final_eval),
            "band_time_initial": self.initial_eval.band_time,
            "band_time_final": self.final_eval.band_time,
            "admissibility_initial": self.fits[0].admissibility if self.fits else {},
            "repair": self.repair,
            "admissibility_final": next((f.admissibility for f in reversed(self.fits)
                                         if f.model is self.final), {}),
            "screens": self.screens,
            "eiv": self.eiv,
            "output_error": self.output_error,
            "timings": self.timings,
        }


def _per(coordinates, values) -> dict[str, float] | None:
    return None if values is None else {c: float(v) for c, v in zip(coordinates, values)}


def _forces_json(model: LagrangianModel) -> dict[str, str]:
    return {c: sp.sstr(e, full_prec=False) for c, e in zip(model.coordinates,
                                                           model.force_exprs(4)) if e != 0}


def add_input_delays(segments: Sequence[Trajectories], delays: Sequence[int]
                     ) -> list[Trajectories]:
    """Each input ``u`` gains delayed copies ``u_lag<d>`` (d samples; the first d samples
    hold the first value), for the input-delay candidates."""
    out = []
    for seg in segments:
        if seg.u is None or not delays or any(n.endswith(f"_lag{delays[0]}") for n in seg.inputs):
            out.append(seg)  # nothing to delay, or delayed already
            continue
        cols, names = [seg.u], list(seg.inputs)
        for d in delays:
            lagged = np.concatenate([np.repeat(seg.u[:, :1], d, axis=1), seg.u[:, :-d]], axis=1)
            cols.append(lagged[:, : seg.u.shape[1]])
            names += [f"{n}_lag{d}" for n in seg.inputs]
        out.append(replace(seg, u=np.concatenate(cols, axis=2), inputs=tuple(names)))
    return out


def _spectrum_peaks(model, segments, coordinates) -> dict[str, float]:
    """Per coordinate, the strongest nonzero frequency [Hz] of the residual spectrum."""
    peaks: dict[str, float] = {}
    series = [residual_series(model, seg, None) for seg in segments]
    for i, c in enumerate(coordinates):
        spectrum = residual_periodogram(model, segments, i, series)
        if spectrum is not None and spectrum[0].size > 2:
            freqs, power = spectrum
            peaks[c] = float(freqs[1 + int(np.argmax(power[1:]))])
    return peaks


def _catalogue(libs: Libraries, train, config: DiagnoseConfig, input_coordinates,
               model) -> list[Effect]:
    qd = np.concatenate([s.qd.reshape(-1, s.n_dof) for s in train])
    scale = np.sqrt((qd**2).mean(axis=0))
    u_scale = {}
    if input_coordinates:
        for name in input_coordinates:
            j = list(train[0].inputs).index(name)
            u_scale[name] = float(max(np.abs(s.u[..., j]).max() for s in train))
    freqs = _spectrum_peaks(model, train, libs.coordinates) if config.spectrum_peaks else None
    effects = default_catalogue(libs.coordinates, scale, input_coordinates, u_scale,
                                config.delays, freqs, config.effects,
                                saturation_levels=config.saturation_levels)
    effects += [user_effect(spec, libs.coordinates) for spec in config.user_effects]
    return effects


def _screen(libs: Libraries, model: LagrangianModel, effects: list[Effect], train, val,
            known: Mapping[str, float], fit_config: FitConfig, config: DiagnoseConfig,
            refit: Callable[[Effect], FitResult] | None = None,
            degenerate: bool = False, fixed: Sequence[str] = ()) -> list[dict]:
    """Every effect's held-out gain, training ΔBIC and coefficient, ranked.

    The regression rows (weak or strong form, as the fit used) are built once for the
    current model's terms and every candidate's columns together, on the training and on
    the held-out data. For an effect e with columns J_e, least squares on S ∪ J_e (S: the
    current support, known terms on the right) is compared with least squares on S::

        gain_i(e) = (RSS_val,i(S) − RSS_val,i(S ∪ J_e)) / RSS_val,i(S)

    per coordinate i on the held-out rows: the fraction of the residual the effect explains
    where it was not fitted. Significant: gain on its own coordinate ≥ ``min_gain``, no
    coordinate's held-out residual worse by that much, the training BIC falls, and a
    dissipative effect (friction, drag) has a positive coefficient. An effect whose columns
    lie in the span of the model's (and the anchor's) is skipped: it adds nothing, or only
    the scale freedom the anchor removed. Coefficient uncertainty of the best significant
    effect: block bootstrap (:func:`~lsindy_torch.regression.rows.bootstrap_std`).

    Where the model has no free term at all (an undeclared effect as large as the known
    force can leave the declared fit empty: nothing in it survives the elimination), S ∪
    J_e would be the effect alone; then S is, per effect, the declared terms of
    ``refit(e)``, the full fit of the declared libraries with the effect added. The gain
    and ΔBIC still compare with the current (empty) model, so they count what those
    declared terms explain too: every effect whose refit restores the dynamics scores
    high, and the ranking says which restores the most. (Against S alone, an effect that
    stands in for a declared term, sin θ as a force for the cos θ potential its refit
    dropped, would score as if it explained the whole potential.) So too where the current
    model is degenerate (``degenerate``: its inertia held up only by the admissibility
    constraint, say): its terms are no dynamics to screen against. There the effects whose
    refit lifts the degeneracy (``lifts``) rank first: an effect is a repair only if its
    model is a physical one."""
    ext, cols, spans = libs, {}, {}
    for e in effects:
        before = ext.sizes()
        ext, names = ext.extend(e)
        cols[e.label] = names
        spans[e.label] = (before, ext.sizes())
    # Column indices of names in the extended libraries (order: L | D | forces).
    all_names = (ext.lagrangian.names + (ext.rayleigh.names if ext.rayleigh is not None else [])
                 + (ext.forces.names if ext.forces is not None else []))
    p0, h0, k0 = libs.sizes()
    p1, h1, _ = ext.sizes()
    # Current model's columns in the extended ordering.
    coef_cur = torch.cat([model.C.detach(), model.E.detach(), model.F.detach()])
    idx_cur = list(range(p0)) + [p1 + j for j in range(h0)] + [p1 + h1 + j for j in range(k0)]
    known_idx = {idx_cur[i]: float(coef_cur[i]) for i, n in
                 enumerate(model.lagrangian_names + model.dissipation_names + model.force_names)
                 if n in known}
    support = [idx_cur[i] for i in range(len(idx_cur)) if coef_cur[i] != 0
               and idx_cur[i] not in known_idx]
    # terms in the model by decision (learned input gains, effects added before): never
    # swapped out
    fixed_idx = {idx_cur[i] for i, nm in enumerate(model.lagrangian_names
                                                   + model.dissipation_names
                                                   + model.force_names) if nm in fixed}

    tr = design_rows(train, ext.lagrangian, ext.rayleigh, ext.forces, fit_config)
    va = design_rows(val, ext.lagrangian, ext.rayleigh, ext.forces, fit_config)
    c_known = torch.zeros(len(all_names), dtype=tr.theta.dtype)
    for j, v in known_idx.items():
        c_known[j] = v
    y_tr = tr.y - tr.theta @ c_known
    y_va = va.y - va.theta @ c_known
    G, b = tr.theta.T @ tr.theta, tr.theta.T @ y_tr
    n = len(libs.coordinates)
    R = tr.theta.shape[0]

    base = least_squares(G, b, support)
    rss_tr0 = rss_per_coordinate(tr, base, y_tr, n)
    rss_va0 = rss_per_coordinate(va, base, y_va, n).clamp_min(1e-300)
    # The largest force a single model term carries on each coordinate (terms balance
    # each other, so their sum is τ, often 0): the scale against which a residual is
    # rounding (or the weak form's quadrature error).
    known_forces = [j for j in known_idx if j >= p1 + h1]
    carried = _carried(va, base + c_known, support, n)
    scale = _carried(va, base + c_known, None, n)
    # A coordinate no term acts on (and no known force) has a zero residual whatever is
    # added there; its equation is homogeneous, so passive data cannot fix any scale on it.
    at_floor = (rss_va0 <= config.residual_floor**2 * scale) | (scale == 0)

    def own_columns(label: str) -> list[int]:
        # the columns the effect's extend appended, in the L | D | forces ordering
        (pb, hb, kb), (pa, ha, ka) = spans[label]
        return ([*range(pb, pa)] + [p1 + j for j in range(hb, ha)]
                + [p1 + h1 + j for j in range(kb, ka)])

    # a column that repeats a declared term (of the same library part) is that term
    part = lambda j: 0 if j < p1 else 1 if j < p1 + h1 else 2
    declared = {(part(j), all_names[j]): j for j in idx_cur}

    out = []
    for e in effects:
        # Names may repeat (two effects with one term): the candidate's own columns are
        # the ones added for it.
        own = own_columns(e.label)
        entry = {"effect": e.name, "coordinate": e.coordinate, "label": e.label,
                 "description": e.description, "kind": e.kind, "terms": cols[e.label]}
        repeats = [declared[(part(j), all_names[j])] for j in own
                   if (part(j), all_names[j]) in declared]
        if repeats:
            # The declared model has it: in the model already, or left out by the fit's
            # selection, which every refit repeats (screened as an effect, viscous damping
            # the noisy declared fit left out would outrank the Coulomb law it stood for).
            in_model = any(j in support or j in known_idx for j in repeats)
            out.append({**entry, "gain": 0.0, "significant": False,
                        "reason": "already in the model" if in_model else
                        "a declared term the fit left out"})
            continue
        new = own  # appended columns: never in the support or the known terms
        sup = support
        if refit is not None and (not support or degenerate):
            try:
                res = refit(e)
            except InadmissibleError:
                out.append({**entry, "gain": 0.0, "significant": False,
                            "reason": NO_ADMISSIBLE_REFIT})
                continue
            m = res.model
            entry["lifts"] = _inadmissible(res) is None
            c_e = torch.cat([m.C.detach()[:p0], m.E.detach()[:h0], m.F.detach()[:k0]])
            sup = [j for j, c in zip(idx_cur, c_e.tolist()) if c != 0 and j not in known_idx]
        # the known force of the input an input effect modifies (its gain is the anchor)
        own_input = [j for j in known_forces if e.needs_inputs
                     and all_names[j] == f"{e.needs_inputs[0]} @ {e.coordinate}"]
        if _collinear(G, sup + list(known_idx), new):
            out.append({**entry, "gain": 0.0, "significant": False,
                        "reason": "representable by terms already in the model (collinear)"})
            continue
        x = least_squares(G, b, sup + new)
        # Declared terms the effect makes insignificant are swapped out (a bias the
        # declared fit carried in sin θ terms): the screen then scores the effect against
        # what the refit with it would keep, where that explains more held-out residual.
        # Only declared terms the fit selected: effects added before stay by decision.
        stay = [j for j in sup if j in fixed_idx]
        swapped = _swapped_out(G, b, float(y_tr @ y_tr), R,
                               [j for j in sup if j not in fixed_idx], new + stay,
                               fit_config.selection.t_min) + stay
        if sorted(swapped) != sorted(sup):
            x_s = least_squares(G, b, swapped + new)
            on_i = [libs.coordinates.index(c) for c in e.coordinate.split("-")
                    if c in libs.coordinates] or list(range(n))
            gain_on = lambda x_: float(((rss_va0 - rss_per_coordinate(va, x_, y_va, n))
                                        / rss_va0)[on_i].max())
            bic = lambda x_, k: (R * np.log(float(rss_per_coordinate(tr, x_, y_tr, n).sum()))
                                 + k * np.log(R))
            # better on held-out data and by BIC, both
            if (gain_on(x_s) > gain_on(x)
                    and bic(x_s, len(swapped)) < bic(x, len(sup))):
                entry["swapped_out"] = [all_names[j] for j in sup if j not in swapped]
                sup, x = swapped, x_s
        # A candidate that lets the model's own terms shrink towards zero trades against
        # the anchor (the scale), whatever it fits: reject it. Not an input effect: where
        # the input's gain is the anchor, the declared fit scales L to the force the
        # linear input term claims, and a right saturation law shrinks it back (the
        # check for those is the input's own force, below).
        live = carried > 0  # coordinates where the model's terms carry any force at all
        ratio = _carried(va, x + c_known, support, n)[live] / carried[live]
        shrink = float(ratio.min()) if bool(live.any()) else 1.0
        if shrink < 0.5 and not own_input:
            out.append({**entry, "gain": 0.0, "significant": False,
                        "reason": f"trades against the anchor: the model's terms shrink to "
                                  f"{shrink:.2g} of their size (a scale change, not an effect)"})
            continue
        # Likewise an input effect that takes away most of a known input's force: k·(f(u)
        # − u) with f(u) nearly proportional to u is a change of the known gain.
        kept = _input_kept(va, x + c_known, own_input, new, n)
        if kept < 0.5:
            out.append({**entry, "gain": 0.0, "significant": False,
                        "reason": f"trades against the anchor: with it the known input's "
                                  f"force shrinks to {kept:.2g} of its size (a gain change, "
                                  f"not an effect)"})
            continue
        rss_tr = rss_per_coordinate(tr, x, y_tr, n)
        rss_va = rss_per_coordinate(va, x, y_va, n)
        gains = torch.where(at_floor, torch.zeros_like(rss_va0),
                            (rss_va0 - rss_va) / rss_va0).tolist()
        on = [libs.coordinates.index(c) for c in e.coordinate.split("-")
              if c in libs.coordinates] or list(range(n))
        gain = max(gains[i] for i in on)
        if all(bool(at_floor[i]) for i in on):
            why = (f"no model term or known force acts on {e.coordinate}: its equation "
                   f"fixes no scale" if all(float(scale[i]) == 0 for i in on) else
                   f"residual on {e.coordinate} is at the rounding floor "
                   f"(< {config.residual_floor:g} of the model's force)")
            out.append({**entry, "gain": 0.0, "significant": False, "reason": why})
            continue
        # parameters added to the current model: the effect's, and on an empty model the
        # declared terms its refit brought
        dbic = (R * (np.log(float(rss_tr.sum())) - np.log(float(rss_tr0.sum())))
                + (len(new) + len(sup) - len(support)) * np.log(R))
        coef = [float(x[j]) for j in new]
        physical = not e.dissipative or all(c > 0 for c in coef)
        worst = min(gains)
        significant = (gain >= config.min_gain and worst > -config.min_gain and dbic < 0
                       and physical)
        reason = ("significant" if significant else
                  "not physical (negative friction)" if not physical else
                  f"held-out gain {gain:.3g} < {config.min_gain:g}" if gain < config.min_gain
                  else "makes another coordinate worse" if worst <= -config.min_gain
                  else "BIC does not fall")
        out.append({**entry, "gain": float(gain), "gains": dict(zip(libs.coordinates, gains)),
                    "delta_bic": float(dbic),
                    "coefficients": dict(zip((all_names[j] for j in new), coef)),
                    "significant": bool(significant), "reason": reason,
                    "_cols": sup + new, "_new": new})
    out.sort(key=lambda d: (not d.get("lifts", False), -d["gain"]) if degenerate
             else -d["gain"])
    # Bootstrap uncertainty for the significant candidates that may be tried.
    for d in [d for d in out if d["significant"]][:config.max_tries]:
        std = bootstrap_std(tr, y_tr, d["_cols"], config.n_boot, config.seed)
        pos = {j: k for k, j in enumerate(d["_cols"])}
        d["std"] = {all_names[j]: float(std[pos[j]]) for j in d["_new"]}
    return out


def _improves(before: Evaluation, after: Evaluation, effect: Effect, coordinates,
              tolerance: float = 0.0, residual_tolerance: float = 0.1) -> str:
    """The check after the full refit (which may reselect every other term too): the
    held-out regression residual must fall on the effect's coordinate(s), and the held-out
    rollout error over all coordinates together (sum of per-coordinate ratios; the
    held-out residual over all coordinates when there is no rollout) must not rise by more
    than ``tolerance``. One-step
    residuals alone can prefer a model that fits the derivative errors of both halves of
    the data (on the double pendulum: a non-physical L); rollouts do not."""
    wb, wa = before.weak_residual_rms, after.weak_residual_rms
    on = [coordinates.index(c) for c in effect.coordinate.split("-") if c in coordinates]
    if not all(wa[i] < wb[i] for i in on):
        return "rejected: the refitted model's held-out residual did not fall on " + effect.coordinate
    stopped = sorted({s for s in after.rollout_status if s != "ok"})
    if stopped:
        # a rollout that stops (a singular mass matrix, a blow-up) scores nothing: it must
        # not pass as an error equal to the model it replaces
        return f"rejected: the refitted model's held-out rollouts stopped ({', '.join(stopped)})"
    rose = [f"{c} (×{wa[i] / max(wb[i], 1e-300):.3g})" for i, c in enumerate(coordinates)
            if not wa[i] <= wb[i] * (1 + residual_tolerance)]
    if rose:
        return (f"rejected: the refitted model's held-out residual rose on {', '.join(rose)}, "
                f"by more than diagnose.residual_tolerance ({residual_tolerance:g})")
    rb, ra = before.rollout_rmse, after.rollout_rmse
    if np.all(np.isfinite(rb)) and np.all(np.isfinite(ra)) and rb.size == len(coordinates):
        ratio = float(np.sum(ra / np.maximum(rb, 1e-300)))
        what = "rollout error"
    else:
        ratio = float(np.sum(wa / np.maximum(wb, 1e-300)))
        what = "residual"
    if ratio >= len(coordinates) * (1 + tolerance):
        return f"rejected: the refitted model's held-out {what} rose (Σ ratio {ratio:.3g})"
    return "accepted"


# a term carrying more than this multiple of the data's RMS force is out of proportion:
# only a partner of opposite sign can cancel it (the same column twice, nearly)
CONTRIBUTION_LIMIT = 1e3


def _well_posed(result: FitResult, fit_config: FitConfig) -> str | None:
    """Why the refit ``result`` cannot be trusted, or None: ill-conditioned on its support
    (condition number above ``regression.condition_limit``), or a term out of proportion to
    the data's forces."""
    if not result.support_condition <= fit_config.regression.condition_limit:
        return (f"rejected: the refit is ill-conditioned on its support (condition number "
                f"{result.support_condition:.3g} > regression.condition_limit "
                f"{fit_config.regression.condition_limit:.3g}): its terms cannot be told apart")
    if not result.contribution_ratio <= CONTRIBUTION_LIMIT:
        return (f"rejected: a term of the refit carries {result.contribution_ratio:.3g} times "
                f"the data's RMS force (terms cancelling each other)")
    return None


def _live_terms(model: LagrangianModel) -> dict[str, float]:
    """{name: coefficient} of every nonzero term of ``model`` (L, D and forces)."""
    return {**model.lagrangian_terms(), **model.dissipation_terms(), **model.force_terms()}


def _swapped_out(G: torch.Tensor, b: torch.Tensor, yy: float, R: int, sup: list[int],
                 new: list[int], t_min: float | None) -> list[int]:
    """``sup`` less the terms that, beside the effect's columns ``new``, are not significant:
    backward elimination of the least significant term of ``sup`` while its iid
    t-statistic on the training rows (normal equations ``G``, ``b``, ``yy`` = yᵀy over
    ``R`` rows) is below ``t_min``; ``new`` always stays."""
    if t_min is None or not sup:
        return list(sup)
    sup = list(sup)
    while sup:
        cols = sup + list(new)
        x = least_squares(G, b, cols)
        idx = torch.as_tensor(cols)
        rss = max(float(yy - 2 * b @ x + x @ (G @ x)), 0.0)
        s2 = rss / max(R - len(cols), 1)
        var = torch.diagonal(torch.linalg.pinv(G[idx][:, idx]))[:len(sup)].clamp_min(0) * s2
        t = x[idx[:len(sup)]].abs() / var.sqrt().clamp_min(1e-300)
        j = int(torch.argmin(t))
        if float(t[j]) >= t_min:
            break
        sup.pop(j)
    return sup


def _input_kept(rows, coef: torch.Tensor, known: list[int], new: list[int], n: int) -> float:
    """The smallest, over coordinates a known force acts on, RMS ratio of the known forces
    with the effect's columns ``new`` added to the known forces alone (Θ columns
    ``known``, ``new``; coefficients ``coef``)."""
    if not known:
        return 1.0
    def rms(cols):
        idx = torch.as_tensor(cols, dtype=torch.long)
        f = rows.theta[:, idx] @ coef[idx]
        return torch.zeros(n, dtype=f.dtype).index_add(0, rows.coord, f**2).sqrt()
    alone = rms(known)
    live = alone > 0
    return float((rms(known + new)[live] / alone[live]).min()) if bool(live.any()) else 1.0


def _carried(rows, coef: torch.Tensor, cols, n: int) -> torch.Tensor:
    """``(n,)`` per coordinate, the largest sum of squares Σ (Θ_j c_j)² a single term j
    carries over ``rows`` (``cols``: the terms to look at; None: every nonzero one)."""
    used = torch.nonzero(coef).flatten() if cols is None else torch.as_tensor(list(cols),
                                                                             dtype=torch.long)
    if not len(used):
        return torch.zeros(n, dtype=rows.theta.dtype)
    contrib = (rows.theta[:, used] * coef[used]) ** 2                  # (R, k)
    per_coord = torch.zeros(n, len(used), dtype=contrib.dtype).index_add(0, rows.coord, contrib)
    return per_coord.max(dim=1).values


def _collinear(G: torch.Tensor, base: list[int], new: list[int], tol: float = 1e-8) -> bool:
    """Whether some column in ``new`` lies in the span of ``base`` and the other new
    columns (relative residual² of its projection below ``tol``): such an effect adds no
    freedom, or (collinear with the anchor) the scale freedom the anchor removed. Near
    proportionalities that only hold on the data are caught afterwards: by the shrinking of
    the model's terms, or for an input effect on a known input, by the shrinking of that
    input's own force (:func:`_input_kept`)."""
    for j in new:
        A = base + [k for k in new if k != j]
        gjj = float(G[j, j])
        if gjj <= 0:
            return True
        if not A:
            continue
        idx = torch.as_tensor(A)
        GA = G[idx][:, idx]
        gA = G[idx, j]
        s = torch.sqrt(torch.clamp(torch.diagonal(GA), min=1e-300))
        proj = torch.linalg.lstsq(GA / torch.outer(s, s), (gA / s).unsqueeze(-1),
                                  driver="gelsd", rcond=1e-12).solution.squeeze(-1) / s
        if (gjj - float(gA @ proj)) / gjj < tol:
            return True
    return False


def _fit(train, libs: Libraries, known, fit_config: FitConfig, unpenalized,
         eiv: SimexCopies | None = None, measured=None, anchor=None) -> FitResult:
    """The fit of ``libs`` on ``train``; with ``eiv``, its selected terms re-estimated from
    the errors-in-variables corrected normal equations of the same libraries; ``measured``:
    ``train`` as measured, the targets of the output-error refinement (when configured)."""
    # the libraries are fitted as they are: cleaned before the loop, then extended by effects;
    # the regression fits' own bootstrap (200 draws, ~0.5 s a fit) is never read here (the
    # screen bootstraps the effects it may add), so only the final refinement keeps it
    cfg = replace(fit_config, regression=replace(fit_config.regression, hygiene=False),
                  **({"uncertainty": replace(fit_config.uncertainty, bootstrap=0)}
                     if measured is None else {}))
    corrected = None
    if eiv is not None:
        corrected = eiv.corrected(lambda d: normal_equations([d], libs.lagrangian, libs.rayleigh,
                                                             libs.forces, cfg))
    return fit(train, libs.lagrangian, libs.rayleigh, known=known, config=cfg,
               unpenalized=tuple(unpenalized), forces=libs.forces, corrected=corrected,
               measured=measured, anchor=anchor or None)


def diagnose(train: Sequence[Trajectories], validation: Sequence[Trajectories],
             libraries: Libraries, known: Mapping[str, float], fit_config: FitConfig,
             config: DiagnoseConfig | None = None, angles: Sequence[bool] | None = None,
             input_coordinates: Mapping[str, str] | None = None,
             unpenalized: Sequence[str] = (), eiv: SimexCopies | None = None,
             measured: Sequence[Trajectories] | None = None,
             anchor: Sequence[MassAnchor] = (),
             progress: Callable[[str], None] | None = None) -> Diagnosis:
    """Fit the declared model, then add significant missing effects one at a time.

    ``train``, ``validation``: segments with q, q̇ (and q̈, for the residual series);
    ``libraries``: the declared (cleaned) libraries; ``known``: anchor / known terms;
    ``input_coordinates``: {input: coordinate it drives} for the input-effect candidates;
    ``unpenalized``: declared terms the L1 penalty must not shrink (learned input gains);
    ``eiv``: re-noised copies of ``train``'s measured signals
    (:func:`~lsindy_torch.identification.eiv.simex_copies`): every fit's selected terms are then
    re-estimated from errors-in-variables corrected normal equations (the screen is not);
    ``measured``: ``train`` as measured, before smoothing (the output-error refinement's
    targets, ``fit_config.output_error.enabled``); ``anchor``: mass anchors (a mean generalised
    mass per listed coordinate, :class:`~lsindy_torch.regression.anchor.MassAnchor`) fixing the
    scale in every fit, besides or instead of ``known`` (the screen holds their pivot terms at
    the current fit's values). The loop selects effects on the regression fits;
    with ``fit_config.output_error.enabled`` the final model is then refit with the refinement
    (see :func:`_refine_final`): the output error of a model that still lacks an effect is
    biased by it, so it is the complete model's coefficients that it estimates.
    ``progress``: called with one line per stage of the work (the step, the candidate
    being refitted, the time so far); ``lsindy-diagnose`` prints them on stderr.
    """
    config = config or DiagnoseConfig()
    config.validate()
    if not validation:
        raise ValueError("diagnose needs validation data (data.split), to test effects on "
                         "data they were not fitted to")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    say = with_elapsed(progress) if progress is not None else (lambda msg: None)
    delays = config.delays if input_coordinates else ()
    train = add_input_delays(train, delays)
    validation = add_input_delays(validation, delays)
    if eiv is not None and delays:
        eiv = replace(eiv, base=add_input_delays(eiv.base, delays),
                      copies=[add_input_delays(c, delays) for c in eiv.copies])
    if delays:
        libraries = replace(libraries, inputs=train[0].inputs)
        if libraries.forces is not None:
            libraries.forces = ForceLibrary(libraries.coordinates, libraries.forces.terms(),
                                            train[0].inputs)
    angles = list(angles) if angles is not None else [False] * len(libraries.coordinates)
    q_all = np.concatenate([s.q.reshape(-1, s.n_dof) for s in validation])
    band = (np.asarray(config.band, dtype=float) * np.ones(q_all.shape[1])
            if config.band is not None else
            np.maximum(0.1 * (q_all.max(axis=0) - q_all.min(axis=0)), 1e-9))
    ev = lambda m: evaluate_model(m, validation, angles, config.horizon, band,
                                  config.rollout_method, fit_config=fit_config,
                                  edge=config.rollout_edge, start=config.rollout_start,
                                  start_window=config.rollout_start_window)

    if measured is not None and len(measured) != len(train):
        raise ValueError(f"measured has {len(measured)} segments, train {len(train)}")
    final_config, fit_config = fit_config, _regression_only(fit_config)
    say(f"fitting the declared model ({sum(libraries.sizes())} candidate terms, "
        f"{sum(s.n_samples * s.n_trajectories for s in train)} training samples)")
    result = _fit(train, libraries, known, fit_config, unpenalized, eiv, anchor=anchor)
    fits = [result]
    model = result.model
    initial, initial_eval = model, ev(model)
    current_eval = initial_eval
    repair: dict = {}
    problem = _degeneracy(result, initial_eval)
    if problem is not None:
        # Repaired before anything is screened: effects scored against a degenerate L
        # score against the wrong dynamics.
        repair = {"problem": problem, "tried": [], "repaired": False}
        say(f"the declared model is degenerate: {problem}")
        last = None  # the last widening tried, where its fit is well posed
        for what, widened in dissipation_repairs(libraries, angles):
            say(f"repair: {what}")
            try:
                r2 = _fit(train, widened, known, fit_config, unpenalized, eiv, anchor=anchor)
            except InadmissibleError:
                repair["tried"].append({"what": what, "lifted": False,
                                        "left": NO_ADMISSIBLE_REFIT})
                last = None
                continue
            e2 = ev(r2.model)
            posed = _well_posed(r2, fit_config)
            last = (what, widened, r2, e2) if posed is None else None
            left = _degeneracy(r2, e2) or posed
            repair["tried"].append({
                "what": what, "lifted": left is None, "left": left,
                "lagrangian": sp.sstr(r2.model.lagrangian_expr(4), full_prec=False),
                "dissipation": sp.sstr(r2.model.dissipation_expr(4), full_prec=False)})
            if left is None:
                libraries, result, model, current_eval = widened, r2, r2.model, e2
                fits.append(r2)
                repair.update(repaired=True, by=what)
                break
        else:
            if last is not None:
                # The widest widening stays for the screen: its rates are the ones a
                # chain's joints damp, and what it did not lift alone (a missing friction)
                # an effect refitted with it may (the elbow Coulomb comes out negative
                # beside absolute rates only).
                repair["kept"], libraries, result, current_eval = last
                model = result.model
                fits.append(result)
    timings["initial_fit"] = time.perf_counter() - t0
    steps, screens, added, added_keys = [], [], [], set()
    unpenalized = list(unpenalized)
    stopped = f"max_steps ({config.max_steps}) effects added"
    libs = libraries
    for step in range(1, config.max_steps + 1):
        t1 = time.perf_counter()
        effects = [e for e in _catalogue(libs, train, config, input_coordinates, model)
                   if e.key not in added_keys]
        say(f"step {step}: screening {len(effects)} candidate effects")

        refits: dict[str, FitResult] = {}

        def full_refit(effect, libs=libs, step=step, count=iter(range(1, len(effects) + 1))):
            say(f"step {step}: full refit with {effect.label} ({next(count)}/{len(effects)})")
            extended, names = libs.extend(effect)
            refits[effect.label] = _fit(train, extended, known, fit_config,
                                        unpenalized + names, anchor=anchor)
            return refits[effect.label]

        degenerate = _degeneracy(fits[-1], current_eval) is not None
        ranked = _screen(libs, model, effects, train, validation,
                         _screen_known(known, fits[-1]), fit_config, config, refit=full_refit,
                         degenerate=degenerate, fixed=unpenalized)
        screens.append([{k: v for k, v in d.items() if not k.startswith("_")} for d in ranked])
        accepted = None
        for cand in [d for d in ranked if d["significant"]][:config.max_tries]:
            effect = next(e for e in effects if e.label == cand["label"])
            trial_libs, names = libs.extend(effect)
            say(f"step {step}: refitting with {effect.label}")
            try:
                # the screen's full refit of this effect is this very fit (without eiv)
                result = (refits[effect.label] if eiv is None and effect.label in refits else
                          _fit(train, trial_libs, known, fit_config, unpenalized + names, eiv,
                               anchor=anchor))
            except InadmissibleError:
                verdict = f"rejected: {NO_ADMISSIBLE_REFIT}"
                cand.update(after_refit=verdict)
                screens[-1][ranked.index(cand)].update(after_refit=verdict)
                continue
            new_eval = ev(result.model)
            still = _degeneracy(result, new_eval) if degenerate else None
            verdict = _well_posed(result, fit_config) or (
                # on a degenerate model an effect is a step only where it makes the model
                # a physical one: residuals of the wrong dynamics fall for wrong reasons
                f"rejected: the model stays degenerate with it ({still})" if still else
                _improves(current_eval, new_eval, effect, libs.coordinates,
                          config.rollout_tolerance, config.residual_tolerance))
            learned = _live_terms(result.model)
            refit = {"coefficients": {nm: learned.get(nm, 0.0) for nm in names},
                     "dropped": [nm for nm in _live_terms(model)
                                 if nm not in learned and nm not in known]}
            if verdict != "accepted" and refit["dropped"]:
                verdict += f"; the refit dropped {', '.join(refit['dropped'])}"
            cand.update(after_refit=verdict, refit=refit)
            screens[-1][ranked.index(cand)].update(after_refit=verdict, refit=refit)
            say(f"step {step}: {effect.label}: {verdict}")
            if verdict == "accepted":
                accepted = (cand, effect, trial_libs, names, result, new_eval)
                break
        if accepted is None:
            tried = [d for d in ranked if "after_refit" in d]
            top = tried[0] if tried else (ranked[0] if ranked else None)
            if tried:
                stopped = (f"nothing missing: the significant candidates did not improve the "
                           f"refitted model on held-out data (first: {top['label']}: "
                           f"{top['after_refit']})")
            else:
                stopped = ("nothing missing: no candidate effect is significant"
                           + (f" (best: {top['label']}, held-out gain {top['gain']:.3g}; "
                              f"{top['reason']})" if top else ""))
            break
        best, effect, libs, names, result, new_eval = accepted
        unpenalized += names
        fits.append(result)
        new_model = result.model
        coefficient = best["refit"]["coefficients"]
        std = best.get("std", {})
        steps.append({
            "effect": effect.name, "coordinate": effect.coordinate,
            "description": effect.description, "kind": effect.kind,
            "coefficient": coefficient,
            "coefficient_std": std,
            "held_out_gain": best["gain"],
            "residual_rms_before": dict(zip(libs.coordinates, current_eval.residual_rms.tolist())),
            "residual_rms_after": dict(zip(libs.coordinates, new_eval.residual_rms.tolist())),
            "weak_residual_rms_before": dict(zip(libs.coordinates,
                                                 current_eval.weak_residual_rms.tolist())),
            "weak_residual_rms_after": dict(zip(libs.coordinates,
                                                new_eval.weak_residual_rms.tolist())),
            "rollout_rmse_before": dict(zip(libs.coordinates, current_eval.rollout_rmse.tolist())),
            "rollout_rmse_after": dict(zip(libs.coordinates, new_eval.rollout_rmse.tolist())),
            "band_time_before": current_eval.band_time, "band_time_after": new_eval.band_time,
            "admissibility": result.admissibility,
            "seconds": time.perf_counter() - t1,
        })
        added.append(effect.label)
        added_keys.add(effect.key)
        if repair and not repair["repaired"]:
            # the screen's full refits found what the widenings could not
            repair.update(repaired=True, by=f"step {len(steps)}: {effect.label}")
        model, current_eval = new_model, new_eval
    else:
        if config.max_steps == 0:
            stopped = "max_steps is 0: nothing screened"
    refinement: dict = {}
    if final_config.output_error.enabled:
        say("output-error refinement of the final model")
        t1 = time.perf_counter()
        model, current_eval, refinement, refined = _refine_final(
            train, measured, libs, known, final_config, unpenalized, eiv, model, current_eval,
            ev, config.rollout_tolerance, anchor)
        if refined is not None:
            fits.append(refined)
        timings["output_error"] = time.perf_counter() - t1
    _final_coefficients(steps, fits[-1] if refinement.get("kept") else None, model)
    final_fit = next((f for f in reversed(fits) if f.model is model), None)
    left = _degeneracy(final_fit, current_eval) if final_fit is not None else None
    if left is not None and stopped.startswith("nothing missing"):
        # nothing can be missing from a model that is not a physical one yet
        stopped = (f"the model is still degenerate ({left}); no effect lifted it, so "
                   f"nothing is claimed missing: {stopped[len('nothing missing: '):]}")
    timings["total"] = time.perf_counter() - t0
    say(f"done: {stopped}")
    return Diagnosis(steps=steps, initial=initial, final=model, initial_eval=initial_eval,
                     final_eval=current_eval, stopped_because=stopped, screens=screens,
                     added_effects=added, fits=fits, coordinates=tuple(libs.coordinates),
                     timings=timings, eiv=dict(eiv.info) if eiv is not None else {},
                     output_error=refinement, repair=repair)


def _screen_known(known: Mapping[str, float], result: FitResult) -> dict[str, float]:
    """The terms the screen holds on the right: ``known``, and the pivots of the fit's
    mass anchors at their fitted values (the anchor fixes them given the other terms; an
    effect screened against a free pivot could trade the scale away)."""
    out = dict(known)
    learned = _live_terms(result.model)
    for term in result.anchor_pivot.values():
        out[term] = learned.get(term, 0.0)
    return out


def _degeneracy(result: FitResult, evaluation: Evaluation) -> str | None:
    """Why a fitted model is no physical model to screen against, or None: not
    admissible, its mass matrix on the admissibility bound (least squares alone would take
    it singular), or every held-out rollout stopping."""
    why = _inadmissible(result)
    if why is not None:
        return why
    status = evaluation.rollout_status
    if status and all(s != "ok" for s in status):
        return f"every held-out rollout stops ({', '.join(sorted(set(status)))})"
    return None


def _inadmissible(result: FitResult) -> str | None:
    """The part of :func:`_degeneracy` the fit alone tells: not admissible, on the bound,
    or terms held only by the constraint."""
    adm = result.admissibility
    if adm and not adm.get("admissible", True):
        return (f"its mass matrix is not positive definite on the data (least eigenvalue "
                f"{adm['min_mass_eigenvalue']:.3g}) or its dissipation function gives power")
    if adm.get("on_bound"):
        return (f"its mass matrix sits on the admissibility bound (least eigenvalue "
                f"{adm['min_mass_eigenvalue']:.3g} = the margin): least squares alone would "
                f"take it singular")
    if adm.get("held_terms"):
        return (f"its terms {', '.join(adm['held_terms'])} are held only by the "
                f"admissibility constraint (their t-statistics are below t_min): the data "
                f"alone do not hold its kinetic energy up")
    return None


def dissipation_repairs(libs: Libraries, angles) -> list[tuple[str, Libraries]]:
    """The widenings of the declared libraries tried, in order, on a degenerate declared
    model: (what, libraries). A dissipation missing from the declaration is the usual
    cause: least squares then buys the missing force from q̇²·f(q) terms of L, which cancel
    the anchored inertia. Widening D, never L, adds no new way to cancel it."""
    # (the chain's rates involve every coordinate, so it needs no own rates on top)
    chain, own = _chain_widened(libs, angles), _own_rates_widened(libs)
    out = []
    if chain is not None:
        out.append(("the declared dissipation widened to the relative rates of the chain",
                    chain))
    if own is not None:
        out.append(("the declared dissipation widened to the own rate of every coordinate "
                    "it left out", own))
    return out


def _own_rates_widened(libs: Libraries) -> Libraries | None:
    """``libs`` with Rayleigh terms on the own rate q̇_i, at the powers declared, of each
    coordinate that no declared rate involves; None where every coordinate has one (or no
    Rayleigh library of rates was declared). A coordinate covered by a relative rate only
    (θ̇2 in θ̇2 − θ̇1) is covered: a chain's joints damp relative rates."""
    ray, n = libs.rayleigh, len(libs.coordinates)
    if ray is None or not hasattr(ray, "weights") or not len(ray.powers):
        return None
    terms = [(tuple(float(v) for v in w), int(p)) for w, p in zip(ray.weights, ray.powers)]
    bare = np.flatnonzero(~np.any(np.asarray(ray.weights) != 0, axis=0))
    if not len(bare):
        return None
    eye = np.eye(n)
    new = [(tuple(float(v) for v in eye[i]), p) for i in bare
           for p in sorted({p for _, p in terms})]
    return replace(libs, rayleigh=RayleighLibrary(libs.coordinates, terms=terms + new))


def _chain_widened(libs: Libraries, angles) -> Libraries | None:
    """``libs`` with Rayleigh terms on the relative rates of a chain (q̇_i − q̇_{i−1}, the
    rate of a joint between two links given in absolute angles) at the powers declared, or
    None where there is nothing to widen (one coordinate, not all angles, no Rayleigh
    library of rates, or those rates already there)."""
    ray, n = libs.rayleigh, len(libs.coordinates)
    if n < 2 or ray is None or not hasattr(ray, "weights") or not all(angles):
        return None
    terms = [(tuple(float(v) for v in w), int(p)) for w, p in zip(ray.weights, ray.powers)]
    eye = np.eye(n)
    chain = [tuple(float(v) for v in eye[i] - eye[i - 1]) for i in range(1, n)]
    have = set(terms) | {(tuple(-v for v in w), p) for w, p in terms}
    new = [(c, p) for c in chain for p in sorted({p for _, p in terms}) if (c, p) not in have]
    if not new:
        return None
    return replace(libs, rayleigh=RayleighLibrary(libs.coordinates, terms=terms + new))


def _regression_only(fit_config: FitConfig) -> FitConfig:
    """``fit_config`` without the output-error refinement and its likelihood tests."""
    off = replace(fit_config.output_error, enabled=False, swaps=False, add=False,
                  add_lagrangian=False, prune=False)
    return replace(fit_config, output_error=off)


def _refine_final(train, measured, libs: Libraries, known, fit_config: FitConfig,
                  unpenalized, eiv, model, model_eval, ev, tolerance: float, anchor=()):
    """The final libraries refit with the output-error refinement against ``measured``
    (None: ``train``'s q). The refined model replaces ``model`` when the refinement applied,
    its trajectories follow the training data over every stage up to whole trajectories
    (else the model still lacks something, and the output error of a wrong model is no
    better an estimate than the regression), and its held-out rollout error does not rise:
    the sum of per-coordinate ratios (as :func:`_improves`) by no more than ``tolerance``,
    or on no coordinate by more than that coordinate's measurement noise (differences the
    noisy validation data cannot resolve). Returns (model, its evaluation, report
    {applied, kept, reason?, cost, horizon, stages, rollout_rmse_before,
    rollout_rmse_after}, the refined fit or None)."""
    refined = _fit(train, libs, known, fit_config, unpenalized, eiv, measured, anchor)
    oe = refined.output_error
    report = {"applied": bool(oe.get("applied")), "kept": False,
              **{k: oe[k] for k in ("reason", "cost", "horizon", "stages", "swaps", "added",
                                    "pruned") if k in oe}}
    if not report["applied"]:
        return model, model_eval, report, None
    lost = [st for st in oe.get("stages", []) if not st["kept"]]
    if lost:
        report["reason"] = (f"its trajectories do not follow the training data over "
                            f"{lost[0]['horizon']:.3g} s windows (cost per sample "
                            f"{lost[0]['cost_per_sample']:.3g}): the model still lacks something")
        return model, model_eval, report, refined
    new_eval = ev(refined.model)
    rb, ra = model_eval.rollout_rmse, new_eval.rollout_rmse
    report["rollout_rmse_before"] = rb.tolist()
    report["rollout_rmse_after"] = ra.tolist()
    ratio = float(np.sum(ra / np.maximum(rb, 1e-300)))
    noise = np.asarray(oe.get("noise_q", np.zeros(rb.size)), dtype=float)
    unresolved = bool(np.all(ra - rb <= noise))
    if not (np.all(np.isfinite(ra)) and (ratio < rb.size * (1 + tolerance) or unresolved)):
        report["reason"] = (f"the refined model's held-out rollout error rose (Σ ratio "
                            f"{ratio:.3g}, by more than the noise)")
        return model, model_eval, report, refined
    report["kept"] = True
    return refined.model, new_eval, report, refined


def _final_coefficients(steps: list[dict], refined: FitResult | None, model) -> None:
    """Each step's effect as it stands in the final model: ``coefficient_final`` (and,
    where the output-error refinement was kept, its Gauss–Newton ``coefficient_std_final``)."""
    learned = _live_terms(model)
    for s in steps:
        s["coefficient_final"] = {nm: learned.get(nm, 0.0) for nm in s["coefficient"]}
        if refined is not None:
            s["coefficient_std_final"] = {nm: refined.coefficient_std.get(nm, 0.0)
                                          for nm in s["coefficient"]}
