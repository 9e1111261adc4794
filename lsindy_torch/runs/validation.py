"""The rollouts of a learned model against the truth, as the paper's Figs. 6–9 show them:
what ``lsindy-rollout checkpoint=<run dir>/model.pt`` (:mod:`lsindy_torch.cli.rollout`) and
``lsindy-train``'s after-training rollout run.

Two windows, each a rollout of the learned model from the true initial state:

* training window — the run's first training trajectory, re-simulated exactly as
  ``lsindy-train`` did (same system, data settings and ``simulate`` seed);
* validation window — ``source=validation`` (default): ``rollout.n_validation`` new initial
  conditions of the checkpoint's true system, drawn by ``system.sample_initial_state`` from
  the run's ``"validate"`` seed (so they differ from the training ones), ``rollout.horizon``
  seconds at ``rollout.rate``; ``source=file``: the initial states of ``data_file`` (npz with
  ``t``, ``q``, ``qd``, optional ``tau``), compared with the file's ``q``.

A checkpoint fitted to measured data is rolled out on its own recording instead
(:mod:`lsindy_torch.runs.measured_rollout`).

Writes ``rollout.json`` and ``rollout.png`` into ``output_dir`` (default: the checkpoint's
directory). A rollout that blows up or meets a singular learned mass matrix is reported,
not raised: ``status`` is ``"stopped: <reason> at t = ..."``, ``rmse`` is null and the error
up to the stop is ``rmse_until_stop`` (an RMSE over a rollout stopped at t = 0 would be 0).
:func:`run_rollout` takes a plain mapping (the console script composes it with Hydra), and
a model in memory or a checkpoint.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from ..data.forcing import make_forcing
from ..data.simulate import simulate
from ..data.trajectories import Trajectories
from ..dynamics.checkpoint import atomic_write_bytes, load_checkpoint
from ..dynamics.model import LagrangianModel
from ..dynamics.rollout import ADAPTIVE_METHODS, FIXED_METHODS, RolloutResult, rollout, status_line
from ..dynamics.rollout_metrics import energy_drift, rmse_per_coordinate, time_in_band
from ..errors import UserError
from .measured_rollout import measured_payload
from .plots import rollout_figure
from .setup import build_system, run_seeds

__all__ = ["run_rollout", "format_summary", "training_window", "validation_window",
           "load_trajectories", "SOURCES"]

SOURCES = ("validation", "file")


# ---- inputs τ(t) ------------------------------------------------------------------------
def _forcing(run_cfg: Mapping):
    """The run's forcing spec (None for a passive run), as ``pipeline.identify`` builds it."""
    if run_cfg.get("mode", "passive") != "active":
        return None
    return make_forcing(dict((run_cfg.get("data") or {}).get("forcing") or {"kind": "multisine"}))


def _signals(system, n_trajectories: int, seed: int, forcing) -> list | None:
    """The input signals ``simulate(system, n_trajectories, seed=seed, forcing=forcing)``
    drew, in its order (initial state, then forcing, per trajectory, from one Generator)."""
    if forcing is None:
        return None
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_trajectories):
        system.sample_initial_state(rng)
        out.append(forcing.draw(rng, system.n_dof))
    return out


class _Batched:
    """``τ(t)`` ``(B, n)`` from one signal per trajectory (callables ``t -> (n,)``)."""

    def __init__(self, signals) -> None:
        self.signals = signals

    def __call__(self, t) -> torch.Tensor:
        return torch.as_tensor(np.stack([s(float(t)) for s in self.signals]), dtype=torch.float64)


class _Sampled:
    """``τ(t)`` ``(B, n)`` linearly interpolated from samples ``tau`` ``(B, S, n)`` on ``t`` ``(S,)``
    (held constant outside the grid)."""

    def __init__(self, t: np.ndarray, tau: np.ndarray) -> None:
        self.t = torch.as_tensor(t, dtype=torch.float64)
        self.tau = torch.as_tensor(tau, dtype=torch.float64)

    def __call__(self, t) -> torch.Tensor:
        t = torch.as_tensor(t, dtype=torch.float64).clamp(self.t[0], self.t[-1])
        k = int(torch.searchsorted(self.t, t).clamp(1, len(self.t) - 1))
        w = (t - self.t[k - 1]) / (self.t[k] - self.t[k - 1])
        return (1 - w) * self.tau[:, k - 1] + w * self.tau[:, k]


