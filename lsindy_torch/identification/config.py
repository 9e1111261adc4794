"""The settings of every identification stage: :class:`FitConfig`, one part per stage.

Each part is a frozen dataclass that checks itself when it is made, so a FitConfig that
exists is valid, and :func:`dataclasses.replace` re-checks. A part's name is its config
group of ``lsindy-train`` / ``lsindy-diagnose`` (``conf/<group>/``), and its errors name the
key as a user writes it (``output_error.horizon must be ...``):

=================  ===========================  ==========================================
part               stages (identification/fit)  what it sets
=================  ===========================  ==========================================
``optimizer``      selection                    the proximal solver and the λ path
``regression``     hygiene, problem             the rows: weak or strong form, cleaning
``selection``      selection                    support threshold, t-test elimination,
                                                refits, admissibility
``cv_rollout``     cv_rollout                   forward selection by rollout error
``output_error``   output_error                 refinement by the model's trajectories
``ensemble``       ensemble                     bagged selection, inclusion probabilities
``uncertainty``    uncertainty                  block-bootstrap coefficient std
=================  ===========================  ==========================================

``FitConfig.from_mapping`` builds one from a run config (a mapping of those groups, plus
``seed``, ``device``, ``dtype``). The keys that used to sit flat under ``optimizer`` (before
the parts) are still read there for one release, through :data:`RENAMED` and with a
:class:`DeprecationWarning`.
"""
from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field, fields
from typing import ClassVar, Iterable, Mapping

from ..errors import ConfigError
from ..optim import OPTIMIZERS

__all__ = ["FitConfig", "OptimizerConfig", "RegressionConfig", "SelectionConfig",
           "CvRolloutConfig", "OutputErrorConfig", "EnsembleConfig", "UncertaintyConfig",
           "RENAMED", "REMOVED", "reject_removed", "renamed_key", "stage_groups",
           "warn_renamed", "config_section"]


# ---- the rules a value is checked against ------------------------------------------------
def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


class _Part:
    """Shared by the parts: ``GROUP`` (the config group) and the checks, which raise
    :class:`ConfigError` naming ``<GROUP>.<key>``."""

    GROUP: ClassVar[str]

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:  # each part lists its rules
        raise NotImplementedError

    def _fail(self, key: str, rule: str) -> None:
        raise ConfigError(f"{self.GROUP}.{key}", f"must be {rule}, got {getattr(self, key)!r}")

    def _bool(self, *keys: str) -> None:
        for key in keys:
            if not isinstance(getattr(self, key), bool):
                self._fail(key, "true or false")

    def _int(self, key: str, least: int) -> None:
        if not (_is_int(getattr(self, key)) and getattr(self, key) >= least):
            self._fail(key, f"an integer >= {least}")

    def _number(self, key: str, *, least: float | None = None, above: float | None = None,
                below: float | None = None, most: float | None = None,
                optional: bool = False) -> None:
        v = getattr(self, key)
        if optional and v is None:
            return
        ok = _is_number(v) and (least is None or v >= least) and (above is None or v > above) \
            and (below is None or v < below) and (most is None or v <= most)
        if not ok:
            bounds = [f">= {least}" if least is not None else "", f"> {above}" if above is not
                      None else "", f"< {below}" if below is not None else "",
                      f"<= {most}" if most is not None else ""]
            rule = "a number " + " and ".join(b for b in bounds if b)
            self._fail(key, ("null or " if optional else "") + rule.strip())

    def _choice(self, key: str, options: Iterable[str]) -> None:
        options = list(options)
        if getattr(self, key) not in options:
            self._fail(key, "one of " + ", ".join(repr(o) for o in options))

    def _needs(self, key: str, switch: str, value: str = "true") -> None:
        """``key`` set (truthy) only when ``switch`` is on."""
        if getattr(self, key) and not getattr(self, switch):
            raise ConfigError(f"{self.GROUP}.{key}", f"needs {self.GROUP}.{switch}={value}")


