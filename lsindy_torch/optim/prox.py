"""Proximal operator of the (weighted) L1 norm and the norm itself.

For g(x) = Σ_i w_i |x_i| with w_i ≥ 0, the proximal operator with step t is

    prox_{t g}(x)_i = argmin_u  ½(u − x_i)² + t w_i |u|
                    = sign(x_i) · max(|x_i| − t w_i, 0),

the soft-threshold (shrinkage) operator. Entries with w_i = 0 pass through unchanged,
which is how known or unpenalised terms stay unshrunk.
"""
from __future__ import annotations

from typing import Union

import torch
from torch import Tensor

__all__ = ["soft_threshold", "l1_norm"]

Weight = Union[float, Tensor]


def soft_threshold(x: Tensor, t: Weight) -> Tensor:
    """Soft-threshold ``sign(x) · max(|x| − t, 0)``.

    Args:
        x: any shape ``(...)``.
        t: threshold ≥ 0, a Python scalar or a tensor broadcastable to ``x``
            (a per-entry threshold such as ``step · w`` for a weighted L1).

    Returns:
        A new tensor of ``x``'s shape and dtype; entries with ``|x| ≤ t`` are exactly 0.
    """
    # x − clamp(x, −t, t) equals sign(x)·max(|x| − t, 0) value for value (exact zeros for
    # |x| ≤ t, x − t or x + t otherwise, x itself where t = 0) in 2 kernels instead of 4.
    if isinstance(t, Tensor):
        return x - torch.clamp(x, -t, t)
    return x - x.clamp(-t, t)


def l1_norm(x: Tensor, w: Weight = 1.0) -> Tensor:
    """Weighted L1 norm ``Σ_i w_i |x_i|`` as a 0-d tensor.

    Args:
        x: any shape ``(...)``.
        w: weight ≥ 0, a scalar or a tensor broadcastable to ``x``.
    """
    if isinstance(w, Tensor):
        return (w * x.abs()).sum()
    # Scalar weight: one multiply on the 0-d sum instead of an n-element product.
    return x.abs().sum() * w
