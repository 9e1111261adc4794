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

Importing the package never imports Hydra; only the ``lsindy_torch.cli`` entry points do.
"""
# Set before the imports below: checkpoint and pipeline read it (``from . import __version__``)
# while this module is still initialising.
__version__ = "0.1.0"

# Three names here are also the names of submodules (lsindy_torch.fit, .rollout, .simulate).
# ``from .fit import fit`` first imports the submodule, which binds the package attribute
# ``fit`` to the module, then rebinds it to the function; a module is bound only when it is
# first imported, so later ``import lsindy_torch.fit`` or ``from lsindy_torch.fit import x``
# leave the function in place (tests/test_public_api.py checks this after importing every
# submodule). Internal code imports from the submodules (``from .fit import fit``), never
# ``from lsindy_torch import fit``-as-a-module, so it is unaffected.
from .checkpoint import load_checkpoint, save_checkpoint
from .data import Trajectories
from .diagnosis import DiagnoseConfig, Libraries, diagnose
from .differentiation import (KalmanRTS, SavitzkyGolay, SmoothingSpline, TotalVariation,
                              estimate_derivatives)
from .fit import FitConfig, FitResult, fit
from .library import (ConcatLibrary, ExpressionLibrary, Library, PolynomialTrigLibrary,
                      RayleighLibrary)
from .library.forces import ForceLibrary
from .measured import load_measured
from .model import LagrangianModel
from .noise import add_noise
from .pipeline import identify
from .rollout import rollout
from .simulate import simulate
from .systems import make_system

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
