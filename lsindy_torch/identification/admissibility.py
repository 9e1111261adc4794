"""Physical admissibility as a constraint of every refit: a positive definite mass matrix and
dissipative Rayleigh forces at every sample of the data.

A sparse fit rewards a nearly Euler–Lagrange-null Lagrangian: an anchored kinetic term
cancelled by q̇²·f(q) terms (L = 0.75 ẋ² − 0.745 ẋ² cos θ − 0.451 ẋ² sin²θ on a cart-pole)
has a singular mass matrix and an almost zero residual. No physical system has such an L,
so no refit may return one. Both conditions are linear in the coefficients c = (C, E):

    M(z_s; c) = ∂²L/∂q̇²(z_s) = Σ_k C_k H_k(z_s),      H_k = ∂²φ_k/∂q̇²   ``(n, n)``
    P(z_s; c) = q̇_sᵀ ∂D/∂q̇(z_s) = Σ_j E_j p_j(z_s),   p_j = q̇ᵀ ∂ψ_j/∂q̇

and the admissible set {c : M(z_s; c) ⪰ ε I and P(z_s; c) ≥ 0 for every sample s} is
convex (a linear matrix inequality per sample and a linear inequality per sample). The
margin is ε = ``margin`` · m_ref, with m_ref the anchor's mass: the mean mass of a mass
anchor, the mean largest eigenvalue of the known terms' mass matrix for a known kinetic
term, otherwise (a known input fixes the scale) the mean largest |eigenvalue| of the mass
matrix of the first unconstrained refit on the whole library.

The refit on a support is the least squares ½xᵀGx − bᵀx on the scaled normal equations
under that constraint, solved by cutting planes (Kelley's method): solve with the cuts so
far; find the sample and unit eigenvector v of the smallest vᵀM(z_s)v below ε, and the
sample of the least dissipated power below 0; add the cuts vᵀM(z_s)v ≥ ε and P(z_s) ≥ 0
(linear in c, hence in x); repeat until no sample violates. Each step is a small
least-distance problem solved exactly by non-negative least squares (Lawson & Hanson,
*Solving Least Squares Problems*, ch. 23). The cuts are valid inequalities of the convex
set, so the loop ends at its constrained minimiser; a support whose cuts are infeasible
(no coefficients on it are admissible) is no candidate.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
from scipy.optimize import nnls

from ..library.base import Library, jvp
from ..library.parts import per_part

__all__ = ["Admissibility", "velocity_hessians", "dissipated_power", "constrained_lstsq",
           "AdmissibilityReport"]

MARGIN = 1e-3      # ε = MARGIN · m_ref (issue 19: λ_min ≥ 1e-3 · the anchor's mass)
MAX_CUTS = 60      # cutting-plane iterations per refit before the support is given up


def velocity_hessians(library: Library, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
    """``(N, p, n, n)``: ∂²φ_k/∂q̇_i∂q̇_j at every sample, by nested forward-mode jvps along
    unit velocities (n(n+1)/2 of them; the library is evaluated sample-wise)."""
    n = q.shape[1]
    out = torch.zeros(q.shape[0], len(library), n, n, dtype=q.dtype, device=q.device)
    for i in range(n):
        ei = torch.zeros_like(qd)
        ei[:, i] = 1.0

        def first(v, ei=ei):
            return jvp(lambda w: library(q, w), (v,), (ei,))[1]

        for j in range(i, n):
            ej = torch.zeros_like(qd)
            ej[:, j] = 1.0
            h = jvp(first, (qd,), (ej,))[1]
            out[:, :, i, j] = h
            out[:, :, j, i] = h
    return out


def dissipated_power(library: Library, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
    """``(N, h)``: q̇ᵀ ∂ψ_j/∂q̇ at every sample, the power each Rayleigh term's force takes
    out of the motion (per unit coefficient), as one jvp along q̇ itself."""
    return jvp(lambda w: library(q, w), (qd,), (qd,))[1]


# The small dense algebra of the refits goes through torch, whose threads follow the run's
# ``threads`` (numpy's OpenBLAS starts its own for a 15 x 15 Cholesky and spins them, which
# doubled the CPU time of a diagnosis on two cores and slows parallel sweep jobs).
def _triangular(L: np.ndarray, rhs: np.ndarray, transpose: bool = False) -> np.ndarray:
    """L⁻¹ rhs (Lᵀ⁻¹ rhs with ``transpose``) for lower-triangular L; rhs ``(k,)`` or
    ``(k, c)``."""
    Lt = torch.from_numpy(L)
    B = torch.from_numpy(np.ascontiguousarray(rhs))
    X = torch.linalg.solve_triangular(Lt.T if transpose else Lt,
                                      B[:, None] if B.ndim == 1 else B, upper=transpose)
    return (X[:, 0] if B.ndim == 1 else X).numpy()


def _solve_spd(A: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cholesky factor L of A (jittered when A is only semidefinite) and A⁻¹ rhs."""
    jitter = 0.0
    scale = max(float(np.trace(A)) / max(A.shape[0], 1), 1e-300)
    At = torch.from_numpy(np.ascontiguousarray(A, dtype=np.float64))
    eye = torch.eye(A.shape[0], dtype=At.dtype)
    for _ in range(8):
        Lt, info = torch.linalg.cholesky_ex(At + jitter * eye)
        if int(info) == 0:
            break
        jitter = scale * (1e-13 if jitter == 0 else 100 * jitter / scale)
    else:
        raise np.linalg.LinAlgError("not positive semidefinite")
    Lc = Lt.numpy()
    return Lc, _triangular(Lc, _triangular(Lc, np.asarray(rhs, dtype=np.float64)), True)


