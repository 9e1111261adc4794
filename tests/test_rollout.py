"""Rollouts of learned models: accuracy against the closed-form equations of motion, batching,
clean stops (indefinite mass matrix, blow-up, step cap) with finite outputs only, the
rollout metrics on arrays with known answers, the figure, and ``lsindy-rollout`` end to end.

Oracles: ``SinglePendulum.closed_form_acceleration`` (hand-written NumPy) integrated by
scipy's DOP853 at 1e-12; hand-computed RMSE / band times / wrapped angles; a hand-made 2-DOF
Lagrangian whose mass matrix diag(1, 1 − x) turns indefinite exactly when x = t passes 1.
The learned model's forward pass costs milliseconds, so horizons and tolerances are
chosen to keep the file well under 40 s.
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from scipy.integrate import solve_ivp

from helpers import run_config
from lsindy_torch.cli.rollout import CONF_DIR
from lsindy_torch.runs.validation import run_rollout
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.dynamics.model import LagrangianModel
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.runs.result import write_outputs
from lsindy_torch.runs.plots import rollout_figure
from lsindy_torch.dynamics.rollout import rollout
from lsindy_torch.dynamics.rollout_metrics import (energy_drift, rmse_per_coordinate, time_in_band,
                                          wrapped_difference)
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import SinglePendulum

JSON_FIELDS = {"status", "message", "t_reached", "horizon", "method", "rtol", "atol", "source",
               "rmse", "rmse_train", "time_in_band", "energy_drift", "n_initial_conditions"}


def pendulum_model(system, coefficients_on):
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    ray = RayleighLibrary(system.coordinates)
    return LagrangianModel(lag, ray, coefficients_on(system.lagrangian, lag, expand=True),
                           coefficients_on(system.dissipation, ray))


def model_from_terms(lagrangian, L, rayleigh=None, D=None):
    C = [L.get(n, 0.0) for n in lagrangian.names]
    E = None if rayleigh is None else [(D or {}).get(n, 0.0) for n in rayleigh.names]
    return LagrangianModel(lagrangian, rayleigh, C, E)


def closed_form(system, q0, qd0, t):
    """``(B, S, 2n)`` states of the hand-written equations of motion (scipy, 1e-12)."""
    n, out = system.n_dof, []
    rhs = lambda _, y: np.concatenate([y[n:], system.closed_form_acceleration(y[:n], y[n:])])
    for a, b in zip(q0, qd0):
        sol = solve_ivp(rhs, (t[0], t[-1]), np.concatenate([a, b]), t_eval=t, method="DOP853",
                        rtol=1e-12, atol=1e-12)
        out.append(sol.y.T)
    return np.stack(out)


def assert_finite(result):
    for x in (result.t, result.q, result.qd):
        assert torch.isfinite(x).all()
    assert result.q.shape[1] == result.t.numel() and result.t_reached == float(result.t[-1])


# ---- integration ------------------------------------------------------------------------
def test_true_model_follows_closed_form_for_5_s(coefficients_on):
    system = SinglePendulum()  # damped: L = 0.5 θ̇² + 9.81 cos θ, D = 0.09 θ̇²
    model = pendulum_model(system, coefficients_on)
    t = np.arange(251) / 50.0
    q0, qd0 = np.array([[2.5], [-1.0]]), np.array([[0.0], [1.5]])
    res = rollout(model, q0, qd0, t, rtol=1e-7, atol=1e-9)
    assert res.status == "ok" and res.q.shape == (2, 251, 1) and "t = 5 s" in res.message
    want = closed_form(system, q0, qd0, t)
    np.testing.assert_allclose(res.q.numpy(), want[..., :1], rtol=0, atol=5e-6)
    np.testing.assert_allclose(res.qd.numpy(), want[..., 1:], rtol=0, atol=2e-5)


def test_batch_equals_single_runs(coefficients_on):
    system = SinglePendulum(damping=0.3)
    model = pendulum_model(system, coefficients_on)
    t = np.arange(6) / 10.0
    q0, qd0 = np.array([[0.5], [-2.0], [3.0]]), np.array([[1.0], [0.0], [-0.5]])
    tau = lambda s: torch.tensor([[0.5], [-0.2], [1.0]], dtype=torch.float64) * torch.sin(3.0 * s)
    batch = rollout(model, q0, qd0, t, tau=tau, rtol=1e-7, atol=1e-9)
    for b in range(3):
        one = rollout(model, q0[b:b + 1], qd0[b:b + 1], t,
                      tau=lambda s, b=b: tau(s)[b:b + 1], rtol=1e-7, atol=1e-9)
        # the same up to the solver tolerance (batched steps are the worst trajectory's)
        torch.testing.assert_close(batch.q[b], one.q[0], rtol=0, atol=1e-6)
        torch.testing.assert_close(batch.qd[b], one.qd[0], rtol=0, atol=1e-6)


def test_negative_kinetic_coefficient_stops_at_start():
    lag = PolynomialTrigLibrary(("theta",), (True,), 2, 2)
    model = model_from_terms(lag, {"theta_dot**2": -0.5, "cos(theta)": 9.81})
    res = rollout(model, [[1.0]], [[0.0]], np.arange(50) / 50.0)
    assert res.status == "singular_mass_matrix"
    assert "indefinite at t = 0 s (trajectory 0)" in res.message
    assert res.q.shape == (1, 1, 1) and res.t_reached == 0.0
    assert_finite(res)


def test_mass_matrix_turning_indefinite_mid_rollout():
    """L = ½ẋ² + ½(1 − x)ẏ²: with ẏ = 0 the motion is x = t, and M = diag(1, 1 − x) is
    indefinite from t = 1 s on; the second trajectory (x = t/2) is fine until t = 2 s."""
    lag = PolynomialTrigLibrary(("x", "y"), (False, False), 3, 0)
    model = model_from_terms(lag, {"x_dot**2": 0.5, "y_dot**2": 0.5, "x*y_dot**2": -0.5})
    t = np.arange(31) / 10.0
    res = rollout(model, [[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [0.5, 0.0]], t)
    assert res.status == "singular_mass_matrix", res.message
    assert "indefinite" in res.message and "(trajectory 0)" in res.message
    t_fail = float(res.message.split("at t = ")[1].split(" s")[0])
    assert 1.0 <= t_fail <= 1.1 and 0.9 <= res.t_reached < 1.0 + 1e-12
    np.testing.assert_allclose(res.q[0, :, 0].numpy(), res.t.numpy(), atol=1e-9)
    assert_finite(res)


def test_anti_damped_model_blows_up_quickly():
    lag, ray = PolynomialTrigLibrary(("theta",), (True,), 2, 2), RayleighLibrary(("theta",))
    # D = −25 θ̇²: a force +50 θ̇, so θ̇ grows like e^{50 t}
    model = model_from_terms(lag, {"theta_dot**2": 0.5, "cos(theta)": 9.81}, ray,
                             {"theta_dot**2/2": -50.0})
    res = rollout(model, [[1.0]], [[0.0]], np.arange(250) / 50.0, rtol=1e-6, atol=1e-8,
                  max_state=1e4)
    assert res.status == "blow_up" and "blow-up" in res.message and "t = 0." in res.message
    assert 0.05 < res.t_reached < 0.5 and res.qd.abs().max() < 1e4
    assert_finite(res)


def test_step_cap_stops_instead_of_hanging(coefficients_on):
    model = pendulum_model(SinglePendulum(), coefficients_on)
    res = rollout(model, [[1.0]], [[0.0]], np.arange(250) / 50.0, max_steps=5)
    assert res.status == "step_limit" and "5 steps" in res.message and res.t_reached < 1.0
    assert_finite(res)


def test_bad_inputs_are_refused(coefficients_on):
    model = pendulum_model(SinglePendulum(), coefficients_on)
    with pytest.raises(ValueError, match="increasing"):
        rollout(model, [[1.0]], [[0.0]], [0.0, 0.2, 0.1])
    with pytest.raises(ValueError, match="NaN|finite"):
        rollout(model, [[float("nan")]], [[0.0]], [0.0, 0.1])
    with pytest.raises(ValueError, match="method"):
        rollout(model, [[1.0]], [[0.0]], [0.0, 0.1], method="nope")


# ---- metrics ----------------------------------------------------------------------------
def test_rmse_of_constant_offset_is_the_offset():
    q = np.random.default_rng(0).normal(size=(3, 40, 2))
    got = rmse_per_coordinate(q, q + np.array([0.3, -0.05]))
    np.testing.assert_allclose(got.numpy(), [0.3, 0.05], rtol=1e-12)
    # common horizon: a shorter rollout is compared on its own samples only
    short = rmse_per_coordinate(q, np.concatenate([q[:, :10] + 0.1, q[:, 10:] + 9.0], 1)[:, :10])
    np.testing.assert_allclose(short.numpy(), [0.1, 0.1], rtol=1e-12)


def test_angle_differences_wrap():
    q_true = np.array([[[math.pi - 0.05, 3.0]]])
    q_learned = np.array([[[-math.pi + 0.05, 3.0 + 2 * math.pi]]])
    d = wrapped_difference(q_true, q_learned, angles=[True, False])
    np.testing.assert_allclose(d.numpy().ravel(), [0.1, 2 * math.pi], atol=1e-12)
    assert float(wrapped_difference([[[0.0]]], [[[math.pi]]], [True])) == pytest.approx(math.pi)
    assert float(wrapped_difference([[[0.0]]], [[[-math.pi]]], [True])) == pytest.approx(math.pi)
    np.testing.assert_allclose(rmse_per_coordinate(q_true, q_learned, [True, False]).numpy(),
                               [0.1, 2 * math.pi], atol=1e-12)


def test_band_time_is_exact_for_a_ramp():
    t = np.arange(101) * 0.05  # 0 .. 5 s
    q = np.zeros((2, 101, 2))
    learned = q.copy()
    learned[0, :, 1] = 0.037 * t   # leaves the 0.1 band at t = 0.1 / 0.037 s
    learned[1, :, 0] = -0.5 * t    # leaves at 0.2 s (per-coordinate tolerance 0.1)
    got = time_in_band(t, q, learned, tolerance=[0.1, 0.1])
    np.testing.assert_allclose(got.numpy(), [0.1 / 0.037, 0.2], rtol=1e-12)
    never = time_in_band(t, q, q + 0.01, tolerance=0.1)
    np.testing.assert_allclose(never.numpy(), [5.0, 5.0])
    assert float(time_in_band(t, q[:1], q[:1] + 1.0, 0.1)[0]) == 0.0


def test_energy_drift_on_exact_trajectories(coefficients_on):
    t = np.linspace(0.0, 3.0, 151)
    q0, qd0 = np.array([[2.0]]), np.array([[0.5]])
    drifts = []
    for damping in (0.0, 0.5):
        system = SinglePendulum(damping=damping)
        z = closed_form(system, q0, qd0, t)
        drifts.append(float(energy_drift(pendulum_model(system, coefficients_on),
                                         z[..., :1], z[..., 1:])[0]))
    assert drifts[0] < 1e-9 and drifts[1] > 0.1


def test_rollout_figure_writes_png(tmp_path):
    t = np.arange(50) / 10.0
    q = np.stack([np.sin(t), np.cos(t)], -1)
    path = rollout_figure(t, q, q[:30] * 1.01, t, q + 0.1, q[:20], ["x", "theta"],
                          tmp_path / "f.png", angles=[False, True])
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- lsindy-rollout ---------------------------------------------------------------------
FAST = ["rollout.rtol=1e-6", "rollout.atol=1e-8", "rollout.horizon=1.0"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A conservative single pendulum identified from exact data (tiny run)."""
    cfg = run_config("single_pendulum", data={"n_trajectories": 3, "duration": 2.0})
    cfg["system"]["params"] = {"damping": 0.0}
    run_dir = tmp_path_factory.mktemp("run")
    write_outputs(identify(cfg), run_dir)
    return run_dir / "model.pt"


