"""Validation of a composed run config before anything (slow) runs.

:func:`check_config` takes the plain mapping :func:`lsindy_torch.runs.pipeline.identify` takes and
raises :class:`ConfigError` (a ``ValueError``) whose message starts with the dotted name of
the offending field, e.g. ``noise.sigma must be a finite number >= 0, got -0.1``. Where a
stage of the engine already has a rule (the system registry, the library and differentiator
constructors, the parts of :class:`FitConfig`, the optimizer registry) that rule is applied here,
so the run fails in milliseconds instead of after the simulation.

Measured data (``data.kind == "measured"``) are checked by their loader: the simulated
protocol's ``data.*`` fields, and the checks that need the trajectory length, are skipped.
Keys this module does not know (``logger``, ``rollout``, ``resume``, ...) are left alone.
"""
from __future__ import annotations

import inspect
import math
import numbers
from typing import Any, Mapping

import torch

from ..errors import ConfigError
from ..identification.config import FitConfig, config_section

__all__ = ["ConfigError", "check_config"]


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _is_int(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _number(cfg: Mapping, key: str, field: str, default, *, positive=False, integer=False,
            minimum=None):
    """``cfg[key]`` (``default`` when absent) checked to be a finite number / integer."""
    value = cfg.get(key, default)
    if integer:
        ok = _is_int(value) and (minimum is None or value >= minimum)
        if not ok:
            raise ConfigError(field, f"must be an integer >= {minimum}, got {value!r}")
        return int(value)
    if not (_is_number(value) and math.isfinite(value)) or (positive and value <= 0) or \
            (minimum is not None and value < minimum):
        bound = "> 0" if positive else f">= {minimum}" if minimum is not None else "finite"
        raise ConfigError(field, f"must be a finite number {bound}, got {value!r}")
    return float(value)


def _from_engine(exc: Exception, field: str, prefix: str) -> ConfigError:
    """An engine ValueError as a ConfigError: its own leading field name when it has one
    under ``prefix`` (``library.poly_order must ...``), else ``field`` and the message."""
    msg = str(exc)
    head, _, rest = msg.partition(" ")
    head = head.rstrip(":")
    if head.startswith(prefix) and rest:
        return ConfigError(head, rest)
    return ConfigError(field, f"rejected: {msg}")


def check_config(cfg: Mapping) -> FitConfig:
    """Raise :class:`ConfigError` naming the first invalid field of the run config ``cfg``;
    return the run's :class:`FitConfig` (built and checked here, once)."""
    if not isinstance(cfg, Mapping):
        raise ConfigError("config", f"must be a mapping, got {type(cfg).__name__}")
    mode = cfg.get("mode", "passive")
    if mode not in ("passive", "active"):
        raise ConfigError("mode", f"must be 'passive' or 'active', got {mode!r}")
    if cfg.get("threads") is not None:
        _number(cfg, "threads", "threads", None, integer=True, minimum=1)
    _check_device(cfg)
    data = config_section(cfg, "data")
    kind = data.get("kind", "simulated")
    if kind not in ("simulated", "measured"):
        raise ConfigError("data.kind", f"must be 'simulated' or 'measured', got {kind!r}")
    measured = kind == "measured"
    system = _check_system(cfg, required=not measured)
    samples = span = None
    if not measured:
        samples, span = _check_simulated_data(data, mode, system)
    sigma = _check_noise(cfg)
    # derivatives are estimated only from noisy or measured data: check what will be used
    _check_derivative(cfg, samples if (measured or sigma > 0) else None)
    config = _check_fit(cfg, span)
    _check_eiv(cfg)
    # on measured data the libraries are built on the data's coordinates, not the system's
    libraries = _check_library(cfg, system) if system is not None and not measured else None
    _check_anchor_and_known(cfg, mode, libraries, measured)
    return config


def _check_device(cfg: Mapping) -> None:
    device = cfg.get("device", "cpu")
    try:
        dev = torch.device(str(device))
    except (RuntimeError, ValueError, TypeError):
        raise ConfigError("device", f"{device!r} is not a torch device (cpu, cuda, cuda:N)") \
            from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device", f"{device!r} requested but CUDA is not available")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError("device", f"{device!r} requested but only "
                                        f"{torch.cuda.device_count()} CUDA device(s) exist")
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise ConfigError("device", f"{device!r} requested but MPS is not available")
    elif dev.type != "cpu":
        raise ConfigError("device", f"must be cpu, cuda[:N] or mps, got {device!r}")


