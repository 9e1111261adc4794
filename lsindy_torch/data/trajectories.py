"""Trajectory containers and their validation.

A :class:`Trajectories` holds ``T`` trajectories of one system with ``n`` generalised
coordinates, each sampled at ``S`` instants (equal length, as the simulator produces):

* ``t``   — ``(T, S)`` sample times [s]
* ``q``   — ``(T, S, n)`` positions
* ``qd``  — ``(T, S, n)`` velocities (``None`` when only positions were measured)
* ``qdd`` — ``(T, S, n)`` accelerations (``None`` until estimated)
* ``tau`` — ``(T, S, n)`` known generalised forces, or ``None`` for passive data
* ``u``   — ``(T, S, n_u)`` measured input signals (actuator commands such as a motor
  voltage, whose force on the system has a gain still to be learned), named by ``inputs``;
  ``None`` when there are none

Arrays are NumPy float64; the regression stage converts them to torch.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

__all__ = ["Trajectories"]


def _check_array(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"Trajectories.{name} has shape {arr.shape}, expected {shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"Trajectories.{name} holds NaN or inf (first at index {idx})")
    return arr


@dataclass
class Trajectories:
    """Sampled trajectories, validated on construction (shapes, finiteness, increasing time)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None
    tau: np.ndarray | None = None
    coordinates: Sequence[str] = field(default_factory=tuple)
    u: np.ndarray | None = None
    inputs: Sequence[str] = field(default_factory=tuple)
    # (T, S, n): per sample the unit weight vector of a rate held by static friction (a
    # cart stuck on its slide while its pole swings: e_x), zeros where none is; the
    # equations are projected off it there (see regression/held_rates.py). None: nothing held.
    held: np.ndarray | None = None

    def __post_init__(self) -> None:
        q = np.asarray(self.q, dtype=np.float64)
        if q.ndim == 2:  # one trajectory given as (S, n)
            q = q[None]
        if q.ndim != 3:
            raise ValueError(f"Trajectories.q must be (T, S, n) or (S, n), got shape {q.shape}")
        T, S, n = q.shape
        t = np.asarray(self.t, dtype=np.float64)
        if t.ndim == 1:
            t = np.broadcast_to(t, (T, t.shape[0])).copy()
        self.t = _check_array("t", t, (T, S))
        self.q = _check_array("q", q, (T, S, n))
        for name in ("qd", "qdd", "tau"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float64)
                if value.ndim == 2:
                    value = value[None]
                setattr(self, name, _check_array(name, value, (T, S, n)))
        if self.u is not None:
            u = np.asarray(self.u, dtype=np.float64)
            if u.ndim == 2 and u.shape[0] == S:
                u = u[None]
            if u.ndim != 3 or u.shape[:2] != (T, S):
                raise ValueError(f"Trajectories.u has shape {u.shape}, expected (T, S, n_u) "
                                 f"with T, S = {T}, {S}")
            self.u = _check_array("u", u, u.shape)
            if not self.inputs:
                self.inputs = tuple(f"u{i}" for i in range(u.shape[2]))
            if len(self.inputs) != u.shape[2]:
                raise ValueError(f"Trajectories.inputs names {len(self.inputs)} inputs, "
                                 f"u has {u.shape[2]}")
            self.inputs = tuple(self.inputs)
        elif self.inputs:
            raise ValueError("Trajectories.inputs is set but u is None")
        if self.held is not None:
            self.held = _check_array("held", np.asarray(self.held, dtype=np.float64),
                                     (T, S, n))
        if S >= 2:
            dt = np.diff(self.t, axis=1)
            if (dt <= 0).any():
                tr, i = (int(v) for v in np.argwhere(dt <= 0)[0])
                raise ValueError(
                    f"Trajectories.t is not increasing in trajectory {tr} at sample {i + 1}"
                )
        if not self.coordinates:
            self.coordinates = tuple(f"q{i}" for i in range(n))
        if len(self.coordinates) != n:
            raise ValueError(
                f"Trajectories.coordinates names {len(self.coordinates)} coordinates, data has {n}"
            )
        self.coordinates = tuple(self.coordinates)

    @property
    def n_trajectories(self) -> int:
        return self.q.shape[0]

    @property
    def n_samples(self) -> int:
        """Samples per trajectory."""
        return self.q.shape[1]

    @property
    def n_dof(self) -> int:
        return self.q.shape[2]

    def flat(self, name: str) -> np.ndarray | None:
        """Field ``name`` stacked over trajectories: ``(T*S, n)`` (``(T*S,)`` for ``t``)."""
        value = getattr(self, name)
        if value is None:
            return None
        return value.reshape(-1) if name == "t" else value.reshape(-1, self.n_dof)

    def select(self, index: Sequence[int] | slice) -> "Trajectories":
        """The trajectories at ``index`` (a new container)."""
        pick = lambda a: None if a is None else a[index]
        return replace(self, t=self.t[index], q=self.q[index], qd=pick(self.qd),
                       qdd=pick(self.qdd), tau=pick(self.tau), u=pick(self.u),
                       held=pick(self.held))

    def flat_inputs(self) -> np.ndarray | None:
        """``u`` stacked over trajectories: ``(T*S, n_u)``."""
        return None if self.u is None else self.u.reshape(-1, self.u.shape[2])
