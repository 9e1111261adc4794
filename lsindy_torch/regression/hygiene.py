"""Library hygiene: find and remove the exact null directions of the regression.

Two kinds of candidates can never be identified, whatever the data:

* **EL-null terms**, whose Euler–Lagrange contribution vanishes identically: constants and
  total time derivatives dF(q)/dt = ∇F·q̇ (a bare q̇, q̇·cos q, ...).
* **Dependent terms**, whose Euler–Lagrange columns are a fixed linear combination of other
  terms' columns (sin² q + cos² q = 1 makes q̇² sin² q, q̇² cos² q and q̇² dependent; a pair of
  terms adding up to a total derivative, ...).

Both are found numerically, for any library: the regression columns are evaluated at random
states (angles uniform on [−π, π], other positions, velocities and accelerations standard
normal — every combination is a valid (q, q̇, q̈), since the columns are identities in them).
A column with (relative) norm ~0 is EL-null; the rest are scanned simplest first (lower total
order, then library order) and a column that adds no new direction to those kept is
dependent, and is reported with the relation that expresses it through the kept terms.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..library.base import Library
from .euler_lagrange import euler_lagrange_parts, rayleigh_columns

__all__ = ["Removal", "HygieneReport", "clean_library", "random_states"]


@dataclass
class Removal:
    """One removed term: ``name``, ``library`` ("lagrangian"/"rayleigh"), ``reason``
    ("el_null" or "dependent") and, for dependent terms, ``relation`` {kept name: coefficient}
    with EL(term) = Σ coefficient · EL(kept term)."""

    name: str
    library: str
    reason: str
    relation: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        if self.reason == "el_null":
            return f"{self.name}: Euler–Lagrange contribution is identically zero " \
                   f"(a constant or a total time derivative)"
        rel = " ".join(f"{c:+.6g}*{n}" for n, c in self.relation.items())
        return f"{self.name}: linearly dependent on kept terms, EL({self.name}) = {rel}"


@dataclass
class HygieneReport:
    """What hygiene kept and removed, with sizes before and after."""

    size_before: dict[str, int]
    size_after: dict[str, int]
    removed: list[Removal]

    def __str__(self) -> str:
        lines = [f"library hygiene: lagrangian {self.size_before['lagrangian']} -> "
                 f"{self.size_after['lagrangian']}, rayleigh {self.size_before['rayleigh']} -> "
                 f"{self.size_after['rayleigh']} terms"]
        lines += [f"  removed {r.describe()}" for r in self.removed]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"size_before": self.size_before, "size_after": self.size_after,
                "removed": [{"name": r.name, "library": r.library, "reason": r.reason,
                             "relation": r.relation} for r in self.removed]}


def random_states(coordinates, angles, n_states: int, seed: int, dtype=torch.float64):
    """Random ``(q, q̇, q̈)``, each ``(n_states, n)``: angles U[−π, π], the rest N(0, 1)."""
    g = torch.Generator().manual_seed(int(seed))
    n = len(coordinates)
    q = torch.randn(n_states, n, generator=g, dtype=dtype)
    ang = torch.as_tensor(list(angles), dtype=torch.bool)
    q[:, ang] = (torch.rand(n_states, int(ang.sum()), generator=g, dtype=dtype) * 2 - 1) * torch.pi
    qd = torch.randn(n_states, n, generator=g, dtype=dtype)
    qdd = torch.randn(n_states, n, generator=g, dtype=dtype)
    return q, qd, qdd


def _complexity(library: Library) -> list[int]:
    exps = getattr(library, "exponents", None)
    if exps is not None:
        return [int(v) for v in np.asarray(exps).sum(axis=1)]
    return [0] * len(library)


def clean_library(lagrangian: Library, rayleigh: Library | None = None, n_states: int = 256,
                  seed: int = 0, null_tol: float = 1e-9, dependence_tol: float = 1e-7,
                  angles=None) -> tuple[Library, Library | None, HygieneReport]:
    """Remove EL-null and dependent terms from a Lagrangian (and Rayleigh) library.

    Returns the reduced libraries and a :class:`HygieneReport`. Rayleigh terms are scanned
    after all Lagrangian terms, so a dissipation term is only dropped when the Lagrangian and
    the other dissipation terms already span it.
    """
    if angles is None:
        angles = getattr(lagrangian, "angles", [False] * lagrangian.n_dof)
    n_terms = len(lagrangian) + (len(rayleigh) if rayleigh is not None else 0)
    # At least three rows per candidate, so that rank decisions are well posed.
    n_states = max(n_states, 3 * n_terms // lagrangian.n_dof + 16)
    q, qd, qdd = random_states(lagrangian.coordinates, angles, n_states, seed)
    ddt, dq = euler_lagrange_parts(lagrangian, q, qd, qdd)
    blocks = [ddt - dq]
    # A column is EL-null when its two parts cancel: judged against the parts' own size,
    # not against other columns, so a library of nothing but total derivatives is emptied.
    part_norms = [np.linalg.norm(ddt.reshape(-1, len(lagrangian)).numpy(), axis=0)
                  + np.linalg.norm(dq.reshape(-1, len(lagrangian)).numpy(), axis=0)]
    owners = [("lagrangian", i) for i in range(len(lagrangian))]
    order_key = [(0, c, i) for i, c in enumerate(_complexity(lagrangian))]
    if rayleigh is not None and len(rayleigh):
        P = rayleigh_columns(rayleigh, q, qd)
        blocks.append(P)
        psi = rayleigh(q, qd).numpy()
        # ∂ψ/∂q̇ vanishes only for a constant ψ; compare with ψ's own size.
        part_norms.append(np.linalg.norm(psi, axis=0))
        owners += [("rayleigh", i) for i in range(len(rayleigh))]
        order_key += [(1, c, i) for i, c in enumerate(_complexity(rayleigh))]
    theta = torch.cat(blocks, dim=-1).reshape(-1, len(owners)).numpy()
    names = {"lagrangian": lagrangian.names, "rayleigh": rayleigh.names if rayleigh else []}

    norms = np.linalg.norm(theta, axis=0)
    own_size = np.concatenate(part_norms)
    removed: list[Removal] = []
    kept: list[int] = []
    basis = np.zeros((theta.shape[0], 0))
    for col in sorted(range(len(owners)), key=lambda k: order_key[k]):
        lib, idx = owners[col]
        name = names[lib][idx]
        if norms[col] <= null_tol * own_size[col]:
            removed.append(Removal(name, lib, "el_null"))
            continue
        v = theta[:, col] / norms[col]
        r = v - basis @ (basis.T @ v)
        r = r - basis @ (basis.T @ r)  # second pass: classical Gram–Schmidt loses orthogonality
        if np.linalg.norm(r) <= dependence_tol:
            coef, *_ = np.linalg.lstsq(theta[:, kept], theta[:, col], rcond=None)
            big = np.abs(coef) > 1e-8 * max(1.0, np.abs(coef).max())
            relation = {names[owners[kept[j]][0]][owners[kept[j]][1]]: float(coef[j])
                        for j in np.flatnonzero(big)}
            removed.append(Removal(name, lib, "dependent", relation))
            continue
        basis = np.column_stack([basis, r / np.linalg.norm(r)])
        kept.append(col)

    keep_lag = sorted(i for (lib, i) in (owners[k] for k in kept) if lib == "lagrangian")
    keep_ray = sorted(i for (lib, i) in (owners[k] for k in kept) if lib == "rayleigh")
    new_lag = lagrangian.subset(keep_lag)
    new_ray = rayleigh.subset(keep_ray) if rayleigh is not None and len(rayleigh) else rayleigh
    before = {"lagrangian": len(lagrangian), "rayleigh": len(rayleigh) if rayleigh else 0}
    after = {"lagrangian": len(new_lag), "rayleigh": len(new_ray) if new_ray else 0}
    removed.sort(key=lambda r: (r.library != "lagrangian", names[r.library].index(r.name)))
    return new_lag, new_ray, HygieneReport(before, after, removed)
