"""Candidate libraries: named terms with a sympy expression and a batched torch function.

A library maps a batch of states to the values of its ``p`` terms::

    library(q, qd) -> (N, p)        q, qd: (N, n)

Each term is evaluated independently per sample, which is what lets the Euler–Lagrange
columns be taken with forward-mode ``torch.func.jvp`` over the whole batch at once (the
Jacobian of a sample-wise map is block diagonal, so one jvp with a per-sample tangent gives
every sample's directional derivative).
"""
from __future__ import annotations

import cmath
from dataclasses import dataclass
from typing import Callable, Sequence

import sympy as sp
import torch
import torch.func
from torch.func import vmap

from ..lean_torch import lean_forward_mode
from .symbols import coordinate_symbols, to_latex

__all__ = ["Library", "ExpressionLibrary", "sympy_to_torch", "unit_jvps", "jvp"]

_TORCH_FUNCS = {
    "sin": torch.sin, "cos": torch.cos, "tan": torch.tan, "exp": torch.exp, "log": torch.log,
    "sqrt": torch.sqrt, "Abs": torch.abs, "sign": torch.sign, "tanh": torch.tanh,
    "sinh": torch.sinh, "cosh": torch.cosh, "atan": torch.atan, "asin": torch.asin,
    "acos": torch.acos, "atan2": torch.atan2, "pi": torch.pi, "torch_sign": torch.sign,
}
# sympy's printer writes sign(x) out as a Python conditional, which a batch cannot take;
# routing it through an opaque function keeps it a tensor op.
_TORCH_SIGN = sp.Function("torch_sign")


def sympy_to_torch(
    exprs: Sequence[sp.Expr], coordinates: Sequence[str], extra: Sequence[sp.Symbol] = ()
) -> Callable[..., torch.Tensor]:
    """Compile sympy expressions in the coordinate symbols into a batched torch function.

    Returns ``f(q, qd, *extra) -> (N, len(exprs))`` for ``q, qd: (N, n)`` and each extra
    argument ``(N,)``. Constant expressions broadcast to the batch.
    """
    q_sym, qd_sym = coordinate_symbols(coordinates)
    args = [*q_sym, *qd_sym, *extra]
    exprs = [sp.sympify(e).replace(sp.sign, _TORCH_SIGN) for e in exprs]
    # one function for all expressions, their common subexpressions computed once
    fn = sp.lambdify(args, exprs, modules=[_TORCH_FUNCS, "math"], cse=True)

    def f(q: torch.Tensor, qd: torch.Tensor, *rest: torch.Tensor) -> torch.Tensor:
        cols = [*q.unbind(-1), *qd.unbind(-1), *rest]
        out = []
        for v in fn(*cols):
            if not isinstance(v, torch.Tensor) or v.shape != q.shape[:-1]:
                v = torch.as_tensor(v, dtype=q.dtype, device=q.device) + torch.zeros_like(q[..., 0])
            out.append(v)
        return torch.stack(out, dim=-1)

    return f