# ---- the two windows --------------------------------------------------------------------
def _integrate(model, data: Trajectories, t: np.ndarray, tau, settings: Mapping) -> RolloutResult:
    return rollout(model, data.q[:, 0], data.qd[:, 0], t, tau=tau,
                   method=str(settings.get("method", "dopri5")),
                   rtol=float(settings.get("rtol", 1e-8)), atol=float(settings.get("atol", 1e-10)),
                   max_state=float(settings.get("max_state", 1e6)),
                   max_steps=int(settings.get("max_steps", 100_000)),
                   max_seconds=settings.get("max_seconds"))


def training_window(model, system, run_cfg: Mapping, settings: Mapping):
    """``(truth, rollout)`` on the run's first training trajectory (noise-free)."""
    d = run_cfg.get("data") or {}
    seed, forcing = run_seeds(int(run_cfg.get("seed", 0)))["simulate"], _forcing(run_cfg)
    # Trajectory 0 is the first draw from the simulate seed: one trajectory reproduces it.
    truth = simulate(system, n_trajectories=1, duration=float(d.get("duration", 5.0)),
                     rate=float(d.get("rate", 50.0)), seed=seed, forcing=forcing)
    signals = _signals(system, 1, seed, forcing)
    tau = None if signals is None else _Batched(signals)
    return truth, _integrate(model, truth, truth.t[0], tau, settings)


def validation_window(model, system, run_cfg: Mapping, cfg: Mapping):
    """``(truth, rollout, forced)`` on the validation initial conditions (``source``)."""
    settings = cfg.get("rollout") or {}
    horizon = settings.get("horizon", 5.0)
    if cfg.get("source", "validation") == "validation":
        seed, forcing = run_seeds(int(run_cfg.get("seed", 0)))["validate"], _forcing(run_cfg)
        n_val = int(settings.get("n_validation", 1))
        truth = simulate(system, n_trajectories=n_val, duration=float(horizon),
                         rate=float(settings.get("rate", 50.0)), seed=seed, forcing=forcing)
        signals = _signals(system, n_val, seed, forcing)
        tau = None if signals is None else _Batched(signals)
        return truth, _integrate(model, truth, truth.t[0], tau, settings), signals is not None
    truth = load_trajectories(cfg.get("data_file"), system.coordinates, horizon)
    t = truth.t[0]
    forced = truth.tau is not None and bool(np.any(truth.tau != 0))
    tau = _Sampled(t, truth.tau) if forced else None
    return truth, _integrate(model, truth, t, tau, settings), forced


