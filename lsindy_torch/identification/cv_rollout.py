"""Forward selection by cross-validated rollout error (``FitConfig.cv_rollout``).

The backward elimination of the refit (``t_min``) is a threshold on the regression. At high
noise on q, a small viscous damping term can fall below it — or be swapped for a spring
or a drag law that fits the regression rows about as well — although leaving it out makes
every rollout drift. This stage offers terms back, judged by the dynamics they predict on
trajectories the refit has not seen:

1. **Screen.** Each excited, penalised free term j ∉ S (S the selected support) is refit
   on S ∪ {j}; the ``cv_candidates`` terms with the largest |t_j| at or above
   ``cv_t_min`` go on.
2. **Score.** The cross-validated rollout error of a support,

       E(S) = sqrt( mean over folds f, held-out windows w, samples s, coordinates i of
                    ((q̂_S,−f(t_s) − q(t_s)) / spread_i)² ),

   with the trajectories split into ``cv_folds`` folds (every ``cv_folds``-th trajectory in
   one), q̂_S,−f the model refit on S from the other folds' group pieces of the normal
   equations (no row is rebuilt), rolled out (RK4) from the data's state at the start of
   each window of ``cv_horizon`` seconds (the first ``cv_edge`` seconds into a trajectory,
   then back to back), with the measured inputs and known forces fed in; ``spread_i`` the
   standard deviation of coordinate i over the data, so that metres and radians add up.
   The part of a window after a rollout stopped early (blow-up, singular mass matrix)
   counts at the error it had plus one spread: the error of predicting nothing.
3. **Accept** the candidate with the lowest E(S ∪ {j}) when it is below (1 − ``cv_gain``)
   E(S) and the term lowers the error in at least the fraction ``cv_agree`` of the held-out
   windows (a missing damping term makes every rollout drift; on a chaotic system a
   spurious term can lower the mean by luck in a few windows); then screen again, up to
   ``cv_max_add`` terms. Otherwise stop.

Terms are only added, never removed, and only when they make the held-out rollouts
better by a margin: the BIC and t-test stay the guard against terms that fit the noise.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from ..data.trajectories import Trajectories
from ..dynamics.rollout import interpolated_signal, rollout
from ..dynamics.rollout_metrics import wrapped_difference
from .config import FitConfig
from .problem import ScaledProblem, group_pieces, model_from_coefficients
from .selection import refit, t_statistics

__all__ = ["rollout_forward", "cv_rollout_error", "rollout_windows"]


def rollout_windows(seg: Trajectories, traj: Sequence[int], horizon: float, edge: float,
                    cover_end: bool = False):
    """Rollout windows of trajectories ``traj`` of ``seg``: lists of (trajectory, start
    index, stop index), the windows of one list on one relative time grid (batched).
    Windows of ``horizon`` seconds run back to back from ``edge`` s in, sharing their end
    samples; ``cover_end``: one shorter window takes the samples after the last full one."""
    batches: dict[tuple, list] = {}
    for k in traj:
        t = seg.t[k]
        start = t[0] + (edge if t[-1] - t[0] > edge + horizon else 0.0)
        starts = [start]
        while starts[-1] + 2 * horizon <= t[-1] + 1e-9:
            starts.append(starts[-1] + horizon)
        spans = []
        for s in starts:
            i0 = int(np.searchsorted(t, s - 1e-9))
            spans.append((i0, int(np.searchsorted(t, t[i0] + horizon + 1e-9))))
        if cover_end and spans and spans[-1][1] < len(t):
            spans.append((spans[-1][1] - 1, len(t)))
        for i0, i1 in spans:
            if i1 - i0 >= 2:
                rel = np.round(t[i0:i1] - t[i0], 9)
                batches.setdefault((i1 - i0, rel.tobytes()), []).append((k, i0, i1))
    return list(batches.values())


def _model(problem: ScaledProblem, x: torch.Tensor):
    return model_from_coefficients(problem, problem.coefficients(x))


def _window_errors(model, seg: Trajectories, traj: Sequence[int], horizon: float, edge: float,
                   spread: torch.Tensor, angles, step: float) -> list[tuple[int, int, float]]:
    """(trajectory, start index, mean normalised squared rollout error) per window of
    trajectories ``traj`` of ``seg``."""
    out = []
    for batch in rollout_windows(seg, traj, horizon, edge):
        ks = [k for k, _, _ in batch]
        idx = [np.arange(i0, i1) for _, i0, i1 in batch]
        rel = seg.t[ks[0]][idx[0]] - seg.t[ks[0]][idx[0][0]]
        q = np.stack([seg.q[k][i] for k, i in zip(ks, idx)])
        qd0 = np.stack([seg.qd[k][i[0]] for k, i in zip(ks, idx)])
        tau = (interpolated_signal(rel, np.stack([seg.tau[k][i] for k, i in zip(ks, idx)]))
               if seg.tau is not None else None)
        u = (interpolated_signal(rel, np.stack([seg.u[k][i] for k, i in zip(ks, idx)]))
             if seg.u is not None else None)
        res = rollout(model, q[:, 0], qd0, rel, tau=tau, u=u, method="rk4",
                      options={"step_size": min(step, float(rel[-1]))}, max_seconds=30.0)
        d = wrapped_difference(q, res.q, angles) / spread              # (B, S', n)
        S, n = q.shape[1], q.shape[2]
        sq = (d ** 2).sum(dim=(1, 2))                                   # (B,)
        if d.shape[1] < S:
            # after the stop: the last error plus one spread, per missing sample
            last = (d[:, -1] ** 2).sum(-1) if d.shape[1] else torch.zeros(len(ks))
            sq = sq + (S - d.shape[1]) * (last + n)
        out.extend((k, i0, float(e) / (S * n)) for (k, i0, _), e in zip(batch, sq))
    return out


def cv_rollout_error(problem: ScaledProblem, support: torch.Tensor,
                     segments: Sequence[Trajectories], config: FitConfig,
                     pieces: tuple[torch.Tensor, torch.Tensor]) -> dict[tuple, float] | None:
    """The mean normalised squared rollout error of each held-out window (keyed by
    (segment, trajectory, start index)) for ``support`` ``(f,)`` (bool over the free
    terms): E(S)² of the module docstring is their mean. ``pieces``: the per-group ``G_g``
    ``(g, f, f)``, ``b_g`` ``(g, f)`` (groups are the trajectories in order, or blocks of
    them: g a multiple of the trajectory count). None when a fold has no admissible
    refit on ``support``."""
    Gg, bg = pieces
    n_traj = sum(seg.n_trajectories for seg in segments)
    per = Gg.shape[0] // n_traj
    traj_of_group = torch.arange(Gg.shape[0]) // per
    owner = [(s, k) for s, seg in enumerate(segments) for k in range(seg.n_trajectories)]
    folds = min(config.cv_folds, n_traj)
    q_all = np.concatenate([seg.q.reshape(-1, seg.n_dof) for seg in segments])
    spread = torch.as_tensor(q_all.std(axis=0), dtype=torch.float64).clamp_min(1e-12)
    angles = getattr(problem.lagrangian, "angles", None)
    dt = min(float(np.median(np.diff(seg.t[0]))) for seg in segments)
    step = max(dt, config.cv_horizon / 400)
    errors: dict[tuple, float] = {}
    for f in range(folds):
        held = [j for j in range(n_traj) if j % folds == f]
        train = torch.as_tensor([int(j) % folds != f for j in traj_of_group])
        x = refit(problem, support, config.refit_ridge, G=Gg[train].sum(0),
                  b=bg[train].sum(0))
        if x is None:
            return None
        model = _model(problem, x)
        for s, seg in enumerate(segments):
            ks = [owner[j][1] for j in held if owner[j][0] == s]
            if ks:
                for k, i0, e in _window_errors(model, seg, ks, config.cv_horizon,
                                               config.cv_edge, spread, angles, step):
                    errors[(s, k, i0)] = e
    return errors


def _rms(errors: dict[tuple, float]) -> float:
    return math.sqrt(sum(errors.values()) / len(errors)) if errors else math.inf


def _improved(trial: dict[tuple, float], base: dict[tuple, float]) -> float:
    """The fraction of windows whose error ``trial`` lowers below ``base``'s."""
    return sum(trial[w] < base[w] for w in base) / max(len(base), 1)


