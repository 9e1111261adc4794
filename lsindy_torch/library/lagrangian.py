"""Lagrangian candidate libraries built from base functions.

The base functions of a system with coordinates ``q`` (some of them angles) are

* polynomial variables: every non-angle position ``q_i`` (optional) and every velocity ``q̇_i``;
* trigonometric variables: ``sin q_a`` and ``cos q_a`` for every angle coordinate ``q_a``.

A term is a product of a polynomial monomial of degree ``0..poly_order`` and a
trigonometric monomial of degree ``0..trig_order`` (optionally capped by ``total_order``),
which is how the paper's libraries of Figs. 10–13 are made (e.g. the double pendulum:
5 velocity monomials, 14 trig monomials and their 70 products, 89 terms).
"""
from __future__ import annotations

from itertools import combinations_with_replacement
from typing import Sequence

import numpy as np
import sympy as sp
import torch

from .base import Library, jvp, unit_jvps
from .symbols import coordinate_symbols

__all__ = ["PolynomialTrigLibrary", "ConcatLibrary", "library_from_spec"]


def _monomials(n_vars: int, max_degree: int, offset: int, width: int) -> list[np.ndarray]:
    """Exponent rows (length ``width``) of all monomials of degree 0..max_degree in
    variables ``offset..offset+n_vars-1``, graded, in combinations order."""
    rows = []
    for deg in range(max_degree + 1):
        for combo in combinations_with_replacement(range(n_vars), deg):
            row = np.zeros(width, dtype=np.int64)
            for v in combo:
                row[offset + v] += 1
            rows.append(row)
    return rows


def _selector(src: Sequence[int], n_in: int) -> torch.Tensor:
    """0/1 matrix ``S`` ``(n_in, len(src))`` with ``(X @ S)[:, j] = X[:, src[j]]``."""
    S = torch.zeros(n_in, len(src), dtype=torch.float64)
    S[torch.as_tensor(list(src), dtype=torch.long), torch.arange(len(src))] = 1.0
    return S


