"""Shared test helpers: small run configs for the pipeline (plain dicts, no Hydra)."""
from __future__ import annotations

import copy

SYSTEM_NAMES = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")

BASE = {
    "seed": 0,
    "mode": "passive",
    "anchor": "auto",
    "known": {},
    "data": {"n_trajectories": 20, "duration": 5.0, "rate": 50.0,
             "forcing": {"kind": "multisine", "amplitude": 1.0, "n_components": 5,
                         "f_min": 0.1, "f_max": 2.0}},
    "library": {"rayleigh": {"powers": [0, 1, 2, 3], "rates": "absolute"}},
    "noise": {"sigma": 0.0, "on": "q_qd"},
    "derivative": {"name": "savgol", "window": None, "order": 3},
    "optimizer": {"name": "apgd"},
}


def run_config(system: str, **overrides) -> dict:
    """The default protocol for ``system`` with top-level ``overrides`` merged in."""
    cfg = copy.deepcopy(BASE)
    cfg["system"] = {"name": system, "params": {}, "library": {"poly_order": 2, "trig_order": 2}}
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key].update(value)
        else:
            cfg[key] = value
    return cfg


def load_script(name: str):
    """The module ``scripts/<name>.py`` (scripts/ is not a package), registered in
    ``sys.modules`` under ``name`` (dataclasses look their module up there)."""
    import importlib.util
    import sys
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module
