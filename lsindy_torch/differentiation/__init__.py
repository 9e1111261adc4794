"""Derivative estimation for noisy measurements."""
from .base import Differentiator, estimate_derivatives
from .kalman import KalmanRTS
from .savgol import SavitzkyGolay
from .spline import SmoothingSpline
from .tv import TotalVariation

DIFFERENTIATORS = {"savgol": SavitzkyGolay, "spline": SmoothingSpline, "tv": TotalVariation,
                   "kalman": KalmanRTS}

__all__ = ["Differentiator", "SavitzkyGolay", "SmoothingSpline", "TotalVariation", "KalmanRTS",
           "estimate_derivatives", "DIFFERENTIATORS"]