# ---- the parts ---------------------------------------------------------------------------
@dataclass(frozen=True)
class OptimizerConfig(_Part):
    """The proximal solver of the sparse phase and the λ path (group ``optimizer``)."""

    GROUP: ClassVar[str] = "optimizer"
    name: str = "apgd"   # a key of lsindy_torch.optim.OPTIMIZERS
    # "path" (λ grid + BIC on the refits) or "fixed" (λ = ``lam``)
    penalty: str = "path"
    lam: float | None = None
    lambda_floor: float = 1e-4
    path_length: int = 10
    max_iter: int = 5000
    tol: float = 1e-6
    # finish each lasso solve with the exact active-set minimiser once the proximal
    # iterations have found its active set (see selection.kkt_solution); False: iterate to tol
    polish: bool = True

    def validate(self) -> None:
        self._choice("name", sorted(OPTIMIZERS))
        reject_removed("optimizer.penalty", self.penalty)
        self._choice("penalty", ("path", "fixed"))
        if self.penalty == "fixed" or self.lam is not None:
            self._number("lam", least=0, optional=self.penalty != "fixed")
        self._number("lambda_floor", least=0)
        self._int("path_length", 1)
        self._int("max_iter", 1)
        self._number("tol", above=0)
        self._bool("polish")


@dataclass(frozen=True)
class RegressionConfig(_Part):
    """How the regression rows are made from the data (group ``regression``): the form, the
    library cleaning before it, the memory bound and the conditioning warning."""

    GROUP: ClassVar[str] = "regression"
    # "weak": integrated against test functions (1 - s²)^weak_power over windows of
    # weak_window s (q̈ never used; regression/weak_form.py); "strong": sample by sample
    formulation: str = "weak"
    weak_window: float = 0.6
    weak_stride: float | None = None   # [s] between windows; None: half a window
    weak_power: int = 4
    # clean the candidate libraries first (regression/hygiene.py); a caller that cleaned
    # them already passes fit its report (``cleaned``) instead of turning this off
    hygiene: bool = True
    hygiene_states: int = 256
    chunk_size: int = 100_000   # samples per chunk of rows: memory flat in the data
    # warn (IllConditionedWarning) when the scaled Gram matrix is worse conditioned than this
    condition_limit: float = 1e10

    def validate(self) -> None:
        self._choice("formulation", ("weak", "strong"))
        self._number("weak_window", above=0)
        self._number("weak_stride", above=0, optional=True)
        self._int("weak_power", 2)
        self._bool("hygiene")
        self._int("hygiene_states", 1)
        self._int("chunk_size", 1)
        self._number("condition_limit", above=0)


@dataclass(frozen=True)
class SelectionConfig(_Part):
    """The support and its refits (group ``selection``)."""

    GROUP: ClassVar[str] = "selection"
    support_threshold: float = 1e-3
    # Backward elimination on the refit: drop the least significant term while its
    # t-statistic |x̂_k| / se_k is below t_min (None: off). See selection.prune_refit.
    t_min: float | None = 10.0
    # the standard errors behind those t-statistics: "iid" (rows independent: optimistic,
    # since windows overlap and derivative errors are smooth) or "cluster" (a sandwich
    # estimate over groups of rows, trajectories or blocks of them, see selection.t_statistics)
    t_test: str = "cluster"
    refit_ridge: float = 0.0
    max_refit_passes: int = 10
    # every refit constrained to admissible models: M(q) = ∂²L/∂q̇² ⪰ 1e-3·m_ref·I and
    # q̇ᵀ∂D/∂q̇ ≥ 0 at every sample (see admissibility.py); False: plain least squares
    admissible: bool = True

    def validate(self) -> None:
        self._number("support_threshold", least=0)
        self._number("t_min", least=0, optional=True)
        self._choice("t_test", ("iid", "cluster"))
        self._number("refit_ridge", least=0)
        self._int("max_refit_passes", 1)
        self._bool("admissible")


