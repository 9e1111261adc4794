"""Sympy symbols for generalised coordinates, shared by systems, libraries and models.

A coordinate named ``theta`` has position symbol ``theta`` and velocity symbol
``theta_dot`` (both real). Every sympy expression in the package (true Lagrangians,
library terms, learned models) is written in these symbols, so expressions from
different places compare and substitute directly.
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp

__all__ = ["coordinate_symbols", "latex_symbol_names", "to_latex"]

_GREEK = {
    "alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "iota", "kappa",
    "lambda", "mu", "nu", "xi", "pi", "rho", "sigma", "tau", "upsilon", "phi", "chi", "psi",
    "omega",
}


def coordinate_symbols(names: Sequence[str]) -> tuple[list[sp.Symbol], list[sp.Symbol]]:
    """Position and velocity symbols for coordinates ``names``: ``([q_i], [q_i_dot])``."""
    q = [sp.Symbol(n, real=True) for n in names]
    qd = [sp.Symbol(f"{n}_dot", real=True) for n in names]
    return q, qd


def _latex_base(name: str) -> str:
    """``theta1`` -> ``\\theta_{1}``, ``x`` -> ``x``: a trailing number becomes a subscript."""
    head = name.rstrip("0123456789")
    index = name[len(head):]
    head = f"\\{head}" if head in _GREEK else head
    return f"{head}_{{{index}}}" if index else head


def latex_symbol_names(names: Sequence[str]) -> dict[sp.Symbol, str]:
    """``symbol_names`` for :func:`sympy.latex`: ``theta1_dot`` prints as ``\\dot{\\theta}_{1}``."""
    q, qd = coordinate_symbols(names)
    out: dict[sp.Symbol, str] = {}
    for n, s, sd in zip(names, q, qd):
        base = _latex_base(n)
        head, sep, sub = base.partition("_")
        out[s] = base
        out[sd] = f"\\dot{{{head}}}{sep}{sub}"
    return out


def to_latex(expr: sp.Expr, names: Sequence[str]) -> str:
    """LaTeX of ``expr`` with dotted velocities and Greek letters."""
    return sp.latex(expr, symbol_names=latex_symbol_names(names))
