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


def _solve_spd(A: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cholesky factor L of A (jittered when A is only semidefinite) and A⁻¹ rhs."""
    jitter = 0.0
    scale = max(float(np.trace(A)) / max(A.shape[0], 1), 1e-300)
    for _ in range(8):
        try:
            Lc = np.linalg.cholesky(A + jitter * np.eye(A.shape[0]))
            break
        except np.linalg.LinAlgError:
            jitter = scale * (1e-13 if jitter == 0 else 100 * jitter / scale)
    else:
        raise np.linalg.LinAlgError("not positive semidefinite")
    y = np.linalg.solve(Lc, rhs)
    return Lc, np.linalg.solve(Lc.T, y)


def constrained_lstsq(G: np.ndarray, b: np.ndarray, A: np.ndarray, h: np.ndarray
                      ) -> np.ndarray | None:
    """argmin ½xᵀGx − bᵀx subject to A x ≥ h, or None when the constraints are infeasible.

    With G = LLᵀ and w = Lᵀ(x − x₀), x₀ = G⁻¹b, the problem is the least-distance problem
    min ‖w‖ s.t. E w ≥ f (E = A L⁻ᵀ, f = h − A x₀), whose solution is w = −r_{1:c}/r_{c+1}
    with r the residual of the non-negative least squares ‖[Eᵀ; fᵀ] u − e_{c+1}‖, u ≥ 0;
    r = 0 means infeasible (Lawson & Hanson, Algorithm LDP)."""
    Lc, x0 = _solve_spd(G, b)
    if A.shape[0] == 0:
        return x0
    E = np.linalg.solve(Lc, A.T).T          # A L⁻ᵀ, (k, c)
    f = h - A @ x0
    if bool(np.all(f <= 0)):
        return x0
    # Row scaling leaves the feasible set alone and keeps the NNLS well balanced.
    norm = np.maximum(np.linalg.norm(E, axis=1), 1e-300)
    E, f = E / norm[:, None], f / norm
    K = np.vstack([E.T, f[None, :]])
    e = np.zeros(K.shape[0])
    e[-1] = 1.0
    u, _ = nnls(K, e, maxiter=50 * K.shape[1] + 100)
    r = K @ u - e
    if not r[-1] < -1e-12:
        return None
    w = -r[:-1] / r[-1]
    return x0 + np.linalg.solve(Lc.T, w)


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
    # the cuts a·coef ≥ level found by the refits, over all m physical coefficients
    _cut_rows: list = field(default_factory=list, repr=False)
    _cut_levels: list = field(default_factory=list, repr=False)

    @classmethod
    def build(cls, segments: Sequence, lagrangian: Library, rayleigh: Library | None,
              m_known: float | None = None, margin: float = MARGIN,
              dtype=torch.float64, device="cpu") -> "Admissibility":
        as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
        q = torch.cat([as_t(s.flat("q")) for s in segments])
        qd = torch.cat([as_t(s.flat("qd")) for s in segments])
        H = velocity_hessians(lagrangian, q, qd)
        kinetic = torch.nonzero(H.abs().amax(dim=(0, 2, 3)) > 0).flatten().tolist()
        H = H[:, kinetic].contiguous()
        if rayleigh is not None and len(rayleigh):
            P = dissipated_power(rayleigh, q, qd)
        else:
            P = torch.zeros(q.shape[0], 0, dtype=dtype, device=device)
        return cls(H, kinetic, P, len(lagrangian), m_known, margin)

    # -- evaluation -------------------------------------------------------------------
    def mass(self, coef: torch.Tensor) -> torch.Tensor:
        """``(N, n, n)``: M(z_s) of physical coefficients ``coef`` ``(m,)``."""
        N, k, n, _ = self.H.shape
        flat = self.__dict__.get("_flat")
        if flat is None:  # (N·n·n, k): one matrix-vector product per evaluation
            flat = self.__dict__["_flat"] = self.H.permute(0, 2, 3, 1).reshape(-1, k)
        return (flat @ coef[self.kinetic].to(self.H.dtype)).reshape(N, n, n)

    def least_eigenvalues(self, coef: torch.Tensor) -> torch.Tensor:
        """``(N,)``: λ_min(M(z_s)), in closed form for one and two coordinates."""
        M = self.mass(coef)
        n = M.shape[-1]
        if n == 1:
            return M[:, 0, 0]
        if n == 2:
            a, b, d = M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]
            return 0.5 * (a + d) - torch.sqrt((0.5 * (a - d)) ** 2 + b ** 2)
        return torch.linalg.eigvalsh(M)[:, 0]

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
        for _ in range(MAX_CUTS):
            # every cut found so far, on any support, is a valid inequality of the set
            A, h = self._pool(J, c0)
            if A is None:
                return None
            try:
                sol = constrained_lstsq(G, b, A, h)
            except np.linalg.LinAlgError:
                return None
            if sol is None:
                return None
            x[idx] = torch.as_tensor(sol, dtype=x.dtype, device=x.device)
            coef = problem.coefficients(x)
            cuts = self._cuts(coef, self.margin * self.reference_mass())
            if not cuts:
                return x.clone()
            self._cut_rows.extend(a for a, _ in cuts)
            self._cut_levels.extend(level for _, level in cuts)
        return None

    def _pool(self, J: torch.Tensor, c0: torch.Tensor):
        """The cut pool on a support: rows ``(c, k)`` and levels ``(c,)`` of (aJ) x ≥
        level − a·c0 (numpy), dropping cuts the support cannot touch; (None, None) when
        one of those is violated (the support is infeasible)."""
        k = J.shape[1]
        if not self._cut_rows:
            return np.zeros((0, k)), np.zeros(0)
        A = torch.stack(self._cut_rows).to(J.dtype)
        rows = A @ J
        h = torch.as_tensor(self._cut_levels, dtype=J.dtype, device=J.device) - A @ c0
        norm = rows.abs().amax(dim=1)
        live = norm > 1e-13 * max(float(norm.max()), 1e-300)
        if bool((~live & (h > 1e-12 * max(float(h.abs().max()), 1e-300))).any()):
            return None, None
        return rows[live].cpu().numpy(), h[live].cpu().numpy()

    def _jacobian(self, problem, idx: torch.Tensor) -> torch.Tensor:
        """``(m, |idx|)``: ∂coef/∂x on the support (scatter, unscale, anchor transform)."""
        m = problem.c_known.numel()
        J = torch.zeros(m, idx.numel(), dtype=problem.b.dtype, device=problem.b.device)
        cols = torch.as_tensor([problem.free_idx[i] for i in idx.tolist()], device=J.device)
        J[cols, torch.arange(idx.numel(), device=J.device)] = 1.0 / problem.scale[idx]
        if problem.transform is not None:
            J = problem.transform.T.to(dtype=J.dtype, device=J.device) @ J
        return J

    def _cuts(self, coef: torch.Tensor, eps: float) -> list[tuple[torch.Tensor, float]]:
        """The violated cuts at ``coef``: the worst sample's mass direction and the worst
        sample's power, as (a ``(m,)``, level) meaning a·coef ≥ level."""
        m = coef.numel()
        cuts = []
        if len(self.kinetic):
            lam = self.least_eigenvalues(coef)
            s = int(torch.argmin(lam))
            if not float(lam[s]) >= eps * (1 - 1e-9) or not float(lam[s]) > 0:
                v = torch.linalg.eigh(self.mass(coef)[s])[1][:, 0]
                a = torch.zeros(m, dtype=coef.dtype, device=coef.device)
                a[self.kinetic] = torch.einsum("i,kij,j->k", v, self.H[s], v).to(coef.dtype)
                # a little above ε, so rounding leaves the re-solved point admissible
                cuts.append((a, eps * (1 + 1e-6) if eps > 0 else 1e-12))
        if self.P.shape[1]:
            pw = self.power(coef)
            s = int(torch.argmin(pw))
            tol = 1e-9 * float(pw.abs().max())
            if float(pw[s]) < -tol:
                a = torch.zeros(m, dtype=coef.dtype, device=coef.device)
                a[self.p:self.p + self.P.shape[1]] = self.P[s].to(coef.dtype)
                cuts.append((a, 0.0))
        return cuts
