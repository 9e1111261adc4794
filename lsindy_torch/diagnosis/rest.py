"""Cutting out the intervals where a system sits at rest (stuck by static friction), and
marking the joints that stick while the rest moves.

At rest the friction force is whatever holds the system (|F| ≤ μ_s), not μ·sign(q̇): the
Coulomb model says nothing there. Worse, the velocity estimated from noisy positions is
pure noise at rest, so sign(q̇) flips at random and the friction column fills with noise,
which attenuates the fitted friction coefficient (−14 % on the single pendulum at
σ = 1e-2 on q, when a trajectory stopped). Those samples carry no information on any
term but the static balance, so the diagnosis drops them and fits on the moving pieces.

A rate r = w·q (a coordinate, w = e_j, or where both are angles the joint between two
consecutive links, w = e_i − e_{i−1}) is held at a sample when, over a window of
``window`` seconds centred on it, r stays within ``k`` of its noise standard deviations
(max − min ≤ k·σ̂_r, σ̂ from :func:`~lsindy_torch.differentiation.tv.estimate_noise_std`)
or within ``floor`` of its range over the trajectory (on exact data a regularised
friction law lets a stuck joint creep). Where every coordinate is held the system is at
rest and the samples are cut out. Where a joint is held while the rest moves (a cart stuck
on its slide while its pole swings, an elbow stuck while the arm swings as one body), the
equations are projected off that rate there (``Trajectories.held``, see
:mod:`lsindy_torch.regression.held_rates`): the stuck joint's unknown static force leaves, the rest
of what the sample says stays.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from ..data.trajectories import Trajectories
from ..differentiation.tv import estimate_noise_std

__all__ = ["rest_mask", "held_mask", "joint_rates", "split_at_rest"]

FLOOR = 1e-3  # of a rate's range over its trajectory: a held joint's creep on exact data


def joint_rates(n: int, angles: Sequence[bool] | None = None) -> np.ndarray:
    """``(r, n)``: the rates whose sticking is looked for: every coordinate, and the joints
    between consecutive angles (absolute angles of a chain)."""
    eye = np.eye(n)
    angles = [False] * n if angles is None else list(angles)
    chain = [eye[i] - eye[i - 1] for i in range(1, n) if angles[i] and angles[i - 1]]
    return np.stack(list(eye) + chain)


def rest_mask(t: np.ndarray, q: np.ndarray, window: float, k: float = 6.0) -> np.ndarray:
    """``(S,)`` True where the trajectory ``q`` ``(S, n)`` at times ``t`` ``(S,)`` is at rest."""
    return held_mask(t, q, window, k).all(axis=1)


def held_mask(t: np.ndarray, q: np.ndarray, window: float, k: float = 6.0,
              rates: np.ndarray | None = None, floor: float = 0.0) -> np.ndarray:
    """``(S, r)`` True where rate j of ``rates`` ``(r, n)`` (default: the coordinates) is
    held in the trajectory ``q`` ``(S, n)`` (see the module doc)."""
    rates = np.eye(q.shape[1]) if rates is None else np.asarray(rates, dtype=float)
    S = t.shape[0]
    if S < 8:
        return np.zeros((S, rates.shape[0]), dtype=bool)
    sigma = estimate_noise_std(t, q)
    r_all = q @ rates.T                                            # (S, r)
    sig_r = np.sqrt((rates**2) @ (sigma**2))
    span = np.ptp(r_all, axis=0)
    tol = np.maximum(np.maximum(k * sig_r, floor * span), 1e-12 * np.maximum(span, 1.0))
    half = window / 2
    lo = np.searchsorted(t, t - half, side="left")
    hi = np.searchsorted(t, t + half, side="right")
    held = np.zeros((S, rates.shape[0]), dtype=bool)
    for j in range(rates.shape[0]):
        x = r_all[:, j]
        rng = np.array([x[a:b].max() - x[a:b].min() for a, b in zip(lo, hi)])
        held[:, j] = rng <= tol[j]
    return held


def _pieces(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b) of the runs of False in ``mask``."""
    out, start = [], None
    for i, m in enumerate(mask):
        if not m and start is None:
            start = i
        elif m and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(mask)))
    return out


def _rate_name(w: np.ndarray, coordinates: Sequence[str]) -> str:
    terms = [(c, v) for c, v in zip(coordinates, w) if v]
    if len(terms) == 1:
        return terms[0][0]
    return "-".join(c for c, v in sorted(terms, key=lambda cv: -cv[1]))


def split_at_rest(segments: Sequence[Trajectories], window: float, min_duration: float,
                  k: float = 6.0, angles: Sequence[bool] | None = None,
                  floor: float = FLOOR) -> tuple[list[Trajectories], dict]:
    """Every trajectory of ``segments`` with its rest intervals cut out: one segment per
    moving piece at least ``min_duration`` long, with ``held`` set where one joint rate
    (:func:`joint_rates`) is held (only there). Returns the pieces and a summary (samples
    kept and dropped, and per held rate the kept samples projected off it)."""
    out: list[Trajectories] = []
    kept = dropped = 0
    if not segments:
        return out, {"samples_kept": 0, "samples_dropped_at_rest": 0, "samples_held": {}}
    coords = segments[0].coordinates
    rates = joint_rates(len(coords), angles)
    names = [_rate_name(w, coords) for w in rates]
    held_rows = dict.fromkeys(names, 0)
    for seg in segments:
        for k_traj in range(seg.n_trajectories):
            one = seg.select(slice(k_traj, k_traj + 1))
            t = one.t[0]
            held = held_mask(t, one.q[0], window, k, rates, floor)      # (S, r)
            # at rest as before: within the noise (a creeping system is not cut out)
            mask = held_mask(t, one.q[0], window, k).all(axis=1)
            held &= ~mask[:, None]
            for a, b in _pieces(mask):
                if b - a >= 2 and t[b - 1] - t[a] >= min_duration:
                    piece = _slice(one, a, b)
                    h = held[a:b]
                    if h.any():
                        first = np.where(h.any(axis=1), h.argmax(axis=1), -1)
                        w = np.where(first[:, None] >= 0, rates[np.maximum(first, 0)], 0.0)
                        w = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
                        piece = replace(piece, held=w[None])
                        for j, name in enumerate(names):
                            held_rows[name] += int((first == j).sum())
                    out.append(piece)
                    kept += b - a
                else:
                    dropped += b - a
            dropped += int(mask.sum())
    return out, {"samples_kept": kept, "samples_dropped_at_rest": dropped,
                 "samples_held": held_rows}


def _slice(one: Trajectories, a: int, b: int) -> Trajectories:
    cut = lambda x: None if x is None else x[:, a:b]
    return replace(one, t=one.t[:, a:b], q=one.q[:, a:b], qd=cut(one.qd), qdd=cut(one.qdd),
                   tau=cut(one.tau), u=cut(one.u), held=cut(one.held))
