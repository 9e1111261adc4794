"""Rayleigh dissipation candidates ψ = |r|^(n+1)/(n+1) of velocity rates r = w·q̇.

Each term yields the generalised force −∂ψ/∂q̇ = −w·sign(r)|r|^n, a genuinely dissipative
force for a positive coefficient: n = 0 Coulomb (constant) friction, n = 1 viscous, n = 2
quadratic drag, n = 3 quartic. Rates are the velocities themselves (``"absolute"``), chain
joint rates q̇_1, q̇_2 − q̇_1, … (``"relative"``, a damper in a joint), both, or explicit
weight vectors.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import sympy as sp
import torch

from .base import Library
from .symbols import coordinate_symbols

__all__ = ["RayleighLibrary"]


def _rate_weights(n_dof: int, rates: str | Sequence[Sequence[float]]) -> np.ndarray:
    eye = np.eye(n_dof)
    chain = [eye[0]] + [eye[i] - eye[i - 1] for i in range(1, n_dof)]
    if isinstance(rates, str):
        if rates == "absolute":
            return eye
        if rates == "relative":
            return np.stack(chain)
        if rates == "both":
            return np.stack(list(eye) + chain[1:])
        raise ValueError(f"rayleigh.rates must be 'absolute', 'relative', 'both' or a list of "
                         f"weight vectors, got {rates!r}")
    w = np.asarray(rates, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != n_dof:
        raise ValueError(f"rayleigh.rates weight vectors must have length {n_dof}, got {w.shape}")
    return w


def _weight(c: float) -> sp.Number:
    """A rate weight as an exact sympy rational of its decimal value (0.5 -> 1/2), so the
    expression computes what :meth:`RayleighLibrary.evaluate` does with the float."""
    return sp.nsimplify(float(c), rational=True)


class RayleighLibrary(Library):
    """``h`` dissipation terms; ``evaluate(q, qd) -> (N, h)`` (``q`` is ignored).

    Term order: for each rate (in order), powers ``n`` in ``powers``.
    """

    def __init__(self, coordinates: Sequence[str], powers: Sequence[int] = (0, 1, 2, 3),
                 rates: str | Sequence[Sequence[float]] = "absolute",
                 terms: Sequence[tuple[Sequence[float], int]] | None = None):
        coordinates = tuple(coordinates)
        if terms is None:
            for n in powers:
                if int(n) != n or n < 0:
                    raise ValueError(f"rayleigh.powers must be non-negative integers, got {n}")
            W = _rate_weights(len(coordinates), rates)
            terms = [(w, int(n)) for w in W for n in powers]
        self.weights = np.array([np.asarray(w, dtype=np.float64) for w, _ in terms]).reshape(
            -1, len(coordinates))
        self.powers = np.array([int(n) for _, n in terms], dtype=np.int64)
        _, qd = coordinate_symbols(coordinates)
        exprs = []
        for w, n in zip(self.weights, self.powers):
            r = sp.Add(*[_weight(c) * v for c, v in zip(w, qd) if c != 0])
            base = r if (n + 1) % 2 == 0 else sp.Abs(r)
            exprs.append(base ** (n + 1) / (n + 1))
        super().__init__(coordinates, tuple(exprs))

    def evaluate(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        W = torch.as_tensor(self.weights, dtype=qd.dtype, device=qd.device)
        r = qd @ W.T  # (N, h)
        k = torch.as_tensor(self.powers + 1, dtype=qd.dtype, device=qd.device)
        even = torch.as_tensor((self.powers + 1) % 2 == 0, device=qd.device)
        # Even powers of r are smooth; writing them without abs keeps the derivative exact.
        base = torch.where(even, r, torch.abs(r))
        return base**k / k

    def subset(self, keep: Sequence[int]) -> "RayleighLibrary":
        keep = list(keep)
        return RayleighLibrary(self.coordinates, terms=[
            (self.weights[i], int(self.powers[i])) for i in keep])

    def to_spec(self) -> dict:
        return {"kind": "rayleigh", "coordinates": list(self.coordinates),
                "weights": self.weights.tolist(), "powers": self.powers.tolist()}

    @classmethod
    def from_spec(cls, spec: dict) -> "RayleighLibrary":
        return cls(spec["coordinates"], terms=list(zip(spec["weights"], spec["powers"])))
