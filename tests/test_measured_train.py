"""Measured data in one command (issue 20, point 4): ``lsindy-train data.path=rig.csv
data.coordinates=[...]`` identifies L and D and writes result.json / model.pt without truth
fields; ``lsindy-diagnose data.path=...`` needs no ``data=measured``; the default split holds
out validation data; a missing anchor lists the choices; an undeclared angle is warned of.
Oracle: a simulated damped pendulum (L = ½ θ̇² + 9.81 cos θ, D = 0.18 θ̇²/2) written as CSV."""
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from helpers import run_config
from lsindy_torch.dynamics.checkpoint import load_checkpoint
from lsindy_torch.cli import select_measured_data
from lsindy_torch.errors import UserError
from lsindy_torch.data.measured import AngleWarning, load_measured
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.runs.result import write_outputs
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

BIN = Path(sys.executable).parent
TEMPLATE = Path(__file__).resolve().parents[1] / "conf" / "data" / "measured.yaml"


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Three 6 s swings of the pendulum in one CSV (t, traj, theta)."""
    d = simulate(make_system("single_pendulum"), n_trajectories=3, duration=6.0, rate=50.0,
                 seed=1)
    rows = [np.hstack([d.t[k][:, None], np.full((d.n_samples, 1), k), d.q[k]])
            for k in range(3)]
    path = tmp_path_factory.mktemp("rig") / "rig.csv"
    np.savetxt(path, np.vstack(rows), delimiter=",", header="t,traj,theta", comments="")
    return path


def _data(path, **over) -> dict:
    template = OmegaConf.to_container(OmegaConf.load(TEMPLATE))
    return {**template, "path": str(path), "coordinates": ["theta"], "trajectory": "traj",
            "angles": ["theta"], **over}


def test_identify_measured_writes_outputs_without_truth(rig, tmp_path):
    cfg = run_config("double_pendulum", anchor={"theta_dot**2": 0.5}, data=None)
    cfg["data"] = _data(rig)
    run = identify(cfg)
    L = run.fit.model.lagrangian_terms()
    assert L["theta_dot**2"] == 0.5 and L["cos(theta)"] == pytest.approx(9.81, rel=1e-3)
    (d_term, d_value), = run.fit.model.dissipation_terms().items()
    assert d_term == "theta_dot**2/2" and d_value == pytest.approx(0.18, rel=1e-2)
    paths = write_outputs(run, tmp_path)
    result = json.loads(paths["result"].read_text())
    assert result["system"] == "measured" and result["data"]["validation"]
    assert not [k for k in result if k.startswith("true_") or k in ("true_positives",
                                                                    "exact_support")]
    model, meta = load_checkpoint(paths["model"])
    assert meta["extra"] == {"system": "measured", "truth": None}
    assert model.coordinates == ("theta",)


def test_default_split_holds_out_validation(rig, tmp_path):
    several = load_measured(_data(rig))
    assert len(several.train) == 2 and len(several.validation) == 1
    assert float(several.source["validation"][0]["trajectory"]) == 2
    rows = np.loadtxt(rig, delimiter=",", skiprows=1)
    path = tmp_path / "one.csv"
    np.savetxt(path, rows[rows[:, 1] == 0], delimiter=",", header="t,traj,theta", comments="")
    one = load_measured(_data(path))
    (train,), (val,) = one.train, one.validation
    assert val.t[0, 0] == pytest.approx(0.75 * 5.98, abs=0.02) and train.t[0, -1] < val.t[0, 0]


def test_missing_anchor_lists_every_choice(rig):
    cfg = run_config("double_pendulum", anchor="mass", data=None)
    cfg["data"] = _data(rig)
    with pytest.raises(UserError) as err:
        identify(cfg)
    msg = str(err.value)
    assert "anchor='{theta_dot**2: 0.5}'" in msg      # a kinetic term
    assert "anchor='{mass: {theta: 1.5}}'" in msg     # a mass
    assert "'+inputs.u={coordinate: theta, gain: 1.0}'" in msg  # an input with a known gain


def test_undeclared_angle_is_warned_of(rig, tmp_path):
    with pytest.warns(AngleWarning, match=r"'theta' is not in data.angles but its name looks"):
        load_measured(_data(rig, angles=[]))
    t = np.linspace(0, 4, 200)
    path = tmp_path / "spin.csv"
    np.savetxt(path, np.stack([t, 3.0 * t, 0.1 * np.sin(t)], 1), delimiter=",",
               header="t,q,x", comments="")
    with pytest.warns(AngleWarning, match=r"'q' is not in data.angles but its range 12 exceeds"):
        load_measured(_data(path, coordinates=["q", "x"], trajectory=None, angles=[]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", AngleWarning)  # a short-range length: no warning
        load_measured(_data(path, coordinates=["x"], trajectory=None, angles=[]))


def test_data_path_selects_measured_data():
    assert select_measured_data(["data.path=a.csv", "seed=1"])[-1] == "data=measured"
    assert select_measured_data(["data=cartpole_real", "data.path=a.csv"]) == [
        "data=cartpole_real", "data.path=a.csv"]
    assert select_measured_data(["seed=1"]) == ["seed=1"]


def _run(script, *args):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([str(BIN / script), *args], capture_output=True, text=True,
                          timeout=600, env=env)


def test_train_console_script_on_a_csv(rig, tmp_path):
    out = _run("lsindy-train", f"data.path={rig}", "data.coordinates=[theta]",
               "data.trajectory=traj", "data.angles=[theta]", "anchor={theta_dot**2: 0.5}",
               "logger=none", "threads=1", "rollout.horizon=2.0", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["system"] == "measured" and "true_lagrangian" not in result
    assert result["lagrangian"]["cos(theta)"] == pytest.approx(9.81, rel=1e-3)
    assert result["rollout"]["status"] == "ok"
    assert result["rollout"]["rmse"]["theta"] < 1e-2
    assert (tmp_path / "model.pt").exists() and (tmp_path / "complete.json").exists()


@pytest.mark.slow
def test_diagnose_console_script_without_naming_measured(rig, tmp_path):
    out = _run("lsindy-diagnose", f"data.path={rig}", "data.coordinates=[theta]",
               "data.trajectory=traj", "data.angles=[theta]", "anchor={theta_dot**2: 0.5}",
               "threads=1", "diagnose.max_steps=0", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 0, out.stderr[-3000:]
    payload = json.loads((tmp_path / "diagnosis.json").read_text())
    assert payload["stopped_because"].startswith("max_steps is 0")
