"""Generalised-force candidates: effects that are neither in L nor in D.

Term j is a force ``f_j(q, q̇, u, t)`` acting on one coordinate ``c_j``, with a learned
coefficient ``F_j``. The Euler–Lagrange equations gain it on the right::

    d/dt ∂L/∂q̇_i − ∂L/∂q_i + ∂D/∂q̇_i = τ_i + Σ_{j: c_j = i} F_j f_j(q, q̇, u, t)

so in the regression Θ [C; E; F] = τ its column is ``−f_j`` on the rows of coordinate
``c_j`` and zero elsewhere. Typical terms: an actuator command with unknown gain (``u``),
a constant bias (``1``), a Stribeck friction curve, a force from a neighbouring velocity,
a periodic disturbance (``sin(2*pi*f*t)``). ``u`` are the measured input signals of
:class:`~lsindy_torch.data.trajectories.Trajectories` (``inputs`` names them, each a sympy
symbol) and ``t`` the sample time.
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp
import torch

from .base import sympy_to_torch
from .symbols import coordinate_symbols

__all__ = ["ForceLibrary", "TIME"]

TIME = sp.Symbol("t", real=True)


class ForceLibrary:
    """``k`` generalised-force terms over ``coordinates`` and input signals ``inputs``.

    ``terms``: ``(coordinate name, expression)`` pairs (expressions as sympy or strings in
    the coordinate symbols ``x``, ``x_dot``, the input names and ``t``).
    """

    def __init__(self, coordinates: Sequence[str], terms: Sequence[tuple[str, sp.Expr | str]] = (),
                 inputs: Sequence[str] = ()):
        self.coordinates = tuple(coordinates)
        self.inputs = tuple(inputs)
        q, qd = coordinate_symbols(self.coordinates)
        self.input_symbols = tuple(sp.Symbol(name, real=True) for name in self.inputs)
        clash = set(self.inputs) & ({str(s) for s in (*q, *qd)} | {"t"})
        if clash:
            raise ValueError(f"input names {sorted(clash)} clash with coordinate or time symbols")
        local = {str(s): s for s in (*q, *qd, *self.input_symbols)}
        local["t"] = TIME
        allowed = set(local.values())
        coords, exprs = [], []
        for coordinate, expr in terms:
            if coordinate not in self.coordinates:
                raise ValueError(f"force term on unknown coordinate {coordinate!r}; "
                                 f"coordinates: {list(self.coordinates)}")
            e = sp.sympify(expr, locals=local) if isinstance(expr, str) else sp.sympify(expr)
            unknown = e.free_symbols - allowed
            if unknown:
                raise ValueError(f"force term {expr!r} uses unknown symbols "
                                 f"{sorted(map(str, unknown))}; allowed: {sorted(local)}")
            coords.append(self.coordinates.index(coordinate))
            exprs.append(e)
        self.coordinate_index = tuple(coords)
        self.exprs = tuple(exprs)
        self._fn = sympy_to_torch(self.exprs, self.coordinates,
                                  extra=(*self.input_symbols, TIME)) if exprs else None

    # ---- names ---------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        """``"<expr> @ <coordinate>"``: the force and where it acts."""
        return [f"{e} @ {self.coordinates[c]}" for e, c in zip(self.exprs, self.coordinate_index)]

    def __len__(self) -> int:
        return len(self.exprs)

    @property
    def uses_inputs(self) -> bool:
        return any(e.free_symbols & set(self.input_symbols) for e in self.exprs)

    @property
    def uses_time(self) -> bool:
        return any(TIME in e.free_symbols for e in self.exprs)

    def index(self, name: str) -> int:
        names = self.names
        if name in names:
            return names.index(name)
        raise ValueError(f"force term {name!r} is not in the library; it has: {', '.join(names)}")

    # ---- values --------------------------------------------------------------------------
    def evaluate(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor | None = None,
                 t: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, k)`` force values; ``q, qd`` ``(N, n)``, ``u`` ``(N, n_u)``, ``t`` ``(N,)``."""
        if self._fn is None:
            return torch.zeros(*q.shape[:-1], 0, dtype=q.dtype, device=q.device)
        if self.inputs and u is None:
            if self.uses_inputs:
                raise ValueError(f"force terms use inputs {list(self.inputs)}: give u")
            u = torch.zeros(*q.shape[:-1], len(self.inputs), dtype=q.dtype, device=q.device)
        if t is None:
            if self.uses_time:
                raise ValueError("force terms depend on time t: give t")
            t = torch.zeros_like(q[..., 0])
        rest = [*(u.unbind(-1) if self.inputs else ()), t.expand(q.shape[:-1])]
        return self._fn(q, qd, *rest)

    def generalised_force(self, F: torch.Tensor, q: torch.Tensor, qd: torch.Tensor,
                          u: torch.Tensor | None = None, t: torch.Tensor | None = None
                          ) -> torch.Tensor:
        """``(N, n)``: Σ_j F_j f_j placed on each term's coordinate."""
        values = self.evaluate(q, qd, u, t) * F
        out = torch.zeros_like(q)
        return out.index_add(-1, torch.as_tensor(self.coordinate_index, device=q.device,
                                                  dtype=torch.long), values)

    def columns(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor | None = None,
                t: torch.Tensor | None = None) -> torch.Tensor:
        """Regression columns ``(N, n, k)``: ``−f_j`` on coordinate ``c_j``, 0 elsewhere."""
        values = self.evaluate(q, qd, u, t)
        out = torch.zeros(*q.shape, len(self), dtype=q.dtype, device=q.device)
        for j, c in enumerate(self.coordinate_index):
            out[..., c, j] = -values[..., j]
        return out

    def expressions_per_coordinate(self, F: Sequence[float]) -> list[sp.Expr]:
        """Σ_j F_j f_j on each coordinate, as sympy (zero where no term acts)."""
        out = [sp.Integer(0)] * len(self.coordinates)
        for f, e, c in zip(F, self.exprs, self.coordinate_index):
            if f != 0:
                out[c] = out[c] + sp.Float(float(f)) * e
        return out

    # ---- building ------------------------------------------------------------------------
    def extend(self, terms: Sequence[tuple[str, sp.Expr | str]]) -> "ForceLibrary":
        return ForceLibrary(self.coordinates, [*self.terms(), *terms], self.inputs)

    def terms(self) -> list[tuple[str, sp.Expr]]:
        return [(self.coordinates[c], e) for c, e in zip(self.coordinate_index, self.exprs)]

    def subset(self, keep: Sequence[int]) -> "ForceLibrary":
        all_terms = self.terms()
        return ForceLibrary(self.coordinates, [all_terms[i] for i in keep], self.inputs)

    def to_spec(self) -> dict:
        return {"kind": "forces", "coordinates": list(self.coordinates),
                "inputs": list(self.inputs),
                "terms": [[c, str(e)] for c, e in self.terms()]}

    @classmethod
    def from_spec(cls, spec: dict) -> "ForceLibrary":
        return cls(spec["coordinates"], [tuple(t) for t in spec["terms"]], spec.get("inputs", ()))
