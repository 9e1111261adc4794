"""The catalogue of candidate missing effects.

Each :class:`Effect` is a small set of extra regression columns on one coordinate (or a
pair), of one of three kinds, matching how it would enter the model:

* ``rayleigh``: terms of D, ``|w·q̇|^(n+1)/(n+1)`` given as (rate weights ``w``, power n):
  Coulomb (n = 0, force ``μ sign(q̇)``), viscous (n = 1), quadratic drag (n = 2, force
  ``c q̇|q̇|``), on one coordinate's rate or on the relative rate of two;
* ``force``: generalised forces ``f(q, q̇, u, t)`` on a coordinate (bias, stiffness, Stribeck
  excess friction, velocity coupling, periodic forcing, input saturation and delay);
* ``lagrangian``: extra terms of L (an undeclared inertia such as a motor armature,
  ``q̇_i²/2``).

Dissipative effects are Rayleigh terms, so the learned model stays a Lagrangian system with
a dissipation function; everything else is a force. Users add their own effects in config
as sympy expressions (:func:`user_effect`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

__all__ = ["Effect", "default_catalogue", "user_effect", "EFFECT_NAMES"]

EFFECT_NAMES = ("coulomb", "viscous", "quadratic_drag", "stribeck", "bias",
                "linear_stiffness", "cubic_stiffness", "position_trig", "relative_viscous",
                "relative_coulomb", "velocity_coupling", "extra_inertia", "periodic",
                "input_saturation", "input_delay", "back_emf")


@dataclass
class Effect:
    """One candidate missing effect.

    ``coordinate``: where it acts (``"x1-x2"`` for a relative rate); ``rayleigh``:
    (weights ``(n,)``, power) pairs; ``forces``: (coordinate, sympy expression) pairs;
    ``lagrangian``: sympy expressions; ``dissipative``: the coefficient must be positive
    to be physical (friction, drag), so a negative fit is rejected; ``needs_inputs``: the
    data inputs its columns read, the first being the input it modifies (an input effect:
    its anchor check is on that input's own force where the input's gain is known);
    ``variant``: what tells it apart from other versions of the same effect.
    """

    name: str
    coordinate: str
    description: str
    rayleigh: list[tuple[tuple[float, ...], int]] = field(default_factory=list)
    dissipation: list[sp.Expr] = field(default_factory=list)  # user D terms, any expression
    forces: list[tuple[str, sp.Expr]] = field(default_factory=list)
    lagrangian: list[sp.Expr] = field(default_factory=list)
    dissipative: bool = False
    needs_inputs: tuple[str, ...] = ()
    variant: str = ""

    @property
    def kind(self) -> str:
        if self.rayleigh or self.dissipation:
            return "rayleigh"
        return "force" if self.forces else "lagrangian"

    @property
    def label(self) -> str:
        return f"{self.name} on {self.coordinate}" + (f" ({self.variant})" if self.variant else "")

    @property
    def key(self) -> tuple[str, str, str]:
        """(name, coordinate, input modified): variants of one effect share it, and only
        one is added."""
        return self.name, self.coordinate, self.needs_inputs[0] if self.needs_inputs else ""

    @property
    def n_columns(self) -> int:
        return (len(self.rayleigh) + len(self.dissipation) + len(self.forces)
                + len(self.lagrangian))


def _unit(n: int, i: int, j: int | None = None) -> tuple[float, ...]:
    w = np.zeros(n)
    w[i] = 1.0
    if j is not None:
        w[j] = -1.0
    return tuple(float(v) for v in w)


def smoothed_abs(r: sp.Expr, eps: float) -> sp.Expr:
    """ε·log cosh(r/ε), written without overflow as ε(|x| + log(1 + e^{−2|x|}) − log 2),
    x = r/ε: a Rayleigh term whose force is μ·tanh(r/ε), Coulomb friction with the sign
    smoothed over |r| ≲ ε. Near-zero velocities estimated from noisy positions flip sign at
    random, which a sharp sign(·) turns into full-size noise in its column (and so shrinks
    the friction coefficient); the smoothed one does not. Tends to |r| as ε → 0."""
    e = sp.Float(eps)
    x = sp.Abs(r / e)
    return e * (x + sp.log(1 + sp.exp(-2 * x)) - sp.Float(np.log(2.0)))


def _coulomb_variants(name: str, coordinate: str, what: str, w: tuple[float, ...], rate: sp.Expr,
                      scale: float, smoothing: Sequence[float]) -> list[Effect]:
    out = [Effect(name, coordinate, f"Coulomb friction μ·sign({what})", rayleigh=[(w, 0)],
                  dissipative=True)]
    for f in smoothing:
        eps = max(float(f) * scale, 1e-9)
        out.append(Effect(name, coordinate, f"Coulomb friction μ·tanh({what}/{eps:.3g})",
                          dissipation=[smoothed_abs(rate, eps)], dissipative=True,
                          variant=f"smoothed, ε = {eps:.3g}"))
    return out


def default_catalogue(coordinates: Sequence[str], velocity_scale: Sequence[float],
                      input_coordinates: Mapping[str, str] | None = None,
                      input_scale: Mapping[str, float] | None = None,
                      delays: Sequence[int] = (1, 2, 3),
                      frequencies: Mapping[str, float] | None = None,
                      include: Sequence[str] | None = None,
                      coulomb_smoothing: Sequence[float] = (0.02, 0.05),
                      saturation_levels: Sequence[float] = (0.5, 0.8)) -> list[Effect]:
    """Every catalogue effect for ``coordinates``.

    ``velocity_scale`` ``(n,)``: a typical |q̇| per coordinate (RMS over the data), which
    sets the Stribeck velocity (10 % of it); ``input_coordinates``: {input name: the
    coordinate it drives}; ``input_scale``: {input: max |u|} (the saturation levels tried
    are ``saturation_levels`` times it, variants of one effect); ``delays``: input delays
    to try, in samples (the delayed copies must be data inputs named ``<u>_lag<d>``);
    ``frequencies``: {coordinate: residual spectrum peak [Hz]}
    for periodic forcing; ``include``: effect names to keep (default: all);
    ``coulomb_smoothing``: Coulomb friction is tried sharp and smoothed, with ε = these
    fractions of the velocity scale (variants of one effect; the held-out gain picks one).
    """
    coordinates = tuple(coordinates)
    n = len(coordinates)
    q = [sp.Symbol(c, real=True) for c in coordinates]
    qd = [sp.Symbol(f"{c}_dot", real=True) for c in coordinates]
    out: list[Effect] = []
    for i, c in enumerate(coordinates):
        e = _unit(n, i)
        vs = max(0.1 * float(velocity_scale[i]), 1e-6)
        out += _coulomb_variants("coulomb", c, f"{c}_dot", e, qd[i], float(velocity_scale[i]),
                                 coulomb_smoothing)
        out += [
            Effect("viscous", c, f"viscous damping b·{c}_dot", rayleigh=[(e, 1)],
                   dissipative=True),
            Effect("quadratic_drag", c, f"quadratic drag c·{c}_dot·|{c}_dot|",
                   rayleigh=[(e, 2)], dissipative=True),
            Effect("stribeck", c, f"stiction / Stribeck excess friction "
                   f"μ_s·sign({c}_dot)·exp(−({c}_dot/{vs:.3g})²)",
                   forces=[(c, -sp.sign(qd[i]) * sp.exp(-(qd[i] / sp.Float(vs)) ** 2))],
                   dissipative=True),
            Effect("bias", c, f"constant bias force on {c}", forces=[(c, sp.Integer(1))]),
            Effect("linear_stiffness", c, f"spring force −k·{c}", forces=[(c, -q[i])]),
            Effect("cubic_stiffness", c, f"nonlinear spring force −k·{c}³",
                   forces=[(c, -q[i] ** 3)]),
            Effect("position_trig", c, f"position-dependent force a·sin({c}) + b·cos({c})",
                   forces=[(c, sp.sin(q[i])), (c, sp.cos(q[i]))]),
            Effect("extra_inertia", c, f"undeclared inertia (armature) J·{c}_dot²/2 in L",
                   lagrangian=[qd[i] ** 2 / 2]),
        ]
        for j, c2 in enumerate(coordinates):
            if j == i:
                continue
            out.append(Effect("velocity_coupling", c, f"force on {c} from {c2}_dot "
                              f"(non-symmetric damping)", forces=[(c, -qd[j])]))
            if j > i:
                rel = f"{c}-{c2}"
                out.append(Effect("relative_viscous", rel, f"viscous damping on {c}_dot − "
                                  f"{c2}_dot", rayleigh=[(_unit(n, i, j), 1)], dissipative=True))
                rate_scale = float(np.hypot(velocity_scale[i], velocity_scale[j]))
                out += _coulomb_variants("relative_coulomb", rel, f"{c}_dot − {c2}_dot",
                                         _unit(n, i, j), qd[i] - qd[j], rate_scale,
                                         coulomb_smoothing)
        if frequencies and c in frequencies:
            f = float(frequencies[c])
            t = sp.Symbol("t", real=True)
            w = sp.Float(2 * np.pi * f)
            out.append(Effect("periodic", c, f"periodic force at {f:.4g} Hz (residual "
                              f"spectrum peak)", forces=[(c, sp.sin(w * t)), (c, sp.cos(w * t))]))
    for u, c in (input_coordinates or {}).items():
        # Input effects are written as departures from the declared input term (k·(f(u) − u)
        # beside its gain g): they leave the input's steady gain alone, so they apply where
        # the gain is known (the anchor) as well as where it is learned, and add no scale
        # freedom. k/g is then the fraction of the input that saturates or is delayed.
        i = coordinates.index(c)
        us = sp.Symbol(u, real=True)
        u_max = float((input_scale or {}).get(u, 1.0)) or 1.0
        for level in sorted({float(f) * u_max for f in saturation_levels}):
            out.append(Effect("input_saturation", c, f"saturation of input {u}: "
                              f"k·({level:.3g}·tanh({u}/{level:.3g}) − {u})",
                              forces=[(c, sp.Float(level) * sp.tanh(us / sp.Float(level)) - us)],
                              needs_inputs=(u,), variant=f"{u}, level {level:.3g}"))
        for d in delays:
            lagged = sp.Symbol(f"{u}_lag{d}", real=True)
            out.append(Effect("input_delay", c, f"input {u} delayed by {d} sample(s): "
                              f"k·({u}_lag{d} − {u}), k/gain = the delayed fraction",
                              forces=[(c, lagged - us)], needs_inputs=(u, f"{u}_lag{d}"),
                              variant=f"{u}, {d} sample(s)"))
    for c in dict.fromkeys((input_coordinates or {}).values()):
        # one per driven coordinate: every actuator's back-EMF there is the same −k·q̇
        i = coordinates.index(c)
        out.append(Effect("back_emf", c, f"back-EMF of the actuator(s) on {c}: −k·{c}_dot",
                          forces=[(c, -qd[i])], dissipative=True))
    if include is not None:
        unknown = sorted(set(include) - set(EFFECT_NAMES))
        if unknown:
            raise ValueError(f"diagnose.effects: unknown effect(s) {unknown}; known: "
                             f"{list(EFFECT_NAMES)}")
        out = [e for e in out if e.name in include]
    return out


def user_effect(spec: Mapping, coordinates: Sequence[str]) -> Effect:
    """An effect from config: ``{name, coordinate, kind: force|lagrangian|rayleigh, expr |
    exprs, dissipative}``. Force expressions are in the coordinate symbols (``x``,
    ``x_dot``), input names and ``t``; Rayleigh ones are terms of D (functions of the
    velocities), one coefficient each."""
    for key in ("name", "coordinate", "kind"):
        if key not in spec:
            raise ValueError(f"diagnose.user_effects: each effect needs {key!r}; got {dict(spec)}")
    kind = spec["kind"]
    exprs = spec.get("exprs") or ([spec["expr"]] if "expr" in spec else [])
    if not exprs:
        raise ValueError(f"diagnose.user_effects[{spec['name']}]: give expr or exprs")
    coordinate = str(spec["coordinate"])
    if coordinate not in coordinates:
        raise ValueError(f"diagnose.user_effects[{spec['name']}].coordinate {coordinate!r} "
                         f"is not one of {list(coordinates)}")
    parsed = [sp.sympify(e, locals={s: sp.Symbol(s, real=True) for s in
                                    [*coordinates, *(f"{c}_dot" for c in coordinates), "t"]})
              for e in exprs]
    common = dict(name=str(spec["name"]), coordinate=coordinate,
                  description=str(spec.get("description", f"user effect {spec['name']}")),
                  dissipative=bool(spec.get("dissipative", False)))
    if kind == "force":
        return Effect(forces=[(coordinate, e) for e in parsed], **common)
    if kind == "lagrangian":
        return Effect(lagrangian=parsed, **common)
    if kind == "rayleigh":
        return Effect(dissipation=parsed, **{**common, "dissipative": True})
    raise ValueError(f"diagnose.user_effects[{spec['name']}].kind must be force, lagrangian "
                     f"or rayleigh, got {kind!r}")
