"""Per-part results of a library (lsindy_torch/library/parts.py): what the diagnosis's refits
reuse must be what a fresh computation gives.

Oracles: the same quantity computed on a library that has never been evaluated (a fresh
object of the same terms, so nothing is remembered), and on the whole concatenation in one
piece (velocity Hessians by nested jvps over all its terms at once). Tolerance: 1e-12
relative (the parts are evaluated separately, so sums may round differently).
"""
import numpy as np
import pytest
import torch

from lsindy_torch.data.trajectories import Trajectories
from lsindy_torch.identification.admissibility import velocity_hessians
from lsindy_torch.library import (ConcatLibrary, ExpressionLibrary, PolynomialTrigLibrary,
                                  RayleighLibrary)
from lsindy_torch.library import parts
from lsindy_torch.library.parts import fingerprint, per_part
from lsindy_torch.regression.weak_form import WeakForm, accumulate_weak_normal_equations

COORDS = ("x", "theta")


def _libraries():
    a = PolynomialTrigLibrary(COORDS, (False, True), 2, 1)
    b = ExpressionLibrary(COORDS, ["theta_dot**2*cos(theta)", "x_dot*theta_dot*sin(theta)"])
    c = ExpressionLibrary(COORDS, ["exp(-x**2)*x_dot**2"])
    return a, b, c


def _states(n=300, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, 2, generator=g, dtype=torch.float64),
            torch.randn(n, 2, generator=g, dtype=torch.float64))


def test_leaves_flatten_nested_concatenations():
    a, b, c = _libraries()
    nested = ConcatLibrary([ConcatLibrary([a, b]), c])
    assert nested.leaves() == [a, b, c]
    assert a.leaves() == [a]


def test_per_part_is_the_whole_librarys_result_and_is_remembered_per_part():
    a, b, c = _libraries()
    q, qd = _states()
    whole = velocity_hessians(ConcatLibrary([a, b, c]), q, qd)     # one piece
    calls = []

    def fn(lib):
        calls.append(lib)
        return velocity_hessians(lib, q, qd)

    lib = ConcatLibrary([ConcatLibrary([a, b]), c])
    first = per_part(lib, "vh", fn, (q, qd), dim=1)
    torch.testing.assert_close(first, whole, rtol=1e-12, atol=1e-12)
    assert calls == [a, b, c]
    # a library that shares parts a and b: only its new part is computed
    d = ExpressionLibrary(COORDS, ["x_dot**4"])
    calls.clear()
    again = per_part(ConcatLibrary([ConcatLibrary([a, b]), d]), "vh", fn, (q, qd), dim=1)
    assert calls == [d]
    torch.testing.assert_close(again[:, :len(a) + len(b)], whole[:, :len(a) + len(b)],
                               rtol=0, atol=0)
    # other data (one sample moved by one ulp), or another quantity: computed again
    calls.clear()
    q2 = q.clone()
    q2[7, 1] = torch.nextafter(q2[7, 1], torch.tensor(np.inf, dtype=q2.dtype))
    per_part(lib, "vh", lambda part: (calls.append(part), velocity_hessians(part, q2, qd))[1],
             (q2, qd), dim=1)
    assert calls == [a, b, c]
    calls.clear()
    per_part(lib, "other", fn, (q, qd), dim=1)
    assert calls == [a, b, c]


def test_per_part_returns_a_fresh_tensor():
    a, _, _ = _libraries()
    q, qd = _states()
    out = per_part(a, "values", lambda lib: lib(q, qd), (q, qd))
    expected = a(q, qd)
    out.zero_()                       # a caller writing into the result
    torch.testing.assert_close(per_part(a, "values", lambda lib: lib(q, qd), (q, qd)),
                               expected, rtol=0, atol=0)


def test_nothing_is_kept_for_tensors_autograd_tracks():
    a, _, _ = _libraries()
    q, qd = _states()
    qd = qd.clone().requires_grad_(True)
    assert fingerprint((q, qd)) is None
    calls = []
    for _ in range(2):
        out = per_part(a, "values", lambda lib: (calls.append(1), lib(q, qd))[1], (q, qd))
    assert len(calls) == 2 and out.requires_grad


def test_memory_kept_per_part_is_bounded(monkeypatch):
    a, _, _ = _libraries()
    q, qd = _states(n=200)
    one = a(q, qd).numel() * 8
    monkeypatch.setattr(parts, "MAX_BYTES", 3 * one)
    for shift in range(10):
        per_part(a, "values", lambda lib, s=shift: lib(q + s, qd), (q + shift, qd))
    kept = a.__dict__["_per_part"]
    assert len(kept) == 3
    assert sum(v.numel() * v.element_size() for v in kept.values()) <= 3 * one


def test_weak_normal_equations_of_refits_equal_a_fresh_computation(simulated_segment):
    """The diagnosis's pattern: the declared library, then the declared library with an
    effect added; the second reuses the declared part's weak rows."""
    a, b, c = _libraries()
    data = simulated_segment
    form = WeakForm(window=0.6)
    ray = RayleighLibrary(COORDS, powers=(1, 2))
    extra = ExpressionLibrary(COORDS, ["x_dot**2*theta_dot**2"])
    accumulate_weak_normal_equations(ConcatLibrary([a, b]), ray, data, form)
    reused = accumulate_weak_normal_equations(ConcatLibrary([a, b, c]), ConcatLibrary([ray, extra]),
                                              data, form)
    fresh_a, fresh_b, fresh_c = _libraries()
    fresh = accumulate_weak_normal_equations(
        ConcatLibrary([fresh_a, fresh_b, fresh_c]),
        ConcatLibrary([RayleighLibrary(COORDS, powers=(1, 2)),
                       ExpressionLibrary(COORDS, ["x_dot**2*theta_dot**2"])]), data, form)
    assert a.__dict__["_per_part"] and ray.__dict__["_per_part"]   # it was reused
    torch.testing.assert_close(reused.gram, fresh.gram, rtol=1e-12,
                               atol=1e-12 * float(fresh.gram.abs().max()))


@pytest.fixture
def simulated_segment():
    """Four trajectories of a cart-pole-like coordinate pair on one time grid (smooth,
    closed-form motions; the weak form needs q and q̇ only)."""
    t = np.linspace(0.0, 4.0, 201)
    k = np.arange(4)[:, None]
    x = 0.3 * np.sin((1.0 + 0.2 * k) * t)
    th = 0.8 * np.cos((1.3 + 0.1 * k) * t + 0.2 * k)
    xd = 0.3 * (1.0 + 0.2 * k) * np.cos((1.0 + 0.2 * k) * t)
    thd = -0.8 * (1.3 + 0.1 * k) * np.sin((1.3 + 0.1 * k) * t + 0.2 * k)
    q = np.stack([x, th], -1)
    qd = np.stack([xd, thd], -1)
    return Trajectories(t=np.broadcast_to(t, (4, t.size)).copy(), q=q, qd=qd,
                        coordinates=COORDS)
