"""Rollouts of a model fitted to measured data (``lsindy-rollout`` / ``lsindy-train``'s
after-training rollout when the checkpoint's ``data.kind`` is measured).

There is no simulator to re-run: the truth is the recording itself. The run's data config
(stored in the checkpoint) is loaded again, the derivatives estimated as for the fit, and
the model rolled out from each validation segment's smoothed state (the training segments
where the split held nothing out) ``rollout.edge`` seconds in, ``rollout.horizon`` seconds
or to the segment's end, with the measured inputs fed in. The training window is the first training segment.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from ..differentiation import from_config as derivative_from_config
from ..dynamics.rollout import RolloutResult, input_function, rollout, status_line
from ..dynamics.rollout_metrics import time_in_band, wrapped_difference
from .measured_fit import differentiate, measured_segments

__all__ = ["measured_payload"]


def _one(model, seg, settings: Mapping) -> tuple[np.ndarray, np.ndarray, RolloutResult]:
    """``(t, q_data, rollout)`` of ``seg`` over the horizon, from ``rollout.edge`` seconds
    in where the segment is long enough (a smoother's q̇ at an end point is its worst)."""
    t = seg.t[0]
    horizon, edge = float(settings.get("horizon", 5.0)), float(settings.get("edge", 0.3))
    i0 = int(np.searchsorted(t, t[0] + edge)) if t[-1] - t[0] > edge + horizon else 0
    keep = (t >= t[i0]) & (t <= t[i0] + horizon + 1e-12)
    res = rollout(model, seg.q[0, i0], seg.qd[0, i0], t[keep], u=input_function(seg),
                  method=str(settings.get("method", "dopri5")),
                  rtol=float(settings.get("rtol", 1e-8)), atol=float(settings.get("atol", 1e-10)),
                  max_state=float(settings.get("max_state", 1e6)),
                  max_steps=int(settings.get("max_steps", 100_000)),
                  max_seconds=settings.get("max_seconds"))
    return t[keep], seg.q[0][keep], res


def _rmse(runs, angles, coords) -> dict[str, float]:
    """RMSE per coordinate over every sample every rollout reached."""
    d = torch.cat([wrapped_difference(torch.as_tensor(q)[None], res.q, angles)[0]
                   for _, q, res in runs])
    return {c: float(v) for c, v in zip(coords, d.pow(2).mean(dim=0).sqrt())}


def _errors(runs, angles, coords, key: str) -> dict[str, Any]:
    """As for simulated data: ``key: None`` plus ``<key>_until_stop`` when one stopped."""
    rmse = _rmse(runs, angles, coords)
    if all(res.ok for _, _, res in runs):
        return {key: rmse}
    return {key: None, f"{key}_until_stop": rmse}


def _first_stop(runs) -> RolloutResult:
    return next((res for _, _, res in runs if not res.ok), runs[0][2])


def measured_payload(model, run_cfg: Mapping, settings: Mapping):
    """The rollout payload's fields and the figure's series (see the module docstring)."""
    md = measured_segments(run_cfg)
    diff, smooth = derivative_from_config(run_cfg.get("derivative"))
    coords, angles = list(md.coordinates), list(md.angles)
    val = [_one(model, s, settings) for s in differentiate(md.validation or md.train, diff, smooth)]
    train = [_one(model, s, settings) for s in differentiate(md.train[:1], diff, smooth)]
    tol = settings.get("tolerance", 0.1)
    band = [float(time_in_band(t[:res.q.shape[1]], q[None, :res.q.shape[1]], res.q, tol,
                               angles)[0]) for t, q, res in val]
    head, first_train = _first_stop(val), train[0][2]
    payload = {
        "status": status_line(head), "message": head.message, "t_reached": head.t_reached,
        "horizon": float(max(t[-1] - t[0] for t, _, _ in val)),
        **_errors(val, angles, coords, "rmse"),
        **_errors(train, angles, coords, "rmse_train"),
        "time_in_band": band, "energy_drift": None, "n_initial_conditions": len(val),
        "train_status": status_line(first_train), "train_message": first_train.message,
        "train_t_reached": first_train.t_reached, "system": "measured",
        "validation": "validation segments" if md.validation else
        "training segments (the split held nothing out)",
    }
    (t_tr, q_tr, r_tr), (t_v, q_v, r_v) = train[0], val[0]
    return payload, (t_tr, q_tr, r_tr.q[0], t_v, q_v, r_v.q[0])
