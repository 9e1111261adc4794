"""Mechanical systems: the paper's four reference pendulums and user-defined sympy systems.

``make_system("double_pendulum", damping=(0.1, 0.1))`` builds a registered system by name;
:data:`SYSTEMS` maps names to classes.
"""
from __future__ import annotations

import inspect

from .base import TIME, MechanicalSystem, rayleigh_dissipation
from .cart_pendulum import CartPendulum
from .double_pendulum import DoublePendulum
from .generic import SympySystem
from .single_pendulum import SinglePendulum
from .spherical_pendulum import SphericalPendulum

__all__ = [
    "TIME", "MechanicalSystem", "SympySystem", "SinglePendulum", "CartPendulum",
    "DoublePendulum", "SphericalPendulum", "SYSTEMS", "make_system", "rayleigh_dissipation",
]

SYSTEMS: dict[str, type[MechanicalSystem]] = {
    "single_pendulum": SinglePendulum,
    "cart_pendulum": CartPendulum,
    "double_pendulum": DoublePendulum,
    "spherical_pendulum": SphericalPendulum,
}


def make_system(name: str, **params) -> MechanicalSystem:
    """The registered system ``name`` built with constructor arguments ``params``.

    Raises ValueError for an unknown name (listing the known ones) or an unknown
    parameter (naming it and listing the accepted ones).
    """
    if name not in SYSTEMS:
        raise ValueError(f"unknown system {name!r}; known systems: {', '.join(sorted(SYSTEMS))}")
    cls = SYSTEMS[name]
    accepted = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(f"unknown parameter(s) {', '.join(map(repr, unknown))} for system "
                         f"{name!r}; accepted: {', '.join(accepted)}")
    return cls(**params)
