"""Materialised regression rows, least squares on a support, and a block bootstrap.

The fit itself works on normal equations; the diagnosis (screening candidate effects on
held-out rows, per coordinate) and the coefficient uncertainties need the rows: Θ ``(R, m)``
and y ``(R,)`` with, per row, its coordinate and a bootstrap group.

Coefficient uncertainty: a block bootstrap over groups of rows (trajectories, or blocks of
consecutive windows when there are few trajectories; rows within a group are correlated
through overlapping windows and smoothed derivatives, so single rows must not be
resampled). Each draw reweights the per-group normal equations: one small solve.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np
import torch

from ..data.trajectories import Trajectories
from .euler_lagrange import regression_matrix
from .held_rates import sample_projectors
from .weak_form import WeakForm, weak_rows_all

__all__ = ["Rows", "design_rows", "least_squares", "rss_per_coordinate", "bootstrap_std",
           "coefficient_std"]


@dataclass
class Rows:
    """Materialised regression rows: Θ ``(R, m)``, y ``(R,)``, and per row its coordinate
    ``(R,)`` and bootstrap group ``(R,)``."""

    theta: torch.Tensor
    y: torch.Tensor
    coord: torch.Tensor
    group: torch.Tensor

    @property
    def n_groups(self) -> int:
        return int(self.group.max()) + 1 if self.group.numel() else 0


def _strong_block(lagrangian, rayleigh, seg: Trajectories, idx: np.ndarray, sl: slice,
                  forces, dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Strong-form rows of trajectories ``idx`` over samples ``sl``: Θ ``(T_b, S_b·n, m)``
    (sample-major, coordinates inner) and y ``(T_b, S_b·n)``."""
    as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
    flat = lambda a: as_t(a[idx][:, sl]).reshape(-1, a.shape[-1])
    q, qd = flat(seg.q), flat(seg.qd)
    extra = ([forces.columns(q, qd, flat(seg.u) if seg.u is not None else None,
                             as_t(seg.t[idx][:, sl]).reshape(-1))]
             if forces is not None and len(forces) else [])
    X = regression_matrix(lagrangian, rayleigh, q, qd, flat(seg.qdd), extra)
    X = X.reshape(len(idx), -1, X.shape[-1])
    Y = (flat(seg.tau).reshape(len(idx), -1) if seg.tau is not None
         else torch.zeros(X.shape[:2], dtype=dtype, device=device))
    if seg.held is not None:  # projected off the held rate, in place (held_rates.py)
        n = seg.n_dof
        P = sample_projectors(flat(seg.held))                                 # (N_b, n, n)
        X = torch.einsum("sij,sjk->sik", P, X.reshape(-1, n, X.shape[-1])).reshape(X.shape)
        Y = torch.einsum("sij,sj->si", P, Y.reshape(-1, n)).reshape(Y.shape)
    return X, Y


