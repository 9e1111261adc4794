"""Systems: Table 1 expressions, generic (sympy) vs hand-written equations of motion,
damping helper, energy, initial conditions, registry and user-defined systems."""
import numpy as np
import pytest
import sympy as sp

from lsindy_torch.library.symbols import coordinate_symbols
from lsindy_torch.systems import (
    SYSTEMS, CartPendulum, DoublePendulum, MechanicalSystem, SinglePendulum, SphericalPendulum,
    SympySystem, make_system, rayleigh_dissipation,
)

KINDS = ["coulomb", "viscous", "quadratic", 3]


def _symbols(*names):
    q, qd = coordinate_symbols(names)
    return (*q, *qd)


def _random_states(system, rng, n=200):
    """Random (q, qd, tau) (n, dof); some velocities exactly zero (Coulomb sign(0) case)."""
    dof = system.n_dof
    q = rng.uniform(-np.pi, np.pi, size=(n, dof))
    if isinstance(system, SphericalPendulum):  # stay off the poles, where M is singular
        q[:, 0] = rng.uniform(0.3, np.pi - 0.3, size=n)
    qd = rng.normal(scale=2.0, size=(n, dof))
    qd[rng.uniform(size=(n, dof)) < 0.1] = 0.0
    if isinstance(system, DoublePendulum):  # equal rates: relative joint rate exactly zero
        qd[:20, 1] = qd[:20, 0]
    tau = rng.normal(scale=3.0, size=(n, dof))
    return q, qd, tau


def _all_variants():
    for kind in KINDS:
        yield SinglePendulum(damping_kind=kind)
        yield SinglePendulum(m=0.7, l=1.3, g=9.5, damping=0.4, damping_kind=kind)
        yield CartPendulum(damping_kind=kind)
        yield CartPendulum(M=2.3, m=0.7, l=1.4, g=9.7, damping=(0.3, 0.8), damping_kind=kind)
        for rates in ("absolute", "relative"):
            yield DoublePendulum(damping_kind=kind, damping_rates=rates)
            yield DoublePendulum(m1=1.5, m2=0.6, l1=0.8, l2=1.2, g=9.6, damping=(0.2, 0.7),
                                 damping_kind=kind, damping_rates=rates)
        yield SphericalPendulum(damping_kind=kind)
        yield SphericalPendulum(m=0.6, l=1.7, g=9.7, damping=(0.2, 0.4), damping_kind=kind)
    yield DoublePendulum(damping_kind=("coulomb", "quadratic"), damping_rates="relative")
    yield CartPendulum(damping_kind=["viscous", "coulomb"])


@pytest.mark.parametrize("system", list(_all_variants()), ids=repr)
def test_generic_matches_closed_form(system):
    rng = np.random.default_rng(1)
    q, qd, tau = _random_states(system, rng)
    for t in (None, tau):
        generic = system.acceleration(q, qd, t)
        closed = system.closed_form_acceleration(q, qd, t)
        scale = np.abs(closed).max()
        np.testing.assert_allclose(generic, closed, rtol=1e-10, atol=1e-10 * scale)


def test_table1_expressions():
    th, thd = _symbols("theta")
    assert sp.simplify(SinglePendulum().lagrangian - (0.5 * thd**2 + 9.81 * sp.cos(th))) == 0
    assert sp.simplify(SinglePendulum().dissipation - 0.09 * thd**2) == 0

    x, th, xd, thd = _symbols("x", "theta")
    cart = CartPendulum()
    L = 0.75 * xd**2 + 0.5 * xd * thd * sp.cos(th) + 0.25 * thd**2 + 4.905 * sp.cos(th)
    assert sp.simplify(cart.lagrangian - L) == 0
    assert sp.simplify(cart.dissipation - (0.25 * xd**2 + 0.25 * thd**2)) == 0
    assert cart.angles == (False, True)

    t1, t2, w1, w2 = _symbols("theta1", "theta2")
    dp = DoublePendulum()
    L = (w1**2 + 0.5 * w2**2 + 19.62 * sp.cos(t1) + 9.81 * sp.cos(t2)
         + w1 * w2 * sp.sin(t1) * sp.sin(t2) + w1 * w2 * sp.cos(t1) * sp.cos(t2))
    assert sp.expand(dp.lagrangian - L) == 0  # Table 1's expanded form, term by term
    assert sp.simplify(dp.dissipation - (0.25 * w1**2 + 0.25 * w2**2)) == 0

    th, ph, thd, phd = _symbols("theta", "phi")
    sph = SphericalPendulum()
    L = 0.5 * thd**2 + 0.5 * phd**2 * sp.sin(th)**2 + 9.81 * sp.cos(th)
    assert sp.simplify(sph.lagrangian - L) == 0
    assert sp.simplify(sph.dissipation - (0.05 * thd**2 + 0.05 * phd**2)) == 0
    assert sph.angles == (True, False)
    assert ph not in sph.lagrangian.free_symbols


