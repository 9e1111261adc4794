"""Derivative estimation for noisy measurements."""
from .base import Differentiator, estimate_derivatives
from .savgol import SavitzkyGolay
from .spline import SmoothingSpline

DIFFERENTIATORS = {"savgol": SavitzkyGolay, "spline": SmoothingSpline}

__all__ = ["Differentiator", "SavitzkyGolay", "SmoothingSpline", "estimate_derivatives", "DIFFERENTIATORS"]
