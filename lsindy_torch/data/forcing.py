"""Known excitation signals τ(t) for simulated trajectories.

A forcing *spec* (e.g. :class:`Multisine`) holds the distribution; ``spec.draw(rng, n_dof)``
draws one signal, a callable ``τ(t)`` mapping times ``(...)`` to forces ``(..., n_dof)``.
Each trajectory gets its own draw; all randomness comes from the Generator passed in.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["Multisine", "MultisineSignal", "make_forcing"]


@dataclass(frozen=True)
class MultisineSignal:
    """``τ_j(t) = Σ_k a_jk sin(2π f_jk t + φ_jk)``; arrays ``(n_dof, n_components)``."""

    amplitudes: np.ndarray
    frequencies: np.ndarray  # [Hz]
    phases: np.ndarray       # [rad]

    def __call__(self, t) -> np.ndarray:
        """τ at times ``t`` ``(...)`` -> ``(..., n_dof)``."""
        t = np.asarray(t, dtype=np.float64)[..., None, None]
        waves = np.sin(2.0 * np.pi * self.frequencies * t + self.phases)
        return (self.amplitudes * waves).sum(axis=-1)


@dataclass(frozen=True)
class Multisine:
    """Sum of ``n_components`` sines per coordinate, frequencies U[f_min, f_max] Hz,
    phases U[0, 2π), component weights U(0, 1] normalised so that the peak of each
    coordinate's force is at most ``amplitude`` (one value or one per coordinate; 0
    leaves a coordinate unforced)."""

    amplitude: float | Sequence[float] = 1.0
    n_components: int = 5
    f_min: float = 0.1
    f_max: float = 2.0

    def __post_init__(self) -> None:
        if self.n_components < 1:
            raise ValueError(f"Multisine needs n_components >= 1, got {self.n_components}")
        if not 0 <= self.f_min <= self.f_max:
            raise ValueError(f"Multisine needs 0 <= f_min <= f_max, got {self.f_min}, {self.f_max}")
        if np.any(np.asarray(self.amplitude, dtype=np.float64) < 0):
            raise ValueError(f"Multisine amplitude must be >= 0, got {self.amplitude}")

    def draw(self, rng: np.random.Generator, n_dof: int) -> MultisineSignal:
        amp = np.asarray(self.amplitude, dtype=np.float64)
        if amp.ndim == 0:
            amp = np.full(n_dof, float(amp))
        if amp.shape != (n_dof,):
            raise ValueError(f"Multisine amplitude has {amp.size} entries, system has {n_dof} coordinates")
        shape = (n_dof, int(self.n_components))
        frequencies = rng.uniform(self.f_min, self.f_max, size=shape)
        phases = rng.uniform(0.0, 2.0 * np.pi, size=shape)
        # 1 - U[0, 1) lies in (0, 1]: no all-zero weights, so normalising is safe.
        weights = 1.0 - rng.uniform(size=shape)
        # Σ_k |a_jk| = amplitude_j bounds the peak of coordinate j by amplitude_j.
        amplitudes = amp[:, None] * weights / weights.sum(axis=1, keepdims=True)
        return MultisineSignal(amplitudes, frequencies, phases)


_KINDS = {"multisine": Multisine}


def make_forcing(spec: Any):
    """A forcing spec from ``None`` (no forcing), a spec object with ``draw``, or a dict
    ``{"kind": "multisine", ...constructor arguments}`` (as from a YAML config)."""
    if spec is None or hasattr(spec, "draw"):
        return spec
    if isinstance(spec, dict):
        options = dict(spec)
        kind = options.pop("kind", "multisine")
        if kind not in _KINDS:
            raise ValueError(f"unknown forcing kind {kind!r}; known: {sorted(_KINDS)}")
        return _KINDS[kind](**options)
    raise TypeError(f"forcing must be None, a dict or have a draw(rng, n_dof) method, got {spec!r}")
