"""lsindy_torch: sparse identification of Lagrangians and Rayleigh dissipation functions.

Public API (the README's "Python API" section runs it end to end)::

    from lsindy_torch import (make_system, simulate, PolynomialTrigLibrary, RayleighLibrary,
                              fit, FitConfig, rollout)

* data: :func:`make_system`, :func:`simulate`, :func:`add_noise`, :func:`load_measured`,
  :class:`Trajectories`, :func:`estimate_derivatives` and its differentiators;
* libraries: :class:`PolynomialTrigLibrary`, :class:`RayleighLibrary`,
  :class:`ExpressionLibrary`, :class:`ConcatLibrary`, :class:`ForceLibrary`, :class:`Library`;
* identification: :func:`fit`, :class:`FitConfig`, :class:`FitResult`, and
  :func:`identify` (one whole run from a config mapping, as ``lsindy-train`` does);
* dynamics: :class:`LagrangianModel`, :func:`rollout`, :func:`save_checkpoint`,
  :func:`load_checkpoint`;
* diagnosis: :func:`diagnose`, :class:`DiagnoseConfig`, :class:`Libraries`.

Each name is imported from its module on first use, so ``import lsindy_torch`` (and a
torch-free submodule such as ``lsindy_torch.runs.summary``, behind ``lsindy-summary``) does
not load torch. Importing the package never imports Hydra; only ``lsindy_torch.cli`` does.
No public name is also the name of a subpackage or module of the package (the modules sit
in their layers, docs/guide/layout.md), so a name always reads the object, whatever was
imported before.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .version import __version__  # noqa: F401

#: public name -> the module defining it (relative to this package)
_SOURCES = {
    "make_system": ".systems", "simulate": ".data.simulate", "add_noise": ".data.noise",
    "load_measured": ".data.measured", "Trajectories": ".data.trajectories",
    "estimate_derivatives": ".differentiation", "SavitzkyGolay": ".differentiation",
    "SmoothingSpline": ".differentiation", "TotalVariation": ".differentiation",
    "KalmanRTS": ".differentiation",
    "Library": ".library", "PolynomialTrigLibrary": ".library", "RayleighLibrary": ".library",
    "ExpressionLibrary": ".library", "ConcatLibrary": ".library",
    "ForceLibrary": ".library.forces",
    "fit": ".identification.fit", "FitConfig": ".identification.config",
    "FitResult": ".identification.fit", "identify": ".runs.pipeline",
    "LagrangianModel": ".dynamics.model", "rollout": ".dynamics.rollout",
    "save_checkpoint": ".dynamics.checkpoint", "load_checkpoint": ".dynamics.checkpoint",
    "diagnose": ".diagnosis", "DiagnoseConfig": ".diagnosis", "Libraries": ".diagnosis",
}

__all__ = [
    # data
    "make_system", "simulate", "add_noise", "load_measured", "Trajectories",
    "estimate_derivatives", "SavitzkyGolay", "SmoothingSpline", "TotalVariation", "KalmanRTS",
    # libraries
    "Library", "PolynomialTrigLibrary", "RayleighLibrary", "ExpressionLibrary",
    "ConcatLibrary", "ForceLibrary",
    # identification
    "fit", "FitConfig", "FitResult", "identify",
    # dynamics
    "LagrangianModel", "rollout", "save_checkpoint", "load_checkpoint",
    # diagnosis
    "diagnose", "DiagnoseConfig", "Libraries",
]

if TYPE_CHECKING:  # the same names, eagerly, for type checkers and editors
    from .data.measured import load_measured
    from .data.noise import add_noise
    from .data.simulate import simulate
    from .data.trajectories import Trajectories
    from .diagnosis import DiagnoseConfig, Libraries, diagnose
    from .differentiation import (KalmanRTS, SavitzkyGolay, SmoothingSpline, TotalVariation,
                                  estimate_derivatives)
    from .dynamics.checkpoint import load_checkpoint, save_checkpoint
    from .dynamics.model import LagrangianModel
    from .dynamics.rollout import rollout
    from .identification.config import FitConfig
    from .identification.fit import FitResult, fit
    from .library import (ConcatLibrary, ExpressionLibrary, Library, PolynomialTrigLibrary,
                          RayleighLibrary)
    from .library.forces import ForceLibrary
    from .runs.pipeline import identify
    from .systems import make_system


def _load(name: str):
    return getattr(importlib.import_module(_SOURCES[name], __name__), name)


def __getattr__(name: str):
    """PEP 562: a public name not loaded yet is imported from its module, then kept."""
    if name not in _SOURCES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = _load(name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

