"""Measurement noise for simulated data.

Gaussian, independent per channel and per sample, with an absolute standard deviation σ
in the units of each signal (rad, m, rad/s, m/s). ``on="q"`` corrupts positions only;
``on="q_qd"`` positions and velocities. Whatever is corrupted, the exact derivatives from the
simulator are dropped, so that they must be estimated from what was "measured".
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .trajectories import Trajectories

__all__ = ["add_noise"]

_SETTINGS = ("q", "q_qd")


def add_noise(data: Trajectories, sigma: float, on: str = "q_qd", seed: int = 0) -> Trajectories:
    """A copy of ``data`` with noise of standard deviation ``sigma`` added.

    ``sigma = 0`` returns the data unchanged (exact derivatives kept). Otherwise ``qdd`` is
    removed, and ``qd`` too when ``on="q"``.
    """
    if not np.isfinite(sigma) or sigma < 0:
        raise ValueError(f"noise.sigma must be a finite non-negative number, got {sigma}")
    if on not in _SETTINGS:
        raise ValueError(f"noise.on must be one of {_SETTINGS}, got {on!r}")
    if sigma == 0:
        return data
    rng = np.random.default_rng(seed)
    q = data.q + sigma * rng.standard_normal(data.q.shape)
    qd = None
    if on == "q_qd":
        if data.qd is None:
            raise ValueError("noise.on='q_qd' needs measured velocities; the data have none")
        qd = data.qd + sigma * rng.standard_normal(data.qd.shape)
    return replace(data, q=q, qd=qd, qdd=None)