def _check_system(cfg: Mapping, required: bool):
    """The system built as the pipeline builds it (None when absent and not required)."""
    from ..systems import SYSTEMS, make_system

    section = cfg.get("system")
    if not required and not (isinstance(section, Mapping) and section.get("name")):
        return None  # measured data: a system section may only carry library settings
    s = config_section(cfg, "system")
    name = s.get("name")
    if name not in SYSTEMS:
        raise ConfigError("system.name", f"{name!r} unknown; known: {sorted(SYSTEMS)}")
    params = s.get("params") or {}
    if not isinstance(params, Mapping):
        raise ConfigError("system.params", f"must be a mapping, got {params!r}")
    system = None
    for field, extra in (("system.params", {}),
                         ("system.initial_conditions",
                          {"initial_conditions": s.get("initial_conditions")})):
        if field == "system.initial_conditions" and not s.get("initial_conditions"):
            break
        try:
            system = make_system(name, **params, **extra)
        except (ValueError, TypeError) as exc:
            raise ConfigError(field, f"rejected by {name}: {exc}") from None
    return system


def _check_simulated_data(data: Mapping, mode: str, system) -> tuple[int, float]:
    """The simulated protocol; returns (samples per trajectory, time span in s)."""
    _number(data, "n_trajectories", "data.n_trajectories", 20, integer=True, minimum=1)
    duration = _number(data, "duration", "data.duration", 5.0, positive=True)
    rate = _number(data, "rate", "data.rate", 50.0, positive=True)
    samples = int(round(duration * rate))  # simulate()'s sample count
    if samples < 1:
        raise ConfigError("data.duration", f"* data.rate = {duration} s * {rate} Hz gives no "
                                           f"sample; need at least 1")
    if mode == "active":
        _check_forcing(data, system)
    return samples, (samples - 1) / rate


def _check_forcing(data: Mapping, system) -> None:
    from ..data.forcing import Multisine

    f = dict(config_section(data, "forcing") or {"kind": "multisine"})
    kind = f.pop("kind", "multisine")
    if kind != "multisine":
        raise ConfigError("data.forcing.kind", f"must be 'multisine', got {kind!r}")
    unknown = sorted(set(f) - set(inspect.signature(Multisine).parameters))
    if unknown:
        raise ConfigError("data.forcing", f"has unknown option(s) {unknown}; known: "
                                          f"{list(inspect.signature(Multisine).parameters)}")
    try:
        Multisine(**f)
    except (ValueError, TypeError) as exc:
        raise ConfigError("data.forcing", f"rejected: {exc}") from None
    amp = f.get("amplitude", 1.0)
    if system is not None and not _is_number(amp) and len(amp) != system.n_dof:
        raise ConfigError("data.forcing.amplitude", f"has {len(amp)} entries, the system has "
                                                    f"{system.n_dof} coordinates")


def _check_noise(cfg: Mapping) -> float:
    noise = config_section(cfg, "noise")
    sigma = _number(noise, "sigma", "noise.sigma", 0.0, minimum=0)
    on = noise.get("on", "q_qd")
    if on not in ("q_qd", "q"):
        raise ConfigError("noise.on", f"must be 'q_qd' or 'q', got {on!r}")
    return sigma


def _check_eiv(cfg: Mapping) -> None:
    from ..identification.eiv import EIVConfig

    e = dict(config_section(cfg, "eiv"))
    fields = EIVConfig.__dataclass_fields__
    unknown = sorted(set(e) - set(fields))
    if unknown:
        raise ConfigError(f"eiv.{unknown[0]}", f"is not an option; accepted: {sorted(fields)}")
    try:
        EIVConfig(**e).validate()
    except ValueError as exc:
        raise _from_engine(exc, "eiv", "eiv.") from None