class _LeastDistance:
    """argmin ½xᵀGx − bᵀx subject to A x ≥ h for a G, b fixed and cuts (rows of A, h) that
    only grow: each cut is put in the least-distance form of :func:`constrained_lstsq` once.

    With G = LLᵀ and w = Lᵀ(x − x₀), x₀ = G⁻¹b, the problem is the least-distance problem
    min ‖w‖ s.t. E w ≥ f (E = A L⁻ᵀ, f = h − A x₀), whose solution is w = −r_{1:c}/r_{c+1}
    with r the residual of the non-negative least squares ‖[Eᵀ; fᵀ] u − e_{c+1}‖, u ≥ 0;
    r = 0 means infeasible (Lawson & Hanson, Algorithm LDP)."""

    def __init__(self, L: np.ndarray, x0: np.ndarray):
        self.L, self.x0 = L, x0
        self.E = np.zeros((0, x0.size))
        self.f = np.zeros(0)

    def add(self, A: np.ndarray, h: np.ndarray) -> None:
        if not A.shape[0]:
            return
        E = _triangular(self.L, A.T).T          # A L⁻ᵀ, (c, k)
        f = h - A @ self.x0
        # Row scaling leaves the feasible set alone and keeps the NNLS well balanced.
        norm = np.maximum(np.linalg.norm(E, axis=1), 1e-300)
        self.E = np.vstack([self.E, E / norm[:, None]])
        self.f = np.concatenate([self.f, f / norm])

    def solve(self) -> np.ndarray | None:
        if not self.f.size or bool(np.all(self.f <= 0)):
            return self.x0
        K = np.vstack([self.E.T, self.f[None, :]])
        e = np.zeros(K.shape[0])
        e[-1] = 1.0
        u, _ = nnls(K, e, maxiter=50 * K.shape[1] + 100)
        r = K @ u - e
        if not r[-1] < -1e-12:
            return None
        return self.x0 + _triangular(self.L, -r[:-1] / r[-1], True)


def constrained_lstsq(G: np.ndarray, b: np.ndarray, A: np.ndarray, h: np.ndarray
                      ) -> np.ndarray | None:
    """argmin ½xᵀGx − bᵀx subject to A x ≥ h, or None when the constraints are infeasible
    (a least-distance problem solved by non-negative least squares, see
    :class:`_LeastDistance`)."""
    system = _LeastDistance(*_solve_spd(G, b))
    system.add(A, h)
    return system.solve()


def _symmetric(upper: torch.Tensor, n: int) -> torch.Tensor:
    """``(S, n, n)`` symmetric matrices from their upper-triangle entries ``(n(n+1)/2, S)``
    (in :func:`torch.triu_indices` order)."""
    rows, cols = torch.triu_indices(n, n)
    M = torch.empty(upper.shape[1], n, n, dtype=upper.dtype, device=upper.device)
    M[:, rows, cols] = upper.T
    M[:, cols, rows] = upper.T
    return M


