"""Simulated trajectories of a :class:`~lsindy_torch.systems.MechanicalSystem`.

Each trajectory integrates ``ẏ = (q̇, q̈)`` with ``q̈`` from the system's generic
(sympy-derived) equations of motion ``M q̈ = τ + f(q, q̇, t)`` using
``scipy.integrate.solve_ivp``, sampled at ``t_k = k / rate``, ``k = 0..S-1``,
``S = round(duration · rate)``.

Coulomb friction (terms ``b|a·q̇|`` in D, force ``b sign(a·q̇) a``) makes the right-hand
side jump where a rate crosses zero. Integrating through the jumps would make an adaptive
solver shrink its step to nothing (chattering), so the integration is split into smooth
segments with frozen friction signs, ended by events:

* slip → a rate ``r_j = a_j·q̇`` reaches zero: the stick test below decides the new mode;
* stick (``r_j ≡ 0``): the friction force ``−μ_j a_j`` is whatever keeps ``a_j·q̈ = 0``,
  from ``[[M, A_Sᵀ], [A_S, 0]] [q̈, μ] = [f, 0]``; it sticks while ``|μ_j| ≤ b_j`` and
  slips in direction ``sign μ_j`` when ``|μ_j|`` reaches ``b_j`` (Filippov sliding mode).

Stick test. Whenever rates are zero (all of them at t = 0 from rest, or one that just
reached zero while others are stuck) the inertia matrix couples their decisions: releasing
one joint changes the force needed to hold another, so deciding joint by joint can cycle
forever. The mode is therefore chosen jointly over the set Z of zero rates: each rate in Z
either sticks or slips from rest with a sign σ_j, and a mode is consistent when every stuck
rate needs ``|μ_j| ≤ b_j`` and every slipping rate accelerates the way its friction opposes,
``σ_j a_j·q̈ > 0``. For ``W = A_Z M⁻¹ A_Zᵀ`` positive definite this complementarity problem
has exactly one solution (the rates' accelerations minimise the strictly convex
``½ (r̈ − c)ᵀ W⁻¹ (r̈ − c) + Σ b_j |r̈_j|``), found by enumerating all ``3^|Z|`` modes
(|Z| is at most the number of Coulomb terms, a few). On a boundary (``|μ_j| = b_j`` with
zero acceleration) the largest stuck set wins; if, through round-off or redundant rates,
no mode is consistent to within a relative 1e-9, the least inconsistent one is used and the
event logic corrects it a moment later.

Batched integration. Without Coulomb terms (the paper's viscous systems) nothing switches,
and all trajectories of a call are integrated together as one stacked ODE by the same
explicit Runge–Kutta method (DOP853 by default; RK45 and RK23 too): one vectorised
right-hand-side evaluation advances every trajectory, which removes the per-trajectory Python
overhead that dominated (about 20× fewer calls for 20 trajectories). The step-size control is
made per trajectory: a step is accepted only when *every* trajectory's own error norm (the
one scipy computes for a lone trajectory) is below 1, so each trajectory is integrated at
least as accurately as alone; results agree with the per-trajectory path to about the
tolerance (1e-10 relative, checked in ``tests/test_simulate.py``), not bit for bit. If the batch
fails (a blow-up, the evaluation budget, non-finite values), the per-trajectory path is run
instead, so failures are reported exactly as before, naming the trajectory.

With Coulomb terms the stack is integrated segment by segment: every trajectory's friction
events are events of the stacked ODE, the first to fire ends the segment, that trajectory
alone makes its stick test and changes mode, and all restart from there (each in its own
mode: slipping rates' friction, stuck sets solved together per set). For 20 single
pendulums over 10 s that is about 140 segments and 9·10³ stacked right-hand sides instead of
1.5·10⁵ single ones (4 s → 1 s). Other solver methods, and ``batch=False``, use the
per-trajectory path.

``qdd`` is ``system.acceleration(q, qd, tau, t)`` at the samples, except where a Coulomb rate
is exactly zero (stuck, or starting to slip from rest, e.g. at t = 0): there it is the
one-sided acceleration the integration used, since the generic formula's ``sign(0) = 0``
drops the friction force acting on a body at rest.
"""
from __future__ import annotations

