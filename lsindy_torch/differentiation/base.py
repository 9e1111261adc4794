"""Derivative estimation from sampled, possibly noisy signals.

A differentiator maps one trajectory's samples ``x`` ``(S, c)`` at times ``t`` ``(S,)`` to a
smoothed signal and its first and second time derivatives, each ``(S, c)``.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from ..data.trajectories import Trajectories

__all__ = ["Differentiator", "estimate_derivatives", "tuned_differentiators"]

# One trajectory's differentiators: (for q, for the measured q̇ or None)
Pair = tuple["Differentiator", "Differentiator | None"]


class Differentiator:
    """Base class: implement :meth:`smooth_and_differentiate`."""

    def smooth_and_differentiate(self, t: np.ndarray, x: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def tuned(self, t: np.ndarray, x: np.ndarray) -> "Differentiator":
        """This differentiator with the smoothing it chooses on ``x`` ``(S, c)`` fixed, so
        that re-noised copies of ``x`` go through the same linear filter (what the
        errors-in-variables correction of :mod:`lsindy_torch.identification.eiv` needs). The base
        returns ``self``: a differentiator without a fixed choice re-chooses on every copy."""
        return self


def tuned_differentiators(data: Trajectories, differentiator: Differentiator) -> list[Pair]:
    """Per trajectory, ``differentiator`` tuned on its q and on its measured q̇ (None when
    q̇ is not measured or already complete with q̈)."""
    return [(differentiator.tuned(data.t[k], data.q[k]),
             differentiator.tuned(data.t[k], data.qd[k]) if data.qd is not None else None)
            for k in range(data.n_trajectories)]


def estimate_derivatives(data: Trajectories, differentiator: "Differentiator | Sequence[Pair]",
                         smooth_positions: bool = True, smooth_velocities: bool = True
                         ) -> Trajectories:
    """Fill in missing ``qd`` and ``qdd``, trajectory by trajectory.

    With measured velocities, q̈ is the first derivative of the smoothed q̇ (more accurate than
    the second derivative of q); without, q̇ and q̈ both come from q. Exact fields already
    present are kept untouched. ``smooth_positions`` / ``smooth_velocities`` false: the
    measured q / q̇ are returned as measured (only what is missing is estimated; the weak
    form averages the noise over its windows without the bias a smoother adds).
    ``differentiator``: one for every trajectory, or per trajectory a (q, q̇) pair of
    :func:`tuned_differentiators`.
    """
    if data.qd is not None and data.qdd is not None:
        return data
    pairs = ([(differentiator, differentiator)] * data.n_trajectories
             if isinstance(differentiator, Differentiator) else list(differentiator))
    if len(pairs) != data.n_trajectories:
        raise ValueError(f"{len(pairs)} differentiator pairs for {data.n_trajectories} "
                         f"trajectories")
    qs, qds, qdds = [], [], []
    for k, (d_q, d_qd) in enumerate(pairs):
        t, q = data.t[k], data.q[k]
        q_s, dq, ddq = d_q.smooth_and_differentiate(t, q)
        if data.qd is not None:
            qd_s, dqd, _ = (d_qd or d_q).smooth_and_differentiate(t, data.qd[k])
            qds.append(qd_s if smooth_velocities else data.qd[k])
            qdds.append(dqd)
        else:
            qds.append(dq)
            qdds.append(ddq)
        qs.append(q_s if smooth_positions else q)
    return replace(data, q=np.stack(qs), qd=np.stack(qds), qdd=np.stack(qdds))