def _certified(upper: np.ndarray, n: int, level: float) -> bool:
    """Whether every matrix of ``upper`` ``(n(n+1)/2, S)`` (upper-triangle entries) has
    λ_min ≥ ``level`` and > 0, without the eigenvalues for n = 2: a 2 × 2 symmetric
    [[a, b], [b, d]] has λ_min ≥ ℓ iff a ≥ ℓ, d ≥ ℓ and (a − ℓ)(d − ℓ) ≥ b² (the check of
    most refits finds nothing, so it is the one to make cheap)."""
    if n == 2:
        a, b, d = upper[0] - level, upper[1], upper[2] - level
        det = a * d - b * b
        if level > 0:
            return bool(a.min() >= 0 and d.min() >= 0 and det.min() >= 0)
        return bool(a.min() > 0 and det.min() > 0)
    lam = _least_eigenvalues(upper, n)
    return bool(lam.min() >= level and lam.min() > 0)


def _least_eigenvalues(upper: np.ndarray, n: int) -> np.ndarray:
    """``(S,)``: λ_min of the symmetric matrices with upper-triangle entries ``upper``."""
    if n == 1:
        return upper[0]
    if n == 2:
        a, b, d = upper
        return 0.5 * (a + d) - np.sqrt((0.5 * (a - d)) ** 2 + b ** 2)
    return torch.linalg.eigvalsh(_symmetric(torch.from_numpy(upper), n))[:, 0].numpy()


def _least_eigenvector(M: np.ndarray) -> np.ndarray:
    """A unit eigenvector of the least eigenvalue of the symmetric ``M`` ``(n, n)``."""
    return torch.linalg.eigh(torch.from_numpy(np.ascontiguousarray(M)))[1][:, 0].numpy()


@dataclass
class AdmissibilityReport:
    """Where a coefficient vector stands: the least eigenvalue of M over the data
    (``min_mass_eigenvalue``), the least dissipated power q̇ᵀ∂D/∂q̇ (``min_power``),
    the margin ε it had to meet, and the verdict."""

    min_mass_eigenvalue: float
    min_power: float
    margin: float
    admissible: bool

    @property
    def on_bound(self) -> bool:
        """The mass constraint is active: least squares alone would have taken a mass
        matrix below the margin (singular or indefinite somewhere on the data), so the
        data do not hold the kinetic energy up by themselves (an undeclared effect, or too
        little excitation, pulls towards a degenerate L)."""
        return self.admissible and self.min_mass_eigenvalue <= self.margin * (1 + 1e-3)

    def as_dict(self) -> dict:
        return {"min_mass_eigenvalue": self.min_mass_eigenvalue, "min_power": self.min_power,
                "mass_margin": self.margin, "admissible": self.admissible,
                "on_bound": self.on_bound}


