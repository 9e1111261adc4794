"""Savitzky–Golay smoothing and differentiation (local polynomial least squares)."""
from __future__ import annotations

import functools

import numpy as np
import scipy.fft
from scipy.ndimage import convolve1d

from .base import Differentiator

__all__ = ["SavitzkyGolay", "smooth_interp"]

# The GCV window search scores every odd window up to EXHAUSTIVE_WINDOW samples (so all
# of them, as before, for trajectories of up to 4 × that many samples: the range ends at
# S/4); above it a geometric grid of windows (ratio GRID_RATIO, closed by the range's last
# window), then every odd window between the neighbours of each grid point scoring within
# REFINE_TOL of the best (a flat stretch of the curve may hold its minimum anywhere). On a
# record of 1.3e5 samples the exhaustive scan smoothed with 16 000 windows of up to 32 000
# samples (O(S³): hours); the grid adds about 90. Past its minimum the GCV score of a
# fixed-degree smoother rises with the window, so the grid misses the minimum only where
# the curve dips sharply between two grid points: on the simulated signals of
# tests/test_differentiation.py and the multi-arm recordings the windows were the same.
EXHAUSTIVE_WINDOW = 401
GRID_RATIO = 1.05
REFINE_TOL = 1e-3
# windows of at least this many samples smooth by FFT convolution (the same interior
# values to rounding, O(S log S) instead of O(S·w)); shorter ones by scipy's direct one
FFT_WINDOW = 64