def load_trajectories(path, coordinates, horizon=None) -> Trajectories:
    """Trajectories from an npz (``t`` ``(S,)`` or ``(T, S)``, ``q``, ``qd`` ``(T, S, n)`` or
    ``(S, n)``, optional ``tau``), cut to ``t[0] + horizon``; all share one time grid."""
    if not path:
        raise UserError("source=file needs data_file=<npz with t, q, qd[, tau]>")
    if not Path(path).is_file():
        raise UserError(f"data_file {path} does not exist or is not a file")
    try:
        archive = np.load(Path(path), allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 -- any unreadable file is the user's to fix
        raise UserError(f"data_file {path} cannot be read as an npz archive "
                        f"({type(exc).__name__}: {exc})") from None
    with archive as f:
        missing = {"t", "q", "qd"} - set(f.files)
        if missing:
            raise UserError(f"data_file {path} lacks {sorted(missing)} (has {f.files})")
        data = Trajectories(t=f["t"], q=f["q"], qd=f["qd"],
                            tau=f["tau"] if "tau" in f.files else None, coordinates=coordinates)
    if not np.allclose(data.t, data.t[:1], rtol=0, atol=1e-12):
        raise UserError(f"data_file {path}: the trajectories must share one time grid")
    if horizon is not None:
        keep = int(np.sum(data.t[0] - data.t[0, 0] <= float(horizon) + 1e-9))
        data = Trajectories(t=data.t[:, :keep], q=data.q[:, :keep], qd=data.qd[:, :keep],
                            tau=None if data.tau is None else data.tau[:, :keep],
                            coordinates=coordinates)
    return data


# ---- the whole command ------------------------------------------------------------------
def _conservative(system, forced: bool) -> bool:
    """True dissipation zero and no input (known or external): then E is conserved."""
    return system.dissipation == 0 and system.external_force is None and not forced


def _per_coordinate(values: torch.Tensor, coordinates) -> dict[str, float]:
    return {c: float(v) for c, v in zip(coordinates, values)}


def _errors(truth: Trajectories, res: RolloutResult, angles, coords, key: str) -> dict:
    """``{key: RMSE per coordinate}`` for a complete rollout. A stopped one gets ``key:
    None`` and the error over the time it reached under ``<key>_until_stop``: an RMSE over
    the few samples before a stop at t = 0 would be ~0 and rank the run as the best."""
    rmse = _per_coordinate(rmse_per_coordinate(truth.q, res.q, angles), coords)
    if res.ok:
        return {key: rmse}
    return {key: None, f"{key}_until_stop": rmse}


def _simulated_payload(model, meta: Mapping, cfg: Mapping, settings: Mapping):
    """The payload fields and the figure's series for a checkpoint of simulated data: the
    truth re-simulated from the run's system (see the module docstring)."""
    run_cfg = meta["config"]
    system = build_system(run_cfg)
    coords, angles = list(model.coordinates), list(meta["angles"])
    train_truth, train = training_window(model, system, run_cfg, settings)
    val_truth, val, forced = validation_window(model, system, run_cfg, cfg)

    t_val = torch.as_tensor(val_truth.t[0])
    band = time_in_band(t_val, val_truth.q, val.q, settings.get("tolerance", 0.1), angles)
    drift = None
    if _conservative(system, forced) and val.ok:
        # (over a part of the horizon only, a drift is not comparable with a complete one)
        value = float(energy_drift(model, val.q, val.qd).max())
        drift = value if math.isfinite(value) else None
    payload = {
        "status": status_line(val), "message": val.message, "t_reached": val.t_reached,
        "horizon": float(t_val[-1] - t_val[0]),
        **_errors(val_truth, val, angles, coords, "rmse"),
        **_errors(train_truth, train, angles, coords, "rmse_train"),
        "time_in_band": [float(v) for v in band],
        "energy_drift": drift,
        "n_initial_conditions": int(val.q.shape[0]),
        "train_status": status_line(train), "train_message": train.message,
        "train_t_reached": train.t_reached,
        "system": run_cfg.get("system", {}).get("name"),
    }
    series = (train_truth.t[0], train_truth.q[0], train.q[0], t_val, val_truth.q[0], val.q[0])
    return payload, series


def _check_settings(settings: Mapping) -> None:
    """The ``rollout.*`` values a user sets, checked before anything is integrated."""
    method = settings.get("method", "dopri5")
    if method not in ADAPTIVE_METHODS + FIXED_METHODS:
        raise UserError(f"rollout.method must be one of {ADAPTIVE_METHODS + FIXED_METHODS}, "
                        f"got {method!r}")
    for key in ("horizon", "rate", "rtol", "atol", "max_state"):
        value = settings.get(key)
        if value is not None and not (isinstance(value, (int, float)) and value > 0):
            raise UserError(f"rollout.{key} must be a number > 0, got {value!r}")
    tol = settings.get("tolerance", 0.1)
    values = tol if isinstance(tol, (list, tuple)) else [tol]
    if not all(isinstance(v, (int, float)) and v > 0 for v in values):
        raise UserError(f"rollout.tolerance must be a number > 0 or one per coordinate, "
                        f"got {tol!r}")


def run_rollout(cfg: Mapping, model: LagrangianModel | None = None,
                meta: Mapping | None = None) -> dict[str, Any]:
    """Run the command for a plain config mapping; writes the outputs, returns the payload.

    The model is ``cfg["checkpoint"]``'s; or ``model`` itself, already in memory, with
    ``meta`` = {"config": the run's config, "angles": its angle flags} (what the checkpoint
    would hold): ``lsindy-train`` rolls out the model it just fitted. The outputs go next to
    the checkpoint either way (or to ``cfg["output_dir"]``)."""
    if cfg.get("checkpoint") in (None, "", "???"):
        raise UserError("checkpoint=<run dir or model.pt> is required")
    if (model is None) != (meta is None):
        raise ValueError("run_rollout: give both model and meta, or neither")
    source = cfg.get("source", "validation")
    if source not in SOURCES:
        raise UserError(f"source must be one of {SOURCES}, got {source!r}")
    settings = dict(cfg.get("rollout") or {})
    _check_settings(settings)
    ckpt = Path(cfg["checkpoint"])
    if model is None:
        model, meta = load_checkpoint(ckpt)
    coords, angles = list(model.coordinates), list(meta["angles"])
    if ((meta["config"].get("data") or {}).get("kind")) == "measured":
        if source != "validation":
            raise UserError("a checkpoint fitted to measured data is rolled out on its own "
                            "validation segments: leave source=validation")
        values, series = measured_payload(model, meta["config"], settings)
        source = "measured"
    else:
        values, series = _simulated_payload(model, meta, cfg, settings)
    payload = {
        "method": settings.get("method", "dopri5"), "rtol": float(settings.get("rtol", 1e-8)),
        "atol": float(settings.get("atol", 1e-10)), "source": source,
        "tolerance": settings.get("tolerance", 0.1), **values, "coordinates": coords,
        "checkpoint": str(ckpt), "data_file": cfg.get("data_file") if source == "file" else None,
    }
    out_dir = Path(cfg.get("output_dir") or (ckpt if ckpt.is_dir() else ckpt.parent))
    paths = {"json": out_dir / "rollout.json", "figure": out_dir / "rollout.png"}
    rollout_figure(*series, coords, paths["figure"], angles=angles,
                   title=f"{payload['system']}: truth (solid) and learned model (dashed)")
    text = json.dumps(payload, indent=2)
    atomic_write_bytes(paths["json"], lambda fh: fh.write(text.encode()))
    payload["paths"] = {k: str(v) for k, v in paths.items()}
    return payload


def format_summary(p: Mapping) -> str:
    """A few lines for the terminal."""
    def fmt(key):
        if p.get(key) is not None:
            return ", ".join(f"{k} {v:.3g}" for k, v in p[key].items())
        until = ", ".join(f"{k} {v:.3g}" for k, v in p[f"{key}_until_stop"].items())
        return f"none (rollout stopped; until the stop: {until})"
    drift = f"{p['energy_drift']:.3g}" if p["energy_drift"] is not None else \
        "n/a (rollout stopped)" if p["status"] != "ok" else \
        "n/a (measured data)" if p["system"] == "measured" else \
        "n/a (truth dissipative or forced)"
    return "\n".join([
        f"rollout of {p['checkpoint']} ({p['system']}), source {p['source']}, "
        f"{p['n_initial_conditions']} initial condition(s), {p['method']} rtol {p['rtol']:g} "
        f"atol {p['atol']:g}",
        f"validation [{p['status']}]: {p['message']}",
        f"  RMSE: {fmt('rmse')};  time in band ±{p['tolerance']}: "
        + ", ".join(f"{v:.3g}" for v in p["time_in_band"]) + f" s of {p['horizon']:.3g} s",
        f"  energy drift: {drift}",
        f"training window [{p['train_status']}]: RMSE {fmt('rmse_train')}",
        f"wrote {p['paths']['json']} and {p['paths']['figure']}"])
