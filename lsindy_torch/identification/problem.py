"""The identification problem: normal equations → known terms moved right → mass anchors →
columns scaled to unit RMS (paper Eqs. 13–15), with the admissibility constraint and the
per-group pieces the later stages use.

With Θ = [EL(φ_k) | P_j] ``(N·n, m)`` (per sample, the strong form; or its integrals
against test functions over windows, the weak form of
:mod:`lsindy_torch.regression.weak_form`, which needs no q̈ and is the default), known
terms K with coefficients c_K moved to the right-hand side, and free terms F::

    y = τ − Θ_K c_K,      min_x  ½ ‖Θ_F x − y‖² / R  +  λ ‖W x‖₁          (R = N·n rows)

The data enter only through G = Θᵀ Θ / R, b = Θᵀ τ / R and τᵀτ / R (accumulated in chunks,
:mod:`lsindy_torch.regression.normal_equations`), so the solver works on an m×m matrix
whatever the number of samples.

**Scaling.** Columns are normalised to unit RMS, s_k = ‖Θ_k‖ / √R, x̃ = s ⊙ x, so the L1
weight treats all terms alike and |x̃_k| is the RMS generalised force term k contributes;
:meth:`ScaledProblem.coefficients` undoes it (x = x̃ / s, known coefficients put back).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Mapping, Sequence

import torch

from ..data.trajectories import Trajectories
from ..dynamics.model import LagrangianModel
from ..errors import DataError, UserError
from ..library.base import Library
from ..library.forces import ForceLibrary
from ..optim import lipschitz_constant
from ..regression.anchor import AnchorTransform, MassAnchor, as_anchors
from ..regression.euler_lagrange import NormalEquations
from ..regression.normal_equations import GroupStatistics, group_statistics, normal_equations
from .admissibility import Admissibility
from .config import FitConfig

__all__ = ["IllConditionedWarning", "condition_check", "resolve_known_terms", "as_segments",
           "check_data", "ScaledProblem", "problem_inputs", "anchor_transform",
           "scale_problem", "admissibility_for", "group_pieces", "build_problem",
           "model_from_coefficients"]


class IllConditionedWarning(UserWarning):
    """The data leave (nearly) null directions in the scaled regression: several term
    combinations explain them equally well, and the selected model is one of many."""


def condition_check(G: torch.Tensor, names: list[str], limit: float,
                     stacklevel: int = 3) -> float:
    """Condition number of the scaled Gram matrix; warns above ``limit`` and names the terms
    of the weakest direction (the eigenvector of the smallest eigenvalue)."""
    if G.numel() == 0:
        return 1.0
    evals, evecs = torch.linalg.eigh(0.5 * (G + G.T))
    top = float(evals[-1])
    low = float(evals[0])
    cond = math.inf if low <= 0 else top / low
    if cond > limit:
        v = evecs[:, 0]
        order = torch.argsort(v.abs(), descending=True)[:5]
        combo = " ".join(f"{float(v[i]):+.2f}·{names[i]}" for i in order.tolist())
        warnings.warn(IllConditionedWarning(
            f"the regression is ill-conditioned on these data (condition number {cond:.2e}): "
            f"the combination {combo} (scaled columns) is nearly invisible, so terms along it "
            f"cannot be told apart; more varied data (other initial conditions, an input) fix "
            f"this"), stacklevel=stacklevel)
    return cond


def resolve_known_terms(known: Mapping[str, float], lagrangian: Library,
                        rayleigh: Library | None, forces: ForceLibrary | None = None
                        ) -> dict[int, float]:
    """Map {term name: coefficient} to column indices of [Lagrangian | Rayleigh | forces]."""
    out: dict[int, float] = {}
    parts = [lib for lib in (lagrangian, rayleigh, forces) if lib is not None]
    for name, value in known.items():
        offset = 0
        for lib in parts:
            try:
                out[offset + lib.index(name)] = float(value)
                break
            except ValueError:
                offset += len(lib)
        else:
            raise UserError(
                f"known/anchor term {name!r} is not in the library (after hygiene); "
                f"Lagrangian terms: {', '.join(lagrangian.names)}"
                + (f"; dissipation terms: {', '.join(rayleigh.names)}" if rayleigh else "")
                + (f"; force terms: {', '.join(forces.names)}" if forces else ""))
    return out


def as_segments(data: "Trajectories | Sequence[Trajectories]") -> list[Trajectories]:
    """Measured data come as segments of different lengths; simulated as one container."""
    segments = [data] if isinstance(data, Trajectories) else list(data)
    if not segments:
        raise ValueError("fit needs data: got an empty list of trajectories")
    n = segments[0].n_dof
    for k, seg in enumerate(segments):
        if not isinstance(seg, Trajectories):
            raise ValueError(f"data[{k}] is a {type(seg).__name__}, not Trajectories")
        if seg.n_dof != n:
            raise ValueError(f"data[{k}] has {seg.n_dof} coordinates, data[0] has {n}")
    return segments


def check_data(segments: list[Trajectories], n_columns: int, weak: bool = False,
              forces: ForceLibrary | None = None) -> None:
    for data in segments:
        if data.qd is None or (data.qdd is None and not weak):
            raise ValueError("fit needs velocities and accelerations: estimate them first "
                             "(Trajectories.qd / .qdd are None)")
        if forces is not None and forces.uses_inputs and data.u is None:
            raise ValueError(f"force terms use inputs {list(forces.inputs)} but the data "
                             f"have no input signals (Trajectories.u is None)")
    rows = sum(d.n_trajectories * d.n_samples * d.n_dof for d in segments)
    if rows < n_columns:
        raise DataError(f"fewer samples than candidate terms: {rows} equation rows "
                        f"(trajectories × samples × coordinates) for {n_columns} terms")


@dataclass
class ScaledProblem:
    """The column-scaled problem ½xᵀGx − bᵀx + ½c over the free terms (c = RMS(y)²), and
    what it takes to map a scaled solution back to physical coefficients.

    ``G`` ``(f, f)``, ``b`` ``(f,)``: scaled Gram matrix and right-hand side of the free terms;
    ``scale`` ``(f,)``: column RMS s_k (x_phys = x / s); ``free_idx``: positions of the free
    terms in [Lagrangian | Rayleigh]; ``c_known`` ``(m,)``: known coefficients (0 elsewhere);
    ``G_all``, ``b_all``, ``yy``: unscaled statistics of all m columns, for residuals.
    """

    G: torch.Tensor
    b: torch.Tensor
    c: float
    weights: torch.Tensor  # per-term L1 weight (0: unpenalised)
    excited: torch.Tensor  # terms with a nonzero column on the data
    L: float               # Lipschitz constant of the gradient, λ_max(G)
    rows: int
    rms_y: float
    scale: torch.Tensor
    free_idx: list[int]
    c_known: torch.Tensor
    G_all: torch.Tensor
    b_all: torch.Tensor
    yy: float
    lagrangian: Library
    rayleigh: Library | None
    condition: float = 1.0  # condition number of G (see IllConditionedWarning)
    forces: ForceLibrary | None = None
    # a mass anchor's column transform (see regression/anchor.py): G, b are in its coordinates
    transform: "AnchorTransform | None" = None
    # per-group (trajectory or block) pieces of G and b, ``(g, f, f)`` and ``(g, f)``, summing
    # to them: set for cluster-robust t-statistics (FitConfig.t_test = "cluster")
    groups: "tuple[torch.Tensor, torch.Tensor] | None" = None
    # the per-sample admissibility constraint of every refit (None: unconstrained)
    admissibility: "Admissibility | None" = None

    @property
    def names(self) -> list[str]:
        return (self.lagrangian.names + (self.rayleigh.names if self.rayleigh is not None else [])
                + (self.forces.names if self.forces is not None else []))

    def coefficients(self, x: torch.Tensor) -> torch.Tensor:
        """Physical coefficients ``(m,)`` of all terms from a scaled free solution ``x``."""
        coef = self.c_known.clone()
        coef[self.free_idx] = x / self.scale
        return coef if self.transform is None else self.transform.coefficients(coef)

    def coefficient_jacobian(self, support: torch.Tensor, dtype=torch.float64) -> torch.Tensor:
        """``(m, p)``: ∂ coefficients / ∂ x[support] (the map is linear), as forward-mode
        autodiff of :meth:`coefficients` gives it (the unit tangents divided by the scale,
        through the anchor transform), without tracing it."""
        support = torch.as_tensor(support, dtype=torch.long).reshape(-1)
        free = torch.as_tensor(self.free_idx, dtype=torch.long)[support]
        D = torch.zeros(len(self.c_known), support.numel(), dtype=dtype,
                        device=self.c_known.device)
        D[free, torch.arange(support.numel())] = 1.0 / self.scale[support].to(dtype)
        return D if self.transform is None else self.transform.coefficients(D)

    def residual_rms(self, coef: torch.Tensor) -> float:
        """RMS of Θc − τ over all rows, for physical coefficients ``coef`` ``(m,)``."""
        r = float(coef @ (self.G_all @ coef) - 2 * self.b_all @ coef + self.yy)
        return math.sqrt(max(r, 0.0))

    def sigma(self, x: torch.Tensor) -> float:
        """RMS residual ‖Θx − y‖/√R."""
        return math.sqrt(max(float(x @ (self.G @ x) - 2 * self.b @ x + self.c), 0.0))

    @property
    def exact_rms(self) -> float:
        """Residual RMS below which a fit is exact to rounding: 1e-7 · RMS(y). (The residual
        is computed from the Gram form c − 2bᵀx + xᵀGx, whose cancellation limits it to about
        √ε · RMS(y) ≈ 1e-8 · RMS(y) in float64.)"""
        return 1e-7 * self.rms_y

    def bic(self, x: torch.Tensor) -> float:
        """Bayesian information criterion R log(RSS/R) + k log R of a refit.

        The RSS is floored at ``exact_rms``²: below that it is rounding, and every support
        that fits exactly should tie on the fit, so that the criterion picks the smallest.
        """
        rss = max(self.sigma(x) ** 2, self.exact_rms ** 2, 1e-300)
        return self.rows * math.log(rss) + int((x != 0).sum()) * math.log(self.rows)

    @property
    def lam_max(self) -> float:
        """Smallest λ for which x = 0 solves the lasso."""
        w = torch.where(self.weights > 0, self.weights, torch.ones_like(self.weights))
        return float((self.b.abs() / w).max())


def problem_inputs(data: "Trajectories | Sequence[Trajectories]", lagrangian: Library,
                    rayleigh: Library | None, known: Mapping[str, float], config: FitConfig,
                    unpenalized: tuple[str, ...] = (), forces: ForceLibrary | None = None,
                    anchor: MassAnchor | None = None):
    """Validate the data against the libraries and resolve known / unpenalised terms.

    Returns ``(segments, forces, known_idx, unpen_idx)``: the data as a list of
    :class:`Trajectories`, ``forces`` (None when empty), {column: coefficient} of the known
    terms and the columns exempt from the L1 penalty, in [Lagrangian | Rayleigh | forces].
    """
    segments = as_segments(data)
    forces = forces if forces is not None and len(forces) else None
    p = len(lagrangian)
    h = len(rayleigh) if rayleigh is not None else 0
    m = p + h + (len(forces) if forces is not None else 0)
    check_data(segments, m, config.regression.formulation == "weak", forces)
    if all(d.tau is None for d in segments) and not known and not as_anchors(anchor):
        raise UserError("passive data fix L only up to a scale: anchor it with a known term "
                        "(known={'theta_dot**2': 0.5}, say), a mean mass "
                        "(anchor=MassAnchor('theta', 1.0)), a known input tau, or the gain "
                        "of a measured input (known={'u @ x': 1.0})")
    known_idx = resolve_known_terms(known, lagrangian, rayleigh, forces)
    unpen = resolve_known_terms({n: 0.0 for n in unpenalized}, lagrangian, rayleigh, forces)
    return segments, forces, known_idx, list(unpen)


def anchor_transform(anchor: "MassAnchor | Sequence[MassAnchor] | None",
                     segments: Sequence[Trajectories],
                     lagrangian: Library, n_columns: int, known_idx: Mapping[int, float],
                     config: FitConfig) -> tuple["AnchorTransform | None", dict[int, float]]:
    """The mass anchors' column transform (None without one) and ``known_idx`` with their
    pivots added (fixed in the transformed coordinates; see regression/anchor.py)."""
    known_idx = dict(known_idx)
    if not as_anchors(anchor):
        return None, known_idx
    coordinates = segments[0].coordinates
    tr = AnchorTransform.build(anchor, lagrangian, n_columns, segments, coordinates,
                               config.regression.chunk_size, getattr(torch, config.dtype),
                               torch.device(config.device))
    for pivot, value in zip(tr.pivots, tr.values.tolist()):
        if pivot in known_idx:
            raise ValueError(f"anchor: the pivot {lagrangian.names[pivot]!r} is also a known "
                             f"term; give the mass anchor another pivot or drop it from known")
        known_idx[pivot] = value
    return tr, known_idx


def scale_problem(ne, lagrangian: Library, rayleigh: Library | None,
                  forces: ForceLibrary | None, known_idx: Mapping[int, float],
                  unpen_idx: Sequence[int], config: FitConfig, warn: bool = True,
                  transform: "AnchorTransform | None" = None) -> ScaledProblem:
    """The column-scaled problem from normal equations ``ne`` (ΘᵀΘ ``(m, m)``, Θᵀτ ``(m,)``,
    τᵀτ over ``ne.n_rows`` rows R): G = ΘᵀΘ/R etc., known terms moved right, columns
    scaled to unit RMS (see the module doc). ``warn``: run the condition check (it warns
    with :class:`IllConditionedWarning`); off, the condition number is not computed.
    ``transform``: a mass anchor's (see :func:`anchor_transform`, whose ``known_idx`` holds
    its pivot); the regression is then over its transformed columns."""
    dtype = getattr(torch, config.dtype)
    device = torch.device(config.device)
    m = ne.gram.shape[0]
    free = torch.tensor([k not in known_idx for k in range(m)], device=device)
    R = ne.n_rows
    raw = (ne.gram / R, ne.rhs / R)  # physical columns, for residuals of physical coefficients
    if transform is not None:
        ne = transform.normal_equations(ne)
    G_all, b_all, yy = ne.gram / R, ne.rhs / R, ne.yy / R
    c_known = torch.zeros(m, dtype=dtype, device=device)
    for k, v in known_idx.items():
        c_known[k] = v
    # Moving known terms to the right: y = τ − Θ_K c_K, expressed through the Gram blocks.
    b_free = (b_all - G_all @ c_known)[free]
    yy_free = yy - 2 * b_all @ c_known + c_known @ (G_all @ c_known)
    G = G_all[free][:, free]
    scale = torch.sqrt(torch.clamp(torch.diagonal(G), min=0.0))
    excited = scale > 1e-12 * max(float(scale.max()), 1e-300)
    scale = torch.where(excited, scale, torch.ones_like(scale))
    Gs = G / torch.outer(scale, scale)
    bs = b_free / scale
    rms_y = math.sqrt(max(float(yy_free), 0.0))
    free_idx = torch.nonzero(free).flatten().tolist()
    weights = torch.ones(len(free_idx), dtype=dtype, device=device)
    for k in unpen_idx:
        if k in free_idx:
            weights[free_idx.index(k)] = 0.0
    weights = torch.where(excited, weights, torch.ones_like(weights))

    L = lipschitz_constant(Gs)
    names = (lagrangian.names + (rayleigh.names if rayleigh is not None else [])
             + (forces.names if forces is not None else []))
    # stacklevel 4: the warning points at the caller of build_problem (fit, say)
    cond = (condition_check(Gs, [names[k] for k in free_idx], config.regression.condition_limit, 4)
            if warn else math.nan)
    return ScaledProblem(Gs, bs, float(yy_free), weights, excited, L, R, rms_y, scale,
                         free_idx, c_known, raw[0], raw[1], float(yy), lagrangian, rayleigh,
                         cond, forces, transform)


def admissibility_for(segments: Sequence[Trajectories], problem: ScaledProblem,
                      anchor: "MassAnchor | Sequence[MassAnchor] | None", config: FitConfig
                      ) -> Admissibility:
    """The admissibility constraint of ``problem`` on the samples of ``segments``, with
    m_ref the anchor's mass: the least mean mass of the mass anchors, else the mean largest
    eigenvalue of the known terms' mass matrix, else (a known input fixed the scale) that
    of the least squares on every term (see admissibility.py)."""
    adm = Admissibility.build(segments, problem.lagrangian, problem.rayleigh,
                              dtype=getattr(torch, config.dtype),
                              device=torch.device(config.device))
    anchors = as_anchors(anchor)
    if anchors:
        adm.m_known = min(a.value for a in anchors)
    elif len(adm.kinetic):
        known = torch.zeros_like(problem.c_known)
        p = len(problem.lagrangian)
        known[:p] = problem.c_known[:p]
        m_known = float(torch.linalg.eigvalsh(adm.mass(known))[:, -1].mean())
        adm.m_known = m_known if m_known > 0 else None
    adm.set_reference(problem)
    return adm


def group_pieces(segments: Sequence[Trajectories], problem: ScaledProblem,
                 config: FitConfig, stats: GroupStatistics | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-group pieces of the scaled free problem: ``G_g`` ``(g, f, f)`` and ``b_g``
    ``(g, f)`` with Σ_g G_g = G and Σ_g b_g = b (the same transforms as scale_problem:
    anchor, known terms moved right, columns scaled). Groups as in the bootstrap;
    ``stats``: their
    :class:`~lsindy_torch.regression.normal_equations.GroupStatistics`, when already built."""
    if stats is None:
        stats = group_statistics(segments, problem.lagrangian, problem.rayleigh,
                                 problem.forces, config)
    G, b = stats.gram, stats.rhs
    if problem.transform is not None:
        T = problem.transform.T.to(dtype=G.dtype, device=G.device)
        G = torch.einsum("ki,gkl,lj->gij", T, G, T)
        b = b @ T
    free = torch.as_tensor(problem.free_idx, device=G.device)
    R = problem.rows
    b_free = (b - torch.einsum("gij,j->gi", G, problem.c_known))[:, free] / R
    G_free = G[:, free][:, :, free] / R
    s = problem.scale
    return G_free / torch.outer(s, s), b_free / s


