"""Simulation: shapes, reproducibility, conservation laws, exact solutions, parameter
effects, Coulomb stick–slip, forcing and failure reporting."""
import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from lsindy_torch.data.forcing import Multisine, make_forcing
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import (
    CartPendulum, DoublePendulum, SinglePendulum, SphericalPendulum, SympySystem,
)


def _undamped():
    return [SinglePendulum(damping=0.0), CartPendulum(damping=0.0),
            DoublePendulum(damping=0.0), SphericalPendulum(damping=0.0)]


def test_shapes_times_and_initial_states():
    system = DoublePendulum()
    tr = simulate(system, n_trajectories=3, duration=1.0, rate=50.0, seed=4)
    assert tr.t.shape == (3, 50) and tr.q.shape == tr.qd.shape == tr.qdd.shape == (3, 50, 2)
    assert tr.tau is None and tr.coordinates == ("theta1", "theta2")
    np.testing.assert_array_equal(tr.t[1], np.arange(50) / 50.0)
    rng = np.random.default_rng(4)  # the same stream drives the initial states
    for i in range(3):
        q0, qd0 = system.sample_initial_state(rng)
        np.testing.assert_array_equal(tr.q[i, 0], q0)
        np.testing.assert_array_equal(tr.qd[i, 0], qd0)
    assert simulate(SinglePendulum(), n_trajectories=1, duration=0.5, rate=10.0).q.shape == (1, 5, 1)
    np.testing.assert_array_equal(tr.qdd, system.acceleration(tr.q, tr.qd))


