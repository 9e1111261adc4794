"""How well a model explains held-out data: generalised-force residual and rollouts.

Residual (strong form, per sample and coordinate), the generalised force the model does not
explain::

    r_i(t) = M(q, q̇) q̈ − (∂L/∂q − N q̇ − ∂D/∂q̇)  − Q_F(q, q̇, u, t) − τ     (at sample t)

Rollout: from each validation segment's first sample, over ``horizon`` seconds (or the
segment), with the measured inputs fed in; the RMSE per coordinate over the horizon and
the time until the rollout leaves a tolerance band.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..data.trajectories import Trajectories
from ..dynamics.initial_state import fit_initial_state
from ..dynamics.model import LagrangianModel
from ..dynamics.rollout import input_function, interpolated_signal, rollout
from ..dynamics.rollout_metrics import rmse_per_coordinate, time_in_band
from ..regression.rows import design_rows, rss_per_coordinate

__all__ = ["residual_series", "residual_periodogram", "Evaluation", "evaluate_model"]


def residual_series(model: LagrangianModel, seg: Trajectories, k: int | None = 0) -> np.ndarray:
    """``(S, n)`` generalised-force residual of trajectory ``k`` of ``seg`` (needs q̈);
    ``k=None``: of every trajectory, ``(T, S, n)``, in one batch (one call of the model's
    derivatives instead of T: their cost is mostly per call)."""
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float64)
    pick = (lambda a: a[k]) if k is not None else (lambda a: a.reshape((-1,) + a.shape[2:]))
    q, qd, qdd = as_t(pick(seg.q)), as_t(pick(seg.qd)), as_t(pick(seg.qdd))
    M, force = model.mass_and_force(q, qd)
    r = (M @ qdd.unsqueeze(-1)).squeeze(-1) - force
    applied = model.applied_force(q, qd, as_t(pick(seg.u)) if seg.u is not None else None,
                                  as_t(pick(seg.t)))
    if applied is not None:
        r = r - applied
    if seg.tau is not None:
        r = r - as_t(pick(seg.tau))
    r = r.detach().numpy()
    return r if k is not None else r.reshape(seg.q.shape)


def residual_periodogram(model: LagrangianModel, segments: Sequence[Trajectories], i: int,
                         series: Sequence[np.ndarray] | None = None
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """Frequencies [Hz] and power of coordinate ``i``'s residual, a Hann-windowed
    periodogram averaged over the trajectories (each resampled onto its median step, on
    the first one's frequency grid); None when no trajectory has 16 samples. ``series``:
    the residuals ``(T, S, n)`` of each segment, when already computed."""
    acc, freqs = None, None
    if series is None:
        series = [residual_series(model, seg, None) for seg in segments]
    for seg, seg_series in zip(segments, series):
        for k in range(seg.n_trajectories):
            t = seg.t[k]
            if t.size < 16:
                continue
            dt = float(np.median(np.diff(t)))
            grid = np.arange(t[0], t[-1], dt)
            r = np.interp(grid, t, seg_series[k][:, i])
            f = np.fft.rfftfreq(grid.size, dt)
            p = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(grid.size))) ** 2
            freqs, acc = (f, p) if freqs is None else (freqs, acc + np.interp(freqs, f, p))
    return None if freqs is None else (freqs, acc)


@dataclass
class Evaluation:
    """Residual RMS per coordinate ``(n,)``, rollout RMSE ``(n,)`` and band time [s]
    (means over the validation segments), and the series behind them (for the plots)."""

    residual_rms: np.ndarray
    rollout_rmse: np.ndarray
    band_time: float
    rollout_status: list[str]
    residuals: list[np.ndarray]
    rollouts: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (t, q_data, q_model)
    # RMS per coordinate of the regression rows the fit minimises (weak form: windowed
    # integrals, which average out the noise of q̈ that dominates ``residual_rms``)
    weak_residual_rms: np.ndarray | None = None


def weak_residual_rms(model: LagrangianModel, segments: Sequence[Trajectories], config
                      ) -> np.ndarray:
    """``(n,)`` RMS per coordinate of Θc − τ over the fit's regression rows (``config``: the
    FitConfig, weak or strong form) on ``segments``."""
    rows = design_rows(segments, model.lagrangian_library, model.rayleigh_library,
                       model.force_library, config)
    coef = torch.cat([model.C.detach(), model.E.detach(), model.F.detach()])
    n = len(model.coordinates)
    rss = rss_per_coordinate(rows, coef, rows.y, n)
    counts = torch.bincount(rows.coord, minlength=n).clamp_min(1)
    return (rss / counts).sqrt().numpy()


def _rollouts(model: LagrangianModel, items, method: str, max_seconds: float):
    """``(seg, plan, q_model (S', n), status)`` of each planned rollout, in order; ``items``:
    ``(seg, plan)`` pairs, a plan ``(k, keep, tt, q0, qd0, options)`` of trajectory k of
    ``seg`` (None: nothing to roll out).

    Rollouts on one time grid with one step are integrated together, as one batch, across
    trajectories and segments: the model's right-hand side is evaluated for all of them at
    once (a fixed-step solver advances each row exactly as it would alone). Where the batch
    does not run to its end (one rollout stopping stops them all), each is rolled out
    alone, as before."""
    items = [(seg, pl) for seg, pl in items if pl is not None]
    groups: dict[tuple, list] = {}
    for n, (seg, pl) in enumerate(items):
        _, _, tt, _, _, opts = pl
        batchable = method in ("rk4", "euler", "midpoint")
        key = (tt.tobytes(), tuple(sorted(opts.items()))) if batchable else (n,)
        groups.setdefault(key, []).append(n)
    done: dict[int, tuple] = {}
    for group in groups.values():
        if len(group) > 1:
            members = [items[n] for n in group]
            seg0, pl0 = members[0]
            grid = seg0.t[pl0[0]]
            same_t = all(np.array_equal(seg.t[pl[0]], grid) for seg, pl in members)
            has_u = [seg.u is not None for seg, _ in members]
            if all(has_u) and same_t:
                u = interpolated_signal(grid, np.stack([seg.u[pl[0]] for seg, pl in members]))
            else:
                u = None if not any(has_u) else False
            if u is not False:
                res = rollout(model, np.stack([pl[3] for _, pl in members]),
                              np.stack([pl[4] for _, pl in members]), pl0[2], u=u,
                              method=method, options=pl0[5], max_seconds=max_seconds)
                if res.status == "ok":
                    for b, n in enumerate(group):
                        done[n] = (*items[n], res.q[b].numpy(), res.status)
                    continue
        for n in group:
            seg, (k, _, tt, q0, qd0, opts) = items[n]
            res = rollout(model, q0, qd0, tt - 0.0, u=input_function(seg, k), method=method,
                          options=opts, max_seconds=max_seconds)
            done[n] = (*items[n], res.q[0].numpy(), res.status)
    return [done[n] for n in range(len(items))]


def evaluate_model(model: LagrangianModel, segments: Sequence[Trajectories], angles,
                   horizon: float, band: np.ndarray, method: str = "rk4",
                   step: float | None = None, max_seconds: float = 60.0,
                   fit_config=None, edge: float = 0.3, start: str = "smoothed",
                   start_window: float = 0.5) -> Evaluation:
    """Residual and rollouts of ``model`` on ``segments`` (validation data); with
    ``fit_config``, also the RMS of its regression rows there. Each rollout starts
    ``edge`` seconds into its segment (at its first sample when the segment is shorter
    than ``edge + horizon``), from the smoothed state there (``start="smoothed"``) or from
    the state whose rollout fits the first ``start_window`` seconds of measured q best
    (``"fitted"``, :func:`~lsindy_torch.dynamics.initial_state.fit_initial_state`, errors scaled
    by ``band``)."""
    residuals, rollouts, rmses, bands, status = [], [], [], [], []
    items = []  # per trajectory of every segment: (seg, (k, keep, tt, q0, qd0, options))
    for seg in segments:
        residuals += list(residual_series(model, seg, None))
        for k in range(seg.n_trajectories):
            t = seg.t[k]
            # Start inside the segment: a smoother's q̇ at the end points is its worst.
            i0 = int(np.searchsorted(t, t[0] + edge)) if t[-1] - t[0] > edge + horizon else 0
            keep = (t >= t[i0]) & (t <= t[i0] + horizon + 1e-12)
            tt = t[keep]
            if tt.size < 2:
                continue
            opts = {}
            if method in ("rk4", "euler", "midpoint"):
                # Friction terms make the learned right-hand side discontinuous at q̇ = 0;
                # a fixed step bounds the chattering instead of letting an adaptive solver
                # shrink its step without end.
                opts["step_size"] = step or float(np.median(np.diff(tt))) / 2
            q0, qd0 = seg.q[k, i0], seg.qd[k, i0]
            if start == "fitted":
                m = int(np.searchsorted(tt, tt[0] + start_window, side="right"))
                if m >= 3:
                    q0, qd0, _ = fit_initial_state(model, tt[:m], seg.q[k][keep][:m], q0, qd0,
                                                   band, angles, u=input_function(seg, k),
                                                   method=method, options=opts)
            items.append((seg, (k, keep, tt, q0, qd0, opts)))
    for seg, plan, q_model, res_status in _rollouts(model, items, method, max_seconds):
        k, keep, tt = plan[:3]
        q_true = seg.q[k][keep]
        S = q_model.shape[0]
        # A rollout that stopped early counts the rest of the horizon at the error it
        # had when it stopped would flatter it; count the missing part as the data's
        # own spread instead (the error of predicting nothing).
        err = rmse_per_coordinate(q_true[:S], q_model, angles).numpy()
        if S < q_true.shape[0]:
            spread = q_true.std(axis=0)
            frac = S / q_true.shape[0]
            err = np.sqrt(frac * err**2 + (1 - frac) * (spread**2 + err**2))
        rmses.append(err)
        bands.append(float(time_in_band(tt[:S], q_true[:S], q_model, band, angles)[0]))
        status.append(res_status)
        rollouts.append((tt, q_true, q_model))
    res_all = np.concatenate(residuals) if residuals else np.zeros((0, 1))
    weak = weak_residual_rms(model, segments, fit_config) if fit_config is not None else None
    return Evaluation(weak_residual_rms=weak, residual_rms=np.sqrt((res_all**2).mean(axis=0)),
                      rollout_rmse=np.mean(rmses, axis=0) if rmses else np.array([np.nan]),
                      band_time=float(np.mean(bands)) if bands else float("nan"),
                      rollout_status=status, residuals=residuals, rollouts=rollouts)
