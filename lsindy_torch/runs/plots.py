"""Figures. ``rollout_figure``: truth and learned model per coordinate, in the style of the
paper's Figs. 6–9 ("the first 5 s would be the training data ..., the rest would be the
validation data that started from a different initial position").

Figures are drawn on a bare ``matplotlib.figure.Figure`` (Agg canvas), never through
pyplot: no display is needed, no window opens, and the process-wide backend is untouched.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["rollout_figure"]


def _np(x) -> np.ndarray:
    x = x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x, dtype=np.float64)
    return np.asarray(x, dtype=np.float64)


def _label(name: str, angle: bool | None) -> str:
    symbol = {"theta": r"$\theta$", "theta1": r"$\theta_1$", "theta2": r"$\theta_2$",
              "phi": r"$\varphi$"}.get(name, name)
    unit = "" if angle is None else (" [rad]" if angle else " [m]")
    return symbol + unit


def rollout_figure(t_train, q_train_true, q_train_learned, t_val, q_val_true, q_val_learned,
                   coordinates: Sequence[str], path: str | Path,
                   angles: Sequence[bool] | None = None, title: str | None = None) -> Path:
    """Save a PNG with one subplot per coordinate: truth solid, learned dashed.

    ``t_train`` ``(S1,)`` with ``q_train_true`` ``(S1, n)`` and ``q_train_learned`` ``(S1', n)``,
    ``t_val`` ``(S2,)`` with ``q_val_true`` ``(S2, n)`` and ``q_val_learned`` ``(S2', n)``; a
    learned rollout that stopped early is shorter (``S' <= S``) and is drawn as far as it
    got. The validation window follows the training window on one time axis (shifted to
    start one sample spacing after it), with a vertical line between. Returns ``path``.
    """
    t1, t2 = _np(t_train).reshape(-1), _np(t_val).reshape(-1)
    dt = float(t1[1] - t1[0]) if t1.size > 1 else 0.0
    shift = (t1[-1] + dt) - t2[0]  # validation starts right after training
    parts = [(t1, _np(q_train_true), _np(q_train_learned)),
             (t2 + shift, _np(q_val_true), _np(q_val_learned))]
    n = len(coordinates)
    from matplotlib.figure import Figure  # here: matplotlib's import (~0.5 s) only for a figure

    fig = Figure(figsize=(9, 2.4 * n + 0.6))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    stopped_label = "rollout stopped"
    for j, ax in enumerate(axes[:, 0]):
        for k, (tt, true, learned) in enumerate(parts):
            first = j == 0 and k == 0
            ax.plot(tt[: len(true)], true[:, j], "-", color="C0", lw=1.4,
                    label="truth" if first else None)
            ax.plot(tt[: len(learned)], learned[:, j], "--", color="C1", lw=1.4,
                    label="learned model" if first else None)
        # The y range follows the truth: a blown-up rollout must not flatten it.
        lo = min(float(p[1][:, j].min()) for p in parts)
        hi = max(float(p[1][:, j].max()) for p in parts)
        pad = max(0.25 * (hi - lo), 0.1)
        ax.set_ylim(lo - pad, hi + pad)
        for tt, true, learned in parts:
            if 0 < len(learned) < len(true):  # mark where a rollout stopped (clipped to view)
                ax.plot(tt[len(learned) - 1], np.clip(learned[-1, j], lo - pad, hi + pad), "x",
                        color="C3", ms=8, mew=2, label=stopped_label if j == 0 else None)
                stopped_label = None
        ax.axvline(t1[-1] + dt / 2, color="0.4", lw=0.8, ls=":")
        ax.set_ylabel(_label(coordinates[j], None if angles is None else bool(angles[j])))
        ax.grid(alpha=0.3)
    top = axes[0, 0]
    y = top.get_ylim()[1]
    top.text(t1[0], y, " training", va="top", fontsize=8, color="0.3")
    top.text(t1[-1] + dt, y, " validation (new initial condition)", va="top", fontsize=8,
             color="0.3")
    top.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)  # a bare Figure saves through the Agg canvas
    return path