@dataclass(frozen=True)
class CvRolloutConfig(_Part):
    """Forward selection by cross-validated rollout error (group ``cv_rollout``,
    identification/cv_rollout.py): after the BIC/t selection, terms with |t| >= ``t_min``
    (the ``candidates`` largest) are offered back, each kept when it lowers the rollout error
    on held-out trajectories (``folds`` folds, windows of ``horizon`` s from ``edge`` s in) by
    more than the fraction ``gain``, in at least the fraction ``agree`` of the windows; at
    most ``max_add`` terms."""

    GROUP: ClassVar[str] = "cv_rollout"
    enabled: bool = False
    folds: int = 5
    horizon: float = 2.0
    edge: float = 0.3
    t_min: float = 3.0
    candidates: int = 5
    gain: float = 0.05
    agree: float = 0.6
    max_add: int = 3

    def validate(self) -> None:
        self._bool("enabled")
        self._int("folds", 2)
        self._int("candidates", 1)
        self._int("max_add", 1)
        self._number("horizon", above=0)
        self._number("edge", least=0)
        self._number("t_min", least=0)
        self._number("gain", least=0, below=1)
        self._number("agree", least=0, most=1)


@dataclass(frozen=True)
class OutputErrorConfig(_Part):
    """The output-error refinement (group ``output_error``, identification/output_error.py):
    the selected coefficients re-estimated by fitting the model's own trajectories to the
    measured samples, over windows of ``horizon`` s (an initial state each) doubling up to
    ``horizon_max`` (None: whole trajectories), by Levenberg–Marquardt; then, when switched
    on, the tests of the support by the same cost (in noise units)."""

    GROUP: ClassVar[str] = "output_error"
    enabled: bool = False
    horizon: float = 0.5
    horizon_max: float | None = None
    iters: int = 30
    substeps: int = 1   # RK4 steps per sample interval
    # each selected damping law swapped for the other powers of its rate, kept when the
    # cost falls by more than the margin
    swaps: bool = False
    swap_margin: float = 10.0
    # on a rate with no damping law, the best law added when the cost falls by more than
    # the margin
    add: bool = False
    add_margin: float = 10.0
    # each excluded L term in turn, the best added when the cost falls by more than
    # add_margin; only when the fit's cost per sample is above ``add_lagrangian_misfit``: a
    # right model's is about one, so at 1.0 the search runs wherever the fit explains the
    # data less well than the noise (the score screen makes it cheap where nothing passes;
    # 1.1 missed wrong models at 1.01-1.06 on the spherical pendulum and the cart)
    add_lagrangian: bool = False
    add_lagrangian_misfit: float = 1.0
    # a selected term dropped when its removal raises the cost by less than the margin
    prune: bool = False
    prune_margin: float = 10.0
    # the score screen of the swap and addition trials: a trial runs only where the
    # Gauss–Newton decrease of the cost from adding its new term(s) to the current fit (a
    # bound on the trial's own decrease, to first order) is at least ``screen`` margins,
    # and a swap only where that model does not predict its cost to double
    # (output_error.SWAP_SCREEN); 0 runs every trial and records both beside its cost
    screen: float = 0.5

    def validate(self) -> None:
        self._number("screen", least=0)
        self._bool("enabled", "swaps", "add", "add_lagrangian", "prune")
        for key in ("swaps", "add", "add_lagrangian", "prune"):
            self._needs(key, "enabled")
        for key in ("swap_margin", "add_margin", "prune_margin", "add_lagrangian_misfit"):
            self._number(key, least=0)
        self._int("iters", 1)
        self._int("substeps", 1)
        self._number("horizon", above=0)
        if self.horizon_max is not None and _is_number(self.horizon) and not (
                _is_number(self.horizon_max) and self.horizon_max >= self.horizon):
            self._fail("horizon_max", "null or a number of at least output_error.horizon")