def _check_derivative(cfg: Mapping, samples: int | None) -> None:
    """Differentiator name, options and their constructor's rules; ``samples`` (when the
    trajectory length is known and derivatives will be estimated): the window fits."""
    from ..differentiation import DIFFERENTIATORS

    d = dict(config_section(cfg, "derivative") or {"name": "savgol"})
    name = d.pop("name", "savgol")
    smooth = d.pop("smooth", True)
    if not isinstance(smooth, bool):
        raise ConfigError("derivative.smooth", f"must be true or false, got {smooth!r}")
    if name not in DIFFERENTIATORS:
        raise ConfigError("derivative.name", f"must be one of {sorted(DIFFERENTIATORS)}, "
                                             f"got {name!r}")
    cls = DIFFERENTIATORS[name]
    accepted = [p for p in inspect.signature(cls).parameters]
    unknown = sorted(set(d) - set(accepted))
    if unknown:
        raise ConfigError(f"derivative.{unknown[0]}", f"is not an option of {name!r}; "
                                                      f"accepted: {accepted}")
    if name == "savgol":
        order = _number(d, "order", "derivative.order", 3, integer=True, minimum=0)
        window = d.get("window")
        if window is not None and not _is_int(window):
            raise ConfigError("derivative.window",
                              f"must be null or an odd integer, got {window!r}")
    try:
        cls(**d)
    except (ValueError, TypeError) as exc:
        raise _from_engine(exc, "derivative", "derivative.") from None
    if samples is None:
        return
    if name == "savgol" and window is not None and window > samples:
        raise ConfigError("derivative.window", f"= {window} samples is longer than a "
                                               f"trajectory ({samples} samples)")
    if name == "savgol" and window is None:
        # SavitzkyGolay.window_for scans odd windows from `start` up to max(order+3, S // 4)
        start = order + 3 + (order + 4) % 2
        need = start if start == order + 3 else 4 * start
        if samples < need:
            raise ConfigError("derivative.window", f"= null (chosen by GCV) needs trajectories "
                                                   f"of at least {need} samples for order "
                                                   f"{order}; they have {samples}")
    elif name == "spline" and samples < 5:
        raise ConfigError("derivative.name", f"'spline' needs at least 5 samples per "
                                             f"trajectory, the data have {samples}")


def _check_fit(cfg: Mapping, span: float | None) -> FitConfig:
    """The :class:`FitConfig` the run will use, from the fit's groups (``optimizer``,
    ``regression``, ``selection``, ...), whose parts check their own values; and the weak
    form's window against the trajectory span (when known)."""
    fc = FitConfig.from_mapping(cfg)
    window = fc.regression.weak_window
    if fc.regression.formulation == "weak" and span is not None and window > span:
        raise ConfigError("regression.weak_window", f"= {window} s is longer than a "
                                                    f"trajectory ({span:.4g} s)")
    return fc


def _library_setting(cfg: Mapping, key: str, default) -> tuple[Any, str]:
    """(value, field): ``library.<key>`` when set, else the system's suggestion, else
    ``default`` -- the pipeline's precedence."""
    value = config_section(cfg, "library").get(key)
    if value is not None:
        return value, f"library.{key}"
    value = ((cfg.get("system") or {}).get("library") or {}).get(key)
    return (default if value is None else value), f"system.library.{key}"


def _check_library(cfg: Mapping, system):
    """The Lagrangian and Rayleigh libraries as the pipeline builds them (no hygiene)."""
    from ..library import PolynomialTrigLibrary, RayleighLibrary

    settings = {}
    for key, default, lo in (("poly_order", 2, 1), ("trig_order", 2, 0)):
        value, field = _library_setting(cfg, key, default)
        if not _is_int(value) or value < lo:
            raise ConfigError(field, f"must be an integer >= {lo}, got {value!r}")
        settings[key] = int(value)
    total, field = _library_setting(cfg, "total_order", None)
    if total is not None and (not _is_int(total) or total < 1):
        raise ConfigError(field, f"must be null or an integer >= 1, got {total!r}")
    for key, default in (("include_positions", True), ("include_constant", False)):
        value, field = _library_setting(cfg, key, default)
        if not isinstance(value, bool):
            raise ConfigError(field, f"must be true or false, got {value!r}")
        settings[key] = value
    try:
        lagrangian = PolynomialTrigLibrary(system.coordinates, system.angles,
                                           total_order=total, **settings)
    except ValueError as exc:
        raise _from_engine(exc, "library", "library") from None
    ray = config_section(config_section(cfg, "library"), "rayleigh")
    powers = ray.get("powers", (0, 1, 2, 3))
    if isinstance(powers, (str, bytes)) or not hasattr(powers, "__iter__") or \
            not all(_is_int(n) and n >= 0 for n in powers):
        raise ConfigError("library.rayleigh.powers", f"must be a list of integers >= 0, got "
                                                     f"{powers!r}")
    try:
        rayleigh = RayleighLibrary(system.coordinates, powers=tuple(powers),
                                   rates=ray.get("rates", "absolute"))
    except (ValueError, TypeError) as exc:
        raise ConfigError("library.rayleigh", f"rejected: {exc}") from None
    if cfg.get("mode", "passive") == "passive" and cfg.get("anchor", "auto") == "auto" and \
            2 not in lagrangian.velocity_degree():
        _, field = _library_setting(cfg, "poly_order", 2)
        raise ConfigError(field, f"= {settings['poly_order']} gives no term quadratic in the "
                                 f"velocities, which anchor=auto needs (a kinetic term)")
    return lagrangian, rayleigh