def strong_row_chunks(lagrangian, rayleigh, seg: Trajectories, forces, dtype,
                      chunk_size: int, device="cpu") -> Iterator[Iterator]:
    """Per trajectory, in order, its strong-form rows as consecutive chunks ``(X, y)``:
    trajectories of at most ``chunk_size`` samples are built in batches of about
    ``chunk_size`` samples (one chunk each), longer ones ``chunk_size`` samples at a time,
    so one block of about ``chunk_size`` samples is held at a time."""
    S = seg.n_samples
    if S <= chunk_size:
        step = max(1, chunk_size // max(S, 1))
        for g0 in range(0, seg.n_trajectories, step):
            idx = np.arange(g0, min(g0 + step, seg.n_trajectories))
            X, Y = _strong_block(lagrangian, rayleigh, seg, idx, slice(None), forces, dtype,
                                 device)
            for t in range(len(idx)):
                yield iter([(X[t], Y[t])])
    else:
        for k in range(seg.n_trajectories):
            yield ((X[0], Y[0]) for X, Y in (
                _strong_block(lagrangian, rayleigh, seg, np.array([k]), slice(a, a + chunk_size),
                              forces, dtype, device) for a in range(0, S, chunk_size)))


def strong_rows(lagrangian, rayleigh, seg: Trajectories, forces, dtype, chunk_size: int,
                device="cpu") -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Per trajectory, in order, all its strong-form rows ``(S·n, m)`` (sample-major) and y
    ``(S·n,)`` (:func:`strong_row_chunks` joined)."""
    for chunks in strong_row_chunks(lagrangian, rayleigh, seg, forces, dtype, chunk_size,
                                    device):
        Xs, Ys = zip(*chunks)
        yield torch.cat(Xs), torch.cat(Ys)


def design_rows(segments: Sequence[Trajectories], lagrangian, rayleigh, forces,
                config, min_groups: int = 10) -> Rows:
    """Rows of every trajectory of every segment, in ``config.regression.formulation`` (a FitConfig)."""
    dtype = getattr(torch, config.dtype)
    thetas, ys, coords, traj = [], [], [], []
    for seg in segments:
        if config.regression.formulation == "weak":
            form = WeakForm(config.regression.weak_window, config.regression.weak_stride, config.regression.weak_power)
            per_traj = weak_rows_all(lagrangian, rayleigh, seg, form, dtype, forces,
                                     config.regression.chunk_size)
        else:
            per_traj = strong_rows(lagrangian, rayleigh, seg, forces, dtype,
                                   config.regression.chunk_size)
        for theta, y in per_traj:
            thetas.append(theta.detach())
            ys.append(y.detach())
            coords.append(torch.arange(theta.shape[0]) % seg.n_dof)
            traj.append(theta.shape[0])
    # Groups: whole trajectories, split into consecutive blocks when there are few of them
    # (rows are in time order within a trajectory), so the bootstrap has enough groups.
    blocks = max(1, math.ceil(min_groups / max(len(traj), 1)))
    groups, g0 = [], 0
    for r in traj:
        groups.append(g0 + (torch.arange(r) * blocks) // max(r, 1))
        g0 += blocks
    return Rows(torch.cat(thetas), torch.cat(ys), torch.cat(coords), torch.cat(groups))


def least_squares(G: torch.Tensor, b: torch.Tensor, cols: Sequence[int]) -> torch.Tensor:
    """Least squares on columns ``cols`` from normal equations ``G`` ``(m, m)``, ``b``
    ``(m,)`` (Jacobi-scaled; minimum norm where rank-deficient). Returns ``(m,)``."""
    x = torch.zeros_like(b)
    if not len(cols):
        return x
    idx = torch.as_tensor(list(cols))
    A, r = G[idx][:, idx], b[idx]
    s = torch.sqrt(torch.clamp(torch.diagonal(A), min=1e-300))
    As = A / torch.outer(s, s)
    sol = torch.linalg.lstsq(As, (r / s).unsqueeze(-1), driver="gelsd", rcond=1e-12).solution
    x[idx] = sol.squeeze(-1) / s
    return x


def rss_per_coordinate(rows: Rows, coef: torch.Tensor, y: torch.Tensor, n: int) -> torch.Tensor:
    """``(n,)`` residual sum of squares Σ (Θc − y)² over the rows of each coordinate."""
    r = rows.theta @ coef - y
    return torch.zeros(n, dtype=r.dtype).index_add(0, rows.coord, r * r)


def group_normal_equations(rows: Rows, y: torch.Tensor, cols: Sequence[int]
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-group ``G_g`` ``(g, k, k)`` and ``b_g`` ``(g, k)`` on columns ``cols``."""
    X = rows.theta[:, list(cols)]
    g = rows.n_groups
    G = torch.zeros(g, X.shape[1], X.shape[1], dtype=X.dtype)
    b = torch.zeros(g, X.shape[1], dtype=X.dtype)
    # One k×k product per group (a rows × k × k outer-product tensor would grow with the
    # samples: 27 GB at 1e6 of them).
    for g_id in range(g):
        sel = rows.group == g_id
        Xg = X[sel]
        G[g_id] = Xg.T @ Xg
        b[g_id] = Xg.T @ y[sel]
    return G, b


def bootstrap_std(rows: Rows, y: torch.Tensor, cols: Sequence[int], n_boot: int = 200,
                  seed: int = 0, draws: bool = False) -> torch.Tensor:
    """``(len(cols),)`` block-bootstrap standard deviation of the least-squares
    coefficients on ``cols`` (groups resampled with replacement, ``n_boot`` draws);
    ``draws``: return the ``(n_boot, len(cols))`` coefficients of every draw instead."""
    if not len(cols) or rows.n_groups < 2:
        shape = (n_boot, len(cols)) if draws else (len(cols),)
        return torch.full(shape, float("nan"), dtype=rows.theta.dtype)
    G, b = group_normal_equations(rows, y, cols)
    rng = np.random.default_rng(seed)
    g = rows.n_groups
    counts = np.stack([np.bincount(rng.integers(0, g, g), minlength=g) for _ in range(n_boot)])
    w = torch.as_tensor(counts, dtype=G.dtype)               # (B, g)
    Gw, bw = torch.einsum("bg,gij->bij", w, G), w @ b         # (B, k, k), (B, k)
    s = torch.sqrt(torch.clamp(torch.diagonal(Gw, dim1=-2, dim2=-1), min=1e-300))
    # One batched, Jacobi-scaled solve for all draws (minimum norm where rank-deficient).
    sol = torch.linalg.lstsq(Gw / (s[:, :, None] * s[:, None, :]), (bw / s).unsqueeze(-1),
                             driver="gelsd", rcond=1e-12).solution.squeeze(-1) / s
    return sol if draws else sol.std(dim=0)


@dataclass
class SupportProblem:
    """A model's nonzero terms as a small regression: libraries restricted to the support,
    term names, coefficients, and which of them are known (held fixed)."""

    libraries: tuple
    names: list[str]
    values: torch.Tensor
    known: list[int]
    # mass anchors on the support: (T ``(n, n)`` the anchor transform restricted to the
    # support's columns, the pivots' positions, their fixed transformed values c'_P);
    # pivots are solved from the constraints, not fitted (see anchor.AnchorTransform)
    constraint: tuple[torch.Tensor, list[int], torch.Tensor] | None = None

    @property
    def free(self) -> list[int]:
        pivots = self.constraint[1] if self.constraint is not None else []
        return [j for j in range(len(self.names)) if j not in self.known and j not in pivots]

    def rows(self, segments: Sequence[Trajectories], config) -> tuple[Rows, torch.Tensor]:
        """The rows on ``segments`` and y with the known terms moved right (with a mass
        anchor: in its transformed columns Θ T, see anchor.py)."""
        rows = design_rows(segments, *self.libraries, config)
        c_known = torch.zeros(len(self.names), dtype=rows.theta.dtype)
        for j in self.known:
            c_known[j] = self.values[j]
        if self.constraint is not None:
            T, P, values = self.constraint
            # the transformed columns Θ T, with c'_P fixed (anchor.AnchorTransform)
            rows = Rows(rows.theta @ T.to(rows.theta.dtype), rows.y, rows.coord, rows.group)
            c_known[P] = values.to(rows.theta.dtype)
        return rows, rows.y - rows.theta @ c_known

    def pivot_values(self, free_coefficients: torch.Tensor) -> torch.Tensor:
        """The pivots' coefficients ``(..., k)`` from free coefficients
        ``(..., len(free))`` (and the known ones): the pivot rows of c = T c'."""
        T, P, values = self.constraint
        T = T.to(free_coefficients.dtype)
        fixed = sum(T[P, j] * float(self.values[j]) for j in self.known) if self.known else 0.0
        return values.to(T.dtype) + fixed + free_coefficients @ T[P][:, self.free].T


def support_problem(model, known, transform=None) -> SupportProblem | None:
    """The model's support (None when it has no Lagrangian term, which the rows need);
    ``transform``: the fit's mass-anchor transform (anchor.AnchorTransform), if any."""
    coef = [model.C.detach(), model.E.detach(), model.F.detach()]
    libs = [model.lagrangian_library, model.rayleigh_library, model.force_library]
    keep = [[i for i, c in enumerate(cs) if c != 0] for cs in coef]
    if not keep[0]:
        return None
    sub = tuple(lib.subset(k) if lib is not None and k else None for lib, k in zip(libs, keep))
    names = [n for lib in sub if lib is not None for n in lib.names]
    values = torch.cat([cs[k] for cs, k in zip(coef, keep) if k])
    constraint = None
    if transform is not None:
        # the transform's row covers [Lagrangian | Rayleigh | forces] of the full libraries
        offsets = np.cumsum([0] + [len(lib) if lib is not None else 0 for lib in libs])
        full = [offsets[b] + k for b, ks in enumerate(keep) for k in ks]
        T = transform.T.detach().cpu()[full][:, full]
        constraint = (T, [full.index(p) for p in transform.pivots],
                      transform.values.detach().cpu())
    return SupportProblem(sub, names, values, [j for j, n in enumerate(names) if n in known],
                          constraint)


def coefficient_std(segments: Sequence[Trajectories], model, known, config,
                    n_boot: int = 200, seed: int = 0, transform=None) -> dict[str, float]:
    """{term name: bootstrap standard deviation} of the model's nonzero free coefficients,
    from least-squares refits of its support (the refit the fit reports) on resampled
    groups of rows. Known terms stay fixed on the right-hand side; with a mass anchor
    (``transform``) its pivot follows each draw through the constraint."""
    sp_ = support_problem(model, known, transform)
    if sp_ is None:
        return {}
    rows, y = sp_.rows(segments, config)
    draws = bootstrap_std(rows, y, sp_.free, n_boot, seed, draws=True)
    out = {sp_.names[j]: float(v) for j, v in zip(sp_.free, draws.std(dim=0))}
    if sp_.constraint is not None:
        pivot_draws = sp_.pivot_values(draws)  # (n_boot, k)
        for j, p in enumerate(sp_.constraint[1]):
            out[sp_.names[p]] = float(pivot_draws[:, j].std())
    return out
