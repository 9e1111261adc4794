"""Cutting out the intervals where a system sits at rest (stuck by static friction).

At rest the friction force is whatever holds the system (|F| ≤ μ_s), not μ·sign(q̇): the
Coulomb model says nothing there. Worse, the velocity estimated from noisy positions is
pure noise at rest, so sign(q̇) flips at random and the friction column fills with noise,
which attenuates the fitted friction coefficient (−14 % on the single pendulum at
σ = 1e-2 on q, when a trajectory stopped). Those samples carry no information on any
term but the static balance, so the diagnosis drops them and fits on the moving pieces.

A coordinate is held at a sample when, over a window of ``window`` seconds centred on it,
its measured position stays within ``k`` noise standard deviations (max − min ≤ k·σ̂, σ̂
from :func:`~lsindy_torch.differentiation.tv.estimate_noise_std`), and on exact data
(σ̂ = 0) when it does not change at all. Where every coordinate is held the system is at
rest and the samples are cut out. Where only some are (a cart stuck on its slide while its
pole swings), the held coordinates' equation rows are cut there (``Trajectories.moving``)
and the others' kept: the stuck cart's equation holds an unknown static friction force,
the pole's equation is as informative as ever.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from ..data import Trajectories
from ..differentiation.tv import estimate_noise_std

__all__ = ["rest_mask", "held_mask", "split_at_rest"]


def rest_mask(t: np.ndarray, q: np.ndarray, window: float, k: float = 6.0) -> np.ndarray:
    """``(S,)`` True where the trajectory ``q`` ``(S, n)`` at times ``t`` ``(S,)`` is at rest."""
    return held_mask(t, q, window, k).all(axis=1)


def held_mask(t: np.ndarray, q: np.ndarray, window: float, k: float = 6.0) -> np.ndarray:
    """``(S, n)`` True where coordinate j of ``q`` ``(S, n)`` is held (see the module doc)."""
    S = t.shape[0]
    if S < 8:
        return np.zeros(q.shape, dtype=bool)
    sigma = estimate_noise_std(t, q)
    span = np.ptp(q, axis=0)
    tol = np.maximum(k * sigma, 1e-12 * np.maximum(span, 1.0))
    half = window / 2
    lo = np.searchsorted(t, t - half, side="left")
    hi = np.searchsorted(t, t + half, side="right")
    held = np.zeros(q.shape, dtype=bool)
    for j in range(q.shape[1]):
        x = q[:, j]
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


def split_at_rest(segments: Sequence[Trajectories], window: float, min_duration: float,
                  k: float = 6.0) -> tuple[list[Trajectories], dict]:
    """Every trajectory of ``segments`` with its rest intervals cut out: one segment per
    moving piece at least ``min_duration`` long, with ``moving`` False where one of its
    coordinates is held (only there). Returns the pieces and a summary (samples kept and
    dropped, and per coordinate the kept samples whose rows are cut as held)."""
    out: list[Trajectories] = []
    kept = dropped = 0
    coords = segments[0].coordinates if segments else ()
    held_rows = dict.fromkeys(coords, 0)
    for seg in segments:
        for k_traj in range(seg.n_trajectories):
            one = seg.select(slice(k_traj, k_traj + 1))
            t = one.t[0]
            held = held_mask(t, one.q[0], window, k)
            mask = held.all(axis=1)
            for a, b in _pieces(mask):
                if b - a >= 2 and t[b - 1] - t[a] >= min_duration:
                    piece = _slice(one, a, b)
                    if held[a:b].any():
                        piece = replace(piece, moving=~held[None, a:b])
                        for j, c in enumerate(coords):
                            held_rows[c] += int(held[a:b, j].sum())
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
                   tau=cut(one.tau), u=cut(one.u), moving=cut(one.moving))