@dataclass(frozen=True)
class EnsembleConfig(_Part):
    """Ensemble-SINDy (group ``ensemble``, identification/ensemble.py): the whole staged
    selection repeated on ``models`` block-bootstrap draws of the rows (0: off), giving each
    term an inclusion probability and each coefficient an ensemble spread."""

    GROUP: ClassVar[str] = "ensemble"
    models: int = 0
    # stability selection: the terms selected in at least this fraction of the draws
    # (0.8: above the ≈ 1 − 1/e = 0.63 at which a term carried by one group is drawn)
    threshold: float = 0.8
    # True: the final model is the stability-selected support refit on all data, instead
    # of the single BIC-selected fit
    support: bool = False

    def validate(self) -> None:
        if not (_is_int(self.models) and (self.models == 0 or self.models >= 2)):
            self._fail("models", "0 (off) or an integer of at least 2 (the number of bagged "
                                 "models)")
        self._number("threshold", above=0, most=1)
        self._bool("support")
        if self.support and not self.models:
            raise ConfigError("ensemble.support", "needs an ensemble: set ensemble.models to "
                                                  "at least 2 (it is 0)")


@dataclass(frozen=True)
class UncertaintyConfig(_Part):
    """The coefficient uncertainties (group ``uncertainty``): ``bootstrap`` block-bootstrap
    draws (0: none); groups of rows are trajectories (or blocks of windows when there are
    fewer than 10)."""

    GROUP: ClassVar[str] = "uncertainty"
    bootstrap: int = 200

    def validate(self) -> None:
        self._int("bootstrap", 0)


_PARTS: dict[str, type[_Part]] = {cls.GROUP: cls for cls in (
    OptimizerConfig, RegressionConfig, SelectionConfig, CvRolloutConfig, OutputErrorConfig,
    EnsembleConfig, UncertaintyConfig)}

# ---- the keys that sat flat under ``optimizer`` before the parts: old key -> group.key ----
RENAMED: dict[str, str] = {
    **{k: f"regression.{k}" for k in ("formulation", "weak_window", "weak_stride",
                                       "weak_power", "hygiene", "hygiene_states", "chunk_size",
                                       "condition_limit")},
    **{k: f"selection.{k}" for k in ("support_threshold", "t_min", "t_test", "refit_ridge",
                                      "max_refit_passes", "admissible")},
    "bootstrap": "uncertainty.bootstrap",
    "ensemble": "ensemble.models", "ensemble_threshold": "ensemble.threshold",
    "ensemble_support": "ensemble.support",
    "cv_rollout": "cv_rollout.enabled",
    **{f"cv_{k}": f"cv_rollout.{k}" for k in ("folds", "horizon", "edge", "t_min",
                                               "candidates", "gain", "agree", "max_add")},
    "output_error": "output_error.enabled",
    **{f"output_error_{k}": f"output_error.{k}" for k in (
        "horizon", "horizon_max", "iters", "substeps", "swaps", "swap_margin", "add",
        "add_margin", "add_lagrangian", "add_lagrangian_misfit", "prune", "prune_margin")},
}


def renamed_key(old: str) -> str | None:
    """``group.key`` for a deprecated ``optimizer.<key>`` (``old`` with or without the
    ``optimizer.`` prefix), None when ``old`` is not one."""
    key = old[len("optimizer."):] if old.startswith("optimizer.") else old
    return RENAMED.get(key)


def warn_renamed(old: str, new: str, stacklevel: int = 2) -> None:
    """The DeprecationWarning of the old flat key ``optimizer.<old>``, naming ``new``."""
    warnings.warn(f"optimizer.{old} is deprecated and will be removed in the next release: "
                  f"use {new}", DeprecationWarning, stacklevel=stacklevel + 1)


@dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`~lsindy_torch.identification.fit.fit`, one part per stage (none of
    them is tuned per system). A part may be given as a mapping of its keys:
    ``FitConfig(output_error={"enabled": True}, uncertainty={"bootstrap": 0})``."""

    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    regression: RegressionConfig = field(default_factory=RegressionConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    cv_rollout: CvRolloutConfig = field(default_factory=CvRolloutConfig)
    output_error: OutputErrorConfig = field(default_factory=OutputErrorConfig)
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    device: str = "cpu"
    dtype: str = "float64"
    seed: int = 0

    def __post_init__(self) -> None:
        for group, cls in _PARTS.items():
            value = getattr(self, group)
            if isinstance(value, Mapping):
                object.__setattr__(self, group, _part_from(cls, value))
            elif not isinstance(value, cls):
                raise ConfigError(group, f"must be a {cls.__name__} or a mapping of its keys, "
                                         f"got {value!r}")
        if self.dtype not in ("float32", "float64"):
            raise ConfigError("dtype", f"must be 'float32' or 'float64', got {self.dtype!r}")
        if not (_is_int(self.seed) and self.seed >= 0):
            raise ConfigError("seed", f"must be an integer >= 0, got {self.seed!r}")

    def validate(self) -> None:
        """Every part's rules again (they ran when the parts were made)."""
        for group in _PARTS:
            getattr(self, group).validate()

    @classmethod
    def from_mapping(cls, cfg: Mapping) -> "FitConfig":
        """The FitConfig of a run config: its groups ``optimizer``, ``regression``, ...
        (absent ones at their defaults) and its ``seed``, ``device``, ``dtype``. A key no
        part has raises :class:`ConfigError` naming it; the old flat ``optimizer.<key>``
        (:data:`RENAMED`) are moved to their part, with a DeprecationWarning."""
        groups = stage_groups(cfg)
        return cls(**groups, seed=cfg.get("seed", 0), device=str(cfg.get("device", "cpu")),
                   dtype=cfg.get("dtype", "float64"))


def stage_groups(cfg: Mapping, warn: bool = True) -> dict[str, dict]:
    """``{group: {key: value}}``: the fit's groups of the run config ``cfg`` (a mapping; an
    absent group is empty), the deprecated flat ``optimizer.<key>`` (:data:`RENAMED`) moved
    to their group, with a DeprecationWarning when ``warn`` (a stored run config of an older
    release is read with ``warn=False``)."""
    groups = {g: dict(config_section(cfg, g)) for g in _PARTS}
    for old in [k for k in groups["optimizer"] if k in RENAMED]:
        new = RENAMED[old]
        if warn:
            warn_renamed(old, new, stacklevel=4)
        group, key = new.split(".")
        groups[group][key] = groups["optimizer"].pop(old)
    return groups


def config_section(cfg: Mapping, key: str) -> Mapping:
    """``cfg[key]``, a mapping (empty when absent or null); else :class:`ConfigError`."""
    value = cfg.get(key)
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(key, f"must be a mapping of its keys, got {value!r}")
    return value


# ---- options removed from the fit (docs/robustness.md, "Options removed"): key -> why ----
REMOVED: dict[str, str] = {
    "optimizer.path_patience": "the λ path always runs to its end (stopped after two "
                               "repeated supports, the regression alone met 12 of the 48 "
                               "robustness settings instead of 31)",
    "optimizer.penalty=scaled_lasso": "use 'path' (the default: the λ grid with the BIC on "
                                      "its refits; the scaled lasso met 18 of the 48 "
                                      "robustness settings, the path 31) or 'fixed'",
    "optimizer.scaled_lasso_iters": "it went with optimizer.penalty=scaled_lasso; the λ path "
                                    "with the BIC on its refits chooses λ",
}


def reject_removed(key: str, value=None) -> None:
    """:class:`ConfigError` saying why, where the dotted ``key``, or the value ``key=value``
    (one removed choice of a kept key), is an option removed from the fit (:data:`REMOVED`)."""
    if value is not None and f"{key}={value}" in REMOVED:
        raise ConfigError(key, f"= {value!r} was removed (docs/robustness.md, 'Options "
                               f"removed'): {REMOVED[f'{key}={value}']}")
    if key in REMOVED:
        raise ConfigError(key, "was removed (docs/robustness.md, 'Options removed'): "
                               f"{REMOVED[key]}")


def _part_from(cls: type[_Part], values: Mapping) -> _Part:
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(values) - set(known))
    for key in unknown:
        reject_removed(f"{cls.GROUP}.{key}")
    if unknown:
        hint = (f" (set at the top level of the config, not under {cls.GROUP})"
                if unknown[0] in ("seed", "device", "dtype") else "")
        raise ConfigError(f"{cls.GROUP}.{unknown[0]}", f"is not an option{hint}; "
                                                        f"known: {', '.join(known)}")
    return cls(**values)