@dataclass
class Library:
    """Base class: ``p`` named terms over coordinates ``coordinates``.

    Subclasses implement :meth:`evaluate` and :meth:`subset`, and keep ``exprs`` (sympy) in
    step with the columns they compute.
    """

    coordinates: tuple[str, ...]
    exprs: tuple[sp.Expr, ...]

    @property
    def names(self) -> list[str]:
        """Readable, unique term names: the sympy string of each term (printed once)."""
        cached = self.__dict__.get("_names")
        if cached is None or len(cached) != len(self.exprs):
            cached = self.__dict__["_names"] = [str(e) for e in self.exprs]
        return list(cached)

    @property
    def n_dof(self) -> int:
        return len(self.coordinates)

    def __len__(self) -> int:
        return len(self.exprs)

    def latex(self) -> list[str]:
        return [to_latex(e, self.coordinates) for e in self.exprs]

    def index(self, name: str) -> int:
        """Position of the term called ``name`` (also accepts an equivalent sympy string)."""
        names = self.names
        if name in names:
            return names.index(name)
        q, qd = coordinate_symbols(self.coordinates)
        try:
            target = sp.sympify(name, locals={str(s): s for s in (*q, *qd)})
        except (sp.SympifyError, SyntaxError, TypeError) as exc:
            raise ValueError(f"term {name!r} is not in the library and does not parse: {exc}")
        point = {s: sp.Float(0.3 + 0.17 * k) for k, s in enumerate((*q, *qd))}
        for i, e in enumerate(self.exprs):
            if _differ_at(e, target, point):
                continue  # not the same function: no need to ask simplify (~0.3 s a term)
            if sp.simplify(e - target) == 0:
                return i
        raise ValueError(f"term {name!r} is not in the library; it has: {', '.join(names)}")

    def evaluate(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def __call__(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        return self.evaluate(q, qd)

    def subset(self, keep: Sequence[int]) -> "Library":  # pragma: no cover
        raise NotImplementedError

    def leaves(self) -> list["Library"]:
        """The libraries whose terms this one's are, side by side, in order (itself, unless
        it is a concatenation)."""
        return [self]

    def to_spec(self) -> dict:  # pragma: no cover
        """A plain dict (JSON/torch.save friendly) that :func:`library_from_spec` rebuilds."""
        raise NotImplementedError


def _differ_at(a: sp.Expr, b: sp.Expr, point: dict) -> bool:
    """Whether ``a`` and ``b`` take clearly different values at ``point`` (so a − b is not
    identically zero); False where that cannot be told numerically."""
    try:
        va, vb = complex(a.evalf(subs=point)), complex(b.evalf(subs=point))
    except (TypeError, ValueError, ZeroDivisionError):
        return False
    if not (cmath.isfinite(va) and cmath.isfinite(vb)):
        return False
    return abs(va - vb) > 1e-8 * (1.0 + abs(va) + abs(vb))


class ExpressionLibrary(Library):
    """Terms given as arbitrary sympy expressions (a user's own candidates, or a truth).

    Evaluated through :func:`sympy_to_torch`; slower than the structured
    :class:`~lsindy_torch.library.lagrangian.PolynomialTrigLibrary` but fully general.
    """

    def __init__(self, coordinates: Sequence[str], exprs: Sequence[sp.Expr | str]):
        q, qd = coordinate_symbols(coordinates)
        local = {str(s): s for s in (*q, *qd)}
        parsed = tuple(sp.sympify(e, locals=local) for e in exprs)
        super().__init__(tuple(coordinates), parsed)
        self._fn = sympy_to_torch(parsed, coordinates)

    def evaluate(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        return self._fn(q, qd)

    def subset(self, keep: Sequence[int]) -> "ExpressionLibrary":
        return ExpressionLibrary(self.coordinates, [self.exprs[i] for i in keep])

    def to_spec(self) -> dict:
        return {"kind": "expression", "coordinates": list(self.coordinates),
                "exprs": [str(e) for e in self.exprs]}


def jvp(f, primals: tuple, tangents: tuple):
    """:func:`torch.func.jvp` (``(f(primals), J·tangents)``), without the one-time loads of
    torch's TorchScript decompositions for backward ops and of torch._dynamo
    (:mod:`lsindy_torch.lean_torch`)."""
    with lean_forward_mode():
        return torch.func.jvp(f, primals, tangents)


def unit_jvps(f, x: torch.Tensor) -> torch.Tensor:
    """Directional derivatives of a sample-wise ``f`` along every unit direction of ``x``
    ``(N, n)``, as one jvp vmapped over the n tangents: ``(n, N, p)``."""
    n = x.shape[-1]
    units = torch.eye(n, dtype=x.dtype, device=x.device)[:, None, :].expand(n, *x.shape)
    return vmap(lambda e: jvp(f, (x,), (e,))[1])(units)
