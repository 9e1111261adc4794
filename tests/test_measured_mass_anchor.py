"""Mass anchors in the identification of measured data (issue 19, point 2):
``anchor={mass: {<coordinate>: <mean mass>}}`` fixes the scale of L from a CSV, for one
coordinate or several, and the result is admissible. Oracle: simulated systems written as
CSV, whose true mean ∂²L/∂q̇² are the anchors (2 × the q̇² coefficient here)."""
import numpy as np
import pytest
from omegaconf import OmegaConf
from pathlib import Path

from helpers import run_config
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

TEMPLATE = Path(__file__).resolve().parents[1] / "conf" / "data" / "measured.yaml"


def _csv(system, path, n=4, duration=5.0):
    d = simulate(system, n_trajectories=n, duration=duration, rate=50.0, seed=1)
    rows = [np.hstack([d.t[k][:, None], np.full((d.n_samples, 1), k), d.q[k]])
            for k in range(n)]
    np.savetxt(path, np.vstack(rows), delimiter=",",
               header=",".join(["t", "traj", *system.coordinates]), comments="")
    return path


def _cfg(path, system, anchor):
    template = OmegaConf.to_container(OmegaConf.load(TEMPLATE))
    cfg = run_config(system.name, anchor=anchor, data=None)
    cfg["data"] = {**template, "path": str(path), "coordinates": list(system.coordinates),
                   "trajectory": "traj",
                   "angles": [c for c, a in zip(system.coordinates, system.angles) if a]}
    cfg["library"] = {"rayleigh": {"powers": [1], "rates": "absolute"}}
    return cfg


def test_one_mass_anchor_on_a_measured_pendulum(tmp_path):
    system = make_system("single_pendulum", damping=0.18)
    run = identify(_cfg(_csv(system, tmp_path / "p.csv"), system, {"mass": {"theta": 1.0}}))
    L = run.fit.model.lagrangian_terms()
    assert L["theta_dot**2"] == pytest.approx(0.5, rel=1e-6)
    assert L["cos(theta)"] == pytest.approx(9.81, rel=1e-3)
    assert run.fit.admissibility["admissible"]
    assert run.to_json()["anchor"]["mass"] == {"theta": 1.0}


def test_a_mass_anchor_per_coordinate_on_a_measured_cart_pendulum(tmp_path):
    """Mean masses 1.5 on x and 0.5 on θ (L = ¾ ẋ² + ½ ẋθ̇ cos θ + ¼ θ̇² + 4.905 cos θ)."""
    system = make_system("cart_pendulum")
    L_true = {"x_dot**2": 0.75, "theta_dot**2": 0.25}
    anchor = {"mass": {"x": 2 * L_true["x_dot**2"], "theta": 2 * L_true["theta_dot**2"]}}
    run = identify(_cfg(_csv(system, tmp_path / "c.csv", n=6), system, anchor))
    L = run.fit.model.lagrangian_terms()
    for term, value in L_true.items():
        assert L[term] == pytest.approx(value, rel=1e-3)
    assert L["cos(theta)"] == pytest.approx(4.905, rel=1e-2)
    assert set(run.to_json()["anchor"]["pivot"]) == {"x", "theta"}
    assert run.fit.admissibility["admissible"]