class PolynomialTrigLibrary(Library):
    """Products of polynomial and trigonometric monomials (see the module docstring).

    ``evaluate(q, qd) -> (N, p)`` for ``q, qd: (N, n)``; the term values are
    ``Π_b B_b(q, q̇)^E[k, b]`` with ``B`` the ``(N, n_base)`` base-function values and ``E``
    the ``(p, n_base)`` exponent matrix, computed as a handful of block tensor ops so that
    nested forward-mode jvps stay cheap.
    """

    def __init__(
        self,
        coordinates: Sequence[str],
        angles: Sequence[bool],
        poly_order: int = 2,
        trig_order: int = 2,
        total_order: int | None = None,
        include_positions: bool = True,
        include_constant: bool = False,
        exponents: np.ndarray | None = None,
    ):
        coordinates = tuple(coordinates)
        angles = tuple(bool(a) for a in angles)
        if len(angles) != len(coordinates):
            raise ValueError(
                f"library: {len(coordinates)} coordinates but {len(angles)} angle flags")
        for key, value in (("poly_order", poly_order), ("trig_order", trig_order)):
            if int(value) != value or value < 0:
                raise ValueError(f"library.{key} must be a non-negative integer, got {value}")
        if poly_order + trig_order < 1:
            raise ValueError("library: poly_order + trig_order must be at least 1")
        if total_order is not None and total_order < 1:
            raise ValueError(f"library.total_order must be at least 1, got {total_order}")
        self.angles = angles
        self.include_positions = include_positions
        self.poly_order, self.trig_order, self.total_order = poly_order, trig_order, total_order
        self.include_constant = include_constant
        q, qd = coordinate_symbols(coordinates)
        self._pos_idx = [i for i, a in enumerate(angles) if not a] if include_positions else []
        self._ang_idx = [i for i, a in enumerate(angles) if a]
        base = [q[i] for i in self._pos_idx] + list(qd)
        base += [sp.sin(q[i]) for i in self._ang_idx] + [sp.cos(q[i]) for i in self._ang_idx]
        self.base_exprs = tuple(base)
        n_poly = len(self._pos_idx) + len(coordinates)
        n_base = len(base)
        if exponents is None:
            exponents = self._enumerate(n_poly, n_base)
        self.exponents = np.asarray(exponents, dtype=np.int64).reshape(-1, n_base)
        exprs = tuple(
            sp.Mul(*[b**int(e) for b, e in zip(base, row) if e]) for row in self.exponents)
        super().__init__(coordinates, exprs)
        # Built eagerly: tensors made lazily inside a torch.func transform would escape it.
        self._plan = self._make_plan()

    def _enumerate(self, n_poly: int, n_base: int) -> np.ndarray:
        poly = _monomials(n_poly, self.poly_order, 0, n_base)
        trig = _monomials(n_base - n_poly, self.trig_order, n_poly, n_base) if self._ang_idx \
            else [np.zeros(n_base, dtype=np.int64)]
        rows = []
        # Paper order: polynomial-only terms, trig-only terms, then their products.
        for group in ("poly", "trig", "mixed"):
            for pr in poly:
                for tr in trig:
                    dp, dt = pr.sum(), tr.sum()
                    kind = "poly" if dt == 0 else ("trig" if dp == 0 else "mixed")
                    if kind != group or (dp == 0 and dt == 0):
                        continue
                    if self.total_order is not None and dp + dt > self.total_order:
                        continue
                    rows.append(pr + tr)
        if self.include_constant:
            rows.insert(0, np.zeros(n_base, dtype=np.int64))
        return np.stack(rows) if rows else np.zeros((0, n_base), dtype=np.int64)

    def velocity_degree(self) -> list[int]:
        """Per term, its total degree in the velocities (2 for a kinetic term q̇_i q̇_j f(q))."""
        n_pos = len(self._pos_idx)
        return [int(v) for v in self.exponents[:, n_pos:n_pos + self.n_dof].sum(axis=1)]

    def _make_plan(self):
        """Evaluation plan: the distinct polynomial and trig monomials, each built from a
        lower-degree parent times one variable, and every term as a (poly, trig) pair.

        Every gather is a product with a 0/1 selection matrix: on CPU a small matmul is
        several times faster than column indexing and is as cheap under forward-mode AD.
        """
        n_poly = len(self._pos_idx) + len(self.coordinates)
        plans, selectors = [], []
        for lo, hi in ((0, n_poly), (n_poly, self.exponents.shape[1])):
            levels: list[list[tuple]] = []  # levels[d-1]: monomials of degree d, in order
            for row in sorted({tuple(r[lo:hi]) for r in self.exponents}, key=sum):
                self._add_monomial(row, levels)
            index = {(0,) * (hi - lo): 0}
            for level in levels:
                for row in level:
                    index[row] = len(index)
            built, level_ops = 1, []
            for level in levels:
                parents, variables = zip(*(self._split(row) for row in level)) if level else ((), ())
                level_ops.append((_selector([index[p] for p in parents], built),
                                  _selector(variables, hi - lo)))
                built += len(level)
            plans.append((level_ops, lo))
            selectors.append(_selector([index[tuple(r[lo:hi])] for r in self.exponents], built))
        return plans, selectors

    @staticmethod
    def _split(row: tuple) -> tuple[tuple, int]:
        """``row`` as (parent monomial, variable): the first variable it contains, removed."""
        var = next(i for i, e in enumerate(row) if e)
        parent = list(row)
        parent[var] -= 1
        return tuple(parent), var

    @staticmethod
    def _add_monomial(row: tuple, levels: list) -> None:
        """Add ``row`` and, recursively, the parents it is built from, grouped by degree."""
        deg = sum(row)
        if deg == 0:
            return
        while len(levels) < deg:
            levels.append([])
        if row in levels[deg - 1]:
            return
        PolynomialTrigLibrary._add_monomial(PolynomialTrigLibrary._split(row)[0], levels)
        levels[deg - 1].append(row)

    @staticmethod
    def _monomial_values(B: torch.Tensor, level_ops) -> torch.Tensor:
        """``(N, m)`` monomials of one variable block ``B`` ``(N, v)``, degree by degree:
        each new column is a lower-degree column times one variable."""
        vals = torch.ones(B.shape[:-1] + (1,), dtype=B.dtype, device=B.device)
        for parent_sel, var_sel in level_ops:
            new = (vals @ parent_sel.to(B)) * (B @ var_sel.to(B))
            vals = torch.cat([vals, new], dim=-1)
        return vals

    def _poly_block(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``(N, m_p)`` polynomial monomials of the non-angle positions and velocities."""
        ((poly_ops, _), _), _ = self._plan
        return self._monomial_values(torch.cat([q[..., self._pos_idx], qd], dim=-1), poly_ops)

    def _trig_block(self, q: torch.Tensor) -> torch.Tensor:
        """``(N, m_t)`` monomials of sin and cos of the angles."""
        (_, (trig_ops, _)), _ = self._plan
        qa = q[..., self._ang_idx]
        return self._monomial_values(torch.cat([torch.sin(qa), torch.cos(qa)], dim=-1), trig_ops)

    def evaluate(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        _, (poly_sel, trig_sel) = self._plan
        P, T = self._poly_block(q, qd), self._trig_block(q)
        return (P @ poly_sel.to(P)) * (T @ trig_sel.to(T))

    def euler_lagrange_columns(self, q: torch.Tensor, qd: torch.Tensor,
                               qdd: torch.Tensor) -> torch.Tensor:
        """``(N, n, p)`` Euler–Lagrange columns by the product rule over the two blocks.

        With φ_k = P_a(q_pos, q̇) · T_b(q_ang) and T independent of q̇::

            EL_i(φ_k) = (d/dt ∂P_a/∂q̇_i − ∂P_a/∂q_i) T_b + ∂P_a/∂q̇_i · dT_b/dt − P_a ∂T_b/∂q_i

        Every derivative is a ``torch.func.jvp`` of a small block (m_p or m_t columns), so the
        p-column products are formed only once per coordinate: several times cheaper than
        nested jvps through the whole library, and equal to them to rounding.
        """

        _, (poly_sel, trig_sel) = self._plan
        Sp, St = poly_sel.to(q), trig_sel.to(q)
        poly, trig = self._poly_block, self._trig_block
        P = poly(q, qd)
        T, dT = jvp(trig, (q,), (qd,))
        Pv, dPv = jvp(lambda q_, qd_: unit_jvps(lambda v: poly(q_, v), qd_), (q, qd), (qd, qdd))
        first = dPv
        if self._pos_idx:  # P depends on q only through the non-angle positions
            first = first - unit_jvps(lambda u: poly(u, qd), q)
        cols = (first @ Sp) * (T @ St) + (Pv @ Sp) * (dT @ St)
        if self._ang_idx:
            cols = cols - (P @ Sp) * (unit_jvps(trig, q) @ St)
        return cols.transpose(0, 1)  # (N, n, p)

    def subset(self, keep: Sequence[int]) -> "PolynomialTrigLibrary":
        return PolynomialTrigLibrary(
            self.coordinates, self.angles, self.poly_order, self.trig_order, self.total_order,
            self.include_positions, self.include_constant,
            exponents=self.exponents[list(keep)])

    def to_spec(self) -> dict:
        return {"kind": "poly_trig", "coordinates": list(self.coordinates),
                "angles": list(self.angles), "poly_order": self.poly_order,
                "trig_order": self.trig_order, "total_order": self.total_order,
                "include_positions": self.include_positions,
                "include_constant": self.include_constant,
                "exponents": self.exponents.tolist()}


class ConcatLibrary(Library):
    """Several libraries over the same coordinates, side by side: ``(N, p_1 + p_2 + ...)``."""

    def __init__(self, parts: Sequence[Library]):
        parts = [p for p in parts if len(p)]
        if not parts:
            raise ValueError("ConcatLibrary needs at least one non-empty library")
        coords = parts[0].coordinates
        if any(p.coordinates != coords for p in parts):
            raise ValueError("ConcatLibrary: all parts must share the same coordinates")
        self.parts = list(parts)
        super().__init__(coords, tuple(e for p in parts for e in p.exprs))

    def evaluate(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        return torch.cat([p.evaluate(q, qd) for p in self.parts], dim=-1)

    def leaves(self) -> list[Library]:
        return [leaf for p in self.parts for leaf in p.leaves()]

    def subset(self, keep: Sequence[int]) -> Library:
        keep = sorted(int(k) for k in keep)
        new, start = [], 0
        for p in self.parts:
            local = [k - start for k in keep if start <= k < start + len(p)]
            if local:
                new.append(p.subset(local))
            start += len(p)
        return new[0] if len(new) == 1 else ConcatLibrary(new)

    def to_spec(self) -> dict:
        return {"kind": "concat", "parts": [p.to_spec() for p in self.parts]}


def library_from_spec(spec: dict) -> Library:
    """Rebuild a library from :meth:`Library.to_spec` output (checkpoints)."""
    from .base import ExpressionLibrary
    from .rayleigh import RayleighLibrary

    kind = spec.get("kind")
    if kind == "poly_trig":
        args = {k: v for k, v in spec.items() if k != "kind"}
        return PolynomialTrigLibrary(**args)
    if kind == "expression":
        return ExpressionLibrary(spec["coordinates"], spec["exprs"])
    if kind == "rayleigh":
        return RayleighLibrary.from_spec(spec)
    if kind == "concat":
        return ConcatLibrary([library_from_spec(p) for p in spec["parts"]])
    raise ValueError(f"unknown library spec kind {kind!r}")
