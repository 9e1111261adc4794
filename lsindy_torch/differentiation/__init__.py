"""Derivative estimation for noisy measurements."""
from .base import Differentiator, estimate_derivatives
from .savgol import SavitzkyGolay

DIFFERENTIATORS = {"savgol": SavitzkyGolay}

__all__ = ["Differentiator", "SavitzkyGolay", "estimate_derivatives", "DIFFERENTIATORS"]
