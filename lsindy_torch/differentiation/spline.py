"""Smoothing splines: a cubic spline minimising Σ (x_i − s(t_i))² + λ ∫ s''(t)² dt per channel.

λ is chosen per trajectory and channel by generalised cross-validation (scipy's
``make_smoothing_spline`` with ``lam=None``) unless set; derivatives are those of the spline,
so non-uniform time stamps are handled exactly.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import make_smoothing_spline

from .base import Differentiator

__all__ = ["SmoothingSpline"]


class SmoothingSpline(Differentiator):
    """``lam=None``: GCV per channel; a number: the same λ everywhere (in units of the
    signal² · s³, since the penalty integrates s''² over time)."""

    def __init__(self, lam: float | None = None):
        if lam is not None and lam < 0:
            raise ValueError(f"derivative.lam must be non-negative, got {lam}")
        self.lam = lam

    def smooth_and_differentiate(self, t, x):
        if x.shape[0] < 5:
            raise ValueError(f"a smoothing spline needs at least 5 samples, got {x.shape[0]}")
        out = np.empty((3,) + x.shape)
        for c in range(x.shape[1]):
            spline = make_smoothing_spline(t, x[:, c], lam=self.lam)
            out[0, :, c] = spline(t)
            out[1, :, c] = spline.derivative(1)(t)
            out[2, :, c] = spline.derivative(2)(t)
        return out[0], out[1], out[2]
