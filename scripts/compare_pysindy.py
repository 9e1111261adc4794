"""Our method (lsindy-train's default, and the regression alone: the previous default) next
to PySINDy's (SINDy with STLSQ, SINDy-PI, weak SINDy, ensemble SINDy), on the same simulated
data and protocol.

    python scripts/compare_pysindy.py --out docs/pysindy_comparison.md

(needs the optional extra ``peers``: ``pip install -e .[peers] cvxpy``; ``--systems``,
``--sigmas``, ``--methods``, ``--seeds`` pick a part of the grid; the JSON and the PNG are
written next to ``--out``.)

Per system, noise level σ and seed, every method sees the same data: our simulator (the
run's ``simulate`` seed), our noise (independent per channel, on q and q̇, the run's ``noise``
seed) and our Savitzky–Golay derivative estimate (window by GCV), exactly what
``lsindy_torch.runs.pipeline.identify`` builds (checked array by array when ``ours`` runs). PySINDy
models the first-order state z = (q, q̇) → ż = (q̇, q̈); only the q̈ rows are identification (the
q̇ rows are the kinematics, used exactly in the rollouts).

Libraries (all contain, or for SINDy-PI exactly represent, the true terms where that is
possible at all):

* explicit (STLSQ, weak, ensemble): Θ(q, q̇) = products of polynomial monomials of degree ≤ 2
  in the velocities and the non-angle positions and of sin/cos monomials of the angles of
  degree ≤ 2 (cos² dropped: sin² + cos² = 1). The single pendulum's q̈ and the spherical
  pendulum's θ̈ lie in it exactly; the cart's and the double pendulum's q̈ (and the spherical
  φ̈, ∝ 1/sin²θ) are rational in sin/cos (the inverse mass matrix) and are only approximated.
* implicit (SINDy-PI): Θ(q, q̇) together with q̈_j × (the sin/cos monomials). Every row of
  M(q) q̈ = f(q, q̇) is a sparse linear relation among these features, for all four systems.

Hyperparameters are chosen on held-out data, never on the truth: the last 20 % of the
training trajectories are held out; for each value on a grid the method is fitted on the
rest and scored by the held-out q̈ error (each coordinate's squared error divided by the
variance of its estimated q̈; weak SINDy: the held-out weak-form residual, so it never uses
q̈); the sparsest value whose score is within 10 % of the best (or within 1e-6 of it, for
noise-free data) is taken, and the model is refitted on all trajectories.

Metrics: support (ours: exact support of L and D; explicit PySINDy rows whose truth is in the
library: the true expansion; SINDy-PI: the true rows of M q̈ = f up to scale), relative RMS
error of the identified q̈ = f(q, q̇) against the closed-form acceleration on noise-free
states of four new trajectories, the validation rollout (5 s from a new initial condition,
Dormand–Prince 5(4), rtol 1e-8, atol 1e-10; diverged: a state non-finite or |z| ≥ 1e6, a
singular learned mass matrix, a solver failure or the step/time cap), and the wall time of
the fit (and of fit plus hyperparameter selection).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import json
import math
import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import emit  # noqa: E402

from lsindy_torch import __version__  # noqa: E402
from lsindy_torch.differentiation import DIFFERENTIATORS, estimate_derivatives  # noqa: E402
from lsindy_torch.data.noise import add_noise  # noqa: E402
from lsindy_torch.runs.setup import run_seeds
from lsindy_torch.runs.pipeline import identify  # noqa: E402
from lsindy_torch.dynamics.rollout import rollout as torch_rollout  # noqa: E402
from lsindy_torch.dynamics.rollout_metrics import rmse_per_coordinate, time_in_band  # noqa: E402
from lsindy_torch.data.simulate import simulate  # noqa: E402
from lsindy_torch.systems import make_system  # noqa: E402

SYSTEMS = ("single_pendulum", "cart_pendulum", "double_pendulum", "spherical_pendulum")
SIGMAS = (0.0, 1e-4, 1e-3, 2e-2, 6e-2, 1e-1)  # the paper's levels
METHODS = ("default", "ours", "stlsq", "sindy_pi", "weak", "ensemble")
LABELS = {"default": "ours: the default", "ours": "ours: regression alone",
          "stlsq": "SINDy (STLSQ)", "sindy_pi": "SINDy-PI", "weak": "weak SINDy",
          "ensemble": "ensemble SINDy"}
OURS = ("default", "ours")  # lsindy-train's default; the regression alone (the previous default)
REGRESSION_ALONE = ("cv_rollout=none", "eiv=none", "output_error=none")
CONF = Path(__file__).resolve().parent.parent / "conf"
STLSQ_THRESHOLDS = tuple(float(v) for v in np.logspace(-3, 1, 9))  # 1e-3 ... 10
PI_ALPHAS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)  # SINDy-PI's l1 weight λ = α · (samples)
PARSIMONY = 1.10       # the sparsest grid value whose held-out score is within 10 % of the best
PARSIMONY_FLOOR = 1e-6  # ... or within this (relative mean square: 0.1 % RMS) of it
HOLDOUT = 0.2          # fraction of the training trajectories held out for the selection
WEAK_K, WEAK_H, WEAK_P = 100, 0.3, 4  # test functions per trajectory, half-width [s], power
ENSEMBLE_MODELS = 20  # PySINDy's default n_models
MAX_STATE = 1e6        # |z| at or above this: the rollout diverged (our rollout's default)
N_EVAL_TRAJ = 4        # new noise-free trajectories for the q̈ error (the first: the rollout)


# ---- the candidate library ---------------------------------------------------------------
class PolyTrigFeatures:
    """Θ(z), z = (q, q̇): polynomial monomials (velocities, non-angle positions; degree ≤
    ``poly_order``) × sin/cos monomials of the angles (degree ≤ ``trig_order``, no cos² of one
    angle). Also the trig monomials alone, for the implicit (SINDy-PI) library."""

    def __init__(self, coordinates, angles, poly_order: int = 2, trig_order: int = 2):
        n = len(coordinates)
        self.n = n
        vel = [f"{c}_dot" for c in coordinates]
        pos = [i for i in range(n) if not angles[i]]
        self.poly_vars = pos + [n + i for i in range(n)]
        poly_names = [coordinates[i] for i in pos] + vel
        self.poly_exps = []
        for d in range(poly_order + 1):
            for combo in itertools.combinations_with_replacement(range(len(self.poly_vars)), d):
                e = np.zeros(len(self.poly_vars), dtype=int)
                for v in combo:
                    e[v] += 1
                self.poly_exps.append(e)
        self.poly_names = [_monomial_name(poly_names, e) for e in self.poly_exps]
        factors = []
        for a in (i for i in range(n) if angles[i]):
            factors += [("sin", a), ("cos", a)]
        self.factors = factors
        self.trig_terms = []
        for d in range(trig_order + 1):
            for combo in itertools.combinations_with_replacement(range(len(factors)), d):
                if any(factors[f][0] == "cos" and combo.count(f) > 1 for f in set(combo)):
                    continue  # cos² = 1 − sin²: linearly dependent on the rest
                self.trig_terms.append(combo)
        self.trig_names = [_trig_name(factors, combo, coordinates) for combo in self.trig_terms]
        self.names = [_product_name(p, t) for p in self.poly_names for t in self.trig_names]

    def __len__(self) -> int:
        return len(self.names)

    def trig(self, q: np.ndarray) -> np.ndarray:
        """``(N, K)`` sin/cos monomials of the angles at positions ``(N, n)``."""
        vals = [np.sin(q[:, a]) if kind == "sin" else np.cos(q[:, a]) for kind, a in self.factors]
        out = np.ones((q.shape[0], len(self.trig_terms)))
        for k, combo in enumerate(self.trig_terms):
            for f in combo:
                out[:, k] *= vals[f]
        return out

    def poly(self, z: np.ndarray) -> np.ndarray:
        out = np.ones((z.shape[0], len(self.poly_exps)))
        for k, e in enumerate(self.poly_exps):
            for v, p in zip(self.poly_vars, e):
                if p:
                    out[:, k] *= z[:, v] ** p
        return out

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """``(N, F)`` features at states ``(N, 2n)``."""
        z = np.asarray(z, dtype=np.float64)
        P, T = self.poly(z), self.trig(z[:, : self.n])
        return (P[:, :, None] * T[:, None, :]).reshape(z.shape[0], -1)

    def implicit(self, z: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """``(N, F + n K)``: Θ(z) and q̈_j × trig monomials (SINDy-PI's library)."""
        T = self.trig(z[:, : self.n])
        return np.hstack([self(z)] + [qdd[:, j:j + 1] * T for j in range(self.n)])

    def implicit_names(self, coordinates) -> list[str]:
        return self.names + [_product_name(f"{c}_ddot", t) for c in coordinates
                             for t in self.trig_names]


def _monomial_name(names, e) -> str:
    parts = [n if p == 1 else f"{n}^{p}" for n, p in zip(names, e) if p]
    return "*".join(parts) or "1"


def _trig_name(factors, combo, coordinates) -> str:
    counts: dict[int, int] = {}
    for f in combo:
        counts[f] = counts.get(f, 0) + 1
    parts = []
    for f, c in counts.items():
        kind, a = factors[f]
        parts.append(f"{kind}({coordinates[a]})" + (f"^{c}" if c > 1 else ""))
    return "*".join(parts) or "1"


def _product_name(a: str, b: str) -> str:
    return b if a == "1" else a if b == "1" else f"{a}*{b}"


def pysindy_library(features: PolyTrigFeatures):
    """The features as a PySINDy feature library (usable in ``SINDy`` and ``WeakPDELibrary``)."""
    from pysindy.feature_library.base import BaseFeatureLibrary, x_sequence_or_item
    from pysindy.utils import AxesArray, comprehend_axes

    class PolyTrigLibrary(BaseFeatureLibrary):
        def __init__(self, features=None):
            self.features = features

        @x_sequence_or_item
        def fit(self, x_full, y=None):
            self.n_features_in_ = int(np.shape(x_full[0])[-1])
            self.n_output_features_ = len(self.features)
            return self

        @x_sequence_or_item
        def transform(self, x_full):
            out = []
            for x in x_full:
                a = np.asarray(x)
                f = self.features(a.reshape(-1, a.shape[-1])).reshape(*a.shape[:-1], -1)
                out.append(AxesArray(f, comprehend_axes(f)))
            return out

        def get_feature_names(self, input_features=None):
            return list(self.features.names)

    return PolyTrigLibrary(features)


# ---- data: exactly what identify() builds -------------------------------------------------
@dataclass
class Cell:
    system_name: str
    sigma: float
    seed: int
    n_trajectories: int = 20
    duration: float = 5.0
    rate: float = 50.0
    system: object = None
    data: object = None          # noisy, smoothed q, q̇ and estimated q̈ (T, S, n)
    evaluation: object = None    # noise-free new trajectories (q̈ error; the first: rollout)
    features: PolyTrigFeatures = None
    truth_rows: list = field(default_factory=list)   # per q̈ row: coefficients or None
    implicit_truth: list = field(default_factory=list)  # rows of M q̈ − f in the PI library

    def config(self, method: str = "default") -> dict:
        """What ``lsindy-train`` runs on this cell (conf/train.yaml composed, as its entry
        point does): its default, or with ``method="ours"`` the regression alone."""
        from hydra import compose, initialize_config_dir
        from omegaconf import OmegaConf
        overrides = [f"system={self.system_name}", f"seed={self.seed}",
                     f"noise.sigma={self.sigma!r}", "noise.on=q_qd",
                     f"data.n_trajectories={self.n_trajectories}",
                     f"data.duration={self.duration!r}", f"data.rate={self.rate!r}"]
        overrides += list(REGRESSION_ALONE) if method == "ours" else []
        with initialize_config_dir(config_dir=str(CONF), version_base=None):
            cfg = compose("train", overrides=overrides)
        return OmegaConf.to_container(cfg, resolve=True)


def prepare(cell: Cell) -> Cell:
    seeds = run_seeds(cell.seed)
    system = make_system(cell.system_name)
    clean = simulate(system, n_trajectories=cell.n_trajectories, duration=cell.duration,
                     rate=cell.rate, seed=seeds["simulate"])
    data = add_noise(clean, cell.sigma, "q_qd", seed=seeds["noise"])
    if data.qdd is None:
        data = estimate_derivatives(data, DIFFERENTIATORS["savgol"](window=None, order=3))
    cell.system, cell.data = system, data
    cell.evaluation = simulate(system, n_trajectories=N_EVAL_TRAJ, duration=5.0, rate=50.0,
                               seed=seeds["validate"])
    cell.features = PolyTrigFeatures(system.coordinates, system.angles)
    cell.truth_rows = explicit_truth(cell)
    cell.implicit_truth = implicit_truth(cell)
    return cell


def _states(data):
    z = np.concatenate([data.flat("q"), data.flat("qd")], axis=1)
    return z, data.flat("qdd")


def explicit_truth(cell: Cell, tol: float = 1e-9) -> list:
    """Per q̈ row: the true expansion ``{index: coefficient}`` if q̈_i lies in the explicit
    library (least squares on noise-free states, relative residual < ``tol``), else None."""
    z, qdd = _states(cell.evaluation)
    qdd = cell.system.closed_form_acceleration(z[:, : cell.system.n_dof], z[:, cell.system.n_dof:])
    X = cell.features(z)
    out = []
    for i in range(qdd.shape[1]):
        c, *_ = np.linalg.lstsq(X, qdd[:, i], rcond=None)
        res = np.linalg.norm(X @ c - qdd[:, i]) / np.linalg.norm(qdd[:, i])
        if res < tol:
            keep = np.abs(c) > 1e-8 * np.abs(c).max()
            out.append({int(k): float(c[k]) for k in np.flatnonzero(keep)})
        else:
            out.append(None)
    return out


def implicit_truth(cell: Cell) -> list:
    """The rows of M(q) q̈ − f(q, q̇) as coefficient vectors on the implicit library (exact:
    regressed on noise-free states with random accelerations; the residual is checked)."""
    z, _ = _states(cell.evaluation)
    n = cell.system.n_dof
    qdd = np.random.default_rng(0).standard_normal((z.shape[0], n))
    M, f = cell.system.mass_and_force(z[:, :n], z[:, n:])
    rows = np.einsum("bij,bj->bi", M, qdd) - f
    X = cell.features.implicit(z, qdd)
    out = []
    for i in range(n):
        c, *_ = np.linalg.lstsq(X, rows[:, i], rcond=None)
        res = np.linalg.norm(X @ c - rows[:, i]) / np.linalg.norm(rows[:, i])
        if res > 1e-9:
            raise AssertionError(f"{cell.system_name}: row {i} of M q̈ = f is not in the "
                                 f"implicit library (residual {res:.2g})")
        c[np.abs(c) < 1e-8 * np.abs(c).max()] = 0.0
        out.append(c)
    return out


def split(cell: Cell):
    """(fit, held-out) trajectory indices: the last ``HOLDOUT`` fraction is held out."""
    T = cell.data.n_trajectories
    h = max(1, int(round(HOLDOUT * T)))
    return np.arange(T - h), np.arange(T - h, T)


def traj_lists(data, idx):
    zs = [np.concatenate([data.q[k], data.qd[k]], axis=1) for k in idx]
    zds = [np.concatenate([data.qd[k], data.qdd[k]], axis=1) for k in idx]
    return zs, zds


def held_out_score(pred: np.ndarray, target: np.ndarray) -> float:
    """Mean over samples and coordinates of the squared error / the target's variance."""
    if not np.isfinite(pred).all():
        return math.inf
    var = np.maximum(target.var(axis=0), np.finfo(float).tiny)
    return float(np.mean((pred - target) ** 2 / var))


def parsimonious(values, scores) -> int:
    """Index of the sparsest (largest) grid value whose score is within PARSIMONY × best."""
    best = min(scores)
    if not math.isfinite(best):
        return len(values) - 1
    ok = [i for i, s in enumerate(scores) if s <= max(PARSIMONY * best, best + PARSIMONY_FLOOR)]
    return max(ok, key=lambda i: values[i])


# ---- PySINDy methods ---------------------------------------------------------------------
@dataclass
class Identified:
    """An identified model: ``qdd(z)`` (N, 2n) -> (N, n), plus its bookkeeping."""
    method: str
    qdd: object = None
    fit_time: float = math.nan
    select_time: float = math.nan
    status: str = "ok"
    message: str = ""
    support: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


def _quiet():
    return contextlib.redirect_stdout(io.StringIO())


def _explicit_model(features, coef_qdd):
    return lambda z: features(z) @ coef_qdd.T


def _stlsq_fit(cell, idx, threshold):
    import pysindy as ps
    zs, zds = traj_lists(cell.data, idx)
    model = ps.SINDy(optimizer=ps.STLSQ(threshold=threshold),
                     feature_library=pysindy_library(cell.features))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "threshold eliminated all coefficients" in the sweep
        model.fit(zs, t=cell.data.t[0], x_dot=zds)
    return model, time.perf_counter() - t0


def _strong_score(cell, coef_qdd, idx) -> float:
    zs, zds = traj_lists(cell.data, idx)
    z, zd = np.concatenate(zs), np.concatenate(zds)
    return held_out_score(cell.features(z) @ coef_qdd.T, zd[:, cell.system.n_dof:])


def select_stlsq(cell):
    """(threshold, scores, seconds): the held-out sweep of STLSQ's threshold."""
    n = cell.system.n_dof
    fit_idx, hold_idx = split(cell)
    t0 = time.perf_counter()
    scores = []
    for thr in STLSQ_THRESHOLDS:
        model, _ = _stlsq_fit(cell, fit_idx, thr)
        scores.append(_strong_score(cell, model.coefficients()[n:], hold_idx))
    return STLSQ_THRESHOLDS[parsimonious(STLSQ_THRESHOLDS, scores)], scores, \
        time.perf_counter() - t0


def run_stlsq(cell, selection=None) -> Identified:
    n = cell.system.n_dof
    thr, scores, t_sel = selection or select_stlsq(cell)
    model, t_fit = _stlsq_fit(cell, np.arange(cell.data.n_trajectories), thr)
    coef = np.asarray(model.coefficients())[n:]
    out = Identified("stlsq", _explicit_model(cell.features, coef), t_fit, t_sel + t_fit)
    out.support = explicit_support(cell, coef)
    out.extra = {"threshold": thr, "selection_scores": dict(zip(map(str, STLSQ_THRESHOLDS), scores)),
                 "n_terms": int(np.count_nonzero(coef)), "equations": equations(cell, coef)}
    return out


def run_ensemble(cell, selection=None, seed=0) -> Identified:
    """Bagging (bootstrap of the samples) around STLSQ at the held-out STLSQ threshold; the
    median model (PySINDy's default aggregation) and the inclusion probabilities."""
    import pysindy as ps
    n = cell.system.n_dof
    thr, _, t_sel = selection or select_stlsq(cell)
    zs, zds = traj_lists(cell.data, np.arange(cell.data.n_trajectories))
    np.random.seed(seed)
    opt = ps.EnsembleOptimizer(ps.STLSQ(threshold=thr), bagging=True, n_models=ENSEMBLE_MODELS)
    model = ps.SINDy(optimizer=opt, feature_library=pysindy_library(cell.features))
    t0 = time.perf_counter()
    model.fit(zs, t=cell.data.t[0], x_dot=zds)
    t_fit = time.perf_counter() - t0
    coef = np.asarray(model.coefficients())[n:]
    inclusion = (np.abs(np.asarray(opt.coef_list)[:, n:]) > 0).mean(axis=0)
    out = Identified("ensemble", _explicit_model(cell.features, coef), t_fit, t_sel + t_fit)
    out.support = explicit_support(cell, coef, inclusion)
    out.extra = {"threshold": thr, "n_models": ENSEMBLE_MODELS,
                 "n_terms": int(np.count_nonzero(coef)), "equations": equations(cell, coef)}
    return out


def _weak_model(cell, threshold, seed):
    import pysindy as ps
    np.random.seed(seed)  # WeakPDELibrary draws its subdomain centres from np.random
    weak = ps.WeakPDELibrary(function_library=pysindy_library(cell.features),
                             spatiotemporal_grid=cell.data.t[0], K=WEAK_K, H_xt=WEAK_H, p=WEAK_P)
    return ps.SINDy(optimizer=ps.STLSQ(threshold=threshold), feature_library=weak)


def _weak_fit(cell, idx, threshold, seed):
    zs, _ = traj_lists(cell.data, idx)
    model = _weak_model(cell, threshold, seed)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(zs, t=cell.data.t[0])
    return model, time.perf_counter() - t0


def run_weak(cell, seed=0) -> Identified:
    n = cell.system.n_dof
    fit_idx, hold_idx = split(cell)
    t0 = time.perf_counter()
    scores = []
    for thr in STLSQ_THRESHOLDS:
        model, _ = _weak_fit(cell, fit_idx, thr, seed)
        lib = model.feature_library
        zs, _ = traj_lists(cell.data, hold_idx)
        G = np.concatenate([np.asarray(g) for g in lib.transform(zs)])
        b = np.concatenate([lib.convert_u_dot_integral(z) for z in zs])[:, n:]
        scores.append(held_out_score(G @ np.asarray(model.coefficients())[n:].T, b))
    thr = STLSQ_THRESHOLDS[parsimonious(STLSQ_THRESHOLDS, scores)]
    t_sel = time.perf_counter() - t0
    model, t_fit = _weak_fit(cell, np.arange(cell.data.n_trajectories), thr, seed)
    coef = np.asarray(model.coefficients())[n:]
    if coef.shape[1] != len(cell.features):
        raise AssertionError("weak library features do not match the explicit library")
    out = Identified("weak", _explicit_model(cell.features, coef), t_fit, t_sel + t_fit)
    out.support = explicit_support(cell, coef)
    out.extra = {"threshold": thr, "selection_scores": dict(zip(map(str, STLSQ_THRESHOLDS), scores)),
                 "K": WEAK_K, "H_xt": WEAK_H, "p": WEAK_P,
                 "n_terms": int(np.count_nonzero(coef)), "equations": equations(cell, coef)}
    return out


class _Timeout(Exception):
    pass


def _pi_models(X, lhs, alpha, deadline, n_samples=None):
    """SINDyPI (l1, cvxpy) for each left-hand side in ``lhs``: {m: ξ_m}; λ = α · n_samples.

    ``X`` may be the R factor of the feature matrix's QR decomposition instead of the matrix
    itself: ‖Θ_m − Θξ‖² = ‖R_m − Rξ‖² for every ξ (Q has orthonormal columns), so the
    problem and its solution are the same, at a fraction of cvxpy's cost (``n_samples``
    then gives the original number of samples)."""
    import pysindy as ps
    n_samples = X.shape[0] if n_samples is None else n_samples
    out = {}
    for m in lhs:
        if time.perf_counter() > deadline:
            raise _Timeout()
        opt = ps.SINDyPI(reg_weight_lam=alpha * n_samples, model_subset=[int(m)],
                         max_iter=10000, tol=1e-5)
        with _quiet(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            opt.fit(X, X)
        xi = np.asarray(opt.coef_)[m].copy()
        xi[m] = 0.0
        out[int(m)] = np.nan_to_num(xi)
    return out


def _pi_equations(cell, models: dict):
    """q̈(z) from implicit relations Θ_m = Θ·ξ_m, linear in q̈: A(q) q̈ = b(z)."""
    n, F = cell.system.n_dof, len(cell.features)
    K = len(cell.features.trig_terms)
    W = []
    for m, xi in models.items():
        w = -xi
        w[m] += 1.0          # w · Θ_PI = 0
        W.append(w)
    W = np.array(W)          # (n, F + nK)

    def qdd(z):
        Th, T = cell.features(z), cell.features.trig(z[:, :n])
        A = np.stack([T @ W[:, F + j * K: F + (j + 1) * K].T for j in range(n)], axis=-1)
        b = -Th @ W[:, :F].T
        with np.errstate(all="ignore"):
            det_ok = np.abs(np.linalg.det(A)) > 1e-12 * np.abs(A).max(axis=(1, 2)) ** n
            out = np.full(b.shape, np.nan)
            if det_ok.any():
                out[det_ok] = np.linalg.solve(A[det_ok], b[det_ok][..., None])[..., 0]
        return out
    return qdd


def _pi_select_tuple(cell, models: dict, z, target):
    """The n models (distinct left-hand sides) whose explicit q̈ scores best on held-out data."""
    best = (math.inf, None)
    for combo in itertools.combinations(sorted(models), cell.system.n_dof):
        s = held_out_score(_pi_equations(cell, {m: models[m] for m in combo})(z), target)
        if s < best[0]:
            best = (s, combo)
    return best


def run_sindy_pi(cell, time_limit: float = 600.0) -> Identified:
    n, F = cell.system.n_dof, len(cell.features)
    lhs = list(range(F, F + n * len(cell.features.trig_terms)))
    fit_idx, hold_idx = split(cell)
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    zs, zds = traj_lists(cell.data, fit_idx)
    z, zd = np.concatenate(zs), np.concatenate(zds)
    Xfit = cell.features.implicit(z, zd[:, n:])
    Rfit = np.linalg.qr(Xfit, mode="r")  # the same l1 problems, p rows instead of N (see above)
    zs, zds = traj_lists(cell.data, hold_idx)
    zh, target = np.concatenate(zs), np.concatenate(zds)[:, n:]
    out = Identified("sindy_pi")
    try:
        scores, combos = [], []
        for alpha in PI_ALPHAS:
            models = _pi_models(Rfit, lhs, alpha, deadline, n_samples=Xfit.shape[0])
            s, combo = _pi_select_tuple(cell, models, zh, target)
            scores.append(s)
            combos.append(combo)
        k = parsimonious(PI_ALPHAS, scores)
        if combos[k] is None:
            raise RuntimeError("no pair of implicit models gives a solvable q̈")
        t_sel = time.perf_counter() - t0
        t1 = time.perf_counter()  # the final fit: on the full feature matrix, as a user would
        zs, zds = traj_lists(cell.data, np.arange(cell.data.n_trajectories))
        z, zd = np.concatenate(zs), np.concatenate(zds)
        X = cell.features.implicit(z, zd[:, n:])
        models = _pi_models(X, combos[k], PI_ALPHAS[k], math.inf)
        out.fit_time = time.perf_counter() - t1
        out.select_time = t_sel + out.fit_time
    except _Timeout:
        out.status, out.message = "timeout", f"SINDy-PI stopped after {time_limit:g} s"
        out.select_time = time.perf_counter() - t0
        return out
    except RuntimeError as err:
        out.status, out.message = "failed", str(err)
        return out
    out.qdd = _pi_equations(cell, models)
    names = cell.features.implicit_names(cell.system.coordinates)
    out.support = implicit_support(cell, models, X)
    out.extra = {"alpha": PI_ALPHAS[k], "lambda": PI_ALPHAS[k] * X.shape[0],
                 "selection_scores": dict(zip(map(str, PI_ALPHAS), scores)),
                 "left_hand_sides": [names[m] for m in models],
                 "equations": [_implicit_equation(names, m, xi) for m, xi in models.items()]}
    return out


def _implicit_equation(names, m, xi, digits=4) -> str:
    terms = [f"{xi[j]:+.{digits}g} {names[j]}" for j in np.flatnonzero(np.abs(xi) > 0)
             if abs(xi[j]) >= 10 ** -digits]
    return f"{names[m]} = " + (" ".join(terms) or "0")


# ---- support -------------------------------------------------------------------------------
def explicit_support(cell, coef, inclusion=None) -> dict:
    """Per q̈ row: exact / counts against the true expansion, or n/a (truth not in library)."""
    rows = {}
    for i, (c, truth) in enumerate(zip(coef, cell.truth_rows)):
        name = cell.system.coordinates[i]
        if truth is None:
            rows[name] = {"status": "n/a"}
            continue
        found, true = set(np.flatnonzero(c).tolist()), set(truth)
        row = {"status": "exact" if found == true else "wrong",
               "false_positives": len(found - true), "false_negatives": len(true - found)}
        if inclusion is not None:
            inc = inclusion[i]
            false = [j for j in range(len(inc)) if j not in true]
            row["min_inclusion_true"] = float(min(inc[j] for j in true))
            row["max_inclusion_false"] = float(max((inc[j] for j in false), default=0.0))
        rows[name] = row
    return rows


def implicit_support(cell, models: dict, X) -> dict:
    """Each implicit equation against the true rows of M q̈ = f (up to scale): a term counts
    when its share of the left-hand side, |ξ_j|·rms(Θ_j) / rms(Θ_m), is at least 1e-3 (the
    l1 solution's zeros are zeros only to the solver's tolerance)."""
    rms = np.sqrt(np.mean(X ** 2, axis=0))
    rows = {}
    names = cell.features.implicit_names(cell.system.coordinates)
    for m, xi in models.items():
        w = -xi.copy()
        w[m] = 1.0
        share = np.abs(w) * rms / rms[m]
        found = set(np.flatnonzero(share >= 1e-3).tolist())
        best = None
        for c in cell.implicit_truth:
            if c[m] == 0:
                continue
            true = set(np.flatnonzero(c).tolist())
            extra = sorted(found - true)
            cand = {"status": "exact" if found == true else "wrong",
                    "false_positives": len(found - true), "false_negatives": len(true - found),
                    "largest_extra_share": float(max((share[j] for j in extra), default=0.0))}
            key = cand["false_positives"] + cand["false_negatives"]
            if best is None or key < best[0]:
                best = (key, cand)
        rows[names[m]] = best[1] if best else {"status": "wrong (LHS in no true row)"}
    return rows


def equations(cell, coef, digits=4) -> list[str]:
    out = []
    for i, c in enumerate(coef):
        terms = [f"{c[j]:+.{digits}g} {cell.features.names[j]}" for j in np.flatnonzero(c)]
        out.append(f"{cell.system.coordinates[i]}_ddot = " + (" ".join(terms) or "0"))
    return out


def support_text(support: dict) -> str:
    if "exact_support" in support:  # ours
        return ("exact" if support["exact_support"] else
                f"wrong (+{support['false_positives']}/−{support['false_negatives']})")
    parts = []
    for name, row in support.items():
        s = row["status"]
        if s == "wrong" and "false_positives" in row:
            s = f"wrong (+{row['false_positives']}/−{row['false_negatives']}"
            if row.get("false_positives") and "largest_extra_share" in row:
                s += f", largest extra {row['largest_extra_share']:.1%} of LHS"
            s += ")"
        parts.append(s)
    if all(p == "n/a" for p in parts):
        return "n/a (truth not in library)"
    if len(set(parts)) == 1:
        return parts[0]
    return "; ".join(f"{n}: {p}" for n, p in zip(support, parts))


# ---- ours --------------------------------------------------------------------------------
def run_ours(cell, method: str = "default") -> tuple[Identified, object]:
    """``identify()`` as ``lsindy-train`` runs it (``method``: "default", or "ours" for the
    regression alone). Fit time: every stage after the data and their derivatives (library
    hygiene, regression, and for the default the EIV, cross-validated rollout and
    output-error stages)."""
    run = identify(cell.config(method))
    for name in ("q", "qd", "qdd"):  # the same data as the peers got
        if not np.array_equal(getattr(run.data, name), getattr(cell.data, name)):
            raise AssertionError(f"identify() built other data ({name}) than the comparison")
    model = run.fit.model
    fit = sum(v for k, v in run.timings.items() if k not in ("data", "derivatives", "total"))
    n = cell.system.n_dof

    def qdd(z):
        with torch.no_grad():
            zt = torch.as_tensor(z, dtype=torch.float64)
            try:
                return model(zt[:, :n], zt[:, n:], check=False).numpy()
            except torch.linalg.LinAlgError:  # a singular learned mass matrix somewhere:
                out = np.full((len(z), n), np.nan)  # NaN there, the rest as usual
                for i in range(len(z)):
                    try:
                        out[i] = model(zt[i:i + 1, :n], zt[i:i + 1, n:], check=False).numpy()[0]
                    except torch.linalg.LinAlgError:
                        pass
                return out
    met = run.metrics()
    out = Identified(method, qdd, fit, fit)
    out.support = {k: met[k] for k in ("exact_support", "true_positives", "false_positives",
                                       "false_negatives")}
    out.extra = {"lagrangian": model.lagrangian_terms(), "dissipation": model.dissipation_terms(),
                 "max_rel_coef_error": met["max_rel_coef_error"], "timings": run.timings}
    return out, model


# ---- evaluation ------------------------------------------------------------------------------
def qdd_error(cell, model: Identified) -> dict:
    """Relative RMS error of q̈ per coordinate on the noise-free evaluation states."""
    z, _ = _states(cell.evaluation)
    n = cell.system.n_dof
    true = cell.system.closed_form_acceleration(z[:, :n], z[:, n:])
    pred = model.qdd(z)
    if not np.isfinite(pred).all():
        bad = float(np.mean(~np.isfinite(pred).all(axis=1)))
        return {"max": math.inf, "per_coordinate": None, "non_finite_fraction": bad}
    err = np.sqrt(np.mean((pred - true) ** 2, axis=0)) / np.sqrt(np.mean(true ** 2, axis=0))
    return {"max": float(err.max()),
            "per_coordinate": dict(zip(cell.system.coordinates, map(float, err)))}


class _Stop(Exception):
    def __init__(self, status, what):
        super().__init__(what)
        self.status, self.what = status, what


def rollout_numpy(qdd_fn, z0, t, n, max_seconds=60.0, max_steps=100_000):
    """Integrate ż = (q̇, q̈(z)) with Dormand–Prince 5(4) (scipy RK45) from ``z0`` over ``t``;
    the samples before a failure: ``(Z (S', 2n), status, message)``."""
    from scipy.integrate import RK45
    deadline = time.monotonic() + max_seconds

    def f(_t, z):
        if time.monotonic() > deadline:
            raise _Stop("step_limit", "wall-clock budget used up")
        if not np.isfinite(z).all() or np.abs(z).max() >= MAX_STATE:
            raise _Stop("blow_up", f"state left |z| < {MAX_STATE:g}")
        a = qdd_fn(z[None])[0]
        if not np.isfinite(a).all():
            raise _Stop("blow_up", "acceleration became non-finite (singular learned equations)")
        return np.concatenate([z[n:], a])

    solver = RK45(f, float(t[0]), np.asarray(z0, dtype=np.float64), float(t[-1]), rtol=1e-8,
                  atol=1e-10)
    out, k, steps = [np.asarray(z0, dtype=np.float64)], 1, 0
    status, message = "ok", ""
    while solver.status == "running" and k < len(t):
        try:
            solver.step()
        except _Stop as stop:
            status, message = stop.status, stop.what
            break
        steps += 1
        if solver.status == "failed":
            status, message = "step_limit", "solver failed (step size too small)"
            break
        if steps > max_steps:
            status, message = "step_limit", f"solver step limit ({max_steps}) reached"
            break
        dense = solver.dense_output()
        while k < len(t) and t[k] <= solver.t + 1e-12:
            zk = dense(t[k])
            if not np.isfinite(zk).all() or np.abs(zk).max() >= MAX_STATE:
                status, message = "blow_up", f"state left |z| < {MAX_STATE:g}"
                break
            out.append(zk)
            k += 1
        if status != "ok":
            break
    return np.array(out), status, message


def rollout_metrics(cell, model: Identified, ours_model=None) -> dict:
    ev = cell.evaluation
    n = cell.system.n_dof
    t = ev.t[0]
    t0 = time.perf_counter()
    if ours_model is not None:
        res = torch_rollout(ours_model, ev.q[0, 0], ev.qd[0, 0], t, method="dopri5", rtol=1e-8,
                            atol=1e-10, max_state=MAX_STATE, max_steps=100_000, max_seconds=60.0)
        q = res.q[0].numpy()
        status, message = res.status, res.message
    else:
        Z, status, message = rollout_numpy(model.qdd, np.concatenate([ev.q[0, 0], ev.qd[0, 0]]), t, n)
        q = Z[:, :n]
    reached = float(t[len(q) - 1])
    rmse = rmse_per_coordinate(ev.q[0], q, cell.system.angles).numpy()
    band = time_in_band(t, ev.q[0], q, 0.1, cell.system.angles)
    return {"status": status, "message": message, "t_reached": reached,
            "diverged": status != "ok", "rmse_max": float(rmse.max()),
            "rmse": dict(zip(cell.system.coordinates, map(float, rmse))),
            "time_in_band_0.1": float(band[0]), "seconds": time.perf_counter() - t0}


def run_cell(system_name: str, sigma: float, seed: int, methods=METHODS,
             n_trajectories: int = 20, pi_time_limit: float = 600.0, log=print) -> list[dict]:
    """Every method on one (system, σ, seed): a list of records (JSON-ready)."""
    cell = prepare(Cell(system_name, float(sigma), int(seed), n_trajectories=n_trajectories))
    records = []
    selection = None
    for method in methods:
        t0 = time.perf_counter()
        ours_model = None
        try:
            if method in OURS:
                model, ours_model = run_ours(cell, method)
            elif method in ("stlsq", "ensemble"):
                if selection is None:
                    selection = select_stlsq(cell)
                model = (run_stlsq if method == "stlsq" else run_ensemble)(cell, selection)
            elif method == "weak":
                model = run_weak(cell, seed=seed)
            elif method == "sindy_pi":
                model = run_sindy_pi(cell, pi_time_limit)
            else:
                raise ValueError(f"unknown method {method!r}; known: {METHODS}")
        except Exception as err:  # noqa: BLE001 -- one failing method must not end the grid
            model = Identified(method, status="failed", message=f"{type(err).__name__}: {err}")
        rec = {"method": method, "system": system_name, "sigma": float(sigma), "seed": int(seed),
               "status": model.status, "message": model.message, "fit_time": model.fit_time,
               "fit_and_selection_time": model.select_time, "support": model.support,
               "support_text": support_text(model.support) if model.support else "—",
               **{k: v for k, v in model.extra.items()}}
        if model.qdd is not None:
            try:
                rec["qdd_error"] = qdd_error(cell, model)
                rec["rollout"] = rollout_metrics(cell, model, ours_model)
            except Exception as err:  # noqa: BLE001
                rec["status"] = "failed"
                rec["message"] = f"evaluation: {type(err).__name__}: {err}"
        rec["cell_seconds"] = time.perf_counter() - t0
        records.append(rec)
        log(f"  {system_name:18s} σ={sigma:<6g} seed={seed} {method:9s} {rec['status']:7s} "
            f"support {rec['support_text']:28s} q̈ err "
            f"{rec.get('qdd_error', {}).get('max', math.nan):9.3g}  rollout "
            f"{_rollout_text(rec):24s} fit {model.fit_time:7.3f} s "
            f"(with selection {model.select_time:7.2f} s)")
    return records


# ---- report ------------------------------------------------------------------------------------
def _rollout_text(rec) -> str:
    r = rec.get("rollout")
    if r is None:
        return "—"
    if r["diverged"]:
        return f"diverged at t = {r['t_reached']:.2f} s"
    return f"{r['rmse_max']:.2e}"


def _qdd_text(rec) -> str:
    e = rec["qdd_error"]
    if e["max"] == math.inf and e.get("non_finite_fraction") is not None:
        return f"∞ (q̈ non-finite at {e['non_finite_fraction']:.1%} of the states)"
    return _g(e["max"])


def _g(x, fmt=".2e") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else \
        ("∞" if x == math.inf else format(x, fmt))


def _median(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.median(xs)) if xs else math.nan


def cell_text(recs: list[dict]) -> list[str]:
    """Table cells for one (method, system, σ) over its seeds."""
    if len(recs) == 1:
        r = recs[0]
        if r["status"] != "ok":
            return [r["status"] + (f": {r['message']}" if r["message"] else ""), "—", "—",
                    _g(r["fit_time"], ".3f"), _g(r["fit_and_selection_time"], ".2f")]
        return [r["support_text"], _qdd_text(r), _rollout_text(r),
                _g(r["fit_time"], ".3f"), _g(r["fit_and_selection_time"], ".2f")]
    ok = [r for r in recs if r["status"] == "ok"]
    sup = {}
    for r in ok:
        sup[r["support_text"]] = sup.get(r["support_text"], 0) + 1
    support = ", ".join(f"{k} ({v}/{len(recs)})" for k, v in sup.items()) or "—"
    div = sum(r["rollout"]["diverged"] for r in ok)
    roll = _g(_median([r["rollout"]["rmse_max"] for r in ok if not r["rollout"]["diverged"]]))
    if div:
        roll += f", {div}/{len(recs)} diverged"
    return [support, _g(_median([r["qdd_error"]["max"] for r in ok])), roll,
            _g(_median([r["fit_time"] for r in recs]), ".3f"),
            _g(_median([r["fit_and_selection_time"] for r in recs]), ".2f")]


def report(records: list[dict], cmd: str, out: Path, runtime: float, meta: dict) -> str:
    systems = [s for s in SYSTEMS if any(r["system"] == s for r in records)]
    methods = [m for m in METHODS if any(r["method"] == m for r in records)]
    sigmas = sorted({r["sigma"] for r in records})
    seeds = sorted({r["seed"] for r in records})
    by = {}
    for r in records:
        by.setdefault((r["method"], r["system"], r["sigma"]), []).append(r)
    v = meta["versions"]
    machine = meta.get("machine", platform.machine())
    threads = meta.get("torch_threads", "?")
    js, png = Path(out).with_suffix(".json").name, Path(out).with_suffix(".png").name
    L = ["# Our method next to PySINDy, on the same data", "",
         f"Made by `{cmd}` ({runtime / 60:.1f} min on {machine}; torch "
         f"{v['torch']} with {threads} threads, pysindy {v['pysindy']}, cvxpy "
         f"{v.get('cvxpy', '?')}, lsindy_torch {v['lsindy_torch']}). Every number is in "
         f"[{js}]({js}); the plot: [{png}]({png}) (q̈ error and rollout RMSE against σ, one "
         f"line per method; × marks a diverged rollout).", "",
         "## Protocol", "",
         "* **Same data for every method.** Per system, σ and seed: our simulator (20 "
         "trajectories × 5 s at 50 Hz, the run's `simulate` seed), our noise (Gaussian, "
         "independent per channel, on q and q̇, the run's `noise` seed), our Savitzky–Golay "
         "estimate of q̈ (and the smoothed q, q̇; window by GCV), i.e. exactly the arrays "
         "`identify()` fits (checked element by element). At σ = 0 the simulator's exact q̈ is "
         "used (as in `identify()`). Seeds: " + ", ".join(map(str, seeds)) + ".",
         "* **ours: the default**: `identify()` on `conf/train.yaml` as `lsindy-train` composes "
         "it with no flags but the data's (weak form, APGD, λ path + BIC, t-test refits with "
         "the admissibility constraint, then errors-in-variables (SIMEX, 10 draws), forward "
         "selection by cross-validated rollout and the output-error refinement with its "
         "likelihood tests; passive with the mass anchor: the true mean ∂²L/∂q̇_i² over the "
         "data for the coordinate of the first kinetic term, `anchor=mass`), the default "
         "Lagrangian library (polynomial × trig, degree 2 / order 2) and Rayleigh library. "
         "**ours: regression alone**: the same with `" + " ".join(REGRESSION_ALONE) + "` "
         "(the previous default).",
         "* **PySINDy** identifies ż = (q̇, q̈) from z = (q, q̇); only the q̈ rows matter (the "
         "q̇ rows are the kinematics and are used exactly in the rollouts). Explicit library "
         "(STLSQ, weak, ensemble): products of polynomial monomials of degree ≤ 2 in the "
         "velocities and non-angle positions (x of the cart, φ of the spherical pendulum) with "
         "sin/cos monomials of the angles of degree ≤ 2 (cos² dropped, = 1 − sin²): 15, 50, 78, "
         "50 features. It contains the single pendulum's q̈ and the spherical pendulum's θ̈ "
         "*exactly*; the cart's and the double pendulum's q̈ and the spherical φ̈ (∝ 1/sin²θ) "
         "are rational in sin/cos (the inverse of the mass matrix), so no finite polynomial × "
         "trig library contains them and these rows are approximations (support: "
         "\"n/a (truth not in library)\"). SINDy-PI's implicit library adds q̈_j × (the sin/cos "
         "monomials): every row of M(q) q̈ = f(q, q̇) is then a sparse relation among the "
         "features, for all four systems — the reason the paper compares with SINDy-PI.",
         f"* **SINDy (STLSQ)**: `ps.SINDy(STLSQ(threshold))` with our derivative estimate as "
         f"`x_dot`. **Ensemble SINDy**: `ps.EnsembleOptimizer(STLSQ(threshold), bagging=True, "
         f"n_models={ENSEMBLE_MODELS})` (bootstrap of the samples; the median model, PySINDy's "
         f"default; the inclusion probabilities are in the JSON) at STLSQ's held-out threshold. "
         f"**Weak SINDy**: `ps.WeakPDELibrary(function_library=<the explicit library>, "
         f"K={WEAK_K}, H_xt={WEAK_H}, p={WEAK_P})` (test functions (1 − s²)^{WEAK_P} on "
         f"{2 * WEAK_H:g} s windows, as ours) with STLSQ; it uses only q and q̇, never q̈. "
         f"**SINDy-PI**: `ps.SINDyPI` (l1, cvxpy) on the implicit library, one model per "
         f"candidate left-hand side q̈_j × (sin/cos monomial), λ = α·N; the n implicit "
         f"equations (distinct left-hand sides) whose solved q̈ = A(q)⁻¹ b(q, q̇) scores best on "
         f"the held-out trajectories make the model.",
         f"* **Hyperparameters from held-out data, never from the truth.** The last "
         f"{int(HOLDOUT * 100)} % of the trajectories are held out; each grid value is fitted on "
         f"the rest and scored by the held-out q̈ error (per coordinate, squared error / variance "
         f"of the estimated q̈; weak SINDy: the held-out weak-form residual); the sparsest value "
         f"within {int(round((PARSIMONY - 1) * 100))} % of the best score (or within "
         f"{PARSIMONY_FLOOR:g} of it: a floor for noise-free data, where every score is "
         f"tiny) is taken and the model refitted on all trajectories. STLSQ threshold ∈ "
         f"{{{', '.join(f'{v:.3g}' for v in STLSQ_THRESHOLDS)}}}; SINDy-PI α ∈ "
         f"{{{', '.join(f'{v:g}' for v in PI_ALPHAS)}}}. Ours chooses its λ itself (path + BIC).",
         "* **Metrics.** *Support*: ours — exact support of L and D (+false/−missed terms); "
         "explicit PySINDy — each q̈ row whose truth lies in the library against its true "
         "expansion; SINDy-PI — each implicit equation against the true row of M q̈ = f with "
         "that left-hand side, up to scale (a term counts when |ξ_j|·rms(Θ_j) ≥ 1e-3·rms(LHS): "
         "the l1 solution has zeros only to the solver's tolerance). *q̈ error*: relative RMS "
         "error of the identified q̈ = f(q, q̇) (ours: `LagrangianModel.forward`) against the "
         "closed-form acceleration on the noise-free states of 4 new trajectories (the "
         "`validate` seed), the worst coordinate. *Rollout*: 5 s from a new initial condition "
         "(the first of those trajectories), Dormand–Prince 5(4), rtol 1e-8, atol 1e-10 (ours: "
         "`lsindy_torch.dynamics.rollout`, PySINDy: scipy `RK45` on the identified right-hand "
         "side), RMSE "
         "of q, the worst coordinate (angles wrapped); *diverged at t*: a non-finite state or "
         f"|z| ≥ {MAX_STATE:g}, a singular learned mass matrix / implicit system, a solver "
         "failure or the 60 s / 1e5-step cap. *Fit [s]*: wall time of the final fit (ours: "
         "every stage after the data and their derivatives — library hygiene, regression "
         "matrix, solve, refits, and for the default its EIV, cross-validated rollout and "
         "output-error stages; "
         "PySINDy: `model.fit` / the SINDy-PI solves); *with selection*: plus the held-out "
         "hyperparameter sweep (ours selects inside its fit).", ""]
    for system in systems:
        L += [f"## {system}", "", validation_line(system, seeds[0]), "",
              "| method | σ | support | q̈ rel. error | rollout RMSE (5 s) | fit [s] | with selection [s] |",
              "|---|---|---|---|---|---|---|"]
        for method in methods:
            for sigma in sigmas:
                recs = by.get((method, system, sigma))
                if recs:
                    L.append(f"| {LABELS[method]} | {sigma:g} | " + " | ".join(cell_text(recs)) + " |")
        L.append("")
    L += summary(by, systems, methods, sigmas)
    for ref in OURS:
        L += timing_ratios(by, systems, methods, sigmas, ref)
    L += sindy_pi_check(by, systems, sigmas)
    L += caveats()
    return "\n".join(L) + "\n"


def validation_line(system: str, seed: int) -> str:
    """Where the validation rollout starts (the first of the evaluation trajectories)."""
    sys_ = make_system(system)
    rng = np.random.default_rng(run_seeds(seed)["validate"])
    states = [sys_.sample_initial_state(rng) for _ in range(N_EVAL_TRAJ)]
    fmt = lambda v: "(" + ", ".join(f"{x:.3g}" for x in v) + ")"
    coords = ", ".join(sys_.coordinates)
    return (f"Rollout from q0 = {fmt(states[0][0])}, q̇0 = {fmt(states[0][1])} (q = ({coords}), "
            f"seed {seed}); the q̈ error is over the 5 s trajectories from it and from q0 = "
            + ", ".join(fmt(st[0]) for st in states[1:])
            + (" (q̇0 as drawn)." if any(np.any(st[1]) for st in states) else " (at rest)."))


def timing_ratios(by, systems, methods, sigmas, ref) -> list[str]:
    """Per system, the median ratio t(method) / t(``ref``) over σ and seeds."""
    peers = [m for m in methods if m != ref]
    if ref not in methods or not peers:
        return []
    L = [f"## Wall time: each method ÷ {LABELS[ref]} (same run)", "",
         f"Per system, the median over σ (and seeds) of t(method) / t({LABELS[ref]}), range in "
         "brackets; > 1: the method is slower. First for the final fit alone, then for the fit "
         "with the hyperparameter selection (ours selects inside its fit, so its time is the "
         "same in both).", "",
         "| system | " + " | ".join(f"{LABELS[m]}: fit | {LABELS[m]}: with selection"
                                   for m in peers) + " |",
         "|---|" + "---|---|" * len(peers)]
    for system in systems:
        cells = []
        for m in peers:
            for key in ("fit_time", "fit_and_selection_time"):
                ratios = []
                for sigma in sigmas:
                    ours = {r["seed"]: r for r in by.get((ref, system, sigma), [])}
                    for r in by.get((m, system, sigma), []):
                        o = ours.get(r["seed"])
                        if o and math.isfinite(r[key]) and math.isfinite(o[key]) and o[key] > 0:
                            ratios.append(r[key] / o[key])
                cells.append("—" if not ratios else
                             f"{np.median(ratios):.3g} [{min(ratios):.3g}–{max(ratios):.3g}]")
        L.append(f"| {system} | " + " | ".join(cells) + " |")
    return L + [""]


def _ref(by) -> str:
    """Ours as compared: the default where it ran, else the regression alone."""
    return "default" if any(k[0] == "default" for k in by) else "ours"


def sindy_pi_check(by, systems, sigmas) -> list[str]:
    """The paper's claim on SINDy-PI, stated with our numbers (filled in by ``verdict``)."""
    if not any(k[0] == "sindy_pi" for k in by):
        return []
    ref = _ref(by)
    L = ["## SINDy-PI: the paper's claim", "",
         "The paper reports that SINDy-PI handles only σ = 1e-4 on the damped cart and double "
         "pendulum. Here, per system and σ: SINDy-PI's support (implicit equations against the "
         f"true rows of M q̈ = f), q̈ error and rollout, next to {LABELS[ref]}.", "",
         "| system | σ | SINDy-PI support | SINDy-PI q̈ error | SINDy-PI rollout | ours q̈ error | ours rollout |",
         "|---|---|---|---|---|---|---|"]
    for system in systems:
        for sigma in sigmas:
            pi, ours = by.get(("sindy_pi", system, sigma)), by.get((ref, system, sigma))
            if not pi:
                continue
            a = cell_text(pi)
            b = cell_text(ours) if ours else ["—"] * 5
            L.append(f"| {system} | {sigma:g} | {a[0]} | {a[1]} | {a[2]} | {b[1]} | {b[2]} |")
    return L + [""] + verdict(by, systems, sigmas) + [""]


def caveats() -> list[str]:
    return [
        "## Reading the numbers", "",
        "* At σ = 0 every method gets the simulator's exact q̈ (as `identify()` does), so the "
        "strong-form PySINDy fits reach round-off where their library contains the truth; the "
        "weak forms (ours, weak SINDy) carry the quadrature error of the test-function "
        "integrals (≈1e-5 for ours), which is why ours is not at round-off there.",
        "* Where the explicit library cannot contain the truth (cart, double pendulum, the "
        "spherical φ̈), STLSQ, weak and ensemble SINDy fit a truncated series of a rational "
        "function: their q̈ error has a floor that no amount of data or noise reduction "
        "removes, and their support cannot be judged. PySINDy's STLSQ uses one threshold for "
        "all rows, so on the spherical pendulum the approximate φ̈ row drives the held-out "
        "choice and the θ̈ row, whose truth is in the library, keeps small extra terms.",
        "* The rollout is one initial condition, the q̈ error four trajectories' states: an "
        "approximate model can follow a gentle validation swing (the cart's starts at θ = "
        "−0.17 rad) and still be far off on the large swings of the other trajectories; the "
        "q̈ error is the more telling of the two for the approximate explicit models.",
        "* Ours anchors the scale with one true number, a mean mass (`anchor=mass`): in passive "
        "mode the scale of L and D is not identifiable (L and D scaled together give the same "
        "motion), so this fixes only the scale and changes no q̈; PySINDy's explicit q̈ needs "
        "no such choice.",
        "* Ours' fit time includes its library hygiene (each stage's time is in the JSON, "
        "`timings`) and, inside `identify()`'s library "
        "stage, the expansion of the truth in the library for its report (bookkeeping, not "
        "fitting): a slight overstatement of our cost. SINDy-PI's hyperparameter sweep solves "
        "its l1 problems on the R factor of the feature matrix's QR decomposition (the same "
        "problems, value for value, ~40× cheaper in cvxpy); its final fit, the one timed in "
        "*fit [s]*, runs on the full matrix as a user would. Timings come from a shared 2-core "
        "machine and vary by up to ~2× between runs.", ""]


def _levels(by, method, system, sigmas, test) -> list[float]:
    """The σ at which ``test(record)`` holds for every seed."""
    out = []
    for sigma in sigmas:
        recs = by.get((method, system, sigma))
        if recs and all(r["status"] == "ok" and test(r) for r in recs):
            out.append(sigma)
    return out


def _exact_judgeable(r) -> bool:
    rows = [v["status"] for v in r["support"].values() if v["status"] != "n/a"]
    return bool(rows) and all(v == "exact" for v in rows)


def _exact(r) -> bool:
    s = r["support"]
    if "exact_support" in s:
        return bool(s["exact_support"])
    rows = [v["status"] for v in s.values()]
    return all(v == "exact" for v in rows) if rows else False


GOOD_QDD = 0.05  # "good" equations of motion: worst-coordinate relative q̈ error below 5 %


def _good(r) -> bool:
    return r["qdd_error"]["max"] < GOOD_QDD and not r["rollout"]["diverged"]


def _fmt_levels(levels) -> str:
    return "{" + ", ".join(f"{v:g}" for v in levels) + "}" if levels else "none"


def _against_claim(levels) -> str:
    """How a set of handled levels compares with the paper's "1e-4 only"."""
    if 1e-4 not in levels:
        return "not even σ = 1e-4: *less* than the paper says"
    beyond = [v for v in levels if v > 1e-4]
    if beyond:
        return f"also σ ∈ {_fmt_levels(beyond)}: *more* than the paper says"
    return "up to σ = 1e-4: *as* the paper says"


def verdict(by, systems, sigmas) -> list[str]:
    L = []
    for system in systems:
        if not any(k[:2] == ("sindy_pi", system) for k in by):
            continue
        exact = _levels(by, "sindy_pi", system, sigmas, _exact)
        good = _levels(by, "sindy_pi", system, sigmas, _good)
        text = (f"* **{system}**: SINDy-PI's implicit equations have the exact support at σ ∈ "
                f"{_fmt_levels(exact)}; its q̈ error is below {GOOD_QDD:.0%} with a rollout that "
                f"does not diverge at σ ∈ {_fmt_levels(good)}.")
        ref = _ref(by)
        if any(k[:2] == (ref, system) for k in by):
            text += (f" Ours ({LABELS[ref].split(': ')[1]}): exact support at σ ∈ "
                     f"{_fmt_levels(_levels(by, ref, system, sigmas, _exact))}, q̈ error below "
                     f"{GOOD_QDD:.0%} with a finite rollout at σ ∈ "
                     f"{_fmt_levels(_levels(by, ref, system, sigmas, _good))}.")
        if system in ("cart_pendulum", "double_pendulum") and 1e-4 in sigmas:
            failed = [v for v in sigmas if v not in exact and v not in good]
            tail = [v for v in failed if all(w in failed for w in sigmas if w >= v)]
            text += (f" Against the paper's claim: by exact support SINDy-PI handles "
                     f"{_against_claim(exact)}; by its equations of motion it handles "
                     f"{_against_claim(good)}.")
            if tail:
                text += f" By both criteria it fails at every σ ≥ {min(tail):g}."
            extras = [(r["sigma"], v) for r in by.get(("sindy_pi", system, 1e-4), [])
                      if r["status"] == "ok" for v in r["support"].values()
                      if v.get("false_positives")]
            if extras and all(v.get("false_negatives") == 0 for _, v in extras):
                worst = max(v["largest_extra_share"] for _, v in extras)
                n_extra = sum(v["false_positives"] for _, v in extras)
                err = max(r["qdd_error"]["max"] for r in by[("sindy_pi", system, 1e-4)])
                text += (f" At σ = 1e-4 its equations keep every true term and add {n_extra} "
                         f"others, the largest worth {worst:.1%} of the left-hand side")
                if worst < GOOD_QDD:
                    text += (": small terms that a thresholding step would remove (pysindy's "
                             "SINDyPI is l1 only).")
                else:
                    text += (f", yet its q̈ error is {err:.1e}: the extra terms cancel on the "
                             f"data. With two coordinates any combination of the two rows of "
                             f"M q̈ = f is an exact implicit relation too, and with noise the l1 "
                             f"fit settles on an accurate one that is not the sparse true row.")
        L.append(text)
    return L


def summary(by, systems, methods, sigmas) -> list[str]:
    L = ["## Summary: the largest σ each method handles", "",
         f"Per system: the largest σ (of those run; every seed) at which the support is exact "
         f"(where it can be judged), and the largest σ at which the worst-coordinate q̈ error "
         f"is below {GOOD_QDD:.0%} and the validation rollout does not diverge (every smaller "
         f"level need not pass; the tables say).", "",
         "| method | " + " | ".join(f"{s}: support / q̈ & rollout" for s in systems) + " |",
         "|---|" + "---|" * len(systems)]
    footnote = False
    for m in methods:
        cells = []
        for system in systems:
            recs = [r for k, rs in by.items() if k[:2] == (m, system) for r in rs]
            rows = [v["status"] for r in recs if r["status"] == "ok" and "exact_support" not in
                    r["support"] for v in r["support"].values()]
            judgeable = any(r["status"] == "ok" for r in recs) and \
                (not rows or any(v != "n/a" for v in rows))
            partial = any(v == "n/a" for v in rows) and judgeable
            ex = _levels(by, m, system, sigmas, _exact_judgeable if partial else _exact)
            gd = _levels(by, m, system, sigmas, _good)
            a = ((f"{max(ex):g}" if ex else "none") + ("†" if partial else "")) \
                if judgeable else "n/a"
            cells.append(f"{a} / {max(gd):g}" if gd else f"{a} / none")
        L.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
        footnote = footnote or any("†" in c for c in cells)
    if footnote:
        L += ["", "† judged on the rows whose truth lies in the library only (the spherical "
              "pendulum's θ̈; its φ̈ ∝ 1/sin²θ does not)."]
    return L + [""]


def _pysindy_version() -> str:
    return _version("pysindy")


def _version(name: str) -> str:
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:  # noqa: BLE001
        return "?"


def _cpu_count() -> int:
    import os
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def command_line(args) -> str:
    parts = ["python scripts/compare_pysindy.py"]
    defaults = {"systems": list(SYSTEMS), "sigmas": list(SIGMAS), "methods": list(METHODS),
                "seeds": [0]}
    for key in ("systems", "sigmas", "methods", "seeds"):
        value = getattr(args, key)
        if list(value) != defaults[key]:
            parts.append(f"--{key} " + " ".join(f"{v:g}" if isinstance(v, float) else str(v)
                                                for v in value))
    if args.pi_time_limit != 600.0:
        parts.append(f"--pi-time-limit {args.pi_time_limit:g}")
    parts.append(f"--out {args.out}")
    return " ".join(parts)


def plot(records: list[dict], path: Path) -> None:
    import matplotlib
    import matplotlib.ticker
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    systems = [s for s in SYSTEMS if any(r["system"] == s for r in records)]
    methods = [m for m in METHODS if any(r["method"] == m for r in records)]
    sigmas = sorted({r["sigma"] for r in records})
    positive = [s for s in sigmas if s > 0]
    zero_at = (min(positive) / 10) if positive else 1e-5
    x_of = lambda s: s if s > 0 else zero_at
    fig, axes = plt.subplots(2, len(systems), figsize=(4.2 * len(systems), 7.5), squeeze=False)
    markers = dict(zip(METHODS, "PosD^v"))
    for j, system in enumerate(systems):
        for row, (key, label) in enumerate((("qdd", "q̈ relative RMS error"),
                                            ("rollout", "rollout RMSE, 5 s (× = diverged)"))):
            ax = axes[row, j]
            ax.set_xscale("log")
            ax.set_yscale("log")
            diverged = []
            for method in methods:
                xs, ys, xd = [], [], []
                for sigma in sigmas:
                    recs = [r for r in records if r["method"] == method and r["system"] == system
                            and r["sigma"] == sigma and r["status"] == "ok"]
                    if not recs:
                        continue
                    if key == "qdd":
                        v = _median([r["qdd_error"]["max"] for r in recs])
                        if math.isfinite(v):
                            xs.append(x_of(sigma))
                            ys.append(v)
                    else:
                        good = [r["rollout"]["rmse_max"] for r in recs if not r["rollout"]["diverged"]]
                        if len(good) > len(recs) / 2:
                            xs.append(x_of(sigma))
                            ys.append(_median(good))
                        else:
                            xd.append(x_of(sigma))
                line, = ax.plot(xs, ys, marker=markers[method], label=LABELS[method])
                if xd:
                    diverged.append((xd, line.get_color()))
            if diverged:  # at the top edge of the panel
                lo, hi = ax.get_ylim() if ax.has_data() else (1e-3, 1.0)
                top = hi * 2
                for k, (xd, color) in enumerate(diverged):  # staggered, so none hides another
                    ax.plot(xd, [top * 1.35 ** k] * len(xd), "x", color=color, ms=8, mew=2,
                            clip_on=False)
                ax.set_ylim(lo, top * 1.35 ** len(diverged))
            ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            ax.set_xticks([x_of(s) for s in sigmas])
            ax.set_xticklabels([f"{s:g}" for s in sigmas], fontsize=7, rotation=45)
            ax.set_xlabel("noise σ on q, q̇")
            ax.set_title(f"{system}: {label}", fontsize=9)
            ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _unfinite(obj):
    """The inverse of :func:`_finite`."""
    if isinstance(obj, str) and obj in ("inf", "-inf", "nan"):
        return float(obj)
    if isinstance(obj, dict):
        return {k: _unfinite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unfinite(v) for v in obj]
    return obj


def _finite(obj):
    """JSON has no inf/NaN: write them as strings."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def warm_up(methods) -> None:
    """One tiny run of every method first, so that one-off costs (imports, torch's jvp
    decompositions, cvxpy's first compile) do not land in the first cell's timings."""
    run_cell("single_pendulum", 1e-3, 99, methods, n_trajectories=5, log=lambda *_: None)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=SYSTEMS)
    ap.add_argument("--sigmas", nargs="+", type=float, default=list(SIGMAS))
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--pi-time-limit", type=float, default=600.0,
                    help="seconds per SINDy-PI cell (selection + fit) before it is marked timeout")
    ap.add_argument("--out", default="docs/pysindy_comparison.md")
    ap.add_argument("--from-json", default=None,
                    help="only re-render the md and png from a JSON this script wrote")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.from_json:
        payload = _unfinite(json.loads(Path(args.from_json).read_text()))
        plot(payload["records"], out.with_suffix(".png"))
        emit(report(payload["records"], payload["command"], out, payload["runtime_seconds"],
                    payload), str(out))
        return
    for module in ("pysindy", "sklearn", "scipy", "cvxpy"):
        warnings.filterwarnings("ignore", module=module)
    t_start = time.perf_counter()
    warm_up(args.methods)
    records = []
    for system in args.systems:
        for sigma in args.sigmas:
            for seed in args.seeds:
                records += run_cell(system, sigma, seed, args.methods,
                                    pi_time_limit=args.pi_time_limit)
    runtime = time.perf_counter() - t_start
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"command": command_line(args), "runtime_seconds": runtime,
               "machine": f"{platform.machine()}, {_cpu_count()} CPU cores (shared)",
               "torch_threads": torch.get_num_threads(),
               "versions": {"lsindy_torch": __version__, "pysindy": _pysindy_version(),
                            "cvxpy": _version("cvxpy"), "torch": torch.__version__,
                            "numpy": np.__version__, "scipy": _version("scipy"),
                            "python": platform.python_version()},
               "settings": {"stlsq_thresholds": STLSQ_THRESHOLDS, "pi_alphas": PI_ALPHAS,
                            "parsimony": PARSIMONY, "parsimony_floor": PARSIMONY_FLOOR, "holdout": HOLDOUT, "weak_K": WEAK_K,
                            "weak_H_xt": WEAK_H, "weak_p": WEAK_P,
                            "ensemble_models": ENSEMBLE_MODELS, "max_state": MAX_STATE},
               "records": records}
    out.with_suffix(".json").write_text(json.dumps(_finite(payload), indent=1,
                                                   default=_json_default) + "\n")
    plot(records, out.with_suffix(".png"))
    emit(report(records, payload["command"], out, runtime, payload), str(out))


if __name__ == "__main__":
    main()
