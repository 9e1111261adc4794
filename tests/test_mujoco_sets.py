"""The MuJoCo test sets (scripts/mujoco_sets.py) against closed-form oracles.

MuJoCo is an independent engine: these tests check that its trajectories are those of the
Lagrangians and dissipation functions the script states (``truth``), in the package's
conventions (angles from the downward vertical, absolute angles of the double pendulum),
so that the diagnosis baseline on them (docs/diagnosis/mujoco_baseline.md) is measured
against the right truth. The oracle is the closed-form L and D given to
:class:`lsindy_torch.systems.generic.SympySystem` (its M(q)⁻¹ forces and its energy
q̇·∂L/∂q̇ − L), and hand-written geometry. Skipped without mujoco (the ``dev`` extra)."""
from __future__ import annotations


import numpy as np
import pytest

from helpers import load_script

pytest.importorskip("mujoco", reason="mujoco is not installed (it is in the dev extra)")
import mujoco  # noqa: E402

from lsindy_torch.data.measured import load_measured  # noqa: E402
from lsindy_torch.systems.generic import SympySystem  # noqa: E402



@pytest.fixture(scope="module")
def ms():
    return load_script("mujoco_sets")


def _oracle(ms, name, dissipation=True, bias=0.0, **params):
    """The case's closed-form system (with parameter ``params`` overridden)."""
    case = ms.CASES[name]
    case = type(case)(**{**case.__dict__, "params": {**case.params, **params}})
    t = ms.truth(case)
    external = [str(bias)] if bias else None
    return SympySystem(name, case.coordinates, t["lagrangian"],
                       t["dissipation"] if dissipation else 0, external,
                       angles=[c in case.angles for c in case.coordinates])


def test_geometry_and_angle_conventions(ms):
    """Angles from the downward vertical, positive towards +x; the double pendulum's output
    angles are absolute (θ2 = θ1 + MuJoCo's relative elbow angle)."""
    m = mujoco.MjModel.from_xml_string(ms.mjcf("cartpole_coulomb"))
    d = mujoco.MjData(m)
    d.qpos[:] = 0.3, 0.7
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.xipos[m.body("pole").id],
                               [0.3 + 0.5 * np.sin(0.7), 0, -0.5 * np.cos(0.7)], atol=1e-12)
    m = mujoco.MjModel.from_xml_string(ms.mjcf("double_coulomb"))
    d = mujoco.MjData(m)
    th1, rel = 0.4, -0.9
    d.qpos[:] = th1, rel
    mujoco.mj_forward(m, d)
    th2 = th1 + rel
    elbow = np.array([np.sin(th1), 0, -np.cos(th1)])
    np.testing.assert_allclose(d.xipos[m.body("link2").id],
                               elbow + 0.4 * np.array([np.sin(th2), 0, -np.cos(th2)]),
                               atol=1e-12)
    data = ms.simulate_case("double_clean", n_traj=1, duration=0.2)
    q, qd = data["q"][0], data["qd"][0]
    # absolute rates are the time derivatives of the absolute angles
    np.testing.assert_allclose(np.gradient(q, 0.02, axis=0)[1:-1], qd[1:-1], atol=0.05)


@pytest.mark.parametrize("name", ["cartpole_clean", "double_clean", "pendulum_forced",
                                  "pendulum_bias"])
def test_accelerations_match_closed_form(ms, name):
    """MuJoCo's q̈ at the samples equals M(q)⁻¹(τ + ∂L/∂q − ... − ∂D/∂q̇) of the stated L,
    D (with the viscous damping, and the bias where there is one) to round-off."""
    data = ms.simulate_case(name, n_traj=2, duration=2.0, seed=3)
    system = _oracle(ms, name, bias=ms.CASES[name].bias)
    q, qd = data["q"].reshape(-1, system.n_dof), data["qd"].reshape(-1, system.n_dof)
    tau = data["tau"].reshape(-1, 1) if "tau" in data else None
    qdd = system.acceleration(q, qd, tau)
    scale = np.abs(data["qdd"]).max()
    assert np.abs(qdd - data["qdd"].reshape(qdd.shape)).max() < 1e-9 * scale


def test_delayed_command(ms):
    """The motor applies the recorded command 2 samples late: the applied torque is the
    command column shifted by 2 samples, and the dynamics follow the shifted command (not
    the recorded one)."""
    data = ms.simulate_case("pendulum_delay", n_traj=2, duration=2.0, seed=5)
    tau, applied = data["tau"], data["tau_applied"]
    np.testing.assert_allclose(applied[:, 2:], tau[:, :-2], rtol=0, atol=1e-12)
    assert np.abs(applied - tau).max() > 0.05  # the shift is visible
    system = _oracle(ms, "pendulum_delay")
    q, qd, qdd = (data[k][:, 2:].reshape(-1, 1) for k in ("q", "qd", "qdd"))
    late = system.acceleration(q, qd, tau[:, :-2].reshape(-1, 1))
    now = system.acceleration(q, qd, tau[:, 2:].reshape(-1, 1))
    assert np.abs(late - qdd).max() < 1e-9 * np.abs(qdd).max()
    assert np.abs(now - qdd).max() > 1e-2 * np.abs(qdd).max()