def _screen(problem: ScaledProblem, support: torch.Tensor, config: FitConfig
            ) -> list[tuple[int, float]]:
    """(term, |t|) of the ``cv_candidates`` free terms outside ``support`` with the largest
    |t| ≥ ``cv_t_min`` when refit on support ∪ {term}."""
    out = []
    for j in torch.nonzero(~support & problem.excited & (problem.weights > 0)).flatten().tolist():
        trial = support.clone()
        trial[j] = True
        x = refit(problem, trial, config.refit_ridge)
        if x is None:
            continue
        idx = torch.nonzero(trial).flatten()
        t = t_statistics(problem, x, idx).abs()
        tj = float(t[int((idx == j).nonzero())])
        if math.isfinite(tj) and tj >= config.cv_t_min:
            out.append((j, tj))
    out.sort(key=lambda jt: -jt[1])
    return out[: config.cv_candidates]


def rollout_forward(problem: ScaledProblem, x: torch.Tensor,
                    segments: Sequence[Trajectories], config: FitConfig
                    ) -> tuple[torch.Tensor, dict]:
    """The selected fit ``x`` ``(f,)`` (scaled) with terms added as the module docstring
    says, refit on all data; and a report {error, steps: [{term, t, error_before,
    error_after, windows_improved}], tried: [{term, t, error, windows_improved}]} (errors
    are E of the module docstring; windows_improved the fraction of held-out windows whose
    error the term lowered)."""
    if sum(seg.n_trajectories for seg in segments) < 2:
        return x, {"error_start": None, "error": None, "steps": [], "tried": [],
                   "reason": "cross-validation needs at least 2 trajectories"}
    pieces = problem.groups
    if pieces is None:
        pieces = group_pieces(segments, problem, config)
    names = [problem.names[k] for k in problem.free_idx]
    support = x != 0
    base = cv_rollout_error(problem, support, segments, config, pieces)
    if base is None:
        return x, {"error_start": None, "error": None, "steps": [], "tried": [],
                   "reason": "the selected support has no admissible refit on some fold"}
    report = {"error_start": _rms(base), "steps": [], "tried": []}
    for _ in range(config.cv_max_add):
        scored = []
        for j, tj in _screen(problem, support, config):
            trial = support.clone()
            trial[j] = True
            errs = cv_rollout_error(problem, trial, segments, config, pieces)
            if errs is None:
                continue
            better = _improved(errs, base)
            scored.append((_rms(errs), j, tj, better, errs))
            report["tried"].append({"term": names[j], "t": tj, "error": _rms(errs),
                                    "windows_improved": better})
        if not scored:
            break
        e, j, tj, better, errs = min(scored, key=lambda c: c[0])
        if not (e < (1 - config.cv_gain) * _rms(base) and better >= config.cv_agree):
            break
        support[j] = True
        report["steps"].append({"term": names[j], "t": tj, "error_before": _rms(base),
                                "error_after": e, "windows_improved": better})
        base = errs
    error = _rms(base)
    report["error"] = error
    if report["steps"]:
        x_new = refit(problem, support, config.refit_ridge)
        if x_new is None:
            report["reason"] = "the added terms leave no admissible refit on all the data"
        else:
            x = x_new
    return x, report
