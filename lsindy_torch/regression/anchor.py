"""Anchoring the scale of L by a mean generalised mass instead of one known coefficient.

Passive data fix L only up to a scale. Fixing one kinetic coefficient (``known``) works when
no other library term can imitate that term on the data. When the data visit only part of a
coordinate's range, one can: on the paper's spherical pendulum (polar angle in about
[0.3, π/2]) a mix of θ̇² sin θ, θ̇² cos θ, θ̇² sin²θ, θ̇² sin θ cos θ equals −0.25 θ̇² to
about 2 % there, so "0.5 θ̇² fixed" no longer fixes anything and noise picks a model scaled
by 0.4–0.5, or the trivial L ≈ 0.

A mass anchor fixes instead the mean over the data of one diagonal entry of the mass matrix,

    (1/N) Σ_samples ∂²L/∂q̇_i²(q, q̇) = m_i,      i.e.   Σ_k a_k c_k = m_i,
    a_k = (1/N) Σ_samples ∂²φ_k/∂q̇_i²,

which every imitation of the kinetic energy has to respect, however the library writes it.
The constraint is linear, so one term (the pivot p, a_p ≠ 0) is solved for,
c_p = (m_i − Σ_{k≠p} a_k c_k) / a_p, and the regression keeps its form with transformed
columns: Θc = Θ T c' with c'_p = m_i / a_p fixed (a known term of the transformed problem)
and T = I − e_p (a − a_p e_p)ᵀ / a_p. On the normal equations that is G' = TᵀGT, b' = Tᵀb;
coefficients map back as c = T c'.

Several anchors (one per coordinate, A c = m with pivots P) work the same way, with
c_P = A_PP⁻¹ (m − A_F c_F). One fixes the scale; one per coordinate also rules out the
degenerate Lagrangians of a single combination X(q) (singular mass matrix), whose
Euler–Lagrange residual on coordinate i is ∂X/∂q_i times that of X, so they fit whenever
X's equation does: the cart pendulum's centre of mass, x + (m l / (M + m)) sin θ, moves
as a free damped particle, and L = ½ (M + m) Ẋ² explains the data once noise hides gravity
in the θ rows.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import torch

from ..errors import UserError
from ..library.base import Library, jvp
from ..library.parts import per_part
from .euler_lagrange import NormalEquations

__all__ = ["MassAnchor", "AnchorTransform", "as_anchors", "mass_row", "mass_anchors_from"]


@dataclass(frozen=True)
class MassAnchor:
    """The mean of ∂²L/∂q̇_i² over the data equals ``value`` for coordinate ``coordinate``.

    ``pivot``: the Lagrangian term solved from the constraint (it is always in the model);
    None takes ``<coordinate>_dot**2`` when the library has it, else the velocity-quadratic
    term with the largest |a_k|.
    """

    coordinate: str
    value: float
    pivot: str | None = None

    def describe(self) -> str:
        return f"mean ∂²L/∂{self.coordinate}_dot² = {self.value:.6g}"


def mass_row(library: Library, segments: Sequence, index: int, chunk_size: int = 100_000,
             dtype=torch.float64, device="cpu") -> torch.Tensor:
    """``(p,)``: a_k, the mean over every sample of every segment of ∂²φ_k/∂q̇_i²
    (i = ``index``), by a nested jvp along the unit velocity e_i."""
    total, count = None, 0
    for seg in segments:
        q_all, qd_all = seg.flat("q"), seg.flat("qd")
        for start in range(0, q_all.shape[0], chunk_size):
            q = torch.as_tensor(q_all[start:start + chunk_size], dtype=dtype, device=device)
            qd = torch.as_tensor(qd_all[start:start + chunk_size], dtype=dtype, device=device)
            e = torch.zeros_like(qd)
            e[:, index] = 1.0

            def summed(lib, q=q, qd=qd, e=e):
                first = lambda v: jvp(lambda w: lib(q, w), (v,), (e,))[1]
                return jvp(first, (qd,), (e,))[1].sum(0)

            second = per_part(library, f"mass_row_{index}", summed, (q, qd))
            total = second if total is None else total + second
            count += q.shape[0]
    return total / max(count, 1)


def mass_anchors_from(anchor_cfg: Mapping) -> list[MassAnchor]:
    """``anchor={mass: {<coordinate>: <mean mass>}, pivot: <term> | {<coordinate>: <term>}}``
    as mass anchors (one per listed coordinate)."""
    masses, pivot = anchor_cfg.get("mass"), anchor_cfg.get("pivot")
    extra = sorted(set(anchor_cfg) - {"mass", "pivot"})
    if not isinstance(masses, Mapping) or not masses or extra:
        raise UserError("anchor: a mass anchor is anchor={mass: {<coordinate>: <mean mass>}} "
                         "(e.g. anchor='{mass: {x: 1.5}}'), optionally with pivot: <term>"
                         + (f"; unknown key(s) {extra}" if extra else ""))
    out = []
    for c, v in masses.items():
        try:
            value = float(v)
        except (TypeError, ValueError):
            raise UserError(f"anchor.mass.{c} must be a number (a mean generalised mass), "
                             f"got {v!r}") from None
        out.append(MassAnchor(str(c), value, pivot.get(c) if isinstance(pivot, Mapping)
                              else pivot))
    return out


def as_anchors(anchor) -> tuple[MassAnchor, ...]:
    """A MassAnchor, a sequence of them, or None as a tuple (one per coordinate)."""
    if anchor is None:
        return ()
    anchors = (anchor,) if isinstance(anchor, MassAnchor) else tuple(anchor)
    coords = [a.coordinate for a in anchors]
    if len(set(coords)) != len(coords):
        raise ValueError(f"anchor: one mass per coordinate, got {coords}")
    return anchors


@dataclass
class AnchorTransform:
    """The column transform of k mass anchors over all m = p + h + f columns.

    ``A`` ``(k, m)``: constraint rows (zero on Rayleigh and force columns), A c = masses;
    ``pivots``: the k columns solved for; ``values`` ``(k,)``: their fixed values
    c'_P = A_PP⁻¹ masses in transformed coordinates; ``T`` ``(m, m)``: c = T c', identity
    except the pivot rows, T[P, F] = −A_PP⁻¹ A_F and T[P, P] = I.
    """

    anchors: tuple[MassAnchor, ...]
    A: torch.Tensor
    pivots: list[int]
    values: torch.Tensor
    T: torch.Tensor

    @classmethod
    def build(cls, anchor, lagrangian: Library, n_columns: int, segments: Sequence,
              coordinates: Sequence[str], chunk_size: int = 100_000, dtype=torch.float64,
              device="cpu") -> "AnchorTransform":
        anchors = as_anchors(anchor)
        names = lagrangian.names
        rows, pivots = [], []
        for anc in anchors:
            if anc.coordinate not in coordinates:
                raise ValueError(f"anchor: mass of {anc.coordinate!r}, which is not a "
                                 f"coordinate (coordinates: {list(coordinates)})")
            if not anc.value > 0:
                raise ValueError(f"anchor: a mean mass must be positive, got {anc.value}")
            i = list(coordinates).index(anc.coordinate)
            a = torch.zeros(n_columns, dtype=dtype, device=device)
            row = mass_row(lagrangian, segments, i, chunk_size, dtype, device)
            a[:len(lagrangian)] = row
            if anc.pivot is not None:
                if anc.pivot not in names:
                    raise ValueError(f"anchor: pivot {anc.pivot!r} is not a Lagrangian term of "
                                     f"the (cleaned) library")
                pivot = names.index(anc.pivot)
            elif f"{anc.coordinate}_dot**2" in names:
                pivot = names.index(f"{anc.coordinate}_dot**2")
            else:
                pivot = int(torch.argmax(row.abs()))
            scale = float(row.abs().max()) if row.numel() else 0.0
            if not abs(float(a[pivot])) > 1e-8 * max(scale, 1e-300):
                raise ValueError(f"anchor: the pivot {names[pivot]!r} has no second derivative "
                                 f"in {anc.coordinate}_dot on the data, so it cannot carry the "
                                 f"mass")
            if pivot in pivots:
                raise ValueError(f"anchor: two masses pivot on {names[pivot]!r}")
            rows.append(a)
            pivots.append(pivot)
        A = torch.stack(rows)
        masses = torch.tensor([anc.value for anc in anchors], dtype=dtype, device=device)
        App = A[:, pivots]
        values = torch.linalg.solve(App, masses)
        T = torch.eye(n_columns, dtype=dtype, device=device)
        T[pivots, :] = -torch.linalg.solve(App, A)
        T[torch.tensor(pivots)[:, None], torch.tensor(pivots)[None, :]] = torch.eye(
            len(pivots), dtype=dtype, device=device)
        return cls(anchors, A, pivots, values, T)

    def normal_equations(self, ne: NormalEquations) -> NormalEquations:
        """ΘᵀΘ, Θᵀy of the transformed columns Θ T (y and the row count unchanged)."""
        T = self.T.to(dtype=ne.gram.dtype, device=ne.gram.device)
        return NormalEquations(T.T @ ne.gram @ T, T.T @ ne.rhs, ne.yy, ne.n_rows)

    def coefficients(self, c_transformed: torch.Tensor) -> torch.Tensor:
        """Physical coefficients ``(m,)`` from transformed ones (c'_P = ``values``)."""
        return self.T.to(dtype=c_transformed.dtype, device=c_transformed.device) @ c_transformed
