"""Spherical pendulum (paper Table 1, fourth row).

Coordinates ``theta`` (polar angle from the downward vertical) and ``phi`` (azimuth) of a
point mass ``m`` on a rod of length ``l``::

    L = ½ m l² (θ̇² + sin²θ φ̇²) + m g l cos θ      (defaults: 0.5 θ̇² + 0.5 sin²θ φ̇² + 9.81 cos θ)
    D = b_θ |θ̇|^(n+1)/(n+1) + b_φ |φ̇|^(n+1)/(n+1)  (defaults: 0.05 θ̇² + 0.05 φ̇²)

Equations of motion (Q: dissipative + applied generalised forces)::

    m l² θ̈ − m l² sin θ cos θ φ̇² + m g l sin θ     = Q_θ
    m l² (sin²θ φ̈ + 2 sin θ cos θ θ̇ φ̇)             = Q_φ

The φ equation is singular at the poles (sin θ = 0), hence the default initial state
starts away from them with azimuthal velocity π (from rest in φ it would stay planar).
``phi`` is marked as not an angle (``angles = (True, False)``): L does not depend on φ and
the paper's library uses it as a polynomial variable.
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from ..library.symbols import coordinate_symbols
from .base import (MechanicalSystem, damping_coefficients, damping_orders, dissipative_forces,
                   rayleigh_dissipation)

__all__ = ["SphericalPendulum"]


class SphericalPendulum(MechanicalSystem):
    """Spherical pendulum; ``damping`` = (b_θ, b_φ) or one value for both."""

    def __init__(self, m: float = 1.0, l: float = 1.0, g: float = 9.81, damping=(0.1, 0.1),
                 damping_kind="viscous", initial_conditions: dict | None = None) -> None:
        if m <= 0 or l <= 0:
            raise ValueError(f"SphericalPendulum needs m > 0 and l > 0, got m={m}, l={l}")
        self.m, self.l, self.g = float(m), float(l), float(g)
        self.damping = damping_coefficients(damping, 2)
        self._n = damping_orders(damping_kind, 2)
        (th, _phi), (thd, phid) = coordinate_symbols(("theta", "phi"))
        m_, l_, g_ = (sp.Float(v) for v in (self.m, self.l, self.g))
        lagrangian = (m_ * l_**2 * (thd**2 + sp.sin(th)**2 * phid**2) / 2
                      + m_ * g_ * l_ * sp.cos(th))
        super().__init__(
            "spherical_pendulum", ("theta", "phi"), lagrangian,
            rayleigh_dissipation([thd, phid], self.damping, self._n), angles=(True, False),
            params={"m": self.m, "l": self.l, "g": self.g, "damping": self.damping,
                    "damping_kind": damping_kind},
            initial_conditions=initial_conditions,
        )

    def default_initial_conditions(self) -> dict:
        return {"q": [[np.pi / 3, np.pi / 2], [0.0, 0.0]], "qd": [[0.0, 0.0], [np.pi, np.pi]]}

    def angular_momentum(self, q, qd) -> np.ndarray:
        """Vertical angular momentum ``p_φ = m l² sin²θ φ̇`` (conserved when b_φ = 0), ``(...)``."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        return self.m * self.l**2 * np.sin(q[..., 0])**2 * qd[..., 1]

    def closed_form_acceleration(self, q, qd, tau=None) -> np.ndarray:
        """``(θ̈, φ̈)`` from the equations above; ``(..., 2)``."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        m, l, g = self.m, self.l, self.g
        th, thd, phid = q[..., 0], qd[..., 0], qd[..., 1]
        s, c = np.sin(th), np.cos(th)
        Q = -dissipative_forces(qd, self.damping, self._n)
        if tau is not None:
            Q = Q + np.asarray(tau, dtype=np.float64)
        thdd = Q[..., 0] / (m * l**2) + s * c * phid**2 - (g / l) * s
        phidd = (Q[..., 1] / (m * l**2) - 2 * s * c * thd * phid) / s**2
        return np.stack([thdd, phidd], axis=-1)