def _filters(window: int, order: int, deriv: int = 0
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the ``deriv``-th derivative with unit sample step: the central weights
    ``(window,)`` of ``mode="interp"``, and for its two ends the fit of a degree-``order``
    polynomial: ``V`` ``(window, order + 1)`` (the ``deriv``-th derivative of the basis at
    the window's samples, the basis on u = (i − m)/m ∈ [−1, 1] so that the fit is well
    conditioned) and the pseudo-inverse of the basis itself. O(window) memory; cached for
    the windows every trajectory's search scores."""
    if window <= EXHAUSTIVE_WINDOW:
        return _cached_filters(window, order, deriv)
    return _make_filters(window, order, deriv)


def _make_filters(window: int, order: int, deriv: int = 0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = max(window // 2, 1)
    u = (np.arange(window) - window // 2) / m
    powers = np.arange(order, -1, -1)  # np.vander's columns: u^order ... u^0
    V = np.vander(u, order + 1)
    # d^k/di^k u^p = p!/(p−k)! u^(p−k) / m^k  (u = (i − m)/m)
    falling = np.ones(order + 1)
    for k in range(deriv):
        falling *= np.maximum(powers - k, 0)
    Vd = falling * np.where(powers >= deriv, u[:, None] ** np.maximum(powers - deriv, 0), 0.0)
    Vd, fit = Vd / m ** deriv, np.linalg.pinv(V)
    # the central weights: the fitted polynomial's derivative at the window's centre, as a
    # convolution kernel (reversed): scipy.signal's savgol_coeffs without importing
    # scipy.signal (0.5 s of every cold start), and better conditioned than its raw powers
    return (Vd[window // 2] @ fit)[::-1].copy(), Vd, fit


_cached_filters = functools.lru_cache(maxsize=1024)(_make_filters)


def _fft_valid(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``(S − w + 1, ...)``: the "valid" part of the convolution of ``x`` ``(S, ...)`` with
    ``h`` ``(w,)`` along axis 0, by FFT (scipy.signal.fftconvolve's to rounding)."""
    S, w = x.shape[0], h.size
    n = scipy.fft.next_fast_len(S + w - 1, real=True)
    H = scipy.fft.rfft(h, n).reshape((-1,) + (1,) * (x.ndim - 1))
    full = scipy.fft.irfft(scipy.fft.rfft(x, n, axis=0) * H, n, axis=0)
    return full[w - 1:S]


def smooth_interp(x: np.ndarray, window: int, order: int, deriv: int = 0,
                  delta: float = 1.0) -> np.ndarray:
    """``savgol_filter(x, window, order, deriv, delta, axis=0, mode="interp")`` to rounding
    where scipy's own weights are (the GCV search's smoother, and the derivatives): the central weights by direct
    convolution, or by FFT for long windows, and the ends by polynomial fits evaluated
    in one product (scipy fits each end of each signal with ``polyfit``); several times
    faster on short trajectories, O(S log S) on long ones. ``x``: ``(S, ...)``."""
    S, m = x.shape[0], window // 2
    if window > S:
        raise ValueError(f"window {window} is longer than the signal ({S} samples)")
    h, V, fit = _filters(window, order, deriv)
    if window < FFT_WINDOW or S < 2 * window:
        out = convolve1d(x, h, axis=0, mode="constant")
    else:
        out = np.empty_like(x, dtype=np.float64)
        out[m:S - m] = _fft_valid(x, h)
    out[:m] = np.tensordot(V[:m], np.tensordot(fit, x[:window], axes=(1, 0)), axes=(1, 0))
    out[S - m:] = np.tensordot(V[window - m:], np.tensordot(fit, x[S - window:], axes=(1, 0)),
                               axes=(1, 0))
    return out / delta ** deriv if deriv else out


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
        hi = max(self.order + 3, S // 4)
        lo = self.order + 3 + (self.order + 3 + 1) % 2
        full = list(range(lo, min(hi, EXHAUSTIVE_WINDOW) + 1, 2))
        grid: list[int] = []
        w = float(full[-1]) if full else float(lo)
        while full:
            w *= GRID_RATIO
            k = int(round(w)) | 1
            if k > hi:
                break
            if k > (grid[-1] if grid else full[-1]):
                grid.append(k)
        if full and hi - (hi + 1) % 2 > (grid[-1] if grid else full[-1]):
            grid.append(hi - (hi + 1) % 2)  # the range's last odd window closes the grid
        scores = {w: self._gcv(x, w) for w in full + grid}
        best = self._best(scores)
        if best is None:
            raise ValueError(f"trajectory of {S} samples is too short for a Savitzky–Golay "
                             f"window of order {self.order}")
        # every odd window between the neighbours of each grid point that scores within
        # REFINE_TOL of the best (a flat stretch of the curve can hold its minimum anywhere)
        cand = full + grid
        near = [i for i, w in enumerate(cand) if w in grid
                and scores[w] <= (1 + REFINE_TOL) * scores[best]]
        for i in near:
            upper = cand[i + 1] if i + 1 < len(cand) else cand[i]
            for w in range(cand[i - 1] + 2, upper, 2):
                if w not in scores:
                    scores[w] = self._gcv(x, w)
        return self._best(scores)

    @staticmethod
    def _best(scores: dict[int, float]) -> int | None:
        """The window of the lowest score, the shortest on ties (the scan's first)."""
        best, best_score = None, np.inf
        for w in sorted(scores):
            if scores[w] < best_score:
                best, best_score = w, scores[w]
        return best

    def _gcv(self, x: np.ndarray, w: int) -> float:
        """GCV score RSS / (1 − h₀)² of window ``w`` (h₀: the filter's central weight)."""
        smooth = smooth_interp(x, w, self.order)
        h0 = float(_filters(w, self.order)[0][w // 2])
        rss = float(np.mean((x - smooth) ** 2))
        return rss / (1.0 - h0) ** 2

    def tuned(self, t, x):
        return SavitzkyGolay(window=self.window_for(x), order=self.order)

    def smooth_and_differentiate(self, t, x):
        dt = float(np.median(np.diff(t)))
        w = self.window_for(x)
        x = np.asarray(x, dtype=np.float64)
        return tuple(smooth_interp(x, w, self.order, d, dt) for d in (0, 1, 2))
