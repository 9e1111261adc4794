"""What a run builds from its config before the fit, for simulated and measured data alike:
the system, the candidate libraries (cleaned), the anchor of the
true L, the random stages' seeds, and the stage timings the run records.
"""
from __future__ import annotations

import time
from typing import Mapping

import numpy as np

from ..errors import UserError
from ..identification.config import FitConfig
from ..identification.fit import FitResult
from ..library import PolynomialTrigLibrary, RayleighLibrary
from ..regression.hygiene import HygieneReport, clean_library
from ..systems import MechanicalSystem, make_system
from .metrics import TruthInLibrary

__all__ = ["build_system", "build_libraries", "cleaned_libraries", "kinetic_anchor",
           "run_seeds", "add_fit_timings"]


def build_system(cfg: Mapping) -> MechanicalSystem:
    s = cfg["system"]
    params = dict(s.get("params") or {})
    if s.get("initial_conditions"):
        params["initial_conditions"] = s["initial_conditions"]
    return make_system(s["name"], **params)


def _library_setting(cfg: Mapping, key: str, default):
    """``library.<key>`` when set, else the system's suggestion, else ``default``."""
    value = (cfg.get("library") or {}).get(key)
    if value is None:
        value = ((cfg["system"].get("library") or {}).get(key))
    return default if value is None else value


def build_libraries(cfg: Mapping, system: MechanicalSystem):
    lib_cfg = cfg.get("library") or {}
    lagrangian = PolynomialTrigLibrary(
        system.coordinates, system.angles,
        poly_order=int(_library_setting(cfg, "poly_order", 2)),
        trig_order=int(_library_setting(cfg, "trig_order", 2)),
        total_order=_library_setting(cfg, "total_order", None),
        include_positions=bool(_library_setting(cfg, "include_positions", True)),
        include_constant=bool(_library_setting(cfg, "include_constant", False)))
    ray_cfg = lib_cfg.get("rayleigh") or {}
    rayleigh = RayleighLibrary(system.coordinates, powers=tuple(ray_cfg.get("powers", (0, 1, 2, 3))),
                               rates=ray_cfg.get("rates", "absolute"))
    return lagrangian, rayleigh


def cleaned_libraries(cfg: Mapping, system, config: FitConfig
                      ) -> tuple[PolynomialTrigLibrary, RayleighLibrary, HygieneReport | None]:
    """``(lagrangian, rayleigh, hygiene report or None)``: the configured libraries of
    ``system``, cleaned when ``config.regression.hygiene`` (pass the report to ``fit(cleaned=...)``,
    which then does not clean them again)."""
    lagrangian, rayleigh = build_libraries(cfg, system)
    if not config.regression.hygiene:
        return lagrangian, rayleigh, None
    return clean_library(lagrangian, rayleigh, n_states=config.regression.hygiene_states,
                         seed=config.seed)


def kinetic_anchor(truth: TruthInLibrary, lagrangian: PolynomialTrigLibrary) -> dict[str, float]:
    """The first library term that is quadratic in velocities and in the true L."""
    for name, degree in zip(lagrangian.names, lagrangian.velocity_degree()):
        if name in truth.lagrangian and degree == 2:
            return {name: truth.lagrangian[name]}
    raise UserError("anchor=auto found no kinetic term of the true Lagrangian in the library; "
                    "give anchor={term: value}")


def run_seeds(seed: int) -> dict[str, int]:
    """Independent child seeds per random stage, all derived from the run's ``seed``."""
    # spawn(n)'s i-th child does not depend on n: a new stage appended keeps the old seeds
    children = np.random.SeedSequence(int(seed)).spawn(4)
    return {k: int(c.generate_state(1)[0])
            for k, c in zip(("simulate", "noise", "validate", "eiv"), children)}


def add_fit_timings(timings: dict, result: FitResult, t_all: float) -> None:
    """The fit's stage timings (Θ, solve, refits, refinements) into a run's ``timings``,
    and the run's total since ``t_all`` (a perf_counter reading)."""
    for key in ("theta", "solve", "refit", "cv_rollout", "output_error"):
        if key in result.timings:
            timings[key] = result.timings[key]
    timings["total"] = time.perf_counter() - t_all
