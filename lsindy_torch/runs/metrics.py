"""Comparing a learned model with a known truth.

The truth is given as sympy L and D, which need not be written in the library's own terms
(hygiene may have replaced cos² by sin², or dropped a total derivative). So the truth is first
*expressed in the library*: its Euler–Lagrange and dissipation columns are evaluated at random
states and regressed on the library's columns. Because hygiene leaves the columns linearly
independent, these coefficients are unique; a nonzero fit residual means the truth is not in
the span of the library, which is reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp
import torch

from ..library.base import ExpressionLibrary, Library
from ..regression.euler_lagrange import lagrangian_columns, rayleigh_columns
from ..regression.hygiene import random_states

__all__ = ["TruthInLibrary", "express_in_library", "support_metrics", "coefficient_errors",
           "coefficient_accuracy"]


@dataclass
class TruthInLibrary:
    """The truth's coefficients on the library terms and how well the library represents it.

    ``lagrangian`` / ``dissipation``: {term name: coefficient} (nonzero terms only);
    ``relative_residual``: ‖Θ c − θ_true‖ / ‖θ_true‖ over the random states (≈1e-12 when the
    truth lies in the library).
    """

    lagrangian: dict[str, float]
    dissipation: dict[str, float]
    relative_residual: float

    @property
    def representable(self) -> bool:
        return self.relative_residual < 1e-8


def express_in_library(lagrangian_true: sp.Expr, dissipation_true: sp.Expr,
                       lagrangian: Library, rayleigh: Library | None, angles,
                       n_states: int = 512, seed: int = 12345,
                       zero_tol: float = 1e-9) -> TruthInLibrary:
    """Coefficients of the true (L, D) in the (cleaned) libraries; see the module docstring."""
    coords = lagrangian.coordinates
    q, qd, qdd = random_states(coords, angles, max(n_states, 2 * len(lagrangian)), seed)
    target = lagrangian_columns(ExpressionLibrary(coords, [lagrangian_true]), q, qd, qdd)[..., 0]
    if dissipation_true != 0:
        target = target + rayleigh_columns(ExpressionLibrary(coords, [dissipation_true]),
                                           q, qd)[..., 0]
    blocks = [lagrangian_columns(lagrangian, q, qd, qdd)]
    if rayleigh is not None and len(rayleigh):
        blocks.append(rayleigh_columns(rayleigh, q, qd))
    theta = torch.cat(blocks, dim=-1).reshape(-1, sum(b.shape[-1] for b in blocks)).numpy()
    y = target.reshape(-1).numpy()
    coef, *_ = np.linalg.lstsq(theta, y, rcond=None)
    resid = float(np.linalg.norm(theta @ coef - y) / max(np.linalg.norm(y), 1e-300))
    big = np.abs(coef) > zero_tol * max(1.0, np.abs(coef).max())
    coef = np.where(big, coef, 0.0)
    p = len(lagrangian)
    lag = {n: float(c) for n, c in zip(lagrangian.names, coef[:p]) if c != 0}
    ray_names = rayleigh.names if rayleigh is not None else []
    dis = {n: float(c) for n, c in zip(ray_names, coef[p:]) if c != 0}
    return TruthInLibrary(lag, dis, resid)


def support_metrics(learned: dict[str, float], truth: dict[str, float]) -> dict[str, int]:
    """Counts of true positive, false positive and false negative terms."""
    ls, ts = {k for k, v in learned.items() if v != 0}, {k for k, v in truth.items() if v != 0}
    return {"true_positives": len(ls & ts), "false_positives": len(ls - ts),
            "false_negatives": len(ts - ls)}


def coefficient_errors(learned: dict[str, float], truth: dict[str, float]) -> dict[str, float]:
    """Relative error |ĉ − c| / |c| of every true term (a missing term counts as 1.0)."""
    return {k: abs(learned.get(k, 0.0) - v) / abs(v) for k, v in truth.items() if v != 0}


def coefficient_accuracy(learned: dict[str, float], truth: dict[str, float]) -> float:
    """The paper's Table 2/3 accuracy, made precise: 1 − ‖ĉ − c‖₂ / ‖c‖₂, clipped at 0.

    ĉ and c run over the union of learned and true terms (L and D together, a term absent
    from one side counts as 0), so it is the root of the coefficients' mean square error
    relative to that of the true coefficients; 1 means exact, 0 an error as large as the
    model itself.
    """
    keys = set(learned) | set(truth)
    err = sum((learned.get(k, 0.0) - truth.get(k, 0.0)) ** 2 for k in keys)
    ref = sum(v ** 2 for v in truth.values())
    return max(0.0, 1.0 - (err / ref) ** 0.5) if ref > 0 else float("nan")