def test_console_script_end_to_end(checkpoint, tmp_path):
    exe = Path(sys.executable).parent / "lsindy-rollout"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "lsindy_torch.cli.rollout"]
    out = subprocess.run(cmd + [f"checkpoint={checkpoint}", f"output_dir={tmp_path}",
                                f"hydra.run.dir={tmp_path / 'hydra'}", *FAST],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "validation [ok]" in out.stdout and "RMSE" in out.stdout
    payload = json.loads((tmp_path / "rollout.json").read_text())
    assert JSON_FIELDS <= set(payload)
    assert payload["status"] == "ok" and payload["source"] == "validation"
    assert payload["n_initial_conditions"] == 1 and payload["horizon"] == pytest.approx(0.98)
    assert payload["rmse"]["theta"] < 1e-3 and payload["rmse_train"]["theta"] < 1e-3
    assert payload["time_in_band"] == [pytest.approx(0.98)]
    assert payload["energy_drift"] is not None and payload["energy_drift"] < 1e-3
    assert (tmp_path / "rollout.png").stat().st_size > 1000


def test_config_defaults():
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = OmegaConf.to_container(compose(config_name="rollout"))
    assert cfg["checkpoint"] == "???" and cfg["rollout"]["method"] == "dopri5"
    assert cfg["rollout"]["horizon"] == 5.0 and cfg["rollout"]["rate"] == 50.0


def test_source_file(checkpoint, tmp_path):
    """Initial states from an npz; a forcing in the file makes the energy drift moot."""
    system = SinglePendulum(damping=0.0)
    data = simulate(system, n_trajectories=2, duration=1.0, rate=20.0, seed=5)
    rng = np.random.default_rng(1)
    tau = 0.5 * np.sin(rng.uniform(1, 3, (2, 1, 1)) * data.t[..., None])  # known input
    forced = SinglePendulum(damping=0.0)
    q, qd = [], []
    for b in range(2):  # the truth under that input (linearly interpolated, as the CLI does)
        f = lambda s, y, b=b: np.concatenate([y[1:], forced.closed_form_acceleration(
            y[:1], y[1:], np.interp(s, data.t[b], tau[b, :, 0]))])
        sol = solve_ivp(f, (0, data.t[b, -1]), [data.q[b, 0, 0], data.qd[b, 0, 0]],
                        t_eval=data.t[b], method="DOP853", rtol=1e-12, atol=1e-12)
        q.append(sol.y[:1].T), qd.append(sol.y[1:].T)
    npz = tmp_path / "traj.npz"
    np.savez(npz, t=data.t[0], q=np.stack(q), qd=np.stack(qd), tau=tau)
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = OmegaConf.to_container(compose(config_name="rollout", overrides=[
            f"checkpoint={checkpoint.parent}", "source=file", f"data_file={npz}",
            f"output_dir={tmp_path}", *FAST]))
    payload = run_rollout(cfg)
    assert payload["status"] == "ok" and payload["source"] == "file"
    assert payload["n_initial_conditions"] == 2 and payload["horizon"] == pytest.approx(0.95)
    assert payload["rmse"]["theta"] < 1e-4 and payload["energy_drift"] is None
    assert json.loads((tmp_path / "rollout.json").read_text())["data_file"] == str(npz)
    assert (tmp_path / "rollout.png").exists()
