"""Pendulum on a cart (paper Table 1, second row).

Coordinates ``x`` (cart position, cart mass ``M``) and ``theta`` (pendulum angle from the
downward vertical, point mass ``m`` on a rod of length ``l``)::

    L = ½ (M+m) ẋ² + m l ẋ θ̇ cos θ + ½ m l² θ̇² + m g l cos θ
        (defaults: 0.75 ẋ² + 0.5 ẋ θ̇ cos θ + 0.25 θ̇² + 4.905 cos θ)
    D = Σ_j b_j |q̇_j|^(n+1)/(n+1)       (defaults: 0.25 ẋ² + 0.25 θ̇²)

Equations of motion::

    (M+m) ẍ + m l cos θ θ̈ − m l sin θ θ̇² = τ_x − ∂D/∂ẋ
    m l cos θ ẍ + m l² θ̈ + m g l sin θ   = τ_θ − ∂D/∂θ̇
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from ..library.symbols import coordinate_symbols
from .base import (MechanicalSystem, damping_coefficients, damping_orders, dissipative_forces,
                   rayleigh_dissipation)

__all__ = ["CartPendulum"]


class CartPendulum(MechanicalSystem):
    """Cart pendulum; ``damping`` = (b_x, b_θ) or one value for both."""

    def __init__(self, M: float = 1.0, m: float = 0.5, l: float = 1.0, g: float = 9.81,
                 damping=(0.5, 0.5), damping_kind="viscous",
                 initial_conditions: dict | None = None) -> None:
        if M <= 0 or m <= 0 or l <= 0:
            raise ValueError(f"CartPendulum needs M, m, l > 0, got M={M}, m={m}, l={l}")
        self.M, self.m, self.l, self.g = float(M), float(m), float(l), float(g)
        self.damping = damping_coefficients(damping, 2)
        self._n = damping_orders(damping_kind, 2)
        (x, th), (xd, thd) = coordinate_symbols(("x", "theta"))
        M_, m_, l_, g_ = (sp.Float(v) for v in (self.M, self.m, self.l, self.g))
        lagrangian = ((M_ + m_) * xd**2 / 2 + m_ * l_ * xd * thd * sp.cos(th)
                      + m_ * l_**2 * thd**2 / 2 + m_ * g_ * l_ * sp.cos(th))
        super().__init__(
            "cart_pendulum", ("x", "theta"), lagrangian,
            rayleigh_dissipation([xd, thd], self.damping, self._n), angles=(False, True),
            params={"M": self.M, "m": self.m, "l": self.l, "g": self.g, "damping": self.damping,
                    "damping_kind": damping_kind},
            initial_conditions=initial_conditions,
        )

    def default_initial_conditions(self) -> dict:
        """x = 0, θ ~ U[−π, π], ẋ ~ U[−1, 1], θ̇ = 0.

        The paper starts the cart at rest (ẋ = 0). But ``d/dt ∂L/∂ẋ = −b_x ẋ`` makes
        ``p_x + b_x x`` (``p_x = (M+m)ẋ + m l θ̇ cos θ``) constant, and zero on EVERY
        trajectory started at rest at x = 0: the data then satisfy an extra identity and
        the sparse regression finds a different, equally exact model. A random initial cart
        velocity breaks it; pass ``initial_conditions`` for the paper's protocol.
        """
        return {"q": [[0.0, 0.0], [-np.pi, np.pi]], "qd": [[-1.0, 1.0], [0.0, 0.0]]}

    def closed_form_acceleration(self, q, qd, tau=None) -> np.ndarray:
        """Solve the 2×2 equations of motion by Cramer's rule; ``(..., 2)``."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        th, thd = q[..., 1], qd[..., 1]
        M, m, l, g = self.M, self.m, self.l, self.g
        c, s = np.cos(th), np.sin(th)
        Q = -dissipative_forces(qd, self.damping, self._n)
        if tau is not None:
            Q = Q + np.asarray(tau, dtype=np.float64)
        # [[a11, a12], [a12, a22]] [ẍ, θ̈] = [r1, r2]
        a11, a12, a22 = (M + m) * np.ones_like(th), m * l * c, m * l**2 * np.ones_like(th)
        r1 = Q[..., 0] + m * l * s * thd**2
        r2 = Q[..., 1] - m * g * l * s
        det = a11 * a22 - a12**2
        xdd = (r1 * a22 - a12 * r2) / det
        thdd = (a11 * r2 - a12 * r1) / det
        return np.stack([xdd, thdd], axis=-1)
