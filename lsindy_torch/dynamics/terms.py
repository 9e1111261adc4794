"""The equations of motion of a set of terms, linear in their coefficients, for integrators
that carry many coefficient sets at once.

:class:`TermDynamics` gives, for selected Lagrangian terms φ_k and Rayleigh terms ψ_j, the
mass matrix M = Σ c_k ∂²φ_k/∂q̇² and the force Σ c_k (∂φ_k/∂q − (∂²φ_k/∂q̇∂q) q̇) −
Σ e_j ∂ψ_j/∂q̇ for any coefficients, one set per block of states (:meth:`TermDynamics.bind`):
the output-error refinement's RK4 over its difference members
(``identification/output_error.py``) and the cross-validated rollouts over their folds
(``identification/cv_rollout.py``). :func:`spd_solve_columns` solves the small batched
systems M q̈ = f in elementwise ops.
"""
from __future__ import annotations

import functools
from typing import Sequence

import sympy as sp
import torch

from ..library.base import sympy_to_torch
from ..library.symbols import coordinate_symbols
from .model import euler_lagrange_exprs

__all__ = ["TermDynamics", "spd_solve_columns"]


class TermDynamics:
    """The equations of motion of selected terms, linear in their coefficients: for
    Lagrangian terms φ_k the mass contributions M_k = ∂²φ_k/∂q̇² ``(n, n)`` and forces
    ∂φ_k/∂q − (∂²φ_k/∂q̇∂q) q̇ ``(n,)``, for Rayleigh terms ψ_j the force −∂ψ_j/∂q̇, so
    that M = Σ c_k M_k and the force is Σ c_k f_k (+ the force library's Σ F_j f_j).

    Every entry is written out as a sum of monomials in a few base functions (q, q̇,
    sin q, cos q and any other function of the state, e.g. the sign of a rate) with
    constant weights (:class:`_MonomialPlan`): an evaluation is then the distinct monomials
    once (a power table, one gather, one product) and one matrix product with the
    coefficients folded into the weights (:meth:`bind`, once per integration). Entries
    that are not such sums (a user's own expressions) fall back to one compiled function
    per entry (:class:`_Compiled`)."""

    def __init__(self, lagrangian_exprs: Sequence[sp.Expr], rayleigh_exprs: Sequence[sp.Expr],
                 coordinates: Sequence[str]):
        self.n = len(coordinates)
        self.p, self.h = len(lagrangian_exprs), len(rayleigh_exprs)
        self.coordinates = tuple(coordinates)
        # per term its entries: the mass (n²) then the force (n) of each Lagrangian term,
        # zero mass and the force of each Rayleigh term
        self._terms = ([(sp.sympify(e), False) for e in lagrangian_exprs]
                       + [(sp.sympify(e), True) for e in rayleigh_exprs])
        self._plan = _MonomialPlan.build(self._terms, self.coordinates)
        self._slow = None
        if self._plan is None:
            self._slow = self._compiled()

    @property
    def exprs(self) -> tuple[list[sp.Expr], list[sp.Expr]]:
        """The Lagrangian and the Rayleigh terms, as given (sympified)."""
        return ([e for e, rayleigh in self._terms if not rayleigh],
                [e for e, rayleigh in self._terms if rayleigh])

    def _compiled(self) -> "tuple[_Compiled, _Compiled]":
        n = self.n
        entries = [_term_entries(e, rayleigh, self.coordinates) for e, rayleigh in self._terms]
        mass = [v for k, got in enumerate(entries) if k < self.p for v in got[:n * n]]
        force = [v for got in entries for v in got[n * n:]]
        return (_Compiled(mass, self.coordinates, n * n), _Compiled(force, self.coordinates, n))

    def reference(self, q: torch.Tensor, qd: torch.Tensor, coef: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """M and force as :meth:`__call__`, by one compiled function per entry (the
        fallback; the tests' reference for the monomial plan)."""
        B, n = q.shape
        coef = coef.expand(B, -1)
        mass, force = self._slow or self._compiled()
        M = mass.contract(q, qd, coef[:, :self.p]).reshape(B, n, n)
        return M, force.contract(q, qd, coef)

    def bind(self, coef: torch.Tensor, members: int, out: torch.Tensor | None = None):
        """``z ↦ entries``, in rows: ``z`` ``(2n, members)`` the states (q, then q̇, a row
        each), ``coef`` ``(R, p + h)`` one coefficient set per consecutive block of
        ``members // R`` members; the entries ``(n² + n, members)`` are M row-major, then
        the force. Where ``out`` (contiguous) is given, every call writes them there and
        returns it (an integrator's one buffer, whose row views it makes once); else each
        call's entries are a new tensor. The function's ``state``: a buffer ``(2n,
        members)`` that a call on it reads in place, without a copy (None: none)."""
        n = self.n
        if self._plan is None:
            full = coef.repeat_interleave(members // coef.shape[0], dim=0)

            def slow(z):
                M, f = self.reference(z[:n].T, z[n:].T, full)
                got = torch.cat([M.reshape(-1, n * n), f], dim=-1).T
                return got.contiguous() if out is None else out.copy_(got)
            slow.state = None
            return slow
        return self._plan.bind(coef, members, n, out)

    def __call__(self, q: torch.Tensor, qd: torch.Tensor, coef: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """M ``(B, n, n)`` and force ``(B, n)`` at states ``q, qd`` ``(B, n)`` for
        coefficients ``coef`` ``(p + h,)`` or one set per state ``(B, p + h)`` (Lagrangian,
        then Rayleigh terms)."""
        B, n = q.shape
        coef = coef.reshape(-1, self.p + self.h)
        out = self.bind(coef, B)(torch.cat([q, qd], dim=-1).T).T
        return out[:, :n * n].reshape(B, n, n), out[:, n * n:]


class _MonomialPlan:
    """Entries ``e_ks`` (term k, slot s) as Σ_j A_kjs φ_j(q, q̇) over distinct monomials φ_j
    of base functions: the coordinates q and rates q̇, sin q and cos q, and any other
    function of the state found (evaluated by one compiled function)."""

    def __init__(self, A, factors, degree, trig, direct, compiled, n_extra):
        self.A = A                # (K, J, E) constant weights
        self.factors = factors    # (J, L) indices into the power table (0: the constant 1)
        self.degree = degree      # the highest power of a base function
        self.trig = trig          # (first, stop) of the coordinates whose sin, cos are used
        # the other base functions: |s| and sign(s) of a coordinate or rate s as one op on
        # its row (the damping laws' Coulomb and drag terms): (row, op, state row) each;
        # the rest by one compiled function: (their rows, (q, q̇) rows ↦ theirs) or None
        self.direct, self.compiled = direct, compiled
        self.n_extra = n_extra

    @classmethod
    def build(cls, terms: Sequence[tuple[sp.Expr, bool]], coordinates: tuple[str, ...]
              ) -> "_MonomialPlan | None":
        """The plan of ``terms`` ((expression, is Rayleigh) each, its entries
        :func:`_term_entries`), or None when some entry is not a polynomial in base
        functions."""
        q, qd = coordinate_symbols(coordinates)
        n = len(q)
        column = {s: i for i, s in enumerate((*q, *qd))}
        extras: list[sp.Expr] = []

        def base_index(b: sp.Expr) -> int:
            # columns: q (n), q̇ (n), sin q (n), cos q (n), the others
            if b in column:
                return column[b]
            if isinstance(b, (sp.sin, sp.cos)) and b.args[0] in column \
                    and column[b.args[0]] < n:
                return (2 if isinstance(b, sp.sin) else 3) * n + column[b.args[0]]
            if b not in extras:
                extras.append(b)
            return 4 * n + extras.index(b)

        monomials: dict[tuple, int] = {}
        weights: list[tuple[int, int, int, float]] = []
        E = n * n + n
        for k, (e, rayleigh) in enumerate(terms):
            parsed = _term_monomials(e, rayleigh, coordinates)
            if parsed is None:
                return None
            for s, c, factors in parsed:
                key = tuple(sorted((base_index(b), p) for b, p in factors))
                j = monomials.setdefault(key, len(monomials))
                weights.append((k, j, s, c))
        if not monomials:
            monomials[()] = 0
        K = len(terms)
        A = torch.zeros(K, len(monomials), E, dtype=torch.float64)
        for k, j, s, c in weights:
            A[k, j, s] += c
        degree = max((p for key in monomials for _, p in key), default=1)
        width = 4 * n + len(extras)
        L = max((len(key) for key in monomials), default=0)
        factors = torch.zeros(len(monomials), max(L, 1), dtype=torch.long)
        for key, j in monomials.items():
            for m, (i, p) in enumerate(key):
                factors[j, m] = 1 + (p - 1) * width + i
        used = [(i - 2 * n) % n for key in monomials for i, _ in key if 2 * n <= i < 4 * n]
        # the sines and cosines of only the coordinates used (one op on their rows)
        trig = (min(used), max(used) + 1) if used else None
        ops = {sp.Abs: torch.abs, sp.sign: torch.sign}
        direct = [(j, ops[e.func], column[e.args[0]]) for j, e in enumerate(extras)
                  if e.func in ops and e.args[0] in column]
        rest = sorted(set(range(len(extras))) - {j for j, _, _ in direct})
        compiled = ((torch.as_tensor(rest, dtype=torch.long),
                     _rows_function([extras[j] for j in rest], coordinates)) if rest else None)
        return cls(A, factors, degree, trig, direct, compiled, len(extras))

    def bind(self, coef: torch.Tensor, members: int, n: int,
             out: torch.Tensor | None = None):
        """:meth:`TermDynamics.bind`, in rows: the weights with the coefficients folded in
        ``(R, E, J)``, and a buffer for the power table ``(1 + width · degree, members)``
        (the constant 1, then the base functions to the powers 1..degree, each block
        ``width = 4n + extras`` rows), its views made once. Every base function, monomial
        and entry is a contiguous row of the batch, so that each op runs on contiguous
        memory, and a call is a few ops on the whole batch."""
        R = coef.shape[0]
        per = members // R
        dev, dtype = coef.device, coef.dtype
        K, J, E = self.A.shape
        WT = (coef @ self.A.to(dev, dtype).reshape(K, J * E)).reshape(R, J, E).transpose(1, 2)
        WT = WT.contiguous()                                           # (R, E, J)
        WT0 = WT[0]
        factors = self.factors.to(dev).reshape(-1)
        L = self.factors.shape[1]
        width = 4 * n + self.n_extra
        buf = torch.zeros(1 + width * self.degree, members, dtype=dtype, device=dev)
        buf[0] = 1.0
        z_v, q_v = buf[1:1 + 2 * n], buf[1:1 + n]
        sin_v, cos_v = buf[1 + 2 * n:1 + 3 * n], buf[1 + 3 * n:1 + 4 * n]
        extra_v = buf[1 + 4 * n:1 + width]
        powers = [buf[1 + e * width:1 + (e + 1) * width] for e in range(self.degree)]
        # every view and buffer of a call made here: at a few hundred members a call
        # costs mostly its ops' overhead, at thousands the memory it allocates
        trig = None if self.trig is None else tuple(
            v[self.trig[0]:self.trig[1]] for v in (q_v, sin_v, cos_v))
        direct = [(op, z_v[i], extra_v[j]) for j, op, i in self.direct]
        rest, extra_fn = self.compiled or (None, None)
        rest = None if rest is None else rest.to(dev)
        gathered = buf.new_empty(J * L, members)
        phi = gathered if L == 1 else buf.new_empty(J, members)
        by_factor = gathered.view(J, L, members)
        blocks = None if R == 1 else buf.new_empty(R, E, per)
        phi_blocks = phi.view(J, R, per).transpose(0, 1)                  # (R, J, per)
        out_blocks = None if out is None else out.view(E, R, per).transpose(0, 1)

        def evaluate(z: torch.Tensor) -> torch.Tensor:
            if z is not z_v:
                z_v.copy_(z)
            if trig is not None:
                torch.sin(trig[0], out=trig[1])
                torch.cos(trig[0], out=trig[2])
            for op, src, dst in direct:
                op(src, out=dst)
            if extra_fn is not None:
                extra_v.index_copy_(0, rest, torch.stack(extra_fn(*z_v.unbind(0)), dim=0))
            for e in range(1, len(powers)):
                torch.mul(powers[e - 1], powers[0], out=powers[e])
            torch.index_select(buf, 0, factors, out=gathered)
            if L > 1:
                torch.prod(by_factor, 1, out=phi)
            if R == 1:
                return WT0 @ phi if out is None else torch.mm(WT0, phi, out=out)
            torch.bmm(WT, phi_blocks, out=blocks)                         # (R, E, per)
            if out is None:
                return blocks.transpose(0, 1).reshape(E, members)
            out_blocks.copy_(blocks)
            return out
        evaluate.state = z_v  # a state written here (an integrator's stage) is not copied
        return evaluate


@functools.lru_cache(maxsize=None)
def _term_entries(expr: sp.Expr, rayleigh: bool, coordinates: tuple[str, ...]
                  ) -> tuple[sp.Expr, ...]:
    """The n² + n entries of one term: M row-major then the force (a Rayleigh term: zero
    mass). Cached per term: the output-error trials build the equations of many unions of
    the same library's terms."""
    n = len(coordinates)
    if rayleigh:
        return (sp.Integer(0),) * (n * n) + tuple(
            euler_lagrange_exprs(sp.Integer(0), expr, coordinates)[1])
    mass, force = euler_lagrange_exprs(expr, sp.Integer(0), coordinates)
    return (*mass, *force)


@functools.lru_cache(maxsize=None)
def _term_monomials(expr: sp.Expr, rayleigh: bool, coordinates: tuple[str, ...]
                    ) -> tuple[tuple[int, float, tuple[tuple[sp.Expr, int], ...]], ...] | None:
    """One term's entries (:func:`_term_entries`) as sums of monomials in base functions:
    (entry slot, weight, ((base function, power), ...)) per monomial; None when some entry
    is not such a sum. A base function is a coordinate or rate, sin or cos of a
    coordinate, or another function of the state alone (not a sum, product, power or
    constant)."""
    q, qd = coordinate_symbols(coordinates)
    states = set(q) | set(qd)
    out = []
    for s, e in enumerate(_term_entries(expr, rayleigh, coordinates)):
        e = sp.expand(e)
        if e == 0:
            continue
        for term in sp.Add.make_args(e):
            c, rest = term.as_coeff_Mul()
            if not c.is_Number or not c.is_real:
                return None
            factors = []
            for b, p in ({} if rest == 1 else rest.as_powers_dict()).items():
                if not (p.is_Integer and p > 0):
                    return None
                if b not in states and (b.is_Add or b.is_Mul or b.is_Pow or b.is_number
                                        or not b.free_symbols or not b.free_symbols <= states):
                    return None
                factors.append((b, int(p)))
            out.append((s, float(c), tuple(factors)))
    return tuple(out)


def _rows_function(exprs: Sequence[sp.Expr], coordinates: Sequence[str]):
    """``(q_1, …, q_n, q̇_1, …, q̇_n) ↦ [e(q, q̇) for e in exprs]``, each a row ``(B,)`` (as
    :func:`~lsindy_torch.library.base.sympy_to_torch` compiles them, constants broadcast)."""
    q, qd = coordinate_symbols(coordinates)
    f = sympy_to_torch(exprs, coordinates)
    n = len(q)

    def rows(*cols: torch.Tensor) -> list[torch.Tensor]:
        return list(f(torch.stack(cols[:n], dim=-1), torch.stack(cols[n:], dim=-1)).unbind(-1))
    return rows


class _Compiled:
    """Σ_k c_k e_k(q, q̇) for expressions ``e`` listed term by term, ``per`` entries a term:
    the constant entries as one weighted sum, the others compiled once."""

    def __init__(self, exprs: Sequence[sp.Expr], coordinates: Sequence[str], per: int):
        self.per = per
        const = [i for i, e in enumerate(exprs) if sp.sympify(e).is_number and e != 0]
        varying = [i for i, e in enumerate(exprs) if not sp.sympify(e).is_number]
        as_long = lambda v: torch.as_tensor(v, dtype=torch.long)
        # (term, entry within the term) of every constant and every varying entry
        self.c_term, self.c_pos = as_long([i // per for i in const]), as_long([i % per for i in const])
        self.c_val = torch.as_tensor([float(exprs[i]) for i in const], dtype=torch.float64)
        self.v_term, self.v_pos = (as_long([i // per for i in varying]),
                                   as_long([i % per for i in varying]))
        self._fn = sympy_to_torch([exprs[i] for i in varying], coordinates) if varying else None

    def contract(self, q: torch.Tensor, qd: torch.Tensor, coef: torch.Tensor) -> torch.Tensor:
        """``(B, per)``: Σ_k coef_bk e_k(q_b, q̇_b) for ``coef`` ``(B, K)``."""
        out = q.new_zeros(q.shape[0], self.per)
        dev = q.device
        if self.c_term.numel():
            out = out.index_add(1, self.c_pos.to(dev),
                                coef[:, self.c_term.to(dev)] * self.c_val.to(dev, q.dtype))
        if self._fn is not None:
            out = out.index_add(1, self.v_pos.to(dev),
                                coef[:, self.v_term.to(dev)] * self._fn(q, qd))
        return out


def spd_solve_columns(m: Sequence[torch.Tensor], b: Sequence[torch.Tensor],
                      out: Sequence[torch.Tensor] | None = None) -> list[torch.Tensor]:
    """M⁻¹ f for a mass matrix M (symmetric positive definite, so no pivoting) by Gaussian
    elimination in elementwise ops, on columns: ``m`` the n² entries of M row-major, ``b``
    the n of f, each ``(B,)``; returns the n columns of the solution. On the tiny batched
    systems of the integrator (2100 of 2 × 2 a call) ``torch.linalg.solve`` took about
    130 µs here, elementwise ops about 40 µs. ``addcmul`` does a multiply
    and a subtraction in one op (the systems are small: the ops' count is the cost).
    ``out``: n rows ``(B,)`` the solution is written into (the last op of each)."""
    n = len(b)
    A = [[m[i * n + j] for j in range(n)] for i in range(n)]
    b = list(b)
    for k in range(n):
        for i in range(k + 1, n):
            w = A[i][k] / A[k][k]
            for j in range(k + 1, n):
                A[i][j] = torch.addcmul(A[i][j], w, A[k][j], value=-1.0)
            b[i] = torch.addcmul(b[i], w, b[k], value=-1.0)
    x = [None] * n
    for i in reversed(range(n)):
        acc = b[i]
        for j in range(i + 1, n):
            acc = torch.addcmul(acc, A[i][j], x[j], value=-1.0)
        x[i] = acc / A[i][i] if out is None else torch.div(acc, A[i][i], out=out[i])
    return x
