"""Planar single pendulum (paper Table 1, first row).

Coordinate ``theta``: angle of a point mass ``m`` on a massless rod of length ``l``,
measured from the downward vertical::

    L = ½ m l² θ̇² + m g l cos θ          (defaults: 0.5 θ̇² + 9.81 cos θ)
    D = b |θ̇|^(n+1) / (n+1)              (defaults: viscous, b = 0.18 → 0.09 θ̇²)
    m l² θ̈ + m g l sin θ + ∂D/∂θ̇ = τ
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from ..library.symbols import coordinate_symbols
from .base import (MechanicalSystem, damping_coefficients, damping_orders, dissipative_forces,
                   rayleigh_dissipation)

__all__ = ["SinglePendulum"]


class SinglePendulum(MechanicalSystem):
    """Single pendulum; ``damping`` b (N·m·s for viscous), ``damping_kind`` see
    :func:`~lsindy_torch.systems.base.rayleigh_dissipation`."""

    def __init__(self, m: float = 1.0, l: float = 1.0, g: float = 9.81,
                 damping: float = 0.18, damping_kind: str | int = "viscous",
                 initial_conditions: dict | None = None) -> None:
        if m <= 0 or l <= 0:
            raise ValueError(f"SinglePendulum needs m > 0 and l > 0, got m={m}, l={l}")
        self.m, self.l, self.g = float(m), float(l), float(g)
        self.damping = damping_coefficients(damping, 1)
        self._n = damping_orders(damping_kind, 1)
        (th,), (thd,) = coordinate_symbols(("theta",))
        m_, l_, g_ = sp.Float(self.m), sp.Float(self.l), sp.Float(self.g)
        lagrangian = m_ * l_**2 * thd**2 / 2 + m_ * g_ * l_ * sp.cos(th)
        dissipation = rayleigh_dissipation([thd], self.damping, self._n)
        super().__init__(
            "single_pendulum", ("theta",), lagrangian, dissipation, angles=(True,),
            params={"m": self.m, "l": self.l, "g": self.g, "damping": self.damping[0],
                    "damping_kind": damping_kind},
            initial_conditions=initial_conditions,
        )

    def default_initial_conditions(self) -> dict:
        return {"q": [[-np.pi, np.pi]], "qd": [[0.0, 0.0]]}

    def closed_form_acceleration(self, q, qd, tau=None) -> np.ndarray:
        """``θ̈ = (τ − m g l sin θ − b sign(θ̇)|θ̇|^n) / (m l²)``, shape ``(..., 1)``."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        force = -self.m * self.g * self.l * np.sin(q) - dissipative_forces(qd, self.damping, self._n)
        if tau is not None:
            force = force + np.asarray(tau, dtype=np.float64)
        return force / (self.m * self.l**2)