def test_seeded_reproducibility():
    system = CartPendulum()
    a = simulate(system, n_trajectories=2, duration=1.0, seed=11)
    b = simulate(system, n_trajectories=2, duration=1.0, seed=11)
    c = simulate(system, n_trajectories=2, duration=1.0, seed=12)
    for name in ("q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.q, c.q)


@pytest.mark.parametrize("system", _undamped(), ids=lambda s: s.name)
def test_energy_conserved_without_damping(system):
    tr = simulate(system, n_trajectories=2, duration=5.0, seed=1)
    E = system.energy(tr.q, tr.qd)
    scale = np.maximum(np.abs(E[:, :1]), 1.0)
    assert np.abs(E - E[:, :1]).max() / scale.min() < 1e-7


@pytest.mark.parametrize("kind", ["viscous", "coulomb", "quadratic"])
@pytest.mark.parametrize("cls", [SinglePendulum, CartPendulum, DoublePendulum, SphericalPendulum])
def test_energy_non_increasing_with_damping(cls, kind):
    system = cls(damping_kind=kind)
    # (2 s: damping of φ̇ itself, not of the bob's velocity l sinθ φ̇, is singular at the pole,
    # which a spherical pendulum losing its angular momentum approaches)
    tr = simulate(system, n_trajectories=2, duration=2.0, seed=2)
    E = system.energy(tr.q, tr.qd)
    assert np.diff(E, axis=1).max() <= 1e-9
    assert (E[:, -1] < E[:, 0] - 1e-3).all()


def test_spherical_angular_momentum_conserved_without_phi_damping():
    system = SphericalPendulum(damping=(0.1, 0.0))
    tr = simulate(system, n_trajectories=3, duration=5.0, seed=3)
    p = system.angular_momentum(tr.q, tr.qd)
    np.testing.assert_allclose(p, p[:, :1] * np.ones_like(p), rtol=1e-8)
    # with φ damping it decays
    damped = SphericalPendulum()
    tr = simulate(damped, n_trajectories=1, duration=5.0, seed=3)
    p = damped.angular_momentum(tr.q, tr.qd)
    assert p[0, -1] < 0.8 * p[0, 0]


def test_sympy_spring_matches_exact_solution():
    m, k, A = 2.0, 8.0, 0.7  # ω = 2
    spring = SympySystem("spring", ["x"], f"{m}/2*x_dot**2 - {k}/2*x**2",
                         initial_conditions={"q": [[A, A]], "qd": [[0.0, 0.0]]})
    tr = simulate(spring, n_trajectories=1, duration=4.0, rate=50.0)
    t = tr.t[0]
    np.testing.assert_allclose(tr.q[0, :, 0], A * np.cos(2 * t), atol=1e-9)
    np.testing.assert_allclose(tr.qd[0, :, 0], -2 * A * np.sin(2 * t), atol=1e-9)
    np.testing.assert_allclose(tr.qdd[0, :, 0], -4 * A * np.cos(2 * t), atol=1e-9)


def _period(tr):
    """Mean period between downward zero crossings of θ, located on the cubic Hermite
    interpolant of the samples (θ, θ̇): O(h⁴) accurate."""
    spline = CubicHermiteSpline(tr.t[0], tr.q[0, :, 0], tr.qd[0, :, 0])
    roots = spline.roots(extrapolate=False)
    down = roots[spline(roots, 1) < 0]
    return (down[-1] - down[0]) / (len(down) - 1)


def test_length_changes_period_by_sqrt2():
    ic = {"q": [[0.2, 0.2]], "qd": [[0.0, 0.0]]}
    short = simulate(SinglePendulum(damping=0.0, initial_conditions=ic), 1, duration=12.0)
    long = simulate(SinglePendulum(l=2.0, damping=0.0, initial_conditions=ic), 1, duration=12.0)
    # T = 2π √(l/g) f(θ0): at equal amplitude the ratio is exactly √2
    assert _period(long) / _period(short) == pytest.approx(np.sqrt(2.0), rel=1e-6)
    assert _period(short) == pytest.approx(2 * np.pi / np.sqrt(9.81), rel=5e-3)  # small angle


def test_coulomb_sticks_at_rest():
    b = 2.0
    system = SinglePendulum(damping=b, damping_kind="coulomb")
    tr = simulate(system, n_trajectories=3, duration=8.0, seed=5)
    final_q, final_qd = tr.q[:, -1, 0], tr.qd[:, -1, 0]
    np.testing.assert_array_equal(final_qd, 0.0)  # held exactly at rest by static friction
    assert (np.abs(9.81 * np.sin(final_q)) <= b + 1e-9).all()
    rest = tr.qd[..., 0] == 0.0
    stuck = rest & np.roll(rest, -1, axis=1)  # at rest now and at the next sample
    assert stuck.sum() > 100
    np.testing.assert_array_equal(tr.qdd[..., 0][stuck], 0.0)  # held: not accelerating
    moving = ~rest
    np.testing.assert_allclose(tr.qdd[moving], system.acceleration(tr.q, tr.qd)[moving], rtol=1e-12)
    # released from rest at t = 0: friction already opposes the motion that starts
    slipping = ~stuck[:, 0]
    direction = np.sign(tr.qd[slipping, 1])
    expected = system.closed_form_acceleration(tr.q[slipping, 0], 1e-300 * direction)
    np.testing.assert_allclose(tr.qdd[slipping, 0], expected, rtol=1e-12)
    assert np.diff(system.energy(tr.q, tr.qd), axis=1).max() <= 1e-9


def test_coulomb_joint_friction_with_forcing_completes():
    system = DoublePendulum(damping=(1.0, 1.0), damping_kind="coulomb", damping_rates="relative")
    tr = simulate(system, n_trajectories=2, duration=5.0, seed=6,
                  forcing=Multisine(amplitude=[3.0, 0.0]))
    relative = tr.qd[..., 1] - tr.qd[..., 0]
    assert (np.abs(relative) < 1e-12).sum() > 10  # the joint locks for a while
    assert np.isfinite(tr.qdd).all()


def test_multisine_draw():
    spec = Multisine(amplitude=[2.0, 0.5, 0.0], n_components=4, f_min=0.2, f_max=1.5)
    f = spec.draw(np.random.default_rng(0), 3)
    g = spec.draw(np.random.default_rng(0), 3)
    h = spec.draw(np.random.default_rng(1), 3)
    t = np.linspace(0.0, 20.0, 4001)
    np.testing.assert_array_equal(f(t), g(t))
    assert not np.allclose(f(t), h(t))
    assert f(t).shape == (4001, 3) and f(0.3).shape == (3,) and f(np.zeros((2, 5))).shape == (2, 5, 3)
    peak = np.abs(f(t)).max(axis=0)
    assert (peak <= np.array([2.0, 0.5, 0.0]) + 1e-12).all() and peak[0] > 0.5
    assert (f.frequencies >= 0.2).all() and (f.frequencies <= 1.5).all()
    with pytest.raises(ValueError, match="coordinates"):
        spec.draw(np.random.default_rng(0), 2)
    assert make_forcing({"kind": "multisine", "amplitude": 0.5}) == Multisine(amplitude=0.5)
    assert make_forcing(None) is None


def test_simulate_with_forcing():
    system = CartPendulum()
    spec = Multisine(amplitude=[2.0, 1.0])
    tr = simulate(system, n_trajectories=2, duration=2.0, rate=200.0, seed=8, forcing=spec)
    assert tr.tau.shape == tr.q.shape
    rng = np.random.default_rng(8)  # initial state, then that trajectory's own forcing draw
    for i in range(2):
        system.sample_initial_state(rng)
        np.testing.assert_array_equal(tr.tau[i], spec.draw(rng, 2)(tr.t[i]))
    assert not np.allclose(tr.tau[0], tr.tau[1])
    np.testing.assert_array_equal(tr.qdd, system.acceleration(tr.q, tr.qd, tr.tau))
    # qdd agrees with the integrated velocities (4th-order central differences, O(h⁴))
    v, h = tr.qd, 1.0 / 200.0
    fd = (-v[:, 4:] + 8 * v[:, 3:-1] - 8 * v[:, 1:-3] + v[:, :-4]) / (12 * h)
    np.testing.assert_allclose(fd, tr.qdd[:, 2:-2], atol=1e-5 * np.abs(tr.qdd).max())
    # and the forcing really acts: passive and forced runs differ
    assert not np.allclose(simulate(system, 2, duration=2.0, rate=200.0, seed=8).q, tr.q)


def test_time_dependent_external_force():
    # ẍ = −x + cos(t) with x(0) = ẋ(0) = 0 (resonance): x = t sin(t) / 2
    drive = SympySystem("driven", ["x"], "x_dot**2/2 - x**2/2", external_force=["cos(t)"],
                        initial_conditions={"q": [0.0], "qd": [0.0]})
    tr = simulate(drive, n_trajectories=1, duration=3.0)
    t = tr.t[0]
    np.testing.assert_allclose(tr.q[0, :, 0], t * np.sin(t) / 2, atol=1e-9)


def test_integration_failure_names_trajectory():
    blowup = SympySystem("blowup", ["x"], "x_dot**2/2 + x**4",  # ẍ = 4x³: finite-time blow-up
                         initial_conditions={"q": [[1.0, 1.0]], "qd": [[0.0, 0.0]]})
    with pytest.raises(RuntimeError, match=r"trajectory 0.*t = 0\.\d+"):
        simulate(blowup, n_trajectories=2, duration=2.0)


def test_unhandled_chattering_fails_fast():
    # a configuration-dependent Coulomb coefficient is not recognised as a stick-slip term:
    # the solver would chatter at rest; the evaluation budget turns that into an error
    odd = SympySystem("odd", ["x"], "x_dot**2/2 - x**2/2", dissipation="Abs(x_dot)*(2 + cos(x))/2",
                      initial_conditions={"q": [1.0], "qd": [0.0]})
    assert odd.coulomb_terms() == []
    with pytest.raises(RuntimeError, match=r"trajectory 0 needed more than 5000 .*recognise"):
        simulate(odd, n_trajectories=1, duration=1.0, max_evaluations=5000)


# -- Coulomb friction on coupled joints (double pendulum, absolute rates) -------------------
# Seed of the pipeline's simulate stage for seed 0
# (lsindy_torch.runs.setup.run_seeds(0)["simulate"]), and the parameter sets / trajectories for which joint-by-joint stick decisions cycled at t = 0.
_PIPELINE_SIMULATE_SEED = 3757552657
_COUPLED_RELEASE_CASES = [((0.05, 0.5), 12), ((0.5, 0.05), 0), ((0.5, 0.1), 5)]


def _check_coulomb_double_pendulum(system, tr):
    assert np.isfinite(tr.q).all() and np.isfinite(tr.qd).all() and np.isfinite(tr.qdd).all()
    E = system.energy(tr.q, tr.qd)
    assert np.diff(E, axis=1).max() <= 1e-9  # friction only dissipates
    assert (E[:, -1] < E[:, 0] - 1e-3).all()
    # released from rest: a joint held at t = 0 has q̈ exactly 0; each joint that starts to
    # slip moves the way it accelerates, and where both slip, q̈(0) is that of the hand-written
    # equations with friction already opposing the motion (sign θ̇ = direction)
    start = tr.qdd[:, 0] != 0.0
    assert start.any(axis=1).all()
    np.testing.assert_array_equal(np.sign(tr.qd[:, 1])[start], np.sign(tr.qdd[:, 0])[start])
    both = start.all(axis=1)
    expected = system.closed_form_acceleration(tr.q[both, 0], 1e-300 * np.sign(tr.qdd[both, 0]))
    np.testing.assert_allclose(tr.qdd[both, 0], expected, rtol=1e-10)


@pytest.mark.parametrize("damping, index", _COUPLED_RELEASE_CASES, ids=str)
def test_coulomb_coupled_joints_released_from_rest(damping, index):
    # The trajectories up to the one that failed (the same initial states as in the full
    # 20-trajectory run: without forcing each trajectory draws only its initial state).
    system = DoublePendulum(damping=damping, damping_kind="coulomb")
    tr = simulate(system, n_trajectories=index + 1, duration=5.0, rate=50.0,
                  seed=_PIPELINE_SIMULATE_SEED)
    _check_coulomb_double_pendulum(system, tr)


@pytest.mark.slow
@pytest.mark.parametrize("damping", [c[0] for c in _COUPLED_RELEASE_CASES], ids=str)
def test_coulomb_coupled_joints_pipeline_runs(damping):
    system = DoublePendulum(damping=damping, damping_kind="coulomb")
    tr = simulate(system, n_trajectories=20, duration=5.0, rate=50.0, seed=_PIPELINE_SIMULATE_SEED)
    _check_coulomb_double_pendulum(system, tr)


def test_coulomb_double_pendulum_held_by_static_friction():
    # At rest with q̈ = 0 the holding forces are the gravity torques −∂V/∂θ_j:
    # (m1 + m2) g l1 sin θ1 = 5.80 and m2 g l2 sin θ2 = 3.82 (θ1 = 0.3, θ2 = −0.4), below b.
    ic = {"q": [[0.3, 0.3], [-0.4, -0.4]], "qd": [[0.0, 0.0], [0.0, 0.0]]}
    system = DoublePendulum(damping=(6.0, 4.0), damping_kind="coulomb", initial_conditions=ic)
    tr = simulate(system, n_trajectories=1, duration=2.0)
    np.testing.assert_array_equal(tr.q, np.broadcast_to([0.3, -0.4], tr.q.shape))
    np.testing.assert_array_equal(tr.qd, 0.0)
    np.testing.assert_array_equal(tr.qdd, 0.0)
    # one joint's friction just too weak (b2 = 3.7 < 3.82): that joint slips, the other holds
    weak = DoublePendulum(damping=(6.0, 3.7), damping_kind="coulomb", initial_conditions=ic)
    tr = simulate(weak, n_trajectories=1, duration=0.1)
    np.testing.assert_array_equal(tr.q[0, :, 0], 0.3)
    assert (tr.qd[0, 1:, 1] > 0).all()


def test_coulomb_locked_shoulder_is_a_single_pendulum():
    # Joint 1's static friction (b1 = 200) exceeds any force the swinging second link exerts,
    # so θ1 stays put and θ2 moves as a single Coulomb pendulum on a fixed pivot
    # (m2 l2² θ̈2 = −m2 g l2 sin θ2 − b2 sign θ̇2), until static friction holds it too.
    ic = {"q": [[0.1, 0.1], [2.0, 2.0]], "qd": [[0.0, 0.0], [0.0, 0.0]]}
    system = DoublePendulum(damping=(200.0, 4.0), damping_kind="coulomb", initial_conditions=ic)
    tr = simulate(system, n_trajectories=1, duration=4.0)
    single = SinglePendulum(damping=4.0, damping_kind="coulomb",
                            initial_conditions={"q": [[2.0, 2.0]], "qd": [[0.0, 0.0]]})
    ref = simulate(single, n_trajectories=1, duration=4.0)
    np.testing.assert_array_equal(tr.q[..., 0], 0.1)
    np.testing.assert_array_equal(tr.qd[..., 0], 0.0)
    np.testing.assert_allclose(tr.q[..., 1], ref.q[..., 0], atol=1e-7)
    np.testing.assert_allclose(tr.qd[..., 1], ref.qd[..., 0], atol=1e-7)
    assert (ref.qd[0, -50:, 0] == 0.0).all()  # it has come to rest (stuck) by the end
    assert (np.abs(ref.qd[0, :100, 0]) > 0.5).sum() > 50  # after swinging for a while


def test_coulomb_double_pendulum_qdd_matches_finite_differences():
    system = DoublePendulum(damping=(0.5, 0.1), damping_kind="coulomb")
    rate = 500.0  # fast swings: the O(h⁴) truncation error needs a fine grid
    tr = simulate(system, n_trajectories=2, duration=2.0, rate=rate, seed=_PIPELINE_SIMULATE_SEED)
    v, h = tr.qd, 1.0 / rate
    # intervals [t_k, t_k+1] with a friction switch: some rate at zero or changing sign
    switch = (np.sign(v[:, 1:]) != np.sign(v[:, :-1])).any(axis=-1)
    clean = ~(switch[:, :-3] | switch[:, 1:-2] | switch[:, 2:-1] | switch[:, 3:])  # stencil k±2
    assert clean.mean() > 0.9
    fd = (-v[:, 4:] + 8 * v[:, 3:-1] - 8 * v[:, 1:-3] + v[:, :-4]) / (12 * h)
    np.testing.assert_allclose(fd[clean], tr.qdd[:, 2:-2][clean], atol=1e-5 * np.abs(tr.qdd).max())
    # and at t = 0 (released from rest), one-sided: the acceleration the motion started with
    fd0 = (-3 * v[:, 0] + 4 * v[:, 1] - v[:, 2]) / (2 * h)
    np.testing.assert_allclose(fd0, tr.qdd[:, 0], atol=1e-3 * np.abs(tr.qdd).max())


# -- batched integration (smooth systems: all trajectories as one stacked ODE) -------------
@pytest.mark.parametrize("forced", [False, True], ids=["passive", "forced"])
@pytest.mark.parametrize("cls", [SinglePendulum, CartPendulum, DoublePendulum, SphericalPendulum])
def test_batched_matches_per_trajectory(cls, forced):
    system = cls()
    forcing = Multisine() if forced else None
    a = simulate(system, n_trajectories=4, duration=3.0, seed=9, forcing=forcing)
    b = simulate(system, n_trajectories=4, duration=3.0, seed=9, forcing=forcing, batch=False)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.q[:, 0], b.q[:, 0])  # the same seeded initial states
    np.testing.assert_array_equal(a.qd[:, 0], b.qd[:, 0])
    if forced:
        np.testing.assert_array_equal(a.tau, b.tau)  # the same forcing draws
    for name in ("q", "qd", "qdd"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.abs(x - y).max() <= 1e-8 * np.abs(y).max(), name
    np.testing.assert_array_equal(a.qdd, system.acceleration(a.q, a.qd, a.tau))


def test_batched_step_control_is_per_trajectory():
    # Each trajectory of the stack is as accurate as alone: compared with a tight reference,
    # its error stays at the tolerance's level (the step is accepted only when every
    # trajectory's own error norm is below 1, not an average over the stack).
    system = DoublePendulum()
    ref = simulate(system, n_trajectories=5, duration=3.0, seed=3, batch=False,
                   rtol=1e-13, atol=1e-13)
    a = simulate(system, n_trajectories=5, duration=3.0, seed=3)
    b = simulate(system, n_trajectories=5, duration=3.0, seed=3, batch=False)
    err_batch = np.abs(a.q - ref.q).max(axis=(1, 2))
    err_alone = np.abs(b.q - ref.q).max(axis=(1, 2))
    assert err_batch.max() < 1e-9
    assert (err_batch <= 10 * err_alone + 1e-12).all()


def test_batched_rk45_and_single_sample():
    system = CartPendulum()
    a = simulate(system, n_trajectories=3, duration=1.0, seed=2, method="RK45")
    b = simulate(system, n_trajectories=3, duration=1.0, seed=2, method="RK45", batch=False)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-8)
    one = simulate(system, n_trajectories=2, duration=0.02, rate=50.0, seed=2)  # S = 1
    assert one.q.shape == (2, 1, 2)
    rng = np.random.default_rng(2)
    np.testing.assert_array_equal(one.q[0, 0], system.sample_initial_state(rng)[0])


