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
from ..dynamics.model import LagrangianModel
from ..dynamics.rollout import interpolated_signal, rollout
from ..dynamics.rollout_metrics import wrapped_difference
from ..dynamics.terms import TermDynamics
from .config import FitConfig
from .problem import ScaledProblem, group_pieces, model_from_coefficients
from .selection import refit, t_statistics

__all__ = ["rollout_forward", "cv_rollout_error", "rollout_windows", "JOINT_ROLLOUTS"]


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


def _batch_inputs(seg: Trajectories, batch):
    """A batch of windows (one relative grid): relative times ``(S,)``, q ``(B, S, n)``,
    initial q̇ ``(B, n)``, tau and u as interpolated signals (or None)."""
    ks = [k for k, _, _ in batch]
    idx = [np.arange(i0, i1) for _, i0, i1 in batch]
    rel = seg.t[ks[0]][idx[0]] - seg.t[ks[0]][idx[0][0]]
    q = np.stack([seg.q[k][i] for k, i in zip(ks, idx)])
    qd0 = np.stack([seg.qd[k][i[0]] for k, i in zip(ks, idx)])
    tau = (interpolated_signal(rel, np.stack([seg.tau[k][i] for k, i in zip(ks, idx)]))
           if seg.tau is not None else None)
    u = (interpolated_signal(rel, np.stack([seg.u[k][i] for k, i in zip(ks, idx)]))
         if seg.u is not None else None)
    return rel, q, qd0, tau, u


def _rollout(model, q, qd0, rel, tau, u, step: float):
    return rollout(model, q[:, 0], qd0, rel, tau=tau, u=u, method="rk4",
                   options={"step_size": min(step, float(rel[-1]))}, max_seconds=30.0)


def _errors_of(batch, q: np.ndarray, q_hat: torch.Tensor, spread: torch.Tensor, angles
               ) -> list[tuple[int, int, float]]:
    """(trajectory, start index, mean normalised squared rollout error) per window of
    ``batch``, from the measured ``q`` ``(B, S, n)`` and the rollout's ``q_hat``
    ``(B, S', n)`` (S' < S: it stopped early)."""
    d = wrapped_difference(q, q_hat, angles) / spread                  # (B, S', n)
    S, n = q.shape[1], q.shape[2]
    sq = (d ** 2).sum(dim=(1, 2))                                       # (B,)
    if d.shape[1] < S:
        # after the stop: the last error plus one spread, per missing sample
        last = (d[:, -1] ** 2).sum(-1) if d.shape[1] else torch.zeros(len(batch))
        sq = sq + (S - d.shape[1]) * (last + n)
    return [(k, i0, float(e) / (S * n)) for (k, i0, _), e in zip(batch, sq)]


def _batch_errors(model, seg: Trajectories, batch, spread: torch.Tensor, angles, step: float
                  ) -> list[tuple[int, int, float]]:
    """:func:`_errors_of` the windows of ``batch`` (one grid) rolled out by ``model``."""
    rel, q, qd0, tau, u = _batch_inputs(seg, batch)
    res = _rollout(model, q, qd0, rel, tau, u, step)
    return _errors_of(batch, q, res.q, spread, angles)


def _window_errors(model, seg: Trajectories, traj: Sequence[int], horizon: float, edge: float,
                   spread: torch.Tensor, angles, step: float) -> list[tuple[int, int, float]]:
    """(trajectory, start index, mean normalised squared rollout error) per window of
    trajectories ``traj`` of ``seg``, rolled out by one ``model`` (the reference that
    :func:`_unit_errors` equals)."""
    return [e for batch in rollout_windows(seg, traj, horizon, edge)
            for e in _batch_errors(model, seg, batch, spread, angles, step)]


