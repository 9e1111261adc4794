"""Errors-in-variables correction of the final refit by simulation–extrapolation (SIMEX).

Noise in the measured signals enters every column of Θ, nonlinearly: with q = q₀ + e,
E[cos(q)] = cos(q₀) e^{−σ²/2}, E[q̇²] = q̇₀² + σ², and the Gram matrix gains the noise's
own covariance. Least squares on noisy regressors is biased (the dissipation shrinks, the
paper's Section 3), however many samples there are. To first order in the noise variance
the normal equations grow linearly with it:

    E[NE(σ²(1 + λ))] = NE₀ + (1 + λ) Δ + O(σ⁴),        NE = (ΘᵀΘ, Θᵀτ, τᵀτ)

so adding fresh noise of the estimated level once more (λ = 1, ``draws`` times, averaged)
measures Δ = E[NE(2σ²)] − NE(σ²), and extrapolating to λ = −1 gives the noise-free
statistics NE₀ ≈ NE(σ²) − Δ = 2 NE(σ²) − mean_b NE_b.

The corrected statistics can be indefinite in directions the data barely excite, where a
Monte Carlo estimate of Δ is as large as the signal, so they are not used to select the
support: the fit selects on the ordinary statistics and re-estimates the selected terms
from the corrected ones (:func:`corrected_refit`, the ``eiv`` stage of
:func:`lsindy_torch.identification.fit.fit` given ``corrected``), falling back to the
ordinary refit where the corrected Gram is not positive definite on the support.

Which signals the corrected statistics are built from (``signals``): where q̇ is measured,
from q and q̇ as measured ("measured"), because a smoother's bias is deterministic and
SIMEX would not remove it (on the double pendulum at σ = 6e-2 the smoothed q̇ leaves the
coupling term 1.3 % low in every seed, the raw signals do not); where q̇ must be estimated
from q, from the smoothed signals the selection used ("smoothed": raw q beside a filtered
q̇ only adds variance). Either way the derivatives that are estimated come from the run's
differentiator with its data-chosen smoothing fixed
(:meth:`~lsindy_torch.differentiation.Differentiator.tuned`), so that every re-noised copy
passes through the same linear filter.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np
import torch

from ..data.trajectories import Trajectories
from ..differentiation import Differentiator, estimate_derivatives, tuned_differentiators
from ..differentiation.tv import estimate_noise_std
from ..regression.euler_lagrange import NormalEquations
from .config import FitConfig
from .problem import ScaledProblem, scale_problem
from .selection import refit

__all__ = ["EIVConfig", "SimexCopies", "noise_std", "simex_copies", "simex_normal_equations",
           "corrected_refit"]


@dataclass
class EIVConfig:
    """``draws``: re-noised copies averaged for Δ (0: off); ``sigma_q`` / ``sigma_qd``:
    the noise standard deviation of the measured q / q̇ (a number for every coordinate, or
    one per coordinate), None: estimated from the data (:func:`noise_std`)."""

    draws: int = 0
    sigma_q: float | list[float] | None = None
    sigma_qd: float | list[float] | None = None
    # the signals the corrected statistics are built from: "measured" (q and a measured q̇
    # as they are; only missing derivatives filtered), "smoothed" (everything through the
    # tuned filters, as the selection saw it), or "auto": measured where q̇ is measured,
    # smoothed where it is estimated from q
    signals: str = "auto"

    def validate(self) -> None:
        if self.signals not in ("auto", "measured", "smoothed"):
            raise ValueError(f"eiv.signals must be 'auto', 'measured' or 'smoothed', got "
                             f"{self.signals!r}")
        if isinstance(self.draws, bool) or not isinstance(self.draws, int) or self.draws < 0:
            raise ValueError(f"eiv.draws must be an integer >= 0, got {self.draws!r}")
        for key in ("sigma_q", "sigma_qd"):
            v = getattr(self, key)
            vals = [] if v is None else (v if isinstance(v, (list, tuple)) else [v])
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x)
                   or x < 0 for x in vals):
                raise ValueError(f"eiv.{key} must be null, a number >= 0 or a list of them, "
                                 f"got {v!r}")


def noise_std(data: Trajectories) -> tuple[np.ndarray, np.ndarray | None]:
    """Per coordinate ``(n,)``: the white-noise standard deviation of the measured q and q̇
    (None when q̇ is not measured), the median over trajectories of a fourth-order
    divided-difference estimate (:func:`~lsindy_torch.differentiation.tv.estimate_noise_std`)."""
    est = lambda x: np.median([estimate_noise_std(data.t[k], x[k])
                               for k in range(data.n_trajectories)], axis=0)
    return est(data.q), (est(data.qd) if data.qd is not None else None)


def _per_coordinate(value, estimate: np.ndarray | None, n: int) -> np.ndarray | None:
    if value is None:
        return estimate
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
    return arr


@dataclass
class SimexCopies:
    """The measured signals through the run's tuned filters (``base``, one Trajectories per
    segment) and ``draws`` re-noised copies of them (``copies[b][segment]``), the noise
    level used (``info``: {draws, signals, sigma_q, sigma_qd}). The copies do not depend on
    the libraries: :meth:`corrected` builds the corrected normal equations of any."""

    base: list[Trajectories]
    copies: list[list[Trajectories]]
    info: dict

    def corrected(self, build: Callable[[Trajectories], NormalEquations]) -> NormalEquations:
        """2 NE(σ²) − mean_b NE_b(2σ²), each NE summed over the segments; ``build``:
        Trajectories → their normal equations (the fit's libraries and form)."""
        def total(segments):
            out = None
            for seg in segments:
                ne = build(seg)
                out = ne if out is None else out.merge(ne)
            return out
        ne = total(self.base)
        acc = None
        for segments in self.copies:
            nb = total(segments)
            acc = nb if acc is None else acc.merge(nb)
        B = len(self.copies)
        return NormalEquations(2 * ne.gram - acc.gram / B, 2 * ne.rhs - acc.rhs / B,
                               2 * ne.yy - acc.yy / B, ne.n_rows)


def simex_copies(raw: "Trajectories | Sequence[Trajectories]", differentiator: Differentiator,
                 config: EIVConfig, seed: int) -> SimexCopies:
    """The re-noised copies behind the correction (see the module doc and
    :class:`SimexCopies`). ``raw``: the trajectories as measured (noisy q, q̇ if measured,
    no estimated fields), or a list of segments (measured data), whose noise level is
    estimated from all of them together (the median per trajectory, weighted by samples);
    ``seed``: the re-noising draws' generator seed."""
    config.validate()
    if config.draws < 1:
        raise ValueError("the errors-in-variables correction needs eiv.draws >= 1")
    segments = [raw] if isinstance(raw, Trajectories) else list(raw)
    if any(seg.qdd is not None for seg in segments):
        raise ValueError("the errors-in-variables correction needs the measured signals "
                         "(noisy data without estimated derivatives)")
    n = segments[0].q.shape[-1]
    has_qd = all(seg.qd is not None for seg in segments)
    est = [noise_std(seg) for seg in segments]
    w = np.array([seg.q.size for seg in segments], dtype=float)
    est_q = np.average([e[0] for e in est], axis=0, weights=w)
    est_qd = np.average([e[1] for e in est], axis=0, weights=w) if has_qd else None
    s_q = _per_coordinate(config.sigma_q, est_q, n)
    s_qd = _per_coordinate(config.sigma_qd, est_qd, n) if has_qd else None

    signals = config.signals if config.signals != "auto" else (
        "measured" if has_qd else "smoothed")
    keep = signals == "measured"
    pairs = [tuned_differentiators(seg, differentiator) for seg in segments]

    def filtered(d: Trajectories, p) -> Trajectories:
        return estimate_derivatives(d, p, smooth_positions=not keep, smooth_velocities=not keep)

    base = [filtered(seg, p) for seg, p in zip(segments, pairs)]
    rng = np.random.default_rng(seed)
    copies = []
    for _ in range(config.draws):
        draw = []
        for seg, p in zip(segments, pairs):
            q = seg.q + s_q * rng.standard_normal(seg.q.shape)
            qd = seg.qd + s_qd * rng.standard_normal(seg.qd.shape) if has_qd else seg.qd
            draw.append(filtered(replace(seg, q=q, qd=qd), p))
        copies.append(draw)
    info = {"draws": config.draws, "signals": signals, "sigma_q": s_q.tolist(),
            "sigma_qd": s_qd.tolist() if s_qd is not None else None}
    return SimexCopies(base, copies, info)


def simex_normal_equations(raw: Trajectories, differentiator: Differentiator,
                           build: Callable[[Trajectories], NormalEquations], config: EIVConfig,
                           seed: int, progress: Callable[[str], None] | None = None
                           ) -> tuple[NormalEquations, dict]:
    """The noise-corrected normal equations 2 NE(σ²) − mean_b NE_b(2σ²) of the measured
    signals (see the module doc), and what was used: {sigma_q, sigma_qd, draws, signals}.

    ``raw``: the trajectories as measured (noisy q, q̇ if measured, no estimated fields);
    ``build``: Trajectories → their normal equations (the fit's libraries and form);
    ``seed``: the re-noising draws' generator seed;
    ``progress``: told one line as the draws start (None: nothing is told).
    """
    if progress is not None:
        progress(f"eiv: {config.draws} re-noised copies of the data and their normal "
                 f"equations")
    copies = simex_copies(raw, differentiator, config, seed)
    return copies.corrected(build), copies.info


def corrected_refit(problem: ScaledProblem, corrected: NormalEquations, x: torch.Tensor,
                    config: FitConfig) -> tuple[torch.Tensor, dict]:
    """The selected support ``x != 0`` re-estimated from ``corrected`` normal equations (from
    :func:`simex_normal_equations`), in ``problem``'s scaling; ``x`` unchanged where the
    corrected Gram is not positive definite on the support. The fit's ``eiv`` stage."""
    m = problem.c_known.numel()
    free = set(problem.free_idx)
    known_idx = {k: float(problem.c_known[k]) for k in range(m) if k not in free}
    pc = scale_problem(corrected, problem.lagrangian, problem.rayleigh, problem.forces,
                       known_idx, [], config, warn=False, transform=problem.transform)
    support = x != 0
    idx = torch.nonzero(support).flatten()
    if idx.numel() == 0:
        return x, {"applied": False, "reason": "empty support"}
    ev = torch.linalg.eigvalsh(pc.G[idx][:, idx])
    if float(ev.min()) <= 1e-10 * float(ev.max().clamp_min(1e-300)):
        return x, {"applied": False, "reason": f"corrected Gram not positive definite on the "
                                               f"support (least eigenvalue {float(ev.min()):.3g})"}
    pc.admissibility = problem.admissibility
    x_c = refit(pc, support, config.selection.refit_ridge)
    if x_c is None:
        return x, {"applied": False, "reason": "no admissible model on the support from the "
                                               "corrected normal equations"}
    x_c = x_c / pc.scale * problem.scale
    names = problem.names
    before, after = problem.coefficients(x), problem.coefficients(x_c)
    change = {names[k]: float(after[k] - before[k]) for k in range(m)
              if float(before[k]) != float(after[k])}
    return x_c, {"applied": True, "change": change}
