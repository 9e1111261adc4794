"""The package's public names (``from lsindy_torch import ...``) are the intended objects.

None of them is also the name of a submodule (``fit`` is ``identification/fit.py``'s
function, the module is ``lsindy_torch.identification.fit``), so each reads the object
whatever was imported before. The names load lazily: ``import lsindy_torch`` loads neither
torch nor Hydra.
"""
import importlib.util
import inspect
import json
import subprocess
import sys

import lsindy_torch

# name -> (module that defines it, kind): the oracle, written out by hand
PUBLIC = {
    "make_system": ("lsindy_torch.systems", "function"),
    "simulate": ("lsindy_torch.data.simulate", "function"),
    "add_noise": ("lsindy_torch.data.noise", "function"),
    "load_measured": ("lsindy_torch.data.measured", "function"),
    "Trajectories": ("lsindy_torch.data.trajectories", "class"),
    "estimate_derivatives": ("lsindy_torch.differentiation.base", "function"),
    "SavitzkyGolay": ("lsindy_torch.differentiation.savgol", "class"),
    "SmoothingSpline": ("lsindy_torch.differentiation.spline", "class"),
    "TotalVariation": ("lsindy_torch.differentiation.tv", "class"),
    "KalmanRTS": ("lsindy_torch.differentiation.kalman", "class"),
    "Library": ("lsindy_torch.library.base", "class"),
    "PolynomialTrigLibrary": ("lsindy_torch.library.lagrangian", "class"),
    "RayleighLibrary": ("lsindy_torch.library.rayleigh", "class"),
    "ExpressionLibrary": ("lsindy_torch.library.base", "class"),
    "ConcatLibrary": ("lsindy_torch.library.lagrangian", "class"),
    "ForceLibrary": ("lsindy_torch.library.forces", "class"),
    "fit": ("lsindy_torch.identification.fit", "function"),
    "FitConfig": ("lsindy_torch.identification.config", "class"),
    "FitResult": ("lsindy_torch.identification.fit", "class"),
    "identify": ("lsindy_torch.runs.pipeline", "function"),
    "LagrangianModel": ("lsindy_torch.dynamics.model", "class"),
    "rollout": ("lsindy_torch.dynamics.rollout", "function"),
    "save_checkpoint": ("lsindy_torch.dynamics.checkpoint", "function"),
    "load_checkpoint": ("lsindy_torch.dynamics.checkpoint", "function"),
    "diagnose": ("lsindy_torch.diagnosis.loop", "function"),
    "DiagnoseConfig": ("lsindy_torch.diagnosis.loop", "class"),
    "Libraries": ("lsindy_torch.diagnosis.loop", "class"),
}


def test_all_lists_exactly_the_public_names():
    assert sorted(lsindy_torch.__all__) == sorted(PUBLIC)
    assert len(set(lsindy_torch.__all__)) == len(lsindy_torch.__all__)


def test_each_public_name_is_the_object_defined_in_its_module():
    for name, (module, kind) in PUBLIC.items():
        obj = getattr(lsindy_torch, name)
        assert not inspect.ismodule(obj), f"lsindy_torch.{name} is a module"
        assert (inspect.isfunction(obj) if kind == "function" else inspect.isclass(obj)), name
        assert obj.__module__ == module, (name, obj.__module__)
        assert obj is getattr(sys.modules[module], name), name


def test_no_public_name_is_also_a_submodule():
    """What keeps ``from lsindy_torch import fit`` the function: no ``lsindy_torch.fit``
    module whose import would bind that name to itself."""
    shared = [n for n in PUBLIC if importlib.util.find_spec(f"lsindy_torch.{n}") is not None]
    assert shared == []


def test_a_public_name_can_be_monkeypatched_and_restored(monkeypatch):
    real = lsindy_torch.fit
    sentinel = object()
    monkeypatch.setattr(lsindy_torch, "fit", sentinel)
    assert lsindy_torch.fit is sentinel
    monkeypatch.undo()
    assert lsindy_torch.fit is real is sys.modules["lsindy_torch.identification.fit"].fit


_AFTER_ALL_SUBMODULES = r"""
import inspect, json, pkgutil, importlib, sys
import lsindy_torch
light = {m: m in sys.modules for m in ("torch", "hydra", "omegaconf")}
import lsindy_torch.cli.summary
light["torch after summary"] = "torch" in sys.modules
# every submodule, cli included, before any public name is read: the order in which a
# submodule import would hide a function behind its module
imported = []
for info in pkgutil.walk_packages(lsindy_torch.__path__, "lsindy_torch."):
    importlib.import_module(info.name)
    imported.append(info.name)
print(json.dumps({"light": light, "imported": imported,
                  "modules": [n for n in lsindy_torch.__all__
                              if inspect.ismodule(getattr(lsindy_torch, n))],
                  "fit": lsindy_torch.fit is sys.modules["lsindy_torch.identification.fit"].fit}))
"""


def test_names_survive_importing_every_submodule_and_the_import_is_light():
    """In a fresh interpreter: ``import lsindy_torch`` pulls in no torch, Hydra or OmegaConf
    (only the cli entry points may use Hydra), nor does ``lsindy_torch.cli.summary``; then
    every submodule is imported (cli included) and no public name is a module after it."""
    out = subprocess.run([sys.executable, "-c", _AFTER_ALL_SUBMODULES], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["light"] == {"torch": False, "hydra": False, "omegaconf": False,
                            "torch after summary": False}
    assert {"lsindy_torch.identification.fit", "lsindy_torch.dynamics.rollout",
            "lsindy_torch.data.simulate", "lsindy_torch.cli.train",
            "lsindy_torch.diagnosis.run"} <= set(got["imported"])
    assert got["modules"] == [] and got["fit"] is True