class _FoldModels:
    """The folds' refits as one model for :func:`rollout`: each member of the batch (a
    held-out window) with its own fold's coefficients over the union of the folds' terms
    (:class:`TermDynamics`; a term a fold lacks has coefficient 0 there, which adds exact
    zeros). Called as a plain model, ``(q, qd, tau, check) -> qdd``, with the same check
    of the mass matrix (its scale over the whole batch: a fold's own threshold is never
    above it, so a batch that passes is one every fold passes)."""

    def __init__(self, problem: ScaledProblem, coefs: Sequence[torch.Tensor]):
        m_l = len(problem.lagrangian)
        h = len(problem.rayleigh) if problem.rayleigh is not None else 0
        active = sorted({int(k) for c in coefs for k in torch.nonzero(c != 0).flatten()})
        self.ok = all(k < m_l + h for k in active)  # no generalised-force term
        lag = [k for k in active if k < m_l]
        ray = [k for k in active if m_l <= k < m_l + h]
        self.coordinates = problem.lagrangian.coordinates
        self.dyn = TermDynamics([problem.lagrangian.exprs[k] for k in lag],
                                [problem.rayleigh.exprs[k - m_l] for k in ray],
                                self.coordinates) if self.ok else None
        self.rows = torch.stack([c[lag + ray] for c in coefs]) if self.ok else None
        self._terms, self._members = None, None

    def bind(self, folds: Sequence[int]) -> None:
        """The members of the next rollout: their folds, in order."""
        coef = self.rows[torch.as_tensor(list(folds), dtype=torch.long)]
        self._terms, self._members = self.dyn.bind(coef, len(folds)), len(folds)

    def _parts(self, q: torch.Tensor, qd: torch.Tensor):
        n = q.shape[-1]
        entries = self._terms(torch.cat([q, qd], dim=-1).T).T          # (B, n² + n)
        return entries[:, :n * n].reshape(-1, n, n), entries[:, n * n:]

    def mass_matrix(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        return self._parts(q, qd)[0]

    def __call__(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor | None = None,
                 check: bool = True) -> torch.Tensor:
        M, force = self._parts(q, qd)
        if tau is not None:
            force = force + tau
        if check:
            LagrangianModel.check_mass_matrices(M, q)
        return torch.linalg.solve(M, force.unsqueeze(-1)).squeeze(-1)


_JOINT_RETRIES = 3  # joint rollouts stopped by one unit before every unit goes alone
# False: every unit rolled out alone with its fold's model (the reference the tests compare
# the joint rollouts with)
JOINT_ROLLOUTS = True


def _joint_errors(folds: _FoldModels, seg: Trajectories, units, out: list, spread, angles,
                  step: float) -> None:
    """``out[u]`` for the units [(u, (fold, segment, batch))] of one grid: rolled out at
    once; where that stops, the unit holding the member that stopped it goes alone and the
    rest at once again (up to ``_JOINT_RETRIES`` times; then each alone). A unit alone is
    rolled out exactly as :func:`_window_errors` would (its own batch, its fold's
    coefficients), so every error is that of its unit alone: a joint rollout that reaches
    the end never stopped any of its units (each unit's mass-matrix threshold is at most
    the joint one)."""
    pending = list(units)
    for _ in range(_JOINT_RETRIES + 1):
        if not pending:
            return
        joint = [w for _, (_, _, batch) in pending for w in batch]
        rel, q, qd0, _, _ = _batch_inputs(seg, joint)
        folds.bind([f for _, (f, _, batch) in pending for _ in batch])
        res = _rollout(folds, q, qd0, rel, None, None, step)
        if res.ok:
            at = 0
            for u, (_, _, batch) in pending:
                out[u] = _errors_of(batch, q[at:at + len(batch)], res.q[at:at + len(batch)],
                                    spread, angles)
                at += len(batch)
            return
        if res.member is None or len(pending) == 1:
            break
        at, culprit = 0, None
        for item in pending:
            at += len(item[1][2])
            if res.member < at:
                culprit = item
                break
        u, (f, _, batch) = culprit
        folds.bind([f] * len(batch))
        out[u] = _batch_errors(folds, seg, batch, spread, angles, step)
        pending.remove(culprit)
    for u, (f, _, batch) in pending:
        folds.bind([f] * len(batch))
        out[u] = _batch_errors(folds, seg, batch, spread, angles, step)


def _unit_errors(problem: ScaledProblem, xs: Sequence[torch.Tensor], units, segments,
                 spread: torch.Tensor, angles, step: float) -> list[list]:
    """The window errors (as :func:`_window_errors`) of each unit (fold, segment index,
    batch of windows on one grid), in order. The units of one segment and one relative
    grid are rolled out at once, every fold with its own coefficients
    (:class:`_FoldModels`, :func:`_joint_errors`: a unit that stops the joint rollout goes
    alone); where the data have inputs or the model generalised forces, each unit is
    rolled out alone with its fold's own model, as :func:`_window_errors` does."""
    out: list = [None] * len(units)
    grids: dict[tuple, list[int]] = {}
    for u, (f, s, batch) in enumerate(units):
        k, i0, i1 = batch[0]
        t = segments[s].t[k]
        grids.setdefault((s, (t[i0:i1] - t[i0]).tobytes()), []).append(u)
    folds, models = None, {}
    for (s, _), members in grids.items():
        seg = segments[s]
        if JOINT_ROLLOUTS and seg.tau is None and seg.u is None:
            if folds is None:
                folds = _FoldModels(problem, [problem.coefficients(x) for x in xs])
            if folds.ok:
                _joint_errors(folds, seg, [(u, units[u]) for u in members], out, spread,
                              angles, step)
                continue
        for u in members:
            f, _, batch = units[u]
            if f not in models:
                models[f] = _model(problem, xs[f])
            out[u] = _batch_errors(models[f], seg, batch, spread, angles, step)
    return out


def cv_rollout_error(problem: ScaledProblem, support: torch.Tensor,
                     segments: Sequence[Trajectories], config: FitConfig,
                     pieces: tuple[torch.Tensor, torch.Tensor]) -> dict[tuple, float] | None:
    """The mean normalised squared rollout error of each held-out window (keyed by
    (segment, trajectory, start index)) for ``support`` ``(f,)`` (bool over the free
    terms): E(S)² of the module docstring is their mean. ``pieces``: the per-group ``G_g``
    ``(g, f, f)``, ``b_g`` ``(g, f)`` (groups are the trajectories in order, or blocks of
    them: g a multiple of the trajectory count). None when a fold has no admissible
    refit on ``support``. The folds' windows are rolled out together where they can be
    (:func:`_unit_errors`); the errors are those of rolling out each fold's alone."""
    Gg, bg = pieces
    n_traj = sum(seg.n_trajectories for seg in segments)
    per = Gg.shape[0] // n_traj
    traj_of_group = torch.arange(Gg.shape[0]) // per
    owner = [(s, k) for s, seg in enumerate(segments) for k in range(seg.n_trajectories)]
    folds = min(config.cv_rollout.folds, n_traj)
    q_all = np.concatenate([seg.q.reshape(-1, seg.n_dof) for seg in segments])
    spread = torch.as_tensor(q_all.std(axis=0), dtype=torch.float64).clamp_min(1e-12)
    angles = getattr(problem.lagrangian, "angles", None)
    dt = min(float(np.median(np.diff(seg.t[0]))) for seg in segments)
    step = max(dt, config.cv_rollout.horizon / 400)
    xs, units = [], []
    for f in range(folds):
        held = [j for j in range(n_traj) if j % folds == f]
        train = torch.as_tensor([int(j) % folds != f for j in traj_of_group])
        x = refit(problem, support, config.selection.refit_ridge, G=Gg[train].sum(0),
                  b=bg[train].sum(0))
        if x is None:
            return None
        xs.append(x)
        for s, seg in enumerate(segments):
            ks = [owner[j][1] for j in held if owner[j][0] == s]
            if ks:
                units += [(f, s, batch) for batch in rollout_windows(
                    seg, ks, config.cv_rollout.horizon, config.cv_rollout.edge)]
    errors: dict[tuple, float] = {}
    for (f, s, _), got in zip(units, _unit_errors(problem, xs, units, segments, spread,
                                                  angles, step)):
        for k, i0, e in got:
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
        x = refit(problem, trial, config.selection.refit_ridge)
        if x is None:
            continue
        idx = torch.nonzero(trial).flatten()
        t = t_statistics(problem, x, idx).abs()
        tj = float(t[int((idx == j).nonzero())])
        if math.isfinite(tj) and tj >= config.cv_rollout.t_min:
            out.append((j, tj))
    out.sort(key=lambda jt: -jt[1])
    return out[: config.cv_rollout.candidates]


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
    for _ in range(config.cv_rollout.max_add):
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
        if not (e < (1 - config.cv_rollout.gain) * _rms(base) and better >= config.cv_rollout.agree):
            break
        support[j] = True
        report["steps"].append({"term": names[j], "t": tj, "error_before": _rms(base),
                                "error_after": e, "windows_improved": better})
        base = errs
    error = _rms(base)
    report["error"] = error
    if report["steps"]:
        x_new = refit(problem, support, config.selection.refit_ridge)
        if x_new is None:
            report["reason"] = "the added terms leave no admissible refit on all the data"
        else:
            x = x_new
    return x, report
