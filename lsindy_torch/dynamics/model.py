"""The learned model: L = Σ c_k φ_k, D = Σ e_j ψ_j, and the forward dynamics they imply.

Forward dynamics (EL form d/dt ∂L/∂q̇ − ∂L/∂q + ∂D/∂q̇ = τ + Q_F)::

    q̈ = M(q, q̇)⁻¹ (τ + Q_F + ∂L/∂q − N(q, q̇) q̇ − ∂D/∂q̇),   M = ∂²L/∂q̇²,  N = ∂²L/∂q̇∂q

with Q_F = Σ_j F_j f_j(q, q̇, u, t) the learned generalised forces of an optional
:class:`~lsindy_torch.library.forces.ForceLibrary` (inputs with unknown gains, added effects).
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp
import torch
from torch import nn

from ..library.base import Library, sympy_to_torch
from ..library.forces import TIME, ForceLibrary
from ..library.symbols import coordinate_symbols, to_latex
from ..regression.euler_lagrange import lagrangian_columns, rayleigh_columns

__all__ = ["LagrangianModel", "SingularMassMatrixError", "CompiledDynamics",
           "euler_lagrange_exprs"]


class SingularMassMatrixError(ValueError):
    """The learned mass matrix ∂²L/∂q̇² is singular or indefinite at some state."""


def _round_expr(expr: sp.Expr, digits: int | None) -> sp.Expr:
    if digits is None:
        return expr
    # Round the value (to `digits` significant decimal digits), keep full binary precision:
    # a low-precision Float would print rounded but evaluate to something else.
    return expr.xreplace({n: sp.Float(float(f"{float(n):.{digits}g}"))
                          for n in expr.atoms(sp.Number) if not n.is_Integer})


class LagrangianModel(nn.Module):
    """Coefficients ``C`` ``(p,)``, ``E`` ``(h,)`` and ``F`` ``(k,)`` as ``nn.Parameter``s
    over a Lagrangian, a Rayleigh and an (optional) generalised-force library.

    ``forward(q, qd, tau=None, check=True, u=None, t=None) -> qdd`` with ``q, qd, tau:
    (N, n)``, ``u`` ``(N, n_u)`` the input signals and ``t`` ``(N,)`` or a scalar (only
    needed when force terms use them).
    """

    def __init__(self, lagrangian: Library, rayleigh: Library | None = None,
                 C: torch.Tensor | Sequence[float] | None = None,
                 E: torch.Tensor | Sequence[float] | None = None, dtype=torch.float64,
                 forces: ForceLibrary | None = None,
                 F: torch.Tensor | Sequence[float] | None = None):
        super().__init__()
        self.lagrangian_library = lagrangian
        self.rayleigh_library = rayleigh
        self.force_library = forces if forces is not None and len(forces) else None
        h = len(rayleigh) if rayleigh is not None else 0
        k = len(self.force_library) if self.force_library is not None else 0
        as_t = lambda v, size: (torch.zeros(size, dtype=dtype) if v is None
                                else torch.as_tensor(v, dtype=dtype))
        C, E, F = as_t(C, len(lagrangian)), as_t(E, h), as_t(F, k)
        if C.shape != (len(lagrangian),) or E.shape != (h,) or F.shape != (k,):
            raise ValueError(f"LagrangianModel: C, E, F have shapes {tuple(C.shape)}, "
                             f"{tuple(E.shape)}, {tuple(F.shape)}; libraries have "
                             f"{len(lagrangian)}, {h} and {k} terms")
        self.C = nn.Parameter(C.clone())
        self.E = nn.Parameter(E.clone())
        self.F = nn.Parameter(F.clone())

    # ---- names and symbolic views -------------------------------------------------------
    @property
    def coordinates(self) -> tuple[str, ...]:
        return self.lagrangian_library.coordinates

    @property
    def lagrangian_names(self) -> list[str]:
        return self.lagrangian_library.names

    @property
    def dissipation_names(self) -> list[str]:
        return self.rayleigh_library.names if self.rayleigh_library is not None else []

    def lagrangian_terms(self, tol: float = 0.0) -> dict[str, float]:
        """{term name: coefficient} of the nonzero (|c| > tol) Lagrangian terms."""
        return {n: float(c) for n, c in zip(self.lagrangian_names, self.C.detach()) if abs(c) > tol}

    def dissipation_terms(self, tol: float = 0.0) -> dict[str, float]:
        return {n: float(c) for n, c in zip(self.dissipation_names, self.E.detach()) if abs(c) > tol}

    @property
    def force_names(self) -> list[str]:
        return self.force_library.names if self.force_library is not None else []

    def force_terms(self, tol: float = 0.0) -> dict[str, float]:
        """{``"<expr> @ <coordinate>"``: coefficient} of the nonzero force terms."""
        return {n: float(c) for n, c in zip(self.force_names, self.F.detach()) if abs(c) > tol}

    def force_exprs(self, digits: int | None = 4) -> list[sp.Expr]:
        """The learned generalised force Q_F on each coordinate, as sympy."""
        if self.force_library is None:
            return [sp.Integer(0)] * len(self.coordinates)
        return [_round_expr(e, digits) for e in
                self.force_library.expressions_per_coordinate(self.F.detach().tolist())]

    def lagrangian_expr(self, digits: int | None = 4) -> sp.Expr:
        """Learned L as a sympy expression, coefficients rounded to ``digits`` significant."""
        return _round_expr(sp.Add(*[sp.Float(float(c)) * e for c, e in zip(
            self.C.detach(), self.lagrangian_library.exprs) if c != 0]), digits)

    def dissipation_expr(self, digits: int | None = 4) -> sp.Expr:
        if self.rayleigh_library is None:
            return sp.Integer(0)
        return _round_expr(sp.Add(*[sp.Float(float(c)) * e for c, e in zip(
            self.E.detach(), self.rayleigh_library.exprs) if c != 0]), digits)

    def latex(self, digits: int = 4) -> dict[str, str]:
        out = {"lagrangian": to_latex(self.lagrangian_expr(digits), self.coordinates),
               "dissipation": to_latex(self.dissipation_expr(digits), self.coordinates)}
        if self.force_library is not None:
            out["forces"] = [to_latex(e, self.coordinates) for e in self.force_exprs(digits)]
        return out

    # ---- dynamics -----------------------------------------------------------------------
    def lagrangian(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``(N,)`` values of L."""
        return self.lagrangian_library(q, qd) @ self.C

    def dissipation(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        if self.rayleigh_library is None or not len(self.rayleigh_library):
            return torch.zeros_like(qd[..., 0])
        return self.rayleigh_library(q, qd) @ self.E

    def mass_and_force(self, q: torch.Tensor, qd: torch.Tensor):
        """M ``(N, n, n)``, and the force ``∂L/∂q − N q̇ − ∂D/∂q̇`` ``(N, n)``.

        From the Euler–Lagrange columns of the library (its own fast form where it has one),
        since ``EL(L) = d/dt ∂L/∂q̇ − ∂L/∂q = M q̈ + N q̇ − ∂L/∂q`` is affine in q̈: at q̈ = 0
        it is minus the force, at q̈ = e_j that plus column j of M; the n + 1 accelerations
        go through as one batch. (``torch.func.grad`` instead would load all of
        torch._dynamo on its first call, see lsindy_torch.lean_torch.)"""
        N, n = q.shape
        accel = torch.cat([torch.zeros(1, n), torch.eye(n)]).to(q)  # (n + 1, n)
        EL = lagrangian_columns(self.lagrangian_library, q.repeat(n + 1, 1), qd.repeat(n + 1, 1),
                                accel.repeat_interleave(N, dim=0)) @ self.C
        EL = EL.reshape(n + 1, N, n)
        M = (EL[1:] - EL[0]).permute(1, 2, 0)  # (N, i, j): q̈ = e_j gives column j
        force = -EL[0]
        if self.rayleigh_library is not None and len(self.rayleigh_library):
            force = force - rayleigh_columns(self.rayleigh_library, q, qd) @ self.E
        return M, force

    def mass_matrix(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``(N, n, n)`` learned mass matrix ∂²L/∂q̇²."""
        return self.mass_and_force(q, qd)[0]

    def check_mass_matrix(self, q: torch.Tensor, qd: torch.Tensor, rtol: float = 1e-10) -> None:
        """Raise :class:`SingularMassMatrixError` unless M is positive definite at every state."""
        M = self.mass_matrix(q, qd).detach()
        self._check(M, q, rtol)

    @staticmethod
    def check_mass_matrices(M: torch.Tensor, q: torch.Tensor, rtol: float = 1e-10) -> None:
        """Raise :class:`SingularMassMatrixError` unless every mass matrix of ``M``
        ``(N, n, n)`` (at the states ``q`` ``(N, n)``) is positive definite: its smallest
        eigenvalue above ``rtol`` times the largest magnitude in the batch."""
        LagrangianModel._check(M, q, rtol)

    @staticmethod
    def _check(M: torch.Tensor, q: torch.Tensor, rtol: float = 1e-10) -> None:
        eig = torch.linalg.eigvalsh(0.5 * (M + M.transpose(-1, -2)))
        scale = eig.abs().amax().clamp_min(torch.finfo(M.dtype).tiny)
        bad = eig[..., 0] <= rtol * scale
        if bool(bad.any()):
            i = int(torch.nonzero(bad)[0])
            kind = "singular" if eig[i, 0].abs() <= rtol * scale else "indefinite"
            raise SingularMassMatrixError(
                f"learned mass matrix ∂²L/∂q̇² is {kind} at sample {i} (q = "
                f"{q[i].tolist()}): eigenvalues {eig[i].tolist()}; the learned Lagrangian "
                f"does not define a forward dynamics there")

    def compile(self) -> "CompiledDynamics":
        """The forward dynamics of the current coefficients as a few torch ops: M and the
        force are derived once with sympy from the (sparse) learned L and D. For rollouts,
        where the model is evaluated thousands of times on small batches; it does not follow
        later changes of C and E."""
        inputs = self.force_library.inputs if self.force_library is not None else ()
        return CompiledDynamics(self.lagrangian_expr(None), self.dissipation_expr(None),
                                self.coordinates, self.force_exprs(None), inputs)

    def applied_force(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor | None = None,
                      t: torch.Tensor | None = None) -> torch.Tensor | None:
        """Q_F ``(N, n)`` of the force library, or None without one."""
        if self.force_library is None:
            return None
        t = None if t is None else torch.as_tensor(t, dtype=q.dtype, device=q.device)
        return self.force_library.generalised_force(self.F, q, qd, u, t)

    def forward(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor | None = None,
                check: bool = True, u: torch.Tensor | None = None,
                t: torch.Tensor | None = None) -> torch.Tensor:
        M, force = self.mass_and_force(q, qd)
        if tau is not None:
            force = force + tau
        applied = self.applied_force(q, qd, u, t)
        if applied is not None:
            force = force + applied
        if check:
            self._check(M.detach(), q)
        return torch.linalg.solve(M, force.unsqueeze(-1)).squeeze(-1)


def euler_lagrange_exprs(lagrangian: sp.Expr, dissipation: sp.Expr, coordinates
                         ) -> tuple[list[sp.Expr], list[sp.Expr]]:
    """The mass matrix M = ∂²L/∂q̇² (row-major, n² entries) and the force
    ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂D/∂q̇ (n entries) of sympy L and D in the coordinate symbols."""
    q, qd = coordinate_symbols(coordinates)
    n = len(q)
    mass = [sp.diff(lagrangian, qd[i], qd[j]) for i in range(n) for j in range(n)]
    force = [sp.diff(lagrangian, q[i])
             - sum(sp.diff(lagrangian, qd[i], q[j]) * qd[j] for j in range(n))
             - sp.diff(dissipation, qd[i]) for i in range(n)]
    return mass, force


class CompiledDynamics:
    """q̈ = M⁻¹(τ + Q_F + ∂L/∂q − N q̇ − ∂D/∂q̇) from sympy L, D and Q_F, compiled once.

    Same call as :meth:`LagrangianModel.forward`: ``(q, qd, tau=None, check=True, u=None,
    t=None) -> qdd``, all ``(N, n)``; ``mass_matrix(q, qd) -> (N, n, n)``. ``applied`` is
    the per-coordinate generalised force Q_F in the coordinate, input and time symbols.
    """

    def __init__(self, lagrangian: sp.Expr, dissipation: sp.Expr, coordinates,
                 applied: Sequence[sp.Expr] | None = None, inputs: Sequence[str] = ()):
        self.coordinates = tuple(coordinates)
        n = len(self.coordinates)
        M, force = euler_lagrange_exprs(lagrangian, dissipation, self.coordinates)
        applied = list(applied) if applied is not None else [sp.Integer(0)] * n
        force = [f + a for f, a in zip(force, applied)]
        self.n = n
        self.inputs = tuple(inputs)
        extra = (*(sp.Symbol(name, real=True) for name in self.inputs), TIME)
        self.uses_inputs = any(sp.sympify(e).free_symbols & set(extra[:-1]) for e in applied)
        self._M = sympy_to_torch(M, self.coordinates)
        self._force = sympy_to_torch(force, self.coordinates, extra=extra)

    def mass_matrix(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        return self._M(q, qd).reshape(*q.shape[:-1], self.n, self.n)

    def check_mass_matrix(self, q: torch.Tensor, qd: torch.Tensor, rtol: float = 1e-10) -> None:
        LagrangianModel._check(self.mass_matrix(q, qd), q, rtol)

    def __call__(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor | None = None,
                 check: bool = True, u: torch.Tensor | None = None,
                 t: torch.Tensor | None = None) -> torch.Tensor:
        M = self.mass_matrix(q, qd)
        batch = q.shape[:-1]
        if u is None and self.uses_inputs:
            raise ValueError(f"the learned forces use inputs {list(self.inputs)}: give u")
        u_cols = ([] if not self.inputs else
                  (torch.zeros(*batch, len(self.inputs), dtype=q.dtype) if u is None
                   else torch.as_tensor(u, dtype=q.dtype).expand(*batch, len(self.inputs))
                   ).unbind(-1))
        t_col = torch.as_tensor(0.0 if t is None else t, dtype=q.dtype).expand(batch)
        force = self._force(q, qd, *u_cols, t_col)
        if tau is not None:
            force = force + tau
        if check:
            LagrangianModel._check(M, q)
        return torch.linalg.solve(M, force.unsqueeze(-1)).squeeze(-1)