@dataclass
class Admissibility:
    """The per-sample constraint data of one problem, and the constrained refit.

    ``H`` ``(N, k, n, n)``: velocity Hessians of the k Lagrangian terms that have one
    (``kinetic``: their columns among the m = p + h + f); ``P`` ``(N, h)``: dissipated
    power of each Rayleigh term (columns p..p+h); ``m_known``: a mass scale given by the
    anchor (None: taken from the first unconstrained refit on the whole library)."""

    H: torch.Tensor
    kinetic: list[int]
    P: torch.Tensor
    p: int
    m_known: float | None
    margin: float = MARGIN
    _m_ref: float | None = field(default=None, repr=False)
    # the cuts a·coef ≥ level found by the refits, over all m physical coefficients: rows
    # [:_n_cuts] of a store that doubles when full (torch, not numpy: its products keep to
    # torch's threads, where numpy's BLAS would spin up its own for these sizes)
    _cut_store: tuple[torch.Tensor, torch.Tensor] | None = field(default=None, repr=False)
    _n_cuts: int = field(default=0, repr=False)

    @classmethod
    def build(cls, segments: Sequence, lagrangian: Library, rayleigh: Library | None,
              m_known: float | None = None, margin: float = MARGIN,
              dtype=torch.float64, device="cpu") -> "Admissibility":
        as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
        q = torch.cat([as_t(s.flat("q")) for s in segments])
        qd = torch.cat([as_t(s.flat("qd")) for s in segments])
        # part by part, remembered: the diagnosis refits the same declared part many times
        H = per_part(lagrangian, "velocity_hessians", lambda lib: velocity_hessians(lib, q, qd),
                     (q, qd), dim=1)
        kinetic = torch.nonzero(H.abs().amax(dim=(0, 2, 3)) > 0).flatten().tolist()
        H = H[:, kinetic].contiguous()
        if rayleigh is not None and len(rayleigh):
            P = per_part(rayleigh, "dissipated_power", lambda lib: dissipated_power(lib, q, qd),
                         (q, qd))
        else:
            P = torch.zeros(q.shape[0], 0, dtype=dtype, device=device)
        return cls(H, kinetic, P, len(lagrangian), m_known, margin)

    # -- evaluation -------------------------------------------------------------------
    def _entries(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The upper-triangle entries of every sample's H as one ``(n(n+1)/2 · N, k)``
        matrix (entry-major: (0,0), (0,1), ..., (1,1), ...), and the kinetic columns as an
        index tensor: one matrix-vector product gives every sample's M."""
        cached = self.__dict__.get("_entries_cache")
        if cached is None:
            N, k, n, _ = self.H.shape
            rows, cols = torch.triu_indices(n, n)
            tri = self.H[:, :, rows, cols].permute(2, 0, 1).reshape(-1, k).contiguous()
            cached = self.__dict__["_entries_cache"] = (
                tri, torch.as_tensor(self.kinetic, dtype=torch.long, device=self.H.device))
        return cached

    def _upper(self, coef: torch.Tensor) -> torch.Tensor:
        """``(n(n+1)/2, N)``: the upper-triangle entries of M(z_s) at ``coef`` ``(m,)``."""
        tri, kinetic = self._entries()
        return (tri @ coef[kinetic].to(tri.dtype)).reshape(-1, self.H.shape[0])

    def _hot_rows(self, pick: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """The hot samples ``pick`` (numpy) and :meth:`_entries` at them, ``(n(n+1)/2,
        len(pick), k)`` (kept for the last index asked: it changes only with a cut)."""
        cached = self._numpy()
        if cached["hot"] is None or cached["hot"][0] is not pick:
            tri = self._entries()[0].reshape(-1, self.H.shape[0], self.H.shape[1])
            cached["hot"] = (pick, pick.numpy(force=True), tri[:, pick].numpy(force=True))
        return cached["hot"][1], cached["hot"][2]

    def mass(self, coef: torch.Tensor) -> torch.Tensor:
        """``(N, n, n)``: M(z_s) of physical coefficients ``coef`` ``(m,)``."""
        return _symmetric(self._upper(coef), self.H.shape[-1])

    def least_eigenvalues(self, coef: torch.Tensor) -> torch.Tensor:
        """``(N,)``: λ_min(M(z_s)), in closed form for one and two coordinates."""
        upper = self._upper(coef)
        return torch.from_numpy(_least_eigenvalues(upper.numpy(force=True), self.H.shape[-1]))

    def power(self, coef: torch.Tensor) -> torch.Tensor:
        """``(N,)``: q̇ᵀ∂D/∂q̇ at every sample."""
        if self.P.shape[1] == 0:
            return torch.zeros(self.P.shape[0], dtype=self.P.dtype, device=self.P.device)
        return self.P @ coef[self.p:self.p + self.P.shape[1]].to(self.P.dtype)

    def reference_mass(self) -> float:
        """m_ref: the anchor's mass, else the one :meth:`set_reference` found (0: none)."""
        if self.m_known is not None:
            return self.m_known
        return self._m_ref or 0.0

    def report(self, coef: torch.Tensor) -> AdmissibilityReport:
        """λ_min of M and the least dissipated power over the data, against the margin."""
        eps = self.margin * self.reference_mass()
        lam = float(self.least_eigenvalues(coef).min()) if len(self.kinetic) else 0.0
        pw = self.power(coef)
        min_power = float(pw.min()) if pw.numel() else 0.0
        tol = 1e-9 * float(pw.abs().max()) if pw.numel() else 0.0
        ok = lam >= eps * (1 - 1e-6) and lam > 0 and min_power >= -tol
        return AdmissibilityReport(lam, min_power, eps, bool(ok))

    def set_reference(self, problem) -> None:
        """Without an anchor's mass, m_ref from the unconstrained least squares on every
        excited term of ``problem`` (a known input has fixed the scale)."""
        if self.m_known is not None or not len(self.kinetic):
            return
        idx = torch.nonzero(problem.excited).flatten()
        x = torch.zeros_like(problem.b)
        if idx.numel():
            x[idx] = torch.linalg.lstsq(problem.G[idx][:, idx], problem.b[idx].unsqueeze(-1),
                                        driver="gelsd").solution.squeeze(-1)
        ev = torch.linalg.eigvalsh(self.mass(problem.coefficients(x)))
        self._m_ref = float(ev.abs().amax(dim=1).mean())

    @property
    def n_cuts(self) -> int:
        """How many cuts the refits have found so far (each kept for every later refit)."""
        return self._n_cuts

    # -- the constrained refit --------------------------------------------------------
    def refit(self, problem, support: torch.Tensor, ridge: float = 0.0,
              G: torch.Tensor | None = None, b: torch.Tensor | None = None
              ) -> torch.Tensor | None:
        """The least squares on ``support`` of ``problem`` (a ScaledProblem, which maps
        scaled free x to physical coefficients affinely; or of ``G``, ``b`` in its
        scaling) under the admissibility constraint; None when no coefficients on the
        support are admissible."""
        idx = torch.nonzero(support).flatten()
        G = (problem.G if G is None else G)[idx][:, idx]
        G = G.detach().cpu().numpy().astype(np.float64)
        if ridge:
            G = G + ridge * np.eye(G.shape[0])
        b = (problem.b if b is None else b)[idx].detach().cpu().numpy().astype(np.float64)
        x = torch.zeros_like(problem.b)
        if not self.kinetic:  # no term has a mass matrix: nothing is admissible
            return None
        if idx.numel() == 0:
            return x if self.report(problem.coefficients(x)).admissible else None
        # coef(x) = c0 + J x on the support (the anchor transform and scaling are linear)
        c0 = problem.coefficients(torch.zeros_like(problem.b))
        J = self._jacobian(problem, idx)
        eps = self.margin * self.reference_mass()
        try:
            system = _LeastDistance(*_solve_spd(G, b))
        except np.linalg.LinAlgError:
            return None
        # every cut found so far, on any support, is a valid inequality of the set
        pool = self._pool(J, c0, 0, None)
        if pool is None:
            return None
        (A, h), biggest = pool
        for _ in range(MAX_CUTS):
            try:
                system.add(A, h)
                sol = system.solve()
            except np.linalg.LinAlgError:
                return None
            if sol is None:
                return None
            x[idx] = torch.as_tensor(sol, dtype=x.dtype, device=x.device)
            coef = c0 + J @ x[idx]
            cuts = self._cuts(coef, eps)
            if not cuts:
                return x.clone()
            start = self._n_cuts
            self._add_cuts(cuts)
            self._note_hot([s for _, _, s in cuts if s is not None])
            pool = self._pool(J, c0, start, biggest)
            if pool is None:
                return None
            (A, h), biggest = pool
        return None

    def _note_hot(self, samples: list[int]) -> None:
        hot = self.__dict__.setdefault("_hot", [])
        new = [s for s in samples if s not in hot]
        if new:
            hot.extend(new)
            self.__dict__["_hot_index"] = torch.as_tensor(hot, dtype=torch.long,
                                                          device=self.H.device)

    def _add_cuts(self, cuts: list) -> None:
        """Append cuts (a ``(m,)``, level, _) to the store: rows a, and their levels."""
        a0 = torch.as_tensor(cuts[0][0])
        need = self._n_cuts + len(cuts)
        if self._cut_store is None or need > self._cut_store[0].shape[0]:
            cap = max(2 * need, 64)
            rows = torch.zeros(cap, a0.numel(), dtype=torch.float64, device=a0.device)
            levels = torch.zeros(cap, dtype=torch.float64, device=a0.device)
            if self._cut_store is not None:
                rows[:self._n_cuts] = self._cut_store[0][:self._n_cuts]
                levels[:self._n_cuts] = self._cut_store[1][:self._n_cuts]
            self._cut_store = (rows, levels)
        for a, level, _ in cuts:
            self._cut_store[0][self._n_cuts] = torch.as_tensor(a, dtype=torch.float64)
            self._cut_store[1][self._n_cuts] = level
            self._n_cuts += 1

    def _pool(self, J: torch.Tensor, c0: torch.Tensor, start: int, biggest: float | None):
        """Cuts ``start:`` of the store on a support: ((rows ``(c, k)``, levels ``(c,)``)
        of (aJ) x ≥ level − a·c0 (numpy), the largest row norm so far), dropping cuts the
        support cannot touch (a row norm below 1e-13 of the largest: ``biggest``, or
        these rows' own when None); None when one of those is violated (the support is
        infeasible)."""
        k = J.shape[1]
        if self._n_cuts <= start:
            return (np.zeros((0, k)), np.zeros(0)), biggest or 0.0
        A = self._cut_store[0][start:self._n_cuts]
        rows = (A @ J.to(A.dtype)).numpy(force=True)
        h = (self._cut_store[1][start:self._n_cuts] - A @ c0.to(A.dtype)).numpy(force=True)
        norm = np.abs(rows).max(axis=1)
        biggest = max(float(norm.max()), biggest or 0.0)
        live = norm > 1e-13 * max(biggest, 1e-300)
        if bool((~live & (h > 1e-12 * max(float(np.abs(h).max()), 1e-300))).any()):
            return None
        return (rows[live], h[live]), biggest

    def _jacobian(self, problem, idx: torch.Tensor) -> torch.Tensor:
        """``(m, |idx|)``: ∂coef/∂x on the support (scatter, unscale, anchor transform)."""
        m = problem.c_known.numel()
        J = torch.zeros(m, idx.numel(), dtype=problem.b.dtype, device=problem.b.device)
        cols = torch.as_tensor([problem.free_idx[i] for i in idx.tolist()], device=J.device)
        J[cols, torch.arange(idx.numel(), device=J.device)] = 1.0 / problem.scale[idx]
        if problem.transform is not None:
            J = problem.transform.T.to(dtype=J.dtype, device=J.device) @ J
        return J

    def _numpy(self) -> dict:
        """numpy copies of what a cut search reads (its many small products are cheaper
        there): H ``(N, k, n, n)``, P ``(N, h)``, the kinetic index, and the hot samples'
        upper-triangle rows ``(n(n+1)/2, h, k)`` for the current hot index."""
        cached = self.__dict__.get("_numpy_cache")
        if cached is None:
            cached = self.__dict__["_numpy_cache"] = {
                "H": self.H.numpy(force=True), "P": self.P.numpy(force=True),
                "kinetic": np.asarray(self.kinetic, dtype=np.int64), "hot": None}
        return cached

    def _cuts(self, coef: torch.Tensor, eps: float
              ) -> list[tuple[np.ndarray, float, int | None]]:
        """The violated cuts at ``coef``, as (a ``(m,)``, level, the mass cut's sample)
        meaning a·coef ≥ level: the least dissipated power's, and the mass matrix's at the
        worst of the samples that gave mass cuts before. Any violated cut serves (the loop
        ends at the constrained minimiser whichever it adds), so every sample's mass
        matrix is asked only when neither finds one: mostly the refit's final check."""
        c = coef.numpy(force=True).astype(np.float64)
        power = self._power_cut(c)
        hot = self.__dict__.get("_hot_index")
        mass = None if hot is None else self._mass_cut(c, eps, hot)
        if mass is None and power is None:
            mass = self._mass_cut(c, eps, None)
        return [cut for cut in (mass, power) if cut is not None]

    def _mass_cut(self, c: np.ndarray, eps: float, pick: torch.Tensor | None):
        """The cut at the sample of least λ_min(M) below ε among the samples ``pick``
        (None: all of them), or None."""
        arrays = self._numpy()
        if not len(self.kinetic):
            return None
        ck = c[arrays["kinetic"]]
        if pick is not None:
            samples, rows = self._hot_rows(pick)
            upper = rows @ ck                                   # (n(n+1)/2, h)
        else:
            samples = None
            tri = self._entries()[0]
            upper = (tri @ torch.from_numpy(ck).to(tri.dtype)).numpy(force=True).reshape(
                -1, self.H.shape[0])
        n = self.H.shape[-1]
        level = eps * (1 - 1e-9)
        if _certified(upper, n, level):
            return None
        lam = _least_eigenvalues(upper, n)
        s = int(np.argmin(lam))
        low = float(lam[s])
        if samples is not None:
            s = int(samples[s])
        if low >= level and low > 0:
            return None
        Hs = arrays["H"][s].reshape(-1, n * n)                  # (k, n²)
        v = _least_eigenvector((ck @ Hs).reshape(n, n))
        a = np.zeros(c.size)
        a[arrays["kinetic"]] = Hs @ np.outer(v, v).reshape(-1)
        # a little above ε, so rounding leaves the re-solved point admissible
        return a, eps * (1 + 1e-6) if eps > 0 else 1e-12, s

    def _power_cut(self, c: np.ndarray):
        """The cut at the sample of least dissipated power, when it is below 0, or None."""
        P = self._numpy()["P"]
        if not P.shape[1]:
            return None
        pw = P @ c[self.p:self.p + P.shape[1]]
        s = int(np.argmin(pw))
        if not float(pw[s]) < -1e-9 * float(np.abs(pw).max()):
            return None
        a = np.zeros(c.size)
        a[self.p:self.p + P.shape[1]] = P[s]
        return a, 0.0, None