def test_rayleigh_dissipation_forms():
    x, y, xd, yd = _symbols("x", "y")
    viscous = rayleigh_dissipation([xd, yd], [0.2, 0.4], "viscous")
    assert not viscous.has(sp.Abs) and sp.simplify(viscous - (0.1 * xd**2 + 0.2 * yd**2)) == 0
    coulomb = rayleigh_dissipation([xd, yd], 0.3, "coulomb")
    assert sp.simplify(coulomb - 0.3 * (sp.Abs(xd) + sp.Abs(yd))) == 0
    quad = rayleigh_dissipation([xd], 0.6, "quadratic")
    v = np.linspace(-2, 2, 9)
    np.testing.assert_allclose(sp.lambdify(xd, quad)(v), 0.6 * np.abs(v)**3 / 3, rtol=1e-15)
    rel = rayleigh_dissipation([xd, yd], [0.5, 1.0], ["viscous", "coulomb"], rates=[xd, yd - xd])
    assert sp.simplify(rel - (0.25 * xd**2 + sp.Abs(yd - xd))) == 0
    with pytest.raises(ValueError, match="kind"):
        rayleigh_dissipation([xd], 1.0, "sticky")
    with pytest.raises(ValueError, match="coefficients"):
        rayleigh_dissipation([xd, yd], [1.0, 2.0, 3.0])


def test_coulomb_force_zero_at_rest():
    q = np.array([[0.4, -1.1]])
    for kind in ("coulomb", "quadratic"):
        damped = DoublePendulum(damping_kind=kind, damping_rates="relative")
        free = DoublePendulum(damping=0.0)
        np.testing.assert_array_equal(damped.acceleration(q, np.zeros((1, 2))),
                                      free.acceleration(q, np.zeros((1, 2))))
    coulomb = SinglePendulum(damping=0.5, damping_kind="coulomb")
    a = coulomb.acceleration(np.zeros((2, 1)), np.array([[1e-9], [-1e-9]]))
    np.testing.assert_allclose(a[:, 0], [-0.5, 0.5])  # full b·sign(θ̇) however slow


def test_batch_shapes_and_broadcast():
    dp = DoublePendulum()
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 5, 2))
    qd = rng.normal(size=(4, 5, 2))
    a = dp.acceleration(q, qd)
    assert a.shape == (4, 5, 2) and a.dtype == np.float64
    np.testing.assert_allclose(a[2, 3], dp.acceleration(q[2, 3], qd[2, 3]), rtol=1e-14)
    assert dp.acceleration(q[0, 0], qd[0, 0]).shape == (2,)
    assert dp.acceleration(q, qd, tau=np.array([1.0, 0.0])).shape == (4, 5, 2)
    assert dp.energy(q, qd).shape == (4, 5)
    M, f = dp.mass_and_force(q, qd)
    assert M.shape == (4, 5, 2, 2) and f.shape == (4, 5, 2)


def test_energy_is_T_plus_V():
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, size=(50, 2))
    qd = rng.normal(size=(50, 2))
    m1, m2, l1, l2, g = 1.2, 0.8, 0.9, 1.1, 9.7
    dp = DoublePendulum(m1=m1, m2=m2, l1=l1, l2=l2, g=g)
    t1, t2, w1, w2 = q[:, 0], q[:, 1], qd[:, 0], qd[:, 1]
    T = 0.5 * (m1 + m2) * l1**2 * w1**2 + 0.5 * m2 * l2**2 * w2**2 \
        + m2 * l1 * l2 * w1 * w2 * np.cos(t1 - t2)
    V = -(m1 + m2) * g * l1 * np.cos(t1) - m2 * g * l2 * np.cos(t2)
    np.testing.assert_allclose(dp.energy(q, qd), T + V, rtol=1e-12, atol=1e-12)
    sph = SphericalPendulum(m=2.0, l=0.5)
    E = 0.5 * 2.0 * 0.25 * (qd[:, 0]**2 + np.sin(q[:, 0])**2 * qd[:, 1]**2) \
        - 2.0 * 9.81 * 0.5 * np.cos(q[:, 0])
    np.testing.assert_allclose(sph.energy(q, qd), E, rtol=1e-12, atol=1e-12)


def test_parameters_change_dynamics():
    q, qd = np.array([0.5]), np.array([0.3])
    base = SinglePendulum(damping=0.0).acceleration(q, qd)
    np.testing.assert_allclose(SinglePendulum(l=2.0, damping=0.0).acceleration(q, qd), base / 2)
    np.testing.assert_allclose(SinglePendulum(g=2 * 9.81, damping=0.0).acceleration(q, qd), 2 * base)
    assert SinglePendulum(m=2.0).acceleration(q, qd) != SinglePendulum().acceleration(q, qd)
    cart = CartPendulum(M=3.0)
    assert cart.params["M"] == 3.0
    assert not np.allclose(cart.acceleration([0.0, 0.5], [0.0, 0.0]),
                           CartPendulum().acceleration([0.0, 0.5], [0.0, 0.0]))


