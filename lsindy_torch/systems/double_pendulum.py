"""Planar double pendulum (paper Table 1, third row).

Coordinates ``theta1``, ``theta2``: ABSOLUTE angles of the two rods from the downward
vertical (point masses ``m1``, ``m2`` at rod ends, lengths ``l1``, ``l2``)::

    L = ½ (m1+m2) l1² θ̇1² + ½ m2 l2² θ̇2² + m2 l1 l2 θ̇1 θ̇2 (cos θ1 cos θ2 + sin θ1 sin θ2)
        + (m1+m2) g l1 cos θ1 + m2 g l2 cos θ2
    (defaults: θ̇1² + 0.5 θ̇2² + θ̇1θ̇2 cosθ1 cosθ2 + θ̇1θ̇2 sinθ1 sinθ2 + 19.62 cosθ1 + 9.81 cosθ2)

``cos(θ1 − θ2)`` is written expanded, as in Table 1. Damping acts on the absolute rates
(θ̇1, θ̇2) (``damping_rates="absolute"``, Table 1: 0.25 θ̇1² + 0.25 θ̇2²) or on the joint
rates (θ̇1, θ̇2 − θ̇1) (``"relative"``: a damper in each joint). Equations of motion, with
δ = θ1 − θ2 and Q the generalised dissipative + applied forces::

    (m1+m2) l1² θ̈1 + m2 l1 l2 cos δ θ̈2 + m2 l1 l2 sin δ θ̇2² + (m1+m2) g l1 sin θ1 = Q1
    m2 l1 l2 cos δ θ̈1 + m2 l2² θ̈2 − m2 l1 l2 sin δ θ̇1² + m2 g l2 sin θ2          = Q2
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from ..library.symbols import coordinate_symbols
from .base import (MechanicalSystem, damping_coefficients, damping_orders, dissipative_forces,
                   rayleigh_dissipation)

__all__ = ["DoublePendulum"]


class DoublePendulum(MechanicalSystem):
    """Double pendulum; ``damping`` = (b1, b2) or one value, ``damping_rates`` absolute|relative."""

    def __init__(self, m1: float = 1.0, m2: float = 1.0, l1: float = 1.0, l2: float = 1.0,
                 g: float = 9.81, damping=(0.5, 0.5), damping_kind="viscous",
                 damping_rates: str = "absolute", initial_conditions: dict | None = None) -> None:
        if min(m1, m2, l1, l2) <= 0:
            raise ValueError(f"DoublePendulum needs positive masses and lengths, got "
                             f"m1={m1}, m2={m2}, l1={l1}, l2={l2}")
        if damping_rates not in ("absolute", "relative"):
            raise ValueError(f"damping_rates must be 'absolute' or 'relative', got {damping_rates!r}")
        self.m1, self.m2, self.l1, self.l2, self.g = (float(v) for v in (m1, m2, l1, l2, g))
        self.damping_rates = damping_rates
        self.damping = damping_coefficients(damping, 2)
        self._n = damping_orders(damping_kind, 2)
        (t1, t2), (w1, w2) = coordinate_symbols(("theta1", "theta2"))
        m1_, m2_, l1_, l2_, g_ = (sp.Float(v) for v in (self.m1, self.m2, self.l1, self.l2, self.g))
        cos_delta = sp.cos(t1) * sp.cos(t2) + sp.sin(t1) * sp.sin(t2)
        # expand (products only, no trig rewriting): a sum of Table 1's monomials
        lagrangian = sp.expand((m1_ + m2_) * l1_**2 * w1**2 / 2 + m2_ * l2_**2 * w2**2 / 2
                               + m2_ * l1_ * l2_ * w1 * w2 * cos_delta
                               + (m1_ + m2_) * g_ * l1_ * sp.cos(t1) + m2_ * g_ * l2_ * sp.cos(t2))
        rates = [w1, w2] if damping_rates == "absolute" else [w1, w2 - w1]
        super().__init__(
            "double_pendulum", ("theta1", "theta2"), lagrangian,
            rayleigh_dissipation([w1, w2], self.damping, self._n, rates=rates), angles=(True, True),
            params={"m1": self.m1, "m2": self.m2, "l1": self.l1, "l2": self.l2, "g": self.g,
                    "damping": self.damping, "damping_kind": damping_kind,
                    "damping_rates": damping_rates},
            initial_conditions=initial_conditions,
        )

    def default_initial_conditions(self) -> dict:
        return {"q": [[-np.pi, np.pi], [-np.pi, np.pi]], "qd": [[0.0, 0.0], [0.0, 0.0]]}

    def _dissipative_generalised_forces(self, qd: np.ndarray) -> np.ndarray:
        """``−∂D/∂q̇`` ``(..., 2)``; relative rates r2 = θ̇2 − θ̇1 act on both angles."""
        if self.damping_rates == "absolute":
            return -dissipative_forces(qd, self.damping, self._n)
        rates = np.stack([qd[..., 0], qd[..., 1] - qd[..., 0]], axis=-1)
        f = dissipative_forces(rates, self.damping, self._n)
        return np.stack([-f[..., 0] + f[..., 1], -f[..., 1]], axis=-1)

    def closed_form_acceleration(self, q, qd, tau=None) -> np.ndarray:
        """Solve the 2×2 equations of motion by Cramer's rule; ``(..., 2)``."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        m1, m2, l1, l2, g = self.m1, self.m2, self.l1, self.l2, self.g
        t1, t2, w1, w2 = q[..., 0], q[..., 1], qd[..., 0], qd[..., 1]
        c, s = np.cos(t1 - t2), np.sin(t1 - t2)
        Q = self._dissipative_generalised_forces(qd)
        if tau is not None:
            Q = Q + np.asarray(tau, dtype=np.float64)
        a11 = (m1 + m2) * l1**2
        a12 = m2 * l1 * l2 * c
        a22 = m2 * l2**2
        r1 = Q[..., 0] - m2 * l1 * l2 * s * w2**2 - (m1 + m2) * g * l1 * np.sin(t1)
        r2 = Q[..., 1] + m2 * l1 * l2 * s * w1**2 - m2 * g * l2 * np.sin(t2)
        det = a11 * a22 - a12**2
        return np.stack([(r1 * a22 - a12 * r2) / det, (a11 * r2 - a12 * r1) / det], axis=-1)
