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
torch-free submodule such as ``lsindy_torch.summary``, behind ``lsindy-summary``) does not
load torch. Importing the package never imports Hydra; only ``lsindy_torch.cli`` does.

``fit``, ``rollout`` and ``simulate`` are also submodules: the package attribute is the
function, the module is ``sys.modules["lsindy_torch.fit"]`` (``from lsindy_torch.fit import
...`` works as ever; ``import lsindy_torch.fit as m`` gives the function, as Python looks the
attribute up first).
"""
from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING

# Read by checkpoint and pipeline (``from . import __version__``).
__version__ = "0.1.0"

#: public name -> the module defining it (relative to this package)
_SOURCES = {
    "make_system": ".systems", "simulate": ".simulate", "add_noise": ".noise",
    "load_measured": ".measured", "Trajectories": ".data",
    "estimate_derivatives": ".differentiation", "SavitzkyGolay": ".differentiation",
    "SmoothingSpline": ".differentiation", "TotalVariation": ".differentiation",
    "KalmanRTS": ".differentiation",
    "Library": ".library", "PolynomialTrigLibrary": ".library", "RayleighLibrary": ".library",
    "ExpressionLibrary": ".library", "ConcatLibrary": ".library",
    "ForceLibrary": ".library.forces",
    "fit": ".fit", "FitConfig": ".fit", "FitResult": ".fit", "identify": ".pipeline",
    "LagrangianModel": ".model", "rollout": ".rollout", "save_checkpoint": ".checkpoint",
    "load_checkpoint": ".checkpoint",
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


# The names shared with submodules. Importing a submodule binds it as an attribute of its
# package (``setattr(lsindy_torch, "fit", <module>)``), and a plain module attribute would
# then hide the function from ``__getattr__`` for good: whether ``from lsindy_torch import
# fit`` gave the function would depend on what had been imported before. A property on the
# package's class wins over that binding: it always reads the function, and its setter
# drops the import system's binding of the submodule (which stays in sys.modules) while
# still letting a test monkeypatch the name.
_SHARED = ("fit", "rollout", "simulate")


class _Package(types.ModuleType):
    _overrides: dict = {}  # shared name -> value set by hand (a monkeypatch)


def _shared(name: str) -> property:
    submodule = f"{__name__}.{name}"

    def get(self):
        return _Package._overrides.get(name) or _load(name)

    def set(self, value):
        if isinstance(value, types.ModuleType) and value.__name__ == submodule:
            return  # the import system binding the submodule
        _Package._overrides[name] = value

    def delete(self):
        _Package._overrides.pop(name, None)

    return property(get, set, delete, f"the function {name} (module: {submodule})")


for _name in _SHARED:
    setattr(_Package, _name, _shared(_name))
del _name
sys.modules[__name__].__class__ = _Package
