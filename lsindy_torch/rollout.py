"""Rollout: integrate the learned dynamics from given initial states with torchdiffeq.

State ``z = (q, q̇)`` ``(B, 2n)``, batched over ``B`` initial conditions in one solve::

    ż = f(t, z) = (q̇, q̈),   q̈ = model(q, q̇, τ(t)) = M⁻¹(τ + ∂L/∂q − N q̇ − ∂D/∂q̇)

(the mass-matrix solve is the model's batched ``torch.linalg.solve``).

A learned model can be wrong in ways the truth never is: its mass matrix ∂²L/∂q̇² can turn
singular or indefinite along the way, or it can blow up. The rollout therefore integrates
one output interval at a time (one ``odeint`` call each) and stops at the first bad
interval, returning only the samples before it — never NaN — with a status and a message
naming the time reached. A cap on solver steps (and optionally wall-clock seconds) turns
stiff or chattering dynamics into ``status="step_limit"`` instead of a hang.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import torch
from torchdiffeq import odeint

from .model import LagrangianModel, SingularMassMatrixError

__all__ = ["rollout", "RolloutResult", "ADAPTIVE_METHODS", "FIXED_METHODS"]

ADAPTIVE_METHODS = ("dopri8", "dopri5", "bosh3", "fehlberg2", "adaptive_heun")
FIXED_METHODS = ("euler", "midpoint", "heun2", "heun3", "rk4", "explicit_adams", "implicit_adams")


@dataclass
class RolloutResult:
    """Samples up to the last good one (``S' <= S``), all finite.

    ``t`` ``(S',)``, ``q`` and ``qd`` ``(B, S', n)``; ``status`` is ``"ok"``, ``"blow_up"``,
    ``"singular_mass_matrix"`` or ``"step_limit"``; ``t_reached`` is ``t[-1]`` (the last good
    sample); ``message`` says what happened and when; ``n_steps`` counts solver steps.
    """

    t: torch.Tensor
    q: torch.Tensor
    qd: torch.Tensor
    status: str
    message: str
    t_reached: float
    n_steps: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class _Stop(Exception):
    """Raised inside the right-hand side (or a step callback) to end the rollout cleanly."""

    def __init__(self, status: str, what: str, t: float, where: str = "") -> None:
        super().__init__(what)
        self.status, self.what, self.t, self.where = status, what, float(t), where


def _first(mask: torch.Tensor) -> int:
    return int(torch.nonzero(mask)[0]) if bool(mask.any()) else 0


class _Dynamics:
    """``f(t, z)`` for torchdiffeq, with the guards; ``callback_step`` counts solver steps."""

    def __init__(self, model: LagrangianModel, n: int, tau, max_state: float, max_steps: int,
                 deadline: float | None) -> None:
        self.model, self.n, self.tau = model, n, tau
        self.max_state, self.max_steps, self.deadline = max_state, max_steps, deadline
        self.n_steps = 0
        self.last_dt: float | None = None

    def _guard_state(self, t, z: torch.Tensor) -> None:
        finite = torch.isfinite(z).all(dim=-1)
        if not bool(finite.all()):
            raise _Stop("blow_up", "state became non-finite", t, f"trajectory {_first(~finite)}")
        big = z.abs().amax(dim=-1) >= self.max_state
        if bool(big.any()):
            raise _Stop("blow_up", f"blow-up: state left |z| < {self.max_state:g}", t,
                        f"trajectory {_first(big)}")

    def _mass_matrix_stop(self, t, q, qd) -> _Stop:
        # Which trajectory, and singular or indefinite, from the eigenvalues of M there.
        try:
            M = self.model.mass_matrix(q, qd).detach()
            eig = torch.linalg.eigvalsh(0.5 * (M + M.transpose(-1, -2)))
            scale = eig.abs().amax().clamp_min(torch.finfo(M.dtype).tiny)
            bad = eig[:, 0] <= 1e-10 * scale
            i = _first(bad)
            kind = "singular" if eig[i, 0].abs() <= 1e-10 * scale else "indefinite"
        except Exception:  # noqa: BLE001 -- the message is all we need from here
            i, kind = 0, "singular"
        return _Stop("singular_mass_matrix", f"learned mass matrix {kind}", t, f"trajectory {i}")

    def __call__(self, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise _Stop("step_limit", "wall-clock budget used up", t)
        self._guard_state(t, z)  # before the model: eigvalsh of a non-finite M raises
        q, qd = z[:, : self.n], z[:, self.n:]
        tau = None if self.tau is None else torch.as_tensor(self.tau(t), dtype=z.dtype)
        try:
            qdd = self.model(q, qd, tau, check=True)
        except (SingularMassMatrixError, torch.linalg.LinAlgError):
            raise self._mass_matrix_stop(t, q, qd) from None
        finite = torch.isfinite(qdd).all(dim=-1)
        if not bool(finite.all()):
            raise _Stop("blow_up", "acceleration became non-finite", t,
                        f"trajectory {_first(~finite)}")
        return torch.cat([qd, qdd], dim=-1)

    def callback_step(self, t0, y0, dt) -> None:
        self.n_steps += 1
        if self.n_steps > self.max_steps:
            raise _Stop("step_limit", f"solver step limit ({self.max_steps} steps) reached", t0)


class _AdaptiveDynamics(_Dynamics):
    """Adaptive solvers also report accepted steps, to carry the step size over segments.

    (Fixed-grid solvers only know ``callback_step``; this callback on their func would only
    earn a torchdiffeq warning, hence the subclass.)
    """

    def callback_accept_step(self, t0, y0, dt) -> None:
        self.last_dt = float(dt)


def _batch_norm(x: torch.Tensor) -> torch.Tensor:
    """Worst per-trajectory RMS: batching must not loosen any one trajectory's tolerance
    (torchdiffeq's default RMS over the whole batch would let one trajectory's error hide
    among the others')."""
    return x.pow(2).mean(dim=-1).sqrt().amax()


def rollout(model: LagrangianModel, q0, qd0, t, tau: Callable | None = None,
            method: str = "dopri5", rtol: float = 1e-8, atol: float = 1e-10,
            max_state: float = 1e6, max_steps: int = 100_000,
            max_seconds: float | None = None, options: dict | None = None) -> RolloutResult:
    """Integrate ``model`` from ``q0, qd0`` ``(B, n)`` (or ``(n,)``) over increasing ``t`` ``(S,)``.

    ``tau``: None or a callable ``τ(t)`` (``t`` a 0-d tensor) -> ``(B, n)``. ``method``, ``rtol``,
    ``atol``: torchdiffeq's (``options`` passes extra solver options, e.g. ``step_size`` for a
    fixed-grid method). The rollout stops (status not ``"ok"``) when a state reaches
    ``|z| >= max_state`` or turns non-finite (``"blow_up"``), the learned mass matrix is not
    positive definite (``"singular_mass_matrix"``), or after ``max_steps`` solver steps or
    ``max_seconds`` of wall-clock time, or a solver failure (``"step_limit"``).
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
    if not bool(torch.isfinite(z0).all()):
        raise ValueError("initial state holds NaN or inf")

    adaptive = method in ADAPTIVE_METHODS
    opts = dict(options or {})
    if adaptive:
        opts.setdefault("norm", _batch_norm)
    deadline = None if max_seconds is None else time.monotonic() + float(max_seconds)

    def attempt(grid: torch.Tensor):
        f = (_AdaptiveDynamics if adaptive else _Dynamics)(model, n, tau, float(max_state),
                                                           int(max_steps), deadline)
        try:
            return f, odeint(f, z0, grid, rtol=rtol, atol=atol, method=method, options=opts), None
        except _Stop as stop:
            return f, None, stop
        except AssertionError as err:  # torchdiffeq's own guards: dt underflow, ...
            return f, None, _Stop("step_limit", f"solver failed ({err})", f.t_step)

    with torch.no_grad():
        f, Z, stop = attempt(t) if t.numel() > 1 else (None, z0[None], None)
        n_steps = 0 if f is None else f.n_steps
        if stop is not None:
            # Every sample up to the start of the failing step came from accepted steps; the
            # solver's steps do not depend on the output grid, so integrating again to the
            # last of those samples retraces the same steps and stops before the bad one.
            good = int((t <= stop.t_step).sum()) if stop.t_step is not None else 1
            Z = z0[None] if good <= 1 else attempt(t[:good])[1]
            if Z is None:  # (cannot happen for a deterministic solver; keep t[0] only)
                Z = z0[None]
        Z = Z.transpose(0, 1)  # (B, S', 2n)
        # Dense-output samples between accepted steps are checked too (never NaN out).
        ok = (torch.isfinite(Z) & (Z.abs() < max_state)).all(dim=-1).all(dim=0)
        if not bool(ok.all()):
            bad = _first(~ok)
            if stop is None:
                stop = _Stop("blow_up", f"blow-up: state left |z| < {max_state:g}",
                             float(t[bad]), f"trajectory {_first(~ok_rows(Z[:, bad], max_state))}")
            Z = Z[:, :bad]
    S = Z.shape[1]
    t_out = t[:S].clone()
    t_reached = float(t_out[-1])
    if stop is None:
        status = "ok"
        message = f"rollout reached t = {t_reached:.4g} s ({n_steps} solver steps)"
    else:
        status = stop.status
        where = f" ({stop.where})" if stop.where else ""
        message = (f"{stop.what} at t = {stop.t:.4g} s{where}; rollout stopped, last good "
                   f"sample at t = {t_reached:.4g} s")
    return RolloutResult(t=t_out, q=Z[..., :n].clone(), qd=Z[..., n:].clone(), status=status,
                         message=message, t_reached=t_reached, n_steps=n_steps)


def ok_rows(z: torch.Tensor, max_state: float) -> torch.Tensor:
    """``(B,)`` True where a state row ``(B, 2n)`` is finite and inside ``|z| < max_state``."""
    return (torch.isfinite(z) & (z.abs() < max_state)).all(dim=-1)