@pytest.mark.parametrize("name, off", [
    ("cartpole_clean", {"b_x": 0.0, "b_theta": 0.0}),
    ("double_clean", {"b1": 0.0, "b2": 0.0}),
    ("pendulum_forced", {"b": 0.0}),
])
def test_energy_conserved_without_dissipation(ms, name, off):
    """Undamped, frictionless, unforced: the closed-form energy of the stated L is
    conserved along MuJoCo's 10 s trajectories to 1e-6 of its scale (RK4 at 1 ms), and
    equals MuJoCo's own energy up to a constant."""
    data = ms.simulate_case(name, n_traj=2, duration=10.0, seed=7, amplitude=0.0, **off)
    system = _oracle(ms, name, dissipation=False, **off)
    n = system.n_dof
    energy = system.energy(data["q"].reshape(-1, n), data["qd"].reshape(-1, n))
    energy = energy.reshape(data["t"].shape)
    potential_scale = sum(abs(v) for v in ms.truth(name)["potential"].values())
    drift = np.abs(energy - energy[:, :1]).max() / potential_scale
    assert drift < 1e-6, drift
    offset = data["energy"] - energy
    assert np.abs(offset - offset[:, :1]).max() < 1e-6 * potential_scale


@pytest.mark.parametrize("name, off, mu, rate_of", [
    ("cartpole_coulomb", {"b_x": 0.0, "b_theta": 0.0}, 0.4, lambda qd: qd[..., 0]),
    ("double_coulomb", {"b1": 0.0, "b2": 0.0}, 0.3, lambda qd: qd[..., 1] - qd[..., 0]),
])
def test_coulomb_dissipates_mu_times_speed(ms, name, off, mu, rate_of):
    """With the viscous dampers off, the energy of the stated L falls at the rate μ·|v| of
    the frictionloss joint while it slides (|v| > 0.05): MuJoCo's regularised friction
    constraint is at its bound, the Coulomb force μ. Sampled at 1 kHz for the derivative."""
    data = ms.simulate_case(name, n_traj=2, duration=3.0, rate=1000.0, seed=11, **off)
    system = _oracle(ms, name, dissipation=False, **off)
    n = system.n_dof
    energy = system.energy(data["q"].reshape(-1, n), data["qd"].reshape(-1, n))
    energy = energy.reshape(data["t"].shape)
    power = np.gradient(energy, 1e-3, axis=1)[:, 1:-1]
    speed = np.abs(rate_of(data["qd"]))[:, 1:-1]
    sliding = speed > 0.05
    assert sliding.mean() > 0.3
    ratio = -power[sliding] / (mu * speed[sliding])
    assert np.median(np.abs(ratio - 1)) < 1e-3
    assert np.quantile(np.abs(ratio - 1), 0.95) < 2e-2
    # Friction adds no energy beyond 1 % of μ·max|v|: near a stop the regularised constraint
    # force lags the velocity's reversal a little (and the differences cross the kink)
    assert power.max() < 1e-2 * mu * speed.max(), (power.max(), mu * speed.max())


def test_coulomb_cart_sticks(ms):
    """The intended stiction: with the default parameters the cart of cartpole_coulomb is
    held (|ẋ| < 5e-3) on a good part of the samples, the control's almost never."""
    stuck = ms.stick_fraction(ms.simulate_case("cartpole_coulomb", n_traj=2, duration=10.0))
    free = ms.stick_fraction(ms.simulate_case("cartpole_clean", n_traj=2, duration=10.0))
    assert stuck > 0.2 and free < 0.05, (stuck, free)


def test_csv_reads_as_measured_data(ms, tmp_path):
    """build_case writes what ``data=measured`` reads: one trajectory per ``traj`` value,
    q and q̇ columns, the command as input; noise is seeded, per channel, of std σ."""
    sigma = 1e-2
    built = ms.build_case("pendulum_delay", sigma=sigma, seed=2, n_traj=3, duration=2.0,
                          out_dir=tmp_path)
    exact = ms.simulate_case("pendulum_delay", n_traj=3, duration=2.0, seed=2)
    cols = ms.columns("pendulum_delay")
    md = load_measured({"kind": "measured", "path": str(built.path), **cols,
                        "split": {"by": "trajectory", "validation": [2]}})
    assert len(md.train) == 2 and len(md.validation) == 1 and md.inputs == ("tau",)
    assert md.coordinates == ("theta",) and md.angles == (True,)
    seg = md.train[1]
    np.testing.assert_allclose(seg.q[0], built.data["q"][1], atol=1e-10)
    np.testing.assert_allclose(seg.qd[0], built.data["qd"][1], atol=1e-10)
    np.testing.assert_allclose(seg.u[0, :, 0], exact["tau"][1], atol=1e-10)
    noise = np.concatenate([(built.data[k] - exact[k]).ravel() for k in ("q", "qd")])
    assert abs(noise.std() / sigma - 1) < 0.1 and abs(noise.mean()) < 3 * sigma / np.sqrt(
        noise.size) * 2
    again = ms.build_case("pendulum_delay", sigma=sigma, seed=2, n_traj=3, duration=2.0)
    np.testing.assert_array_equal(again.data["q"], built.data["q"])
    assert built.path.with_suffix(".json").exists()
