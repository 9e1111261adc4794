"""Normal equations ΘᵀΘ, Θᵀτ, τᵀτ of every row, or of each group of rows, in the form a
fit is configured for (weak: integrated against test functions over windows; strong: per
sample). The identification works on these only (:mod:`lsindy_torch.identification.problem`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import torch

from ..data.trajectories import Trajectories
from ..library.base import Library
from ..library.forces import ForceLibrary
from .euler_lagrange import NormalEquations, accumulate_normal_equations
from .rows import strong_row_chunks
from .weak_form import (WeakForm, accumulate_weak_normal_equations,
                        weak_group_normal_equations)

__all__ = ["FormSettings", "normal_equations", "GroupStatistics", "group_statistics"]


class FormSettings(Protocol):
    """What the normal equations need of a config (a
    :class:`~lsindy_torch.identification.config.FitConfig` has it all)."""

    formulation: str          # "weak" or "strong"
    weak_window: float        # [s]
    weak_stride: float | None
    weak_power: int
    chunk_size: int           # samples per batch of rows
    dtype: str                # a torch dtype's name
    device: str


def normal_equations(segments: list[Trajectories], lagrangian: Library,
                     rayleigh: Library | None, forces: ForceLibrary | None,
                     config: FormSettings):
    """ΘᵀΘ, Θᵀτ, τᵀτ over every segment, in the configured form (weak or strong)."""
    dtype = getattr(torch, config.dtype)
    device = torch.device(config.device)
    total = None
    for data in segments:
        if config.regression.formulation == "weak":
            form = WeakForm(config.regression.weak_window, config.regression.weak_stride, config.regression.weak_power)
            ne = accumulate_weak_normal_equations(lagrangian, rayleigh, data, form, dtype,
                                                  device, forces=forces,
                                                  chunk_size=config.regression.chunk_size)
        else:
            as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
            extra = None
            if forces is not None and len(forces):
                u = as_t(data.flat_inputs()) if data.u is not None else None
                t = as_t(data.flat("t"))
                q, qd = as_t(data.flat("q")), as_t(data.flat("qd"))
                extra = lambda sl: forces.columns(q[sl], qd[sl], None if u is None else u[sl],
                                                  t[sl])
            ne = accumulate_normal_equations(
                lagrangian, rayleigh, as_t(data.flat("q")), as_t(data.flat("qd")),
                as_t(data.flat("qdd")), as_t(data.flat("tau")) if data.tau is not None else None,
                chunk_size=config.regression.chunk_size, forces=extra,
                held=as_t(data.flat("held")) if data.held is not None else None)
        total = ne if total is None else total.merge(ne)
    return total


@dataclass
class GroupStatistics:
    """Normal equations of each of g groups of rows: ``gram`` ``(g, m, m)``, ``rhs``
    ``(g, m)``, ``yy`` ``(g,)``, ``n_rows`` ``(g,)`` (int64)."""

    gram: torch.Tensor
    rhs: torch.Tensor
    yy: torch.Tensor
    n_rows: torch.Tensor

    @property
    def n_groups(self) -> int:
        return int(self.gram.shape[0])

    def weighted(self, w: torch.Tensor) -> NormalEquations:
        """The normal equations of the rows of group g repeated ``w[g]`` times, ``w``
        ``(g,)`` non-negative integers: Σ_g w_g (G_g, b_g, yy_g, R_g)."""
        n_rows = int((w.detach().cpu().to(torch.int64) * self.n_rows).sum())
        w = w.to(dtype=self.gram.dtype, device=self.gram.device)
        return NormalEquations(torch.einsum("g,gij->ij", w, self.gram), w @ self.rhs,
                               w @ self.yy, n_rows)

    def total(self) -> NormalEquations:
        """All rows once (every group weight 1)."""
        return self.weighted(torch.ones(self.n_groups, dtype=self.gram.dtype))


def group_statistics(segments: Sequence[Trajectories], lagrangian: Library,
                     rayleigh: Library | None, forces: ForceLibrary | None,
                     config: FormSettings, min_groups: int = 10) -> GroupStatistics:
    """Per-group normal equations of all m = p + h + f columns, in ``config.regression.formulation``.

    Groups are trajectories (of all segments, in order); when there are fewer than
    ``min_groups`` trajectories, each is cut into ⌈min_groups / T⌉ consecutive blocks of
    rows (rows are in time order within a trajectory), with the row order and grouping of
    :func:`~lsindy_torch.regression.rows.design_rows`. Rows are built for batches of trajectories of
    about ``config.regression.chunk_size`` samples, so memory does not grow with the data.
    """
    n_traj = sum(seg.n_trajectories for seg in segments)
    blocks = max(1, math.ceil(min_groups / max(n_traj, 1)))
    dtype = getattr(torch, config.dtype)
    device = torch.device(config.device)
    if config.regression.formulation == "weak":
        # Batched over trajectories and windows, as the fit's own normal equations are.
        form = WeakForm(config.regression.weak_window, config.regression.weak_stride, config.regression.weak_power)
        parts = [weak_group_normal_equations(lagrangian, rayleigh, seg, form, blocks, dtype,
                                             device, forces, config.regression.chunk_size)
                 for seg in segments]
        return GroupStatistics(*(torch.cat([p[i] for p in parts]) for i in range(4)))
    # Strong form: per-sample rows in chunks of about chunk_size samples (rows.strong_row_chunks).
    grams, rhss, yys, counts = [], [], [], []
    for seg in segments:
        R = seg.n_samples * seg.n_dof
        block = (torch.arange(R, device=device) * blocks) // R
        pieces = strong_row_chunks(lagrangian, rayleigh, seg, forces, dtype, config.regression.chunk_size,
                                   device)
        for chunks in pieces:
            G = torch.zeros(blocks, 0, 0, dtype=dtype, device=device)
            r0 = 0
            for X, Y in chunks:
                if G.shape[1] == 0:
                    m = X.shape[-1]
                    G = torch.zeros(blocks, m, m, dtype=dtype, device=device)
                    b_ = torch.zeros(blocks, m, dtype=dtype, device=device)
                    yy_ = torch.zeros(blocks, dtype=dtype, device=device)
                    c_ = [0] * blocks
                blk = block[r0:r0 + X.shape[0]]
                r0 += X.shape[0]
                for b in torch.unique(blk).tolist():
                    sel = blk == b
                    Xb, Yb = X[sel], Y[sel]
                    G[b] += Xb.T @ Xb
                    b_[b] += Xb.T @ Yb
                    yy_[b] += Yb @ Yb
                    c_[b] += int(sel.sum())
            grams.extend(G)
            rhss.extend(b_)
            yys.extend(yy_)
            counts.extend(c_)
    return GroupStatistics(torch.stack(grams).to(dtype=dtype, device=device),
                           torch.stack(rhss).to(dtype=dtype, device=device),
                           torch.stack(yys).to(dtype=dtype, device=device),
                           torch.as_tensor(counts, dtype=torch.int64))
