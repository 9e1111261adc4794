"""The package's public names (``from lsindy_torch import ...``) are the intended objects.

Three of them share their name with a submodule (``fit``, ``rollout``, ``simulate``): the
package attribute must be the function whatever was imported before, and the submodules
must stay importable as modules. The names load lazily: ``import lsindy_torch`` loads
neither torch nor Hydra.
"""
import inspect
import json
import subprocess
import sys

import lsindy_torch

# name -> (module that defines it, kind): the oracle, written out by hand
PUBLIC = {
    "make_system": ("lsindy_torch.systems", "function"),
    "simulate": ("lsindy_torch.simulate", "function"),
    "add_noise": ("lsindy_torch.noise", "function"),
    "load_measured": ("lsindy_torch.measured", "function"),
    "Trajectories": ("lsindy_torch.data", "class"),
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
    "fit": ("lsindy_torch.fit", "function"),
    "FitConfig": ("lsindy_torch.fit", "class"),
    "FitResult": ("lsindy_torch.fit", "class"),
    "identify": ("lsindy_torch.pipeline", "function"),
    "LagrangianModel": ("lsindy_torch.model", "class"),
    "rollout": ("lsindy_torch.rollout", "function"),
    "save_checkpoint": ("lsindy_torch.checkpoint", "function"),
    "load_checkpoint": ("lsindy_torch.checkpoint", "function"),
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


def test_from_import_gives_the_functions_not_the_submodules():
    from lsindy_torch import fit, rollout, simulate
    from lsindy_torch.fit import fit as fit_function
    from lsindy_torch.rollout import rollout as rollout_function
    from lsindy_torch.simulate import simulate as simulate_function

    assert (fit, rollout, simulate) == (fit_function, rollout_function, simulate_function)
    # the submodules are still modules, reachable through sys.modules
    for name in ("fit", "rollout", "simulate"):
        assert inspect.ismodule(sys.modules[f"lsindy_torch.{name}"]), name


def test_a_shared_name_can_be_monkeypatched_and_restored(monkeypatch):
    real = lsindy_torch.fit
    sentinel = object()
    monkeypatch.setattr(lsindy_torch, "fit", sentinel)
    assert lsindy_torch.fit is sentinel
    monkeypatch.undo()
    assert lsindy_torch.fit is real is sys.modules["lsindy_torch.fit"].fit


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
                  "fit": lsindy_torch.fit is sys.modules["lsindy_torch.fit"].fit}))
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
    assert {"lsindy_torch.fit", "lsindy_torch.rollout", "lsindy_torch.simulate",
            "lsindy_torch.cli.train", "lsindy_torch.diagnosis.run"} <= set(got["imported"])
    assert got["modules"] == [] and got["fit"] is True
