"""Savitzky–Golay smoothing and differentiation (local polynomial least squares)."""
from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from .base import Differentiator

__all__ = ["SavitzkyGolay"]


class SavitzkyGolay(Differentiator):
    """Local polynomial fits of degree ``order`` over ``window`` samples (odd).

    ``window=None`` picks the window from the data: the odd length in [order+3, S/4] that
    minimises a generalised cross-validation score of the smoothed signal (GCV of a linear
    smoother, RSS / (1 − tr(H)/S)², with tr(H)/S ≈ h₀ the central weight of the filter).
    Assumes uniform sampling: the step is the median of ``diff(t)``.
    """

    def __init__(self, window: int | None = None, order: int = 3):
        if window is not None and (window < order + 2 or window % 2 == 0):
            raise ValueError(f"derivative.window must be odd and > order+1, got {window}")
        self.window, self.order = window, order

    def window_for(self, x: np.ndarray) -> int:
        S = x.shape[0]
        if self.window is not None:
            if self.window > S:
                raise ValueError(f"derivative.window={self.window} is longer than the "
                                 f"trajectory ({S} samples)")
            return self.window
        best, best_score = None, np.inf
        hi = max(self.order + 3, S // 4)
        for w in range(self.order + 3 + (self.order + 3 + 1) % 2, hi + 1, 2):
            smooth = savgol_filter(x, w, self.order, axis=0, mode="interp")
            h0 = savgol_filter(np.eye(w)[w // 2], w, self.order, mode="interp")[w // 2]
            rss = float(np.mean((x - smooth) ** 2))
            score = rss / (1.0 - h0) ** 2
            if score < best_score:
                best, best_score = w, score
        if best is None:
            raise ValueError(f"trajectory of {S} samples is too short for a Savitzky–Golay "
                             f"window of order {self.order}")
        return best

    def tuned(self, t, x):
        return SavitzkyGolay(window=self.window_for(x), order=self.order)

    def smooth_and_differentiate(self, t, x):
        dt = float(np.median(np.diff(t)))
        w = self.window_for(x)
        f = lambda d: savgol_filter(x, w, self.order, deriv=d, delta=dt, axis=0, mode="interp")
        return f(0), f(1), f(2)