def _check_mass_anchor(anchor: Mapping, cfg: Mapping) -> None:
    """``anchor: {mass: {coordinate: value, ...}, pivot: term or {coordinate: term}}``."""
    mass = anchor["mass"]
    if not isinstance(mass, Mapping) or not mass:
        raise ConfigError("anchor.mass", f"must map coordinates to mean masses, got {mass!r}")
    for coord, value in mass.items():
        if not (_is_number(value) and math.isfinite(value) and value > 0):
            raise ConfigError(f"anchor.mass.{coord}", f"must be a positive number (a mean "
                                                      f"generalised mass), got {value!r}")
    pivot = anchor.get("pivot")
    if pivot is not None and not isinstance(pivot, (str, Mapping)):
        raise ConfigError("anchor.pivot", f"must be a term or {{coordinate: term}}, got "
                                          f"{pivot!r}")
    if isinstance(pivot, str) and len(mass) > 1:
        raise ConfigError("anchor.pivot", "with several masses give {coordinate: term}")
    extra = sorted(set(anchor) - {"mass", "pivot"})
    if extra:
        raise ConfigError(f"anchor.{extra[0]}", "a mass anchor takes only mass and pivot")


def _check_anchor_and_known(cfg: Mapping, mode: str, libraries, measured: bool) -> None:
    anchor = cfg.get("anchor", "auto")
    if not (anchor is None or anchor in ("auto", "mass", "masses")
            or isinstance(anchor, Mapping)):
        raise ConfigError("anchor", f"must be auto, mass, masses, null, a mapping term → value "
                                    f"or {{mass: {{coordinate: value}}}}, got {anchor!r}")
    if isinstance(anchor, Mapping) and "mass" in anchor:
        _check_mass_anchor(anchor, cfg)
        anchor = {k: v for k, v in anchor.items() if k not in ("mass", "pivot")}
    known = cfg.get("known") or {}
    if not isinstance(known, Mapping):
        raise ConfigError("known", f"must be a mapping term → value, got {known!r}")
    terms = {}
    for field, mapping in (("anchor", anchor if isinstance(anchor, Mapping) else {}),
                           ("known", known)):
        for term, value in mapping.items():
            if not (_is_number(value) and math.isfinite(value)):
                raise ConfigError(f"{field}.{term}", f"must be a finite number, got {value!r}")
            if field == "anchor" and value == 0:
                raise ConfigError(f"anchor.{term}", "must be nonzero: the anchor fixes the "
                                                    "scale of L")
            terms[str(term)] = field
    if mode == "passive" and anchor is None and not known and not measured:
        raise ConfigError("anchor", "is null and no known terms are given: passive data fix L "
                                    "only up to a scale; use anchor=auto or {term: value}")
    if libraries is None:
        return
    lagrangian, rayleigh = libraries
    exact = set(lagrangian.names) | set(rayleigh.names)
    for term, field in terms.items():
        if term in exact:
            continue
        for lib in (lagrangian, rayleigh):  # an equivalent expression (slower: simplify)
            try:
                lib.index(term)
                break
            except ValueError:
                continue
        else:
            raise ConfigError(f"{field}.{term}", f"is not a term of the library; Lagrangian "
                                                 f"terms: {', '.join(lagrangian.names)}")
