"""lsindy_torch: sparse identification of Lagrangians and Rayleigh dissipation functions.

Public API::

    from lsindy_torch import (make_system, simulate, PolynomialTrigLibrary, RayleighLibrary,
                              fit, FitConfig, LagrangianModel, identify)
"""
from .version import __version__  # noqa: F401
