"""Mechanical systems given by a Lagrangian ``L(q, q̇)`` and a Rayleigh dissipation ``D(q, q̇)``.

Equations of motion (Euler–Lagrange with dissipation and known generalised forces)::

    d/dt ∂L/∂q̇ − ∂L/∂q + ∂D/∂q̇ = τ + F_ext(q, q̇, t)

Expanding ``d/dt ∂L/∂q̇ = (∂²L/∂q̇²) q̈ + (∂²L/∂q̇∂q) q̇`` gives the linear system for q̈::

    M(q, q̇) q̈ = τ + F_ext + ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂D/∂q̇,     M = ∂²L/∂q̇²

:class:`MechanicalSystem` derives ``M`` and the right-hand side with sympy and lambdifies
them to NumPy once (the *generic* path). Reference systems add a hand-written NumPy
``closed_form_acceleration`` as an independent oracle. Arrays are float64 with shape
``(..., n)``: any leading batch dimensions broadcast.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import sympy as sp

from ..library.symbols import coordinate_symbols

__all__ = [
    "TIME",
    "MechanicalSystem",
    "rayleigh_dissipation",
    "damping_coefficients",
    "damping_orders",
    "dissipative_forces",
]

#: Time symbol allowed in external forces (``F_ext(q, q̇, t)``).
TIME = sp.Symbol("t", real=True)

# Damping kind -> Rayleigh order n (force ∝ |r|^n): D = b |r|^(n+1) / (n+1).
_KIND_ORDER = {"coulomb": 0, "constant": 0, "viscous": 1, "linear": 1, "quadratic": 2}


def damping_orders(kind: str | int | Sequence[str | int], n_joints: int) -> tuple[int, ...]:
    """Rayleigh order ``n`` per joint from a kind name (or integer order), one or per joint."""
    kinds = [kind] * n_joints if isinstance(kind, (str, int)) else list(kind)
    if len(kinds) != n_joints:
        raise ValueError(f"damping kind gives {len(kinds)} entries, expected {n_joints}")
    orders = []
    for k in kinds:
        if isinstance(k, str):
            if k.lower() not in _KIND_ORDER:
                raise ValueError(f"unknown damping kind {k!r}; known: {sorted(_KIND_ORDER)}")
            orders.append(_KIND_ORDER[k.lower()])
        elif isinstance(k, (int, np.integer)) and k >= 0:
            orders.append(int(k))
        else:
            raise ValueError(f"damping kind must be a name or an order n >= 0, got {k!r}")
    return tuple(orders)


def damping_coefficients(damping: float | Sequence[float], n_joints: int) -> tuple[float, ...]:
    """Per-joint damping coefficients ``b_j`` from one number or a sequence."""
    b = np.asarray(damping, dtype=np.float64)
    if b.ndim == 0:
        b = np.full(n_joints, float(b))
    if b.shape != (n_joints,):
        raise ValueError(f"damping gives {b.size} coefficients, expected {n_joints}")
    if (b < 0).any():
        raise ValueError(f"damping coefficients must be >= 0, got {b.tolist()}")
    return tuple(float(v) for v in b)


def rayleigh_dissipation(
    qd_symbols: Sequence[sp.Symbol],
    damping: float | Sequence[float],
    kind: str | int | Sequence[str | int] = "viscous",
    rates: Sequence[sp.Expr] | None = None,
) -> sp.Expr:
    """Rayleigh dissipation ``D = Σ_j b_j |r_j|^(n_j+1) / (n_j+1)``.

    ``r_j`` is ``q̇_j`` by default, or ``rates[j]`` (e.g. a joint's relative rate
    ``q̇_2 − q̇_1``). ``kind``: "coulomb"/"constant" (n=0, force b·sign r), "viscous"
    (n=1, force b·r), "quadratic" (n=2, force b·r|r|) or an integer n; one for all
    joints or one per joint. For odd n, ``|r|^(n+1) = r^(n+1)`` is written without
    ``Abs`` so the viscous case is the polynomial ``b r²/2``.
    """
    rates = list(qd_symbols) if rates is None else [sp.sympify(r) for r in rates]
    b = damping_coefficients(damping, len(rates))
    orders = damping_orders(kind, len(rates))
    D = sp.Integer(0)
    for bj, nj, r in zip(b, orders, rates):
        if bj == 0.0:
            continue
        power = r ** (nj + 1) if nj % 2 == 1 else sp.Abs(r) ** (nj + 1)
        D += sp.Float(bj) * power / (nj + 1)
    return D


def dissipative_forces(rates: np.ndarray, b: Sequence[float], orders: Sequence[int]) -> np.ndarray:
    """NumPy ``∂D/∂r_j = b_j sign(r_j) |r_j|^n_j`` for rates ``(..., k)`` (zero at r = 0)."""
    rates = np.asarray(rates, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    orders = np.asarray(orders, dtype=np.float64)
    return b * np.sign(rates) * np.abs(rates) ** orders


def _interval(spec: Any, what: str) -> tuple[float, float]:
    """``[lo, hi]`` (or one number for a fixed value) -> ``(lo, hi)``, lo <= hi."""
    values = np.atleast_1d(np.asarray(spec, dtype=np.float64))
    if values.shape == (1,):
        values = np.repeat(values, 2)
    if values.shape != (2,) or not np.isfinite(values).all() or values[0] > values[1]:
        raise ValueError(f"initial condition for {what} must be [lo, hi] with lo <= hi, got {spec!r}")
    return float(values[0]), float(values[1])


class MechanicalSystem:
    """A system with Lagrangian ``L``, dissipation ``D`` and optional known force ``F_ext``.

    Attributes: ``name``, ``coordinates`` (names), ``angles`` (which coordinates are
    angles, for library building), ``params`` (physical parameters used),
    ``q_symbols`` / ``qd_symbols`` (see :func:`lsindy_torch.library.symbols.coordinate_symbols`),
    ``initial_conditions`` (``{"q": [[lo, hi], ...], "qd": [[lo, hi], ...]}``).

    Expressions may be sympy objects or strings; symbols are matched to the coordinate
    symbols by name (``t`` only in ``external_force``), unknown symbols raise ValueError.
    """

    def __init__(
        self,
        name: str,
        coordinates: Sequence[str],
        lagrangian: sp.Expr | str,
        dissipation: sp.Expr | str | float = 0,
        external_force: Sequence[sp.Expr | str] | None = None,
        angles: Sequence[bool] | None = None,
        params: dict | None = None,
        initial_conditions: dict | None = None,
    ) -> None:
        self.name = str(name)
        self.coordinates = tuple(str(c) for c in coordinates)
        n = len(self.coordinates)
        if n == 0 or len(set(self.coordinates)) != n:
            raise ValueError(f"coordinates must be distinct names, got {self.coordinates}")
        q, qd = coordinate_symbols(self.coordinates)
        self.q_symbols, self.qd_symbols = tuple(q), tuple(qd)
        self.angles = (False,) * n if angles is None else tuple(bool(a) for a in angles)
        if len(self.angles) != n:
            raise ValueError(f"angles has {len(self.angles)} entries, expected {n}")
        self.params = dict(params or {})
        self._lagrangian = self._canonical(lagrangian, "lagrangian", allow_time=False)
        self._dissipation = self._canonical(dissipation, "dissipation", allow_time=False)
        if external_force is None:
            self._external_force = None
        else:
            forces = [external_force] if isinstance(external_force, str) else list(external_force)
            if len(forces) != n:
                raise ValueError(f"external_force has {len(forces)} entries, expected {n}")
            self._external_force = [self._canonical(f, "external_force", True) for f in forces]
        ic = self.default_initial_conditions() if initial_conditions is None else initial_conditions
        self.initial_conditions = self._check_initial_conditions(ic)
        self._compiled: dict[str, Any] = {}
        self._coulomb = None

    # ------------------------------------------------------------------ expressions
    @property
    def n_dof(self) -> int:
        return len(self.coordinates)

    @property
    def lagrangian(self) -> sp.Expr:
        return self._lagrangian

    @property
    def dissipation(self) -> sp.Expr:
        return self._dissipation

    @property
    def external_force(self) -> list[sp.Expr] | None:
        return None if self._external_force is None else list(self._external_force)

    def default_initial_conditions(self) -> dict:
        """Generic default: positions U[-1, 1], velocities 0 (reference systems override)."""
        return {"q": [[-1.0, 1.0]] * self.n_dof, "qd": [[0.0, 0.0]] * self.n_dof}

    def _locals(self, allow_time: bool) -> dict[str, sp.Symbol]:
        names = {s.name: s for s in (*self.q_symbols, *self.qd_symbols)}
        if allow_time:
            names[TIME.name] = TIME
        return names

    def _canonical(self, expr: Any, what: str, allow_time: bool) -> sp.Expr:
        """Parse strings, and map symbols by name onto the canonical (real) symbols."""
        known = self._locals(allow_time)
        expr = sp.sympify(expr, locals=known) if isinstance(expr, str) else sp.sympify(expr)
        replace = {}
        for s in expr.free_symbols:
            target = known.get(s.name)
            if target is None:
                hint = " (time dependence is only allowed in external_force)" if s.name == "t" else ""
                raise ValueError(
                    f"{what} of system {self.name!r} uses unknown symbol {s.name!r}{hint}; "
                    f"known symbols: {sorted(known)}"
                )
            if target is not s:
                replace[s] = target  # same name, other assumptions (e.g. not real)
        return expr.xreplace(replace)

    def _check_initial_conditions(self, ic: dict) -> dict:
        if not isinstance(ic, dict) or set(ic) - {"q", "qd"}:
            raise ValueError(f"initial_conditions must be a dict with keys 'q' and 'qd', got {ic!r}")
        out = {}
        for key in ("q", "qd"):
            spec = ic.get(key, [[0.0, 0.0]] * self.n_dof)
            if len(spec) != self.n_dof:
                raise ValueError(f"initial_conditions[{key!r}] has {len(spec)} entries, "
                                 f"expected {self.n_dof}")
            out[key] = [list(_interval(s, f"{key}[{i}]")) for i, s in enumerate(spec)]
        return out

    # ------------------------------------------------------------------ compilation
    def coulomb_terms(self) -> list[tuple[float, np.ndarray]]:
        """Coulomb (n = 0) terms ``b |a·q̇|`` of ``D``, as ``(b, a)`` with ``a`` shape ``(n,)``.

        Their force ``b sign(a·q̇) a`` jumps at zero rate; the simulator treats these
        stick–slip switches as events. Only positive constant ``b`` and constant ``a``
        are recognised; any other ``Abs`` term stays in the smooth part.
        """
        if self._coulomb is None:
            terms, rest = [], []
            for term in sp.Add.make_args(self._dissipation):
                coeff, factor = term.as_coeff_Mul()
                if isinstance(factor, sp.Abs) and coeff > 0:
                    arg = factor.args[0]
                    a = [sp.diff(arg, v) for v in self.qd_symbols]
                    if all(ai.is_number for ai in a) and any(ai != 0 for ai in a) and \
                            sp.simplify(arg - sum(ai * v for ai, v in zip(a, self.qd_symbols))) == 0:
                        terms.append((float(coeff), np.array([float(ai) for ai in a])))
                        continue
                rest.append(term)
            self._coulomb = (terms, sp.Add(*rest))
        return list(self._coulomb[0])

    @property
    def smooth_dissipation(self) -> sp.Expr:
        """``D`` without the Coulomb terms of :meth:`coulomb_terms`."""
        self.coulomb_terms()
        return self._coulomb[1]

    def _compile(self, key: str):
        """Lambdified ``[M entries (row-major)..., rhs entries...]`` or ``[E]`` (cached)."""
        if key in self._compiled:
            return self._compiled[key]
        q, qd, L = self.q_symbols, self.qd_symbols, self._lagrangian
        if key == "energy":
            exprs = [sum(v * sp.diff(L, v) for v in qd) - L]
        else:
            D = self.smooth_dissipation if key == "smooth" else self._dissipation
            p = [sp.diff(L, v) for v in qd]  # ∂L/∂q̇
            M = [sp.diff(pi, v) for pi in p for v in qd]
            F = self._external_force or [0] * len(q)
            rhs = [
                F[i] + sp.diff(L, q[i])
                - sum(sp.diff(p[i], qj) * vj for qj, vj in zip(q, qd))
                - sp.diff(D, qd[i])
                for i in range(len(q))
            ]
            exprs = M + rhs
        # "numpy" maps Abs -> np.abs and sign -> np.sign (sign(0) = 0: no Coulomb force at rest).
        fn = sp.lambdify((*q, *qd, TIME), exprs, modules="numpy", cse=True)
        self._compiled[key] = fn
        return fn

    def _evaluate(self, key: str, q, qd, t) -> tuple[np.ndarray, tuple[int, ...]]:
        """Evaluate compiled ``key`` on broadcast batches -> ``(..., n_outputs)``."""
        n = self.n_dof
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        if q.shape[-1:] != (n,) or qd.shape[-1:] != (n,):
            raise ValueError(f"q and qd must have shape (..., {n}), got {q.shape} and {qd.shape}")
        if t is None:
            if self._external_force is not None and any(TIME in f.free_symbols
                                                         for f in self._external_force):
                raise ValueError(f"system {self.name!r} has a time-dependent external force: pass t")
            t = 0.0
        t = np.asarray(t, dtype=np.float64)
        batch = np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], t.shape)
        values = self._compile(key)(*(q[..., i] for i in range(n)),
                                    *(qd[..., i] for i in range(n)), t)
        out = np.empty(batch + (len(values),))
        for k, v in enumerate(values):
            out[..., k] = v  # constant entries come back as scalars: broadcast on assignment
        return out, batch

    # ------------------------------------------------------------------ dynamics
    def mass_and_force(self, q, qd, t=None, smooth: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``M = ∂²L/∂q̇²`` ``(..., n, n)`` and ``f = F_ext + ∂L/∂q − (∂²L/∂q̇∂q)q̇ − ∂D/∂q̇`` ``(..., n)``.

        ``smooth=True`` leaves the Coulomb terms of :meth:`coulomb_terms` out of ``D``.
        """
        n = self.n_dof
        out, batch = self._evaluate("smooth" if smooth else "full", q, qd, t)
        return out[..., : n * n].reshape(batch + (n, n)), out[..., n * n:]

    def point_mass_and_force(self, q: np.ndarray, qd: np.ndarray, t: float = 0.0,
                             smooth: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mass_and_force` at one state (``q``, ``qd`` ``(n,)``, scalar ``t``), the
        same values without the batch bookkeeping: the per-trajectory simulator calls it
        once per right-hand side (10⁵ times for 16 stick-slip trajectories of 10 s), where
        that bookkeeping cost as much as the equations themselves."""
        n = self.n_dof
        values = self._compile("smooth" if smooth else "full")(*q, *qd, t)
        out = np.array(values, dtype=np.float64)
        return out[: n * n].reshape(n, n), out[n * n:]

    def acceleration(self, q, qd, tau=None, t=None) -> np.ndarray:
        """Generic q̈ ``(..., n)`` solving ``M q̈ = τ + F_ext + ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂D/∂q̇``.

        ``q``, ``qd``, ``tau`` ``(..., n)`` and ``t`` ``(...)`` broadcast together; ``t`` is
        needed only for a time-dependent ``external_force``.
        """
        M, f = self.mass_and_force(q, qd, t)
        if tau is not None:
            f = f + np.asarray(tau, dtype=np.float64)
            M = np.broadcast_to(M, f.shape[:-1] + M.shape[-2:])
        return np.linalg.solve(M, f[..., None])[..., 0]

    def closed_form_acceleration(self, q, qd, tau=None) -> np.ndarray:
        """Hand-written q̈ (independent oracle); only the reference systems have one."""
        raise NotImplementedError(f"system {self.name!r} has no closed-form equations of motion")

    def energy(self, q, qd) -> np.ndarray:
        """Energy ``E = q̇·∂L/∂q̇ − L`` (= T + V for natural systems), shape ``(...)``."""
        out, _ = self._evaluate("energy", q, qd, None)
        return out[..., 0]

    def sample_initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(q0, qd0)``, each ``(n,)``, uniform in the ``initial_conditions`` intervals."""
        lo_q, hi_q = np.asarray(self.initial_conditions["q"]).T
        lo_v, hi_v = np.asarray(self.initial_conditions["qd"]).T
        # One draw per coordinate even where lo == hi, so the stream does not depend on
        # which coordinates happen to be fixed.
        q0 = rng.uniform(lo_q, hi_q)
        qd0 = rng.uniform(lo_v, hi_v)
        return q0.astype(np.float64), qd0.astype(np.float64)

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({params})" if params else \
            f"{type(self).__name__}(name={self.name!r}, coordinates={self.coordinates})"