def _first_draws(system, seed, k):
    rng = np.random.default_rng(seed)
    return [system.sample_initial_state(rng)[0][0] for _ in range(k)]


def test_batch_failure_reports_the_failing_trajectory():
    # ẍ = 4x³ blows up at t* ≈ 0.93 / x0: from x0 > 0.9 within 1.2 s, from x0 < 0.3 not for
    # 3 s. The stacked run fails, the per-trajectory rerun names trajectory 1, the one that fails.
    blowup = SympySystem("blowup", ["x"], "x_dot**2/2 + x**4",
                         initial_conditions={"q": [[0.1, 1.0]], "qd": [[0.0, 0.0]]})
    seed = next(s for s in range(1000)
                if (lambda x: x[0] < 0.3 and x[1] > 0.9)(_first_draws(blowup, s, 2)))
    with pytest.raises(RuntimeError, match=r"blowup: integration of trajectory 1 failed"):
        simulate(blowup, n_trajectories=2, duration=1.2, seed=seed)
    ok = simulate(blowup, n_trajectories=1, duration=1.2, seed=seed)  # trajectory 0 alone is fine
    assert np.isfinite(ok.q).all()


@pytest.mark.parametrize("system, duration, forcing", [
    (SinglePendulum(damping_kind="coulomb"), 10.0, None),
    (DoublePendulum(damping=(3.0, 2.0), damping_kind="coulomb"), 3.0, None),
    (DoublePendulum(damping=(1.0, 1.0), damping_kind="coulomb", damping_rates="relative"), 3.0,
     Multisine(amplitude=2.0)),
], ids=["single", "double", "double-joint-forced"])
def test_stick_slip_batched_matches_per_trajectory(system, duration, forcing):
    # Coulomb systems integrate as one stack too, segment by segment between the friction
    # events of all trajectories: the same stick and slip phases (bit for bit at rest, where
    # the projection makes a held rate exactly 0), states to the tolerance's level. (Shorter
    # for the chaotic double pendulum, which amplifies 1e-10 differences over 10 s.)
    a = simulate(system, n_trajectories=6, duration=duration, seed=0, forcing=forcing)
    b = simulate(system, n_trajectories=6, duration=duration, seed=0, batch=False,
                 forcing=forcing)
    np.testing.assert_array_equal(a.q[:, 0], b.q[:, 0])
    for name in ("q", "qd", "qdd"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.abs(x - y).max() <= 1e-7 * np.abs(y).max(), name
    rates = np.stack([tr.qd @ np.array([a_ for _, a_ in system.coulomb_terms()]).T
                      for tr in (a, b)])
    np.testing.assert_array_equal(rates[0] == 0.0, rates[1] == 0.0)
    assert (rates[0] == 0.0).sum() > 20  # the test sees stick phases


def _bench_scaling():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / "scripts" / "bench_scaling.py"
    spec = importlib.util.spec_from_file_location("bench_scaling", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_n_link_pendulum_of_the_benchmarks():
    # the benchmarks' n-link pendulum (SympySystem): two links are the reference double
    # pendulum; three links integrate batched as they do trajectory by trajectory
    import sympy as sp
    bench = _bench_scaling()
    two = bench.n_link_pendulum(2)
    assert sp.simplify(two.lagrangian - DoublePendulum().lagrangian) == 0
    assert sp.simplify(two.dissipation - DoublePendulum().dissipation) == 0
    three = bench.n_link_pendulum(3)
    a = simulate(three, n_trajectories=3, duration=2.0, seed=1)
    b = simulate(three, n_trajectories=3, duration=2.0, seed=1, batch=False)
    assert np.abs(a.q - b.q).max() <= 1e-8 * np.abs(b.q).max()
    E = three.energy(a.q, a.qd)
    assert np.diff(E, axis=1).max() <= 1e-9  # damped: energy never increases
