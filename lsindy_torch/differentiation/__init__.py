"""Derivative estimation for noisy measurements."""
from .base import Differentiator, estimate_derivatives, tuned_differentiators
from .kalman import KalmanRTS
from .savgol import SavitzkyGolay
from .spline import SmoothingSpline
from .tv import TotalVariation

DIFFERENTIATORS = {"savgol": SavitzkyGolay, "spline": SmoothingSpline, "tv": TotalVariation,
                   "kalman": KalmanRTS}



def from_config(section=None) -> tuple[Differentiator, bool]:
    """A run config's ``derivative`` section ``{name, smooth, <constructor options>}`` →
    ``(differentiator, smooth)``; ``smooth`` (default true) says whether the measured
    signals enter the regression smoothed (see :func:`estimate_derivatives`)."""
    d = dict(section or {"name": "savgol"})
    name = d.pop("name", "savgol")
    smooth = d.pop("smooth", True)
    if name not in DIFFERENTIATORS:
        raise ValueError(f"derivative.name must be one of {sorted(DIFFERENTIATORS)}, got {name!r}")
    if not isinstance(smooth, bool):
        raise ValueError(f"derivative.smooth must be true or false, got {smooth!r}")
    return DIFFERENTIATORS[name](**d), smooth


__all__ = ["from_config", "Differentiator", "SavitzkyGolay", "SmoothingSpline", "TotalVariation", "KalmanRTS",
           "estimate_derivatives", "tuned_differentiators", "DIFFERENTIATORS"]
