"""User-defined systems from a sympy (or string) Lagrangian.

Example — a damped mass on a spring (m = 2, k = 8, viscous b = 0.3)::

    SympySystem("spring", ["x"], "x_dot**2 - 4*x**2", dissipation="0.15*x_dot**2",
                initial_conditions={"q": [[0.5, 1.0]], "qd": [0.0]})

Expressions use the symbols of :func:`lsindy_torch.library.symbols.coordinate_symbols`
(``x``, ``x_dot``; ``t`` in ``external_force`` only). Strings are parsed with
``sympy.sympify`` with those symbols as locals, so YAML configs can give them (sympify
evaluates the text: parse trusted configs only).
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp

from .base import MechanicalSystem

__all__ = ["SympySystem"]


class SympySystem(MechanicalSystem):
    """A :class:`MechanicalSystem` from given ``L``, ``D`` and optional ``F_ext`` (no closed form).

    ``angles`` defaults to all False; ``initial_conditions`` to q ~ U[-1, 1], q̇ = 0.
    """

    def __init__(
        self,
        name: str,
        coordinates: Sequence[str],
        lagrangian: sp.Expr | str,
        dissipation: sp.Expr | str | float = 0,
        external_force: Sequence[sp.Expr | str] | None = None,
        angles: Sequence[bool] | None = None,
        params: dict | None = None,
        initial_conditions: dict | None = None,
    ) -> None:
        super().__init__(name, coordinates, lagrangian, dissipation, external_force,
                         angles, params, initial_conditions)