import itertools

import numpy as np
import sympy as sp
from scipy.integrate import DOP853, RK23, RK45, solve_ivp

from ..systems.base import MechanicalSystem
from .forcing import MultisineSignal, make_forcing
from .trajectories import Trajectories

__all__ = ["simulate"]

_ZERO_RATE = 1e-12       # |a·q̇| at or below this counts as zero (at rest) when choosing a mode
_EVENT_OFFSET = 1e-13   # a slip ends when s·r reaches −δ: just past zero (δ < _ZERO_RATE)
_MAX_SWITCHES = 100_000  # friction mode changes per trajectory before giving up (Zeno guard)
_MAX_STALLED = 50        # consecutive mode changes without time advancing before giving up
_MODE_TOL = 1e-9         # relative violation of the stick / slip conditions still accepted


class IntegrationError(RuntimeError):
    """Integration of one trajectory failed (names the trajectory and the time reached)."""


class _Budget(Exception):
    pass


class _Trajectory:
    """Piecewise-smooth integration of one trajectory (see the module docstring)."""

    def __init__(self, system: MechanicalSystem, tau_fn, max_evaluations: int) -> None:
        self.system, self.tau_fn, self.n = system, tau_fn, system.n_dof
        terms = system.coulomb_terms()
        self.b = np.array([b for b, _ in terms], dtype=np.float64)
        self.A = np.array([a for _, a in terms], dtype=np.float64).reshape(len(terms), self.n)
        self.signs = np.zeros(len(terms))       # friction sign of slipping rates
        self.stuck = np.zeros(len(terms), bool)  # rates held at zero
        self.evaluations, self.max_evaluations, self.t_last = 0, max_evaluations, 0.0
        # per friction mode (stuck set, signs): the slipping rates' friction force and the
        # stuck rates' constraint rows; a mode holds for many right-hand sides in a row
        self._modes: dict[bytes, tuple[np.ndarray | None, np.ndarray | None]] = {}

    # -- dynamics in the current mode --------------------------------------------------
    def forces(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``M`` and ``f`` (smooth part plus forcing, no Coulomb force) at ``(t, y)``."""
        M, f = self.system.point_mass_and_force(y[: self.n], y[self.n:], t, smooth=True)
        if self.tau_fn is not None:
            f = f + self.tau_fn(t)
        return M, f

    def _mode(self, stuck: np.ndarray, signs: np.ndarray):
        """(friction force of the slipping rates or None, stuck rows A_S or None)."""
        key = stuck.tobytes() + signs.tobytes()
        mode = self._modes.get(key)
        if mode is None:
            slip = ~stuck
            friction = self.A[slip].T @ (self.b[slip] * signs[slip]) if slip.any() else None
            mode = (friction, self.A[stuck] if stuck.any() else None)
            self._modes[key] = mode
        return mode

    def mode_solve(self, M: np.ndarray, f: np.ndarray, stuck: np.ndarray, signs: np.ndarray):
        """``(q̈, μ of the stuck rates)`` with rates ``stuck`` held and the others slipping."""
        friction, As = self._mode(stuck, signs)
        if friction is not None:
            f = f - friction
        if As is None:
            if self.n == 1:  # what LAPACK's 1×1 solve computes, bit for bit, minus its overhead
                return f / M[0, 0], np.zeros(0)
            return np.linalg.solve(M, f), np.zeros(0)
        k = As.shape[0]
        K = np.block([[M, As.T], [As, np.zeros((k, k))]])
        x = np.linalg.solve(K, np.concatenate([f, np.zeros(k)]))
        # remove the round-off part along A_S, so that a stuck rate stays exactly zero
        # (for a rate that is one coordinate's q̇, its q̈ comes out exactly 0)
        qdd = x[: self.n]
        qdd = qdd - As.T @ np.linalg.solve(As @ As.T, As @ qdd)
        return qdd, x[self.n:]

    def solve(self, t: float, y: np.ndarray, stuck: np.ndarray | None = None):
        """``(q̈ (n,), μ of the stuck rates)`` in the current mode (or with ``stuck`` given)."""
        M, f = self.forces(t, y)
        return self.mode_solve(M, f, self.stuck if stuck is None else stuck, self.signs)

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        self.t_last = t
        if self.evaluations > self.max_evaluations:
            raise _Budget()
        return np.concatenate([y[self.n:], self.solve(t, y)[0]])

    def events(self) -> list:
        """Terminal events of the current mode, each tagged ``(kind, j)``."""
        out = []
        stuck_index = np.flatnonzero(self.stuck)
        for j in range(len(self.b)):
            if not self.stuck[j]:
                # s_j r_j falls through −δ: zero is crossed from the slip side. The offset keeps
                # a rate that starts at zero (just released) from "crossing" at the start itself,
                # where the root finder would return t0 again and again.
                s = self.signs[j]
                ev = lambda t, y, j=j, s=s: s * (self.A[j] @ y[self.n:]) + _EVENT_OFFSET
                ev.direction = -1.0
                ev.tag = ("zero", j, 0.0)
                out.append(ev)
            else:
                pos = int(np.searchsorted(stuck_index, j))
                for s in (1.0, -1.0):
                    ev = lambda t, y, pos=pos, s=s, j=j: self.solve(t, y)[1][pos] - s * self.b[j]
                    ev.direction = s
                    ev.tag = ("break", j, s)
                    out.append(ev)
        for ev in out:
            ev.terminal = True
        return out

    # -- mode selection ---------------------------------------------------------------
    def settle(self, t: float, y: np.ndarray, zero=(), release=None) -> np.ndarray:
        """Choose signs / stuck set at ``(t, y)``; returns ``y`` with the zero rates projected to 0.

        ``zero``: rates that just reached zero; ``release``: ``(j, sign)`` forced to slip
        (a break-away event), so a root found a hair early cannot re-stick it forever.
        The zero rates' modes are chosen jointly (see the module docstring).
        """
        if len(self.b) == 0:
            return y
        y = y.copy()
        r = self.A @ y[self.n:]
        cand = self.stuck | (np.abs(r) <= _ZERO_RATE)
        cand[list(zero)] = True
        if release is not None:
            cand[release[0]] = True
        signs = np.where(cand, 0.0, np.sign(r))  # rates away from zero keep sign(r)
        Z = np.flatnonzero(cand)
        if Z.size == 0:
            self.signs, self.stuck = signs, cand
            return y
        # put q̇ exactly on A_Z q̇ = 0 (minimal change): stuck rates, and slips starting from rest
        Az = self.A[Z]
        qd = y[self.n:]
        G = Az @ Az.T
        if np.linalg.matrix_rank(G) == len(Z):
            y[self.n:] = qd - Az.T @ np.linalg.solve(G, Az @ qd)
        else:  # redundant rates (e.g. the same rate twice)
            y[self.n:] = qd - Az.T @ np.linalg.lstsq(G, Az @ qd, rcond=None)[0]
        M, f = self.forces(t, y)
        Minv = np.linalg.inv(M)
        # acceleration of rate j that its friction b_j alone would cause: the slip scale
        scale = self.b * np.einsum("ji,ik,jk->j", self.A, Minv, self.A)
        forced = -1 if release is None else int(release[0])
        options = [(release[1],) if j == forced else (0.0, 1.0, -1.0) for j in Z]  # 0: stuck
        best = None
        for combo in itertools.product(*options):
            combo = np.asarray(combo, dtype=np.float64)
            stuck = np.zeros_like(cand)
            stuck[Z] = combo == 0.0
            if stuck.any() and np.linalg.matrix_rank(self.A[stuck]) < stuck.sum():
                continue  # redundant constraints: their split of μ is undetermined
            trial = signs.copy()
            trial[Z] = combo
            qdd, mu = self.mode_solve(M, f, stuck, trial)
            violation = 0.0
            if stuck.any():  # static friction must be able to hold the stuck rates
                violation = max(violation, float(np.max(np.abs(mu) / self.b[stuck])) - 1.0)
            for j, s in zip(Z, combo):  # slips from rest must move the way friction opposes
                if s != 0.0 and j != forced:
                    violation = max(violation, -s * float(self.A[j] @ qdd) / scale[j])
            ok = violation <= _MODE_TOL
            key = (0, -int(stuck.sum()), violation) if ok else (1, violation, -int(stuck.sum()))
            if best is None or key < best[0]:
                best = (key, stuck, trial)
        _, self.stuck, self.signs = best
        return y

    # -- the whole trajectory ---------------------------------------------------------
    def run(self, y0, t_samples, method, rtol, atol, max_step):
        S = len(t_samples)
        states = np.empty((S, 2 * self.n))
        stuck_qdd = np.full((S, self.n), np.nan)  # constrained q̈ at samples in stick phases
        t0, y, filled = float(t_samples[0]), self.settle(float(t_samples[0]), y0), 0
        t_end, switches, stalled = float(t_samples[-1]), 0, 0
        while True:
            if t0 >= t_end:  # only the last sample (or a single-sample trajectory) remains
                states[filled:] = y
                k = range(filled, S)
                filled = S
            else:
                events = self.events()
                sol = solve_ivp(self.rhs, (t0, t_end), y, method=method, t_eval=t_samples[filled:],
                                events=events or None, rtol=rtol, atol=atol, max_step=max_step)
                if sol.status == -1:
                    raise IntegrationError(sol.message)
                m = np.size(sol.t)  # (a list, not an array, when no sample fell in the segment)
                if m:
                    states[filled:filled + m] = np.asarray(sol.y).T
                k = range(filled, filled + m)
                filled += m
            for i in k:  # at rest (stuck, or starting to slip): the one-sided q̈ actually used
                if self.stuck.any() or (np.abs(self.A @ states[i, self.n:]) <= _ZERO_RATE).any():
                    stuck_qdd[i] = self.solve(float(t_samples[i]), states[i])[0]
            if filled >= S:
                return states, stuck_qdd
            fired = [(te[0], ev.tag, ye[0]) for te, ye, ev in
                     zip(sol.t_events, sol.y_events, events) if te.size]
            t_event, (kind, j, s), y_event = min(fired, key=lambda e: e[0])
            switches += 1
            stalled = stalled + 1 if t_event <= t0 + 1e-12 else 0
            if switches > _MAX_SWITCHES or stalled > _MAX_STALLED:
                raise IntegrationError(f"friction mode switching did not settle ({switches} switches, "
                                       f"{stalled} without progress) at t = {t_event:.6g} s")
            if kind == "zero":
                y = self.settle(t_event, y_event, zero=[j])
            else:
                y = self.settle(t_event, y_event, release=(j, s))
            t0 = float(t_event)


class _BatchFailed(Exception):
    """The stacked integration did not complete: rerun trajectory by trajectory."""


# numerical failures of a stacked run: the per-trajectory rerun says which trajectory and why
_BATCH_ERRORS = (np.linalg.LinAlgError, FloatingPointError, ValueError, ZeroDivisionError)


def _rk_rms(self, K, h, scale):
    """Largest per-trajectory RMS error norm (scipy's norm for RK23/RK45, row by row)."""
    e = (self._estimate_error(K, h) / scale).reshape(self.n_batch, -1)
    return float(np.sqrt(np.einsum("ij,ij->i", e, e) / e.shape[1]).max())


def _dop853_norm(self, K, h, scale):
    """Largest per-trajectory DOP853 error norm (scipy's formula, row by row)."""
    err5 = (np.dot(K.T, self.E5) / scale).reshape(self.n_batch, -1)
    err3 = (np.dot(K.T, self.E3) / scale).reshape(self.n_batch, -1)
    e5 = np.einsum("ij,ij->i", err5, err5)
    e3 = np.einsum("ij,ij->i", err3, err3)
    denom = e5 + 0.01 * e3
    with np.errstate(invalid="ignore", divide="ignore"):
        norms = np.where(denom > 0, np.abs(h) * e5 / np.sqrt(denom * err5.shape[1]), 0.0)
    return float(norms.max())  # NaN (a trajectory gone non-finite) rejects the step


def _batched(base, norm):
    class Batched(base):
        def __init__(self, fun, t0, y0, t_bound, n_batch: int = 1, **options):
            self.n_batch = int(n_batch)
            super().__init__(fun, t0, y0, t_bound, **options)

        _estimate_error_norm = norm

    Batched.__name__ = Batched.__qualname__ = f"Batched{base.__name__}"
    return Batched


# scipy's explicit Runge–Kutta solvers with the step accepted only when every trajectory of
# the stack meets the tolerance on its own (``_estimate_error_norm`` is the hook scipy's
# RungeKutta.step uses; without it, fall back to the per-trajectory path)
_BATCH_METHODS = {name: _batched(cls, norm) for name, cls, norm in
                  (("DOP853", DOP853, _dop853_norm), ("RK45", RK45, _rk_rms),
                   ("RK23", RK23, _rk_rms))
                  if hasattr(cls, "_estimate_error_norm") and hasattr(cls, "_estimate_error")}


def _batchable(system: MechanicalSystem, method) -> bool:
    return (isinstance(method, str) and method in _BATCH_METHODS
            and not system.smooth_dissipation.has(sp.Abs, sp.sign))


def _stacked_forcing(tau_fns):
    """τ(t) of all trajectories ``(T, n)`` at a scalar ``t``: one vectorised call when every
    signal is a multisine of one shape, else one call per trajectory."""
    if all(isinstance(f, MultisineSignal) for f in tau_fns) and \
            len({f.amplitudes.shape for f in tau_fns}) == 1:
        stacked = MultisineSignal(np.stack([f.amplitudes for f in tau_fns]),
                                  np.stack([f.frequencies for f in tau_fns]),
                                  np.stack([f.phases for f in tau_fns]))
        return stacked  # (T, n, K) arrays: stacked(t) for a scalar t is (T, n)
    return lambda t: np.stack([f(t) for f in tau_fns])


def _run_batch(system: MechanicalSystem, y0: np.ndarray, tau_fns, t_samples: np.ndarray,
               method: str, rtol, atol, max_step, max_evaluations: int) -> np.ndarray:
    """All trajectories ``y0`` ``(T, 2n)`` as one stacked ODE -> states ``(T, S, 2n)``.

    Raises :class:`_BatchFailed` on any failure (the caller reruns per trajectory)."""
    T, n = y0.shape[0], system.n_dof
    S = len(t_samples)
    tau = None if tau_fns[0] is None else _stacked_forcing(tau_fns)
    evaluations = 0

    def rhs(t, y):
        nonlocal evaluations
        evaluations += 1
        if evaluations > max_evaluations:
            raise _BatchFailed()
        Y = y.reshape(T, 2 * n)
        M, f = system.mass_and_force(Y[:, :n], Y[:, n:], t, smooth=True)
        if tau is not None:
            f = f + tau(t)
        qdd = np.linalg.solve(M, f[..., None])[..., 0]
        return np.concatenate([Y[:, n:], qdd], axis=1).reshape(-1)

    if S == 1:
        return y0[:, None, :].copy()
    try:
        with np.errstate(all="ignore"):
            sol = solve_ivp(rhs, (float(t_samples[0]), float(t_samples[-1])), y0.reshape(-1),
                            method=_BATCH_METHODS[method], t_eval=t_samples, rtol=rtol,
                            atol=atol, max_step=max_step, n_batch=T)
    except _BATCH_ERRORS as err:
        raise _BatchFailed() from err
    if sol.status != 0 or np.size(sol.t) != S:
        raise _BatchFailed()
    states = np.asarray(sol.y).reshape(T, 2 * n, S).transpose(0, 2, 1)
    if not np.isfinite(states).all():
        raise _BatchFailed()
    return np.ascontiguousarray(states)


class _StickSlipBatch:
    """All trajectories of a system with Coulomb terms as one stacked ODE (see the module
    docstring): segment by segment, each ended by the first friction event of any
    trajectory. Only that trajectory's mode changes (its own :class:`_Trajectory` makes the
    stick test); the others go on in theirs. Raises :class:`_BatchFailed` on any trouble."""

    def __init__(self, system: MechanicalSystem, tau_fns, max_evaluations: int) -> None:
        self.system, self.n, self.T = system, system.n_dof, len(tau_fns)
        self.runs = [_Trajectory(system, f, max_evaluations) for f in tau_fns]
        self.tau = None if tau_fns[0] is None else _stacked_forcing(tau_fns)
        self.evaluations, self.max_evaluations = 0, max_evaluations
        self._key, self._values = None, None

    def _set_modes(self) -> None:
        """Per trajectory: the friction of its slipping rates ``(T, n)``; per stuck set: the
        trajectories held by it, its rows A_S and the projection onto A_S q̈ = 0."""
        self.friction = np.zeros((self.T, self.n))
        groups: dict[bytes, list] = {}
        for i, run in enumerate(self.runs):
            friction, As = run._mode(run.stuck, run.signs)
            if friction is not None:
                self.friction[i] = friction
            if As is not None:
                groups.setdefault(run.stuck.tobytes(), [As, []])[1].append(i)
        # q̈ − A_Sᵀ (A_S A_Sᵀ)⁻¹ A_S q̈, as in _Trajectory.mode_solve (exactly 0 for a rate
        # that is one coordinate's q̇)
        self.groups = [(As, As.T @ np.linalg.solve(As @ As.T, As), np.array(idx))
                       for As, idx in groups.values()]
        self._key = None

    def _accelerations(self, t: float, Y: np.ndarray):
        """``q̈`` ``(T, n)`` of every trajectory in its mode, and ``{i: μ}`` of the held ones
        (the batched form of :meth:`_Trajectory.mode_solve`)."""
        n = self.n
        M, f = self.system.mass_and_force(Y[:, :n], Y[:, n:], t, smooth=True)
        if self.tau is not None:
            f = f + self.tau(t)
        g = f - self.friction
        if n == 1:  # as _Trajectory.mode_solve: f / M, what LAPACK's 1×1 solve computes
            qdd = g / M[:, 0]
        else:
            qdd = np.linalg.solve(M, g[..., None])[..., 0]
        mu = {}
        for As, W, idx in self.groups:
            k = As.shape[0]
            K = np.zeros((idx.size, n + k, n + k))
            K[:, :n, :n], K[:, :n, n:], K[:, n:, :n] = M[idx], As.T, As
            x = np.linalg.solve(K, np.concatenate([g[idx], np.zeros((idx.size, k))], 1)[..., None])
            qdd[idx] = x[:, :n, 0] - x[:, :n, 0] @ W
            mu.update(zip(idx.tolist(), x[:, n:, 0]))
        return qdd, mu

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        if self.evaluations > self.max_evaluations:
            raise _BatchFailed()
        Y = y.reshape(self.T, 2 * self.n)
        return np.concatenate([Y[:, self.n:], self._accelerations(t, Y)[0]], 1).reshape(-1)

    def _event_values(self, t: float, y: np.ndarray) -> list:
        """All event functions' values at ``(t, y)``, in the order of
        :meth:`_Trajectory.events`; computed once per state, since scipy asks each event
        function in turn at the same state."""
        key = (t, y.tobytes())
        if key != self._key:
            Y = y.reshape(self.T, 2 * self.n)
            rates = Y[:, self.n:] @ self.runs[0].A.T  # (T, terms)
            mu = self._accelerations(t, Y)[1] if self.groups else {}
            values = []
            for i, run in enumerate(self.runs):
                pos = 0
                for j in range(len(run.b)):
                    if not run.stuck[j]:
                        values.append(run.signs[j] * rates[i, j] + _EVENT_OFFSET)
                    else:
                        values += [mu[i][pos] - run.b[j], mu[i][pos] + run.b[j]]
                        pos += 1
            self._key, self._values = key, values
        return self._values

    def _event_functions(self) -> list:
        out = []
        for i, run in enumerate(self.runs):
            for ev in run.events():
                f = lambda t, y, k=len(out): self._event_values(t, y)[k]
                f.terminal, f.direction, f.tag = True, ev.direction, (i,) + ev.tag
                out.append(f)
        return out

    def run(self, y0: np.ndarray, t_samples: np.ndarray, method: str, rtol, atol, max_step):
        """States ``(T, S, 2n)`` and the one-sided q̈ at rest ``(T, S, n)`` (NaN elsewhere)."""
        T, n, S = self.T, self.n, len(t_samples)
        states = np.empty((T, S, 2 * n))
        stuck_qdd = np.full((T, S, n), np.nan)
        t0 = float(t_samples[0])
        y = np.stack([run.settle(t0, y0[i]) for i, run in enumerate(self.runs)])
        t_end, filled = float(t_samples[-1]), 0
        switches, stalled = np.zeros(T, int), np.zeros(T, int)
        while True:
            self._set_modes()
            if t0 >= t_end:
                states[:, filled:] = y[:, None]
                k, filled = range(filled, S), S
            else:
                events = self._event_functions()
                sol = solve_ivp(self.rhs, (t0, t_end), y.reshape(-1), t_eval=t_samples[filled:],
                                method=_BATCH_METHODS[method], events=events or None,
                                rtol=rtol, atol=atol, max_step=max_step, n_batch=T)
                if sol.status == -1:
                    raise _BatchFailed()
                m = np.size(sol.t)
                if m:
                    states[:, filled:filled + m] = np.asarray(sol.y).reshape(T, 2 * n, m) \
                        .transpose(0, 2, 1)
                k = range(filled, filled + m)
                filled += m
            for i, run in enumerate(self.runs):  # at rest: the one-sided q̈ actually used
                for j in k:
                    if run.stuck.any() or (np.abs(run.A @ states[i, j, n:]) <= _ZERO_RATE).any():
                        stuck_qdd[i, j] = run.solve(float(t_samples[j]), states[i, j])[0]
            if filled >= S:
                return states, stuck_qdd
            fired = [(te[0], ev.tag, ye[0]) for te, ye, ev in
                     zip(sol.t_events, sol.y_events, events) if te.size]
            t_event, (i, kind, j, s), y_event = min(fired, key=lambda e: e[0])
            switches[i] += 1
            stalled[i] = stalled[i] + 1 if t_event <= t0 + 1e-12 else 0
            if switches[i] > _MAX_SWITCHES or stalled[i] > _MAX_STALLED:
                raise _BatchFailed()  # the lone run of trajectory i says what went wrong
            y = y_event.reshape(T, 2 * n).copy()
            run = self.runs[i]
            y[i] = (run.settle(t_event, y[i], zero=[j]) if kind == "zero"
                    else run.settle(t_event, y[i], release=(j, s)))
            t0 = float(t_event)


def _run_stick_slip_batch(system: MechanicalSystem, y0: np.ndarray, tau_fns, t_samples,
                          method: str, rtol, atol, max_step, max_evaluations: int):
    """:class:`_StickSlipBatch` of all trajectories; :class:`_BatchFailed` on any failure."""
    # twice a lone trajectory's budget: every trajectory's events restart the whole stack
    batch = _StickSlipBatch(system, tau_fns, 2 * max_evaluations)
    try:
        with np.errstate(all="ignore"):
            states, stuck_qdd = batch.run(y0, t_samples, method, rtol, atol, max_step)
    except _BATCH_ERRORS as err:
        raise _BatchFailed() from err
    if not np.isfinite(states).all():
        raise _BatchFailed()
    return states, stuck_qdd


def _nonsmooth_hint(system: MechanicalSystem) -> str:
    if system.smooth_dissipation.has(sp.Abs, sp.sign):
        return ("; its dissipation has Abs terms that the stick-slip handling does not "
                "recognise (only b*|a.q_dot| with constant b > 0 and constant a) and so chatter")
    return ""


def simulate(
    system: MechanicalSystem,
    n_trajectories: int = 20,
    duration: float = 5.0,
    rate: float = 50.0,
    seed: int = 0,
    forcing=None,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    max_step: float | None = None,
    max_evaluations: int | None = None,
    batch: bool = True,
) -> Trajectories:
    """``n_trajectories`` trajectories ``(T, S, n)`` of ``system`` sampled at ``t_k = k/rate``.

    Initial states come from ``system.sample_initial_state``; ``forcing`` (None, a spec
    such as :class:`~lsindy_torch.data.forcing.Multisine`, or a dict ``{"kind": ...}``) is drawn
    once per trajectory after its initial state, all from ``np.random.default_rng(seed)``.
    ``max_step`` (default ``1/rate``) bounds the solver step so no friction switch or
    forcing period is stepped over; ``max_evaluations`` bounds the right-hand-side calls
    per trajectory (default: 20× what steps of ``max_step`` would take, plus 10⁵), so stiff
    or chattering dynamics fail in seconds instead of hanging. Returns exact ``q``, ``qd``, ``qdd`` and (if forced) ``tau``.
    Raises :class:`IntegrationError` (a RuntimeError) naming the trajectory and time reached.
    ``batch`` (default True): integrate all trajectories together (see the module
    docstring); False forces the per-trajectory path.
    """
    S = int(round(duration * rate))
    if S < 1 or rate <= 0 or n_trajectories < 1:
        raise ValueError(f"need n_trajectories >= 1 and duration * rate >= 1, got "
                         f"n_trajectories={n_trajectories}, duration={duration}, rate={rate}")
    t = np.arange(S, dtype=np.float64) / rate
    max_step = 1.0 / rate if max_step is None else float(max_step)
    if max_evaluations is None:  # DOP853: 12 evaluations per step
        max_evaluations = int(20 * 12 * t[-1] / max_step) + 100_000
    forcing = make_forcing(forcing)
    rng = np.random.default_rng(seed)
    n = system.n_dof
    q = np.empty((n_trajectories, S, n))
    qd = np.empty_like(q)
    tau = None if forcing is None else np.empty_like(q)
    stuck_qdd = np.full_like(q, np.nan)
    # all random draws first, in the per-trajectory order (initial state, then its forcing)
    y0 = np.empty((n_trajectories, 2 * n))
    tau_fns = []
    for i in range(n_trajectories):
        q0, qd0 = system.sample_initial_state(rng)
        y0[i] = np.concatenate([q0, qd0])
        tau_fns.append(None if forcing is None else forcing.draw(rng, n))
    states_all = None
    if batch and _batchable(system, method):
        try:
            if system.coulomb_terms():
                states_all, stuck_qdd = _run_stick_slip_batch(
                    system, y0, tau_fns, t, method, rtol, atol, max_step, max_evaluations)
            else:
                states_all = _run_batch(system, y0, tau_fns, t, method, rtol, atol, max_step,
                                        max_evaluations)
        except _BatchFailed:
            states_all = None  # rerun one by one: reports the failing trajectory exactly
    if states_all is not None:
        q[:], qd[:] = states_all[..., :n], states_all[..., n:]
    for i in range(n_trajectories if states_all is None else 0):
        tau_fn = tau_fns[i]
        run = _Trajectory(system, tau_fn, max_evaluations)
        try:
            states, stuck_qdd[i] = run.run(y0[i], t, method, rtol, atol, max_step)
        except _Budget:
            raise IntegrationError(
                f"{system.name}: trajectory {i} needed more than {max_evaluations} right-hand-side "
                f"evaluations (stiff or chattering dynamics?); reached t = {run.t_last:.6g} s"
                + _nonsmooth_hint(system)) from None
        except (IntegrationError, np.linalg.LinAlgError, FloatingPointError) as err:
            raise IntegrationError(f"{system.name}: integration of trajectory {i} failed, reached "
                                   f"t = {run.t_last:.6g} s of {t[-1]:.6g} s: {err}") from err
        if not np.isfinite(states).all():
            raise IntegrationError(f"{system.name}: trajectory {i} became non-finite "
                                   f"(reached t = {run.t_last:.6g} s)")
        q[i], qd[i] = states[:, :n], states[:, n:]
    if tau is not None:
        for i, tau_fn in enumerate(tau_fns):
            tau[i] = tau_fn(t)
    tt = np.broadcast_to(t, (n_trajectories, S))
    qdd = system.acceleration(q, qd, tau, tt)
    stuck = ~np.isnan(stuck_qdd[..., 0])
    qdd[stuck] = stuck_qdd[stuck]
    return Trajectories(t=tt.copy(), q=q, qd=qd, qdd=qdd, tau=tau, coordinates=system.coordinates)