def build_problem(data: "Trajectories | Sequence[Trajectories]", lagrangian: Library,
                  rayleigh: Library | None, known: Mapping[str, float], config: FitConfig,
                  unpenalized: tuple[str, ...] = (), timings: dict | None = None,
                  forces: ForceLibrary | None = None, anchor: MassAnchor | None = None
                  ) -> ScaledProblem:
    """Stages validate → build Θ (as normal equations) → move known terms right → scale."""
    timings = {} if timings is None else timings
    segments, forces, known_idx, unpen = problem_inputs(data, lagrangian, rayleigh, known,
                                                        config, unpenalized, forces, anchor)
    m = (len(lagrangian) + (len(rayleigh) if rayleigh is not None else 0)
         + (len(forces) if forces is not None else 0))
    t0 = time.perf_counter()
    stats = None
    if config.selection.t_test == "cluster" and config.selection.t_min is not None:
        # The cluster-robust t-statistics need every group's normal equations: build those
        # and sum them, rather than building Θ twice.
        stats = group_statistics(segments, lagrangian, rayleigh, forces, config)
        ne = NormalEquations(stats.gram.sum(0), stats.rhs.sum(0), stats.yy.sum(),
                             int(stats.n_rows.sum()))
    else:
        ne = normal_equations(segments, lagrangian, rayleigh, forces, config)
    if config.regression.formulation == "weak" and ne.n_rows < m:
        raise DataError(f"fewer weak-form rows than candidate terms: {ne.n_rows} rows "
                        f"(windows × coordinates) for {m} terms; shorten weak_window")
    transform, known_idx = anchor_transform(anchor, segments, lagrangian, m, known_idx, config)
    timings["theta"] = time.perf_counter() - t0
    problem = scale_problem(ne, lagrangian, rayleigh, forces, known_idx, unpen, config,
                            transform=transform)
    if config.selection.admissible:
        t0 = time.perf_counter()
        problem.admissibility = admissibility_for(segments, problem, anchor, config)
        timings["admissibility"] = time.perf_counter() - t0
    if stats is not None:
        t0 = time.perf_counter()
        problem.groups = group_pieces(segments, problem, config, stats)
        timings["groups"] = time.perf_counter() - t0
    return problem


def model_from_coefficients(problem: ScaledProblem, coef: torch.Tensor) -> LagrangianModel:
    """The model of physical coefficients ``coef`` ``(m,)`` over ``problem``'s libraries."""
    p = len(problem.lagrangian)
    h = len(problem.rayleigh) if problem.rayleigh is not None else 0
    return LagrangianModel(problem.lagrangian, problem.rayleigh, coef[:p].cpu(),
                           coef[p:p + h].cpu(), dtype=coef.dtype, forces=problem.forces,
                           F=coef[p + h:].cpu() if problem.forces is not None else None)
