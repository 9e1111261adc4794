"""Derivative estimation from sampled, possibly noisy signals.

A differentiator maps one trajectory's samples ``x`` ``(S, c)`` at times ``t`` ``(S,)`` to a
smoothed signal and its first and second time derivatives, each ``(S, c)``.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..data import Trajectories

__all__ = ["Differentiator", "estimate_derivatives"]


class Differentiator:
    """Base class: implement :meth:`smooth_and_differentiate`."""

    def smooth_and_differentiate(self, t: np.ndarray, x: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError


def estimate_derivatives(data: Trajectories, differentiator: Differentiator,
                         smooth_positions: bool = True) -> Trajectories:
    """Fill in missing ``qd`` and ``qdd``, trajectory by trajectory.

    With measured velocities, q̈ is the first derivative of the smoothed q̇ (more accurate than
    the second derivative of q); without, q̇ and q̈ both come from q. Exact fields already
    present are kept untouched.
    """
    if data.qd is not None and data.qdd is not None:
        return data
    qs, qds, qdds = [], [], []
    for k in range(data.n_trajectories):
        t, q = data.t[k], data.q[k]
        q_s, dq, ddq = differentiator.smooth_and_differentiate(t, q)
        if data.qd is not None:
            qd_s, dqd, _ = differentiator.smooth_and_differentiate(t, data.qd[k])
            qds.append(qd_s)
            qdds.append(dqd)
        else:
            qds.append(dq)
            qdds.append(ddq)
        qs.append(q_s if smooth_positions else q)
    return replace(data, q=np.stack(qs), qd=np.stack(qds), qdd=np.stack(qdds))
