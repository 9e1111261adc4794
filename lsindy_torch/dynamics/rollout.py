"""Rollout: integrate the learned dynamics from given initial states with torchdiffeq.

State ``z = (q, q̇)`` ``(B, 2n)``, batched over ``B`` initial conditions in one ``odeint``::

    ż = f(t, z) = (q̇, q̈),   q̈ = model(q, q̇, τ(t), u(t), t) = M⁻¹(τ + Q_F + ∂L/∂q − N q̇ − ∂D/∂q̇)

(Q_F: the model's learned generalised forces, functions of the state, the measured input
signals u(t) and t.)

(the mass-matrix solve is the model's batched ``torch.linalg.solve`` over all ``B``).

A learned model can fail in ways the truth never does: its mass matrix ∂²L/∂q̇² can turn
singular or indefinite along the way, or the motion can blow up. The right-hand side checks
every state it is called on (finite, ``|z| < max_state``, M positive definite) and stops the
solve with an exception; a step counter (and optionally a wall-clock budget) stops stiff or
chattering dynamics instead of hanging. The result holds only the samples before the
failing solver step — never NaN — with a status and a message naming the time:

1. one ``odeint`` over the whole grid (the solver picks its steps freely);
2. on a stop, the samples before the failing step are recovered by solving again to the
   last of them (the steps do not depend on the output grid; the recorded evaluations are
   replayed, so this costs no model calls);
3. if the failing step began more than two output intervals before the failure showed,
   the solve is repeated from the last good sample with steps no longer than the output
   spacing, which places the stop within one interval (or finds the alarm was a trial
   stage of a long step that the solution never reaches).

The output-error refinement integrates the same equations with its own fixed-step RK4;
its module docstring (``identification/output_error.py``) says why.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import torch
from torchdiffeq import odeint

from ..data.trajectories import Trajectories
from .model import CompiledDynamics, LagrangianModel, SingularMassMatrixError

__all__ = ["rollout", "RolloutResult", "status_line", "interpolated_signal", "input_function",
           "ADAPTIVE_METHODS", "FIXED_METHODS"]

ADAPTIVE_METHODS = ("dopri8", "dopri5", "bosh3", "fehlberg2", "adaptive_heun")
FIXED_METHODS = ("euler", "midpoint", "heun2", "heun3", "rk4", "explicit_adams", "implicit_adams")
_MAX_RECORDED = 20_000_000  # float64 values of (z, ż) kept for replay (160 MB)
_NEAR_SINGULAR = 1e-6       # smallest eigenvalue of M relative to its initial largest one


@dataclass
class RolloutResult:
    """Samples up to the last good one (``S' <= S``), all finite.

    ``t`` ``(S',)``, ``q`` and ``qd`` ``(B, S', n)``; ``status`` is ``"ok"``, ``"blow_up"``,
    ``"singular_mass_matrix"`` or ``"step_limit"``; ``t_reached`` is ``t[-1]`` (the last good
    sample); ``message`` says what happened and when; ``n_steps`` counts solver steps;
    ``member``: the trajectory (batch index) where the stop showed, when one did.
    """

    t: torch.Tensor
    q: torch.Tensor
    qd: torch.Tensor
    status: str
    message: str
    t_reached: float
    n_steps: int = 0
    member: int | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class _Stop(Exception):
    """Raised inside the right-hand side (or a step callback) to end the solve cleanly.

    ``t``: where the problem showed; ``t_step``: start of the solver step in progress
    (filled in by the caller), ``None`` before the first step.
    """

    def __init__(self, status: str, what: str, t, where: str = "") -> None:
        super().__init__(what)
        self.status, self.what, self.t, self.where = status, what, float(t), where
        self.t_step: float | None = None
        # every stop that names a trajectory names it "trajectory <batch index>"
        head, _, index = where.partition(" ")
        self.member = int(index) if head == "trajectory" and index.isdigit() else None


def _first(mask: torch.Tensor) -> int:
    return int(torch.nonzero(mask)[0]) if bool(mask.any()) else 0


def _good_rows(z: torch.Tensor, max_state: float) -> torch.Tensor:
    """``(...)`` True where a state ``(..., 2n)`` is finite and inside ``|z| < max_state``."""
    return (torch.isfinite(z) & (z.abs() < max_state)).all(dim=-1)


class _Dynamics:
    """``f(t, z)`` for torchdiffeq, with the guards; ``callback_step`` counts solver steps
    (torchdiffeq calls it before every attempted step, adaptive and fixed-grid alike)."""

    def __init__(self, model: LagrangianModel, n: int, tau, max_state: float,
                 max_steps: int | None, deadline: float | None, replay: list | None = None,
                 u=None) -> None:
        # The compiled dynamics (a few torch ops from the sympy model) are what the solver
        # calls thousands of times; the autograd path costs ~10 ms per call on CPU.
        self.model = model.compile() if hasattr(model, "compile") else model
        self.n, self.tau, self.u = n, tau, u
        # Only the package's models take u and t (learned forces may depend on them); a
        # plain callable passed as a model gets (q, qd, tau) as before.
        self.timed = isinstance(self.model, (CompiledDynamics, LagrangianModel))
        self.max_state, self.max_steps, self.deadline = max_state, max_steps, deadline
        self.n_steps = 0
        self.t_step: float | None = None
        self.z_step: torch.Tensor | None = None
        # Every evaluation (t, z, ż) in order, so that a second solve over a shorter grid,
        # which asks for exactly the same evaluations, replays them instead of recomputing.
        self.record: list | None = []
        self._recorded = 0
        self.replay, self._next = replay, 0

    def _guard_state(self, t, z: torch.Tensor) -> None:
        good = _good_rows(z, self.max_state)
        if not bool(good.all()):
            i = _first(~good)
            what = ("state became non-finite" if not bool(torch.isfinite(z[i]).all())
                    else f"blow-up: state left |z| < {self.max_state:g}")
            raise _Stop("blow_up", what, t, f"trajectory {i}")

    def _mass_matrix_stop(self, t, q, qd) -> _Stop:
        # Which trajectory, and singular or indefinite, from the eigenvalues of M there
        # (the same test as LagrangianModel's check).
        try:
            M = self.model.mass_matrix(q, qd).detach()
            eig = torch.linalg.eigvalsh(0.5 * (M + M.transpose(-1, -2)))
            scale = eig.abs().amax().clamp_min(torch.finfo(M.dtype).tiny)
            i = _first(eig[:, 0] <= 1e-10 * scale)
            kind = "singular" if eig[i, 0].abs() <= 1e-10 * scale else "indefinite"
        except Exception:  # noqa: BLE001 -- only the message depends on it
            i, kind = 0, "singular"
        return _Stop("singular_mass_matrix", f"learned mass matrix {kind}", t, f"trajectory {i}")

    def solver_failure(self, err: AssertionError, z0: torch.Tensor, t0: float) -> _Stop:
        """Name the cause when torchdiffeq gives up (typically dt underflow): a mass matrix
        shrunk to ``_NEAR_SINGULAR`` of its initial size drives q̈ = M⁻¹ f to infinity, which
        the step-size control chases without ever stepping past the singular point."""
        t = self.t_step if self.t_step is not None else t0
        if self.z_step is not None:
            try:
                eig = lambda z: torch.linalg.eigvalsh(self.model.mass_matrix(
                    z[:, : self.n], z[:, self.n:]).detach())
                lo, ref = eig(self.z_step)[:, 0], eig(z0)[:, -1]
                ratio = lo / ref.clamp_min(torch.finfo(lo.dtype).tiny)
                if bool((ratio <= _NEAR_SINGULAR).any()):
                    i = _first(ratio <= _NEAR_SINGULAR)
                    return _Stop("singular_mass_matrix", f"learned mass matrix nearly singular "
                                 f"(smallest eigenvalue {float(ratio[i]):.2g} of its initial "
                                 f"size; the step size underflowed)", t, f"trajectory {i}")
            except Exception:  # noqa: BLE001 -- fall back to the solver's own message
                pass
        return _Stop("step_limit", f"solver failed ({err})", t)

    def __call__(self, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if self.replay is not None and self._next < len(self.replay):
            t_r, z_r, out = self.replay[self._next]
            if float(t) == t_r and torch.equal(z, z_r):
                self._next += 1
                return out
            self.replay = None  # diverged (should not happen): compute from here on
        out = self._evaluate(t, z)
        if self.record is not None:
            self._recorded += 2 * z.numel()
            self.record.append((float(t), z, out))
            if self._recorded > _MAX_RECORDED:
                self.record = None  # too long to keep: a second solve recomputes
        return out

    def _evaluate(self, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise _Stop("step_limit", "wall-clock budget used up", t)
        self._guard_state(t, z)  # before the model: eigvalsh of a non-finite M would raise
        q, qd = z[:, : self.n], z[:, self.n:]
        tau = None if self.tau is None else torch.as_tensor(self.tau(t), dtype=z.dtype)
        kw = {}
        if self.timed:
            kw["t"] = t
            if self.u is not None:
                kw["u"] = torch.as_tensor(self.u(t), dtype=z.dtype)
        try:
            qdd = self.model(q, qd, tau, check=True, **kw)
        except (SingularMassMatrixError, torch.linalg.LinAlgError):
            raise self._mass_matrix_stop(t, q, qd) from None
        finite = torch.isfinite(qdd).all(dim=-1)
        if not bool(finite.all()):
            raise _Stop("blow_up", "acceleration became non-finite", t,
                        f"trajectory {_first(~finite)}")
        return torch.cat([qd, qdd], dim=-1)

    def callback_step(self, t0, y0, dt) -> None:
        self.t_step, self.z_step = float(t0), y0
        self.n_steps += 1
        if self.max_steps is not None and self.n_steps > self.max_steps:
            raise _Stop("step_limit", f"solver step limit ({self.max_steps} steps) reached", t0)


def _batch_norm(x: torch.Tensor) -> torch.Tensor:
    """Worst per-trajectory RMS of ``(B, 2n)``: batching must not loosen any one trajectory's
    tolerance (torchdiffeq's default, the RMS over the whole batch, would let one trajectory's
    error hide among the others')."""
    return x.pow(2).mean(dim=-1).sqrt().amax()


def interpolated_signal(t, values) -> Callable:
    """``f(s)`` ``(B, c)``: linear interpolation in time of ``values`` ``(B, S, c)`` given
    on the increasing grid ``t`` ``(S,)`` (held at the ends), as the ``tau`` or ``u`` of
    :func:`rollout` for measured inputs."""
    grid = torch.as_tensor(t, dtype=torch.float64)
    v = torch.as_tensor(values, dtype=torch.float64)

    def f(s):
        s = float(s)
        i = int(torch.searchsorted(grid, torch.tensor(s, dtype=torch.float64)))
        if i <= 0:
            return v[:, 0]
        if i >= grid.numel():
            return v[:, -1]
        w = (s - float(grid[i - 1])) / float(grid[i] - grid[i - 1])
        return (1 - w) * v[:, i - 1] + w * v[:, i]
    return f


def input_function(seg: Trajectories, k: int = 0):
    """``u(t)`` ``(1, n_u)`` by linear interpolation of the measured inputs, or None."""
    return None if seg.u is None else interpolated_signal(seg.t[k], seg.u[k][None])


def status_line(res: RolloutResult) -> str:
    """``"ok"``, or ``"stopped: <reason> at t = <time> s"`` for a rollout that ended early
    (``res.status`` as reason: blow_up, singular_mass_matrix, step_limit), as records and
    summaries show it."""
    if res.ok:
        return "ok"
    return f"stopped: {res.status} at t = {res.t_reached:.4g} s"


def rollout(model: LagrangianModel, q0, qd0, t, tau: Callable | None = None,
            u: Callable | None = None, method: str = "dopri5", rtol: float = 1e-8, atol: float = 1e-10,
            max_state: float = 1e6, max_steps: int = 100_000,
            max_seconds: float | None = None, options: dict | None = None) -> RolloutResult:
    """Integrate ``model`` from ``q0, qd0`` ``(B, n)`` (or ``(n,)``) over increasing ``t`` ``(S,)``.

    ``tau``: None or a callable ``τ(t)`` (``t`` a 0-d tensor) -> ``(B, n)``; ``u``: None or a
    callable ``u(t)`` -> ``(B, n_u)`` (or ``(n_u,)``), the input signals that the model's
    learned forces read (an actuator command, say). ``method``, ``rtol``,
    ``atol``: torchdiffeq's; ``options`` passes further solver options (e.g. ``step_size``
    for a fixed-grid method). The rollout stops early (status not ``"ok"``) when a state
    reaches ``|z| >= max_state`` or turns non-finite (``"blow_up"``), the learned mass matrix
    is not positive definite (``"singular_mass_matrix"``), or after ``max_steps`` solver steps,
    ``max_seconds`` of wall-clock time or a solver failure such as step-size underflow
    (``"step_limit"``). Raises ValueError for bad inputs (shapes, grid, initial state).
    """
    if method not in ADAPTIVE_METHODS + FIXED_METHODS:
        raise ValueError(f"method must be one of {ADAPTIVE_METHODS + FIXED_METHODS}, got {method!r}")
    q0 = torch.as_tensor(q0, dtype=torch.float64)
    qd0 = torch.as_tensor(qd0, dtype=torch.float64)
    q0, qd0 = (q0[None], qd0[None]) if q0.ndim == 1 else (q0, qd0)
    n = len(model.coordinates)
    if q0.ndim != 2 or q0.shape != qd0.shape or q0.shape[1] != n:
        raise ValueError(f"q0 and qd0 must both be (B, {n}), got {tuple(q0.shape)} and "
                         f"{tuple(qd0.shape)}")
    t = torch.as_tensor(t, dtype=torch.float64).reshape(-1)
    if t.numel() < 1 or (t.numel() > 1 and not bool((t.diff() > 0).all())):
        raise ValueError("t must be a non-empty, strictly increasing 1-D time grid")
    z0 = torch.cat([q0, qd0], dim=-1)
    if not bool(_good_rows(z0, max_state).all()):
        raise ValueError(f"initial state must be finite with |z| < max_state = {max_state:g}")

    adaptive = method in ADAPTIVE_METHODS
    opts = dict(options or {})
    if adaptive:
        opts.setdefault("norm", _batch_norm)
    setup = dict(model=model, n=n, tau=tau, u=u, max_state=float(max_state), method=method,
                 rtol=rtol, atol=atol, z_ref=z0)
    deadline = None if max_seconds is None else time.monotonic() + float(max_seconds)
    with torch.no_grad():
        Z, stop, n_steps = _integrate(z0, t, opts, max_steps, deadline, **setup)
        k = Z.shape[0] - 1
        spacing = float(t.diff().min()) if t.numel() > 1 else 0.0
        if (stop is not None and adaptive and stop.status != "step_limit"
                and stop.t - float(t[k]) > 2 * spacing):
            # The failing step began well before the failure showed (steps can be much
            # longer than the output spacing, and a trial stage of a long step can even
            # probe a state the solution never reaches): go again from the last good sample
            # with steps no longer than the spacing, which places the stop within one
            # output interval — or finds there is none.
            fine = {**opts, "max_step": min(float(opts.get("max_step", math.inf)), spacing)}
            Z2, stop, more = _integrate(Z[k], t[k:], fine, max_steps - n_steps, deadline,
                                        **setup)
            Z, n_steps = torch.cat([Z[:k], Z2]), n_steps + more
        Z = Z.transpose(0, 1)  # (B, S', 2n)
        # The dense-output samples themselves must be good too (never NaN out).
        ok = _good_rows(Z, max_state).all(dim=0)
        if not bool(ok.all()):
            bad = _first(~ok)
            if stop is None:
                stop = _Stop("blow_up", f"blow-up: state left |z| < {max_state:g}",
                             t[bad], f"trajectory {_first(~_good_rows(Z[:, bad], max_state))}")
            Z = Z[:, :bad]
    t_out = t[: Z.shape[1]].clone()
    t_reached = float(t_out[-1])
    if stop is None:
        status, message = "ok", f"rollout reached t = {t_reached:.4g} s ({n_steps} solver steps)"
    else:
        status = stop.status
        where = f" ({stop.where})" if stop.where else ""
        message = (f"{stop.what} at t = {stop.t:.4g} s{where}; rollout stopped, last good "
                   f"sample at t = {t_reached:.4g} s")
    return RolloutResult(t=t_out, q=Z[..., :n].clone(), qd=Z[..., n:].clone(), status=status,
                         message=message, t_reached=t_reached, n_steps=n_steps,
                         member=None if stop is None else stop.member)


def _solve(z0, grid, opts, max_steps, deadline, replay, *, model, n, tau, u, max_state, method,
           rtol, atol, z_ref):
    """One ``odeint`` over ``grid``: ``(Z (S, B, 2n) or None, _Stop or None, dynamics)``."""
    f = _Dynamics(model, n, tau, max_state, max_steps, deadline, replay, u)
    try:
        return odeint(f, z0, grid, rtol=rtol, atol=atol, method=method, options=opts), None, f
    except _Stop as stop:
        stop.t_step = f.t_step
        return None, stop, f
    except AssertionError as err:  # torchdiffeq's own guards: dt underflow, ...
        stop = f.solver_failure(err, z_ref, float(grid[0]))
        stop.t_step = f.t_step
        return None, stop, f


def _integrate(z0, grid, opts, max_steps, deadline, **setup):
    """The good samples ``(S', B, 2n)`` of a solve from ``z0`` over ``grid``, the stop (or
    None) and the number of solver steps."""
    if grid.numel() < 2:
        return z0[None], None, 0
    Z, stop, f = _solve(z0, grid, opts, max_steps, deadline, None, **setup)
    if stop is None:
        return Z, None, f.n_steps
    # Every sample up to the start of the failing step is interpolated from accepted steps,
    # and the solver's steps do not depend on the output grid: solving again to the last
    # such sample retraces those steps (replaying the recorded evaluations; no step or
    # time cap) and ends before the bad one.
    good = 1 if stop.t_step is None else int((grid <= stop.t_step).sum())
    Z = _solve(z0, grid[:good], opts, None, None, f.record, **setup)[0] if good > 1 else None
    return (z0[None] if Z is None else Z), stop, f.n_steps
