"""The fitted initial state of a rollout (lsindy_torch/dynamics/initial_state.py).

Oracles: on exact data of a known model the true initial state is the unique zero of the
fitted window's error, so a perturbed start must come back to it; under noise, with
Coulomb friction (whose velocity errors do not decay), the exact model started from the
fitted state must roll out closer to the data than from the smoothed one.
"""
from __future__ import annotations

import numpy as np
import torch

from lsindy_torch.diagnosis.evaluate import evaluate_model
from lsindy_torch.differentiation import SavitzkyGolay, estimate_derivatives
from lsindy_torch.dynamics.initial_state import fit_initial_state
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.dynamics.model import LagrangianModel
from lsindy_torch.data.noise import add_noise
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system


def _true_model(powers, damping):
    """The single pendulum L = θ̇²/2 + 9.81 cos θ with D = damping · (the law of power
    ``powers[0]``: 0 → |θ̇|, 1 → θ̇²/2), in library form."""
    lag = PolynomialTrigLibrary(["theta"], [True], poly_order=2, trig_order=1)
    ray = RayleighLibrary(["theta"], powers=powers)
    C = torch.zeros(len(lag), dtype=torch.float64)
    C[lag.names.index("theta_dot**2")] = 0.5
    C[lag.names.index("cos(theta)")] = 9.81
    E = torch.full((len(ray),), float(damping), dtype=torch.float64)
    return LagrangianModel(lag, ray, C, E)


def test_exact_data_bring_a_perturbed_start_back():
    system = make_system("single_pendulum", damping=0.18)
    data = simulate(system, n_trajectories=1, duration=1.0, rate=50.0, seed=3)
    model = _true_model((1,), 0.18)
    t, q = data.t[0][:26], data.q[0][:26]
    q0, qd0 = data.q[0, 0] + 0.05, data.qd[0, 0] - 0.3
    q_fit, qd_fit, info = fit_initial_state(model, t, q, q0, qd0, scale=[0.1], angles=[True],
                                            options={"step_size": 0.005}, iters=10, rtol=1e-12)
    np.testing.assert_allclose(q_fit, data.q[0, 0], atol=1e-6)
    np.testing.assert_allclose(qd_fit, data.qd[0, 0], atol=1e-5)
    assert info["cost"] < 1e-8 * info["cost_start"] and info["iterations"] >= 2


def test_a_start_that_does_not_integrate_is_returned_as_it_is():
    model = _true_model((1,), 0.18)
    with torch.no_grad():
        model.C.zero_()  # no kinetic energy: a singular mass matrix
    t = np.linspace(0.0, 0.5, 26)
    q0, qd0, info = fit_initial_state(model, t, np.zeros((26, 1)), np.array([0.3]),
                                      np.array([0.0]), scale=[0.1], angles=[True])
    assert (q0, qd0) == (0.3, 0.0) and info["iterations"] == 0
    assert info["cost"] == float("inf")


def test_with_coulomb_friction_the_fitted_start_rolls_out_closer():
    """σ = 1e-2 on q, the exact Coulomb model: from the smoother's state the velocity
    error lasts (a Coulomb-damped swing's decay is set by where it starts), from the
    fitted state the rollout follows the data to about the noise."""
    system = make_system("single_pendulum", damping_kind="coulomb", damping=0.18)
    raw = simulate(system, n_trajectories=4, duration=3.0, rate=50.0, seed=5)
    noisy = add_noise(raw, 1e-2, "q", seed=6)
    data = estimate_derivatives(noisy, SavitzkyGolay())
    model = _true_model((0,), 0.18)
    band = np.array([0.3])
    smoothed = evaluate_model(model, [data], [True], 2.0, band)
    fitted = evaluate_model(model, [data], [True], 2.0, band, start="fitted")
    assert fitted.rollout_rmse[0] < 0.5 * smoothed.rollout_rmse[0]
    assert fitted.rollout_rmse[0] < 2e-2