def test_initial_conditions():
    rng = np.random.default_rng(0)
    sph = SphericalPendulum()
    for _ in range(50):
        q0, qd0 = sph.sample_initial_state(rng)
        assert np.pi / 3 <= q0[0] <= np.pi / 2 and q0[1] == 0.0
        assert qd0[0] == 0.0 and qd0[1] == np.pi
    cart = CartPendulum()
    qs, vs = map(np.array, zip(*[cart.sample_initial_state(rng) for _ in range(200)]))
    assert (qs[:, 0] == 0).all() and np.abs(qs[:, 1]).max() <= np.pi and qs[:, 1].std() > 1.0
    # cart velocity random (breaks the p_x + b x = 0 identity of rest starts), θ̇ = 0
    assert np.abs(vs[:, 0]).max() <= 1.0 and vs[:, 0].std() > 0.3 and (vs[:, 1] == 0).all()
    custom = SinglePendulum(initial_conditions={"q": [[0.1, 0.2]], "qd": [0.5]})
    q0, qd0 = custom.sample_initial_state(rng)
    assert 0.1 <= q0[0] <= 0.2 and qd0[0] == 0.5
    a = SinglePendulum().sample_initial_state(np.random.default_rng(7))
    b = SinglePendulum().sample_initial_state(np.random.default_rng(7))
    assert a[0] == b[0]
    with pytest.raises(ValueError, match="lo <= hi"):
        SinglePendulum(initial_conditions={"q": [[1.0, 0.0]], "qd": [[0, 0]]})
    with pytest.raises(ValueError, match="entries"):
        SinglePendulum(initial_conditions={"q": [[0, 1], [0, 1]], "qd": [[0, 0]]})


def test_registry():
    assert set(SYSTEMS) == {"single_pendulum", "cart_pendulum", "double_pendulum",
                            "spherical_pendulum"}
    dp = make_system("double_pendulum", damping=(0.1, 0.2), damping_rates="relative")
    assert isinstance(dp, DoublePendulum) and dp.params["damping"] == (0.1, 0.2)
    for name, cls in SYSTEMS.items():
        system = make_system(name)
        assert isinstance(system, cls) and isinstance(system, MechanicalSystem)
        assert system.name == name and len(system.angles) == system.n_dof
    with pytest.raises(ValueError, match="cart_pendulum.*double_pendulum"):
        make_system("triple_pendulum")
    with pytest.raises(ValueError, match="'length'"):
        make_system("single_pendulum", length=2.0)


def test_sympy_system_from_strings_and_exprs():
    x, xd = _symbols("x")
    by_expr = SympySystem("spring", ["x"], 0.5 * 2.0 * xd**2 - 0.5 * 8.0 * x**2, 0.3 * xd**2 / 2)
    by_text = SympySystem("spring", ["x"], "0.5*2.0*x_dot**2 - 0.5*8.0*x**2",
                          dissipation="0.15*x_dot**2")
    assert sp.simplify(by_expr.lagrangian - by_text.lagrangian) == 0
    np.testing.assert_allclose(by_text.acceleration([1.0], [2.0]), [(-8.0 - 0.3 * 2.0) / 2.0])
    with pytest.raises(NotImplementedError):
        by_text.closed_form_acceleration([1.0], [2.0])
    # names are matched to the canonical real symbols, whatever assumptions the user's have
    plain = sp.Symbol("x_dot")
    assert SympySystem("s", ["x"], plain**2 / 2).lagrangian.free_symbols == {xd}
    with pytest.raises(ValueError, match="unknown symbol 'k'"):
        SympySystem("s", ["x"], "x_dot**2/2 - k*x**2/2")
    with pytest.raises(ValueError, match="time"):
        SympySystem("s", ["x"], "x_dot**2/2 - t*x**2/2")


def test_external_force_with_time():
    drive = SympySystem("driven", ["x"], "x_dot**2/2 - x**2/2", external_force=["cos(2*t)"])
    a = drive.acceleration(np.array([[0.5], [0.5]]), np.zeros((2, 1)), t=np.array([0.0, 1.0]))
    np.testing.assert_allclose(a[:, 0], [-0.5 + 1.0, -0.5 + np.cos(2.0)])
    np.testing.assert_allclose(drive.acceleration([0.5], [0.0], tau=[2.0], t=0.0), [2.5])
    with pytest.raises(ValueError, match="pass t"):
        drive.acceleration([0.5], [0.0])
