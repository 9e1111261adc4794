"""Bad input gets a ValueError that names the problem."""
import numpy as np
import pytest

from lsindy_torch.data.trajectories import Trajectories
from lsindy_torch.identification.config import FitConfig
from lsindy_torch.identification.fit import fit
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.runs.pipeline import identify
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system

from helpers import run_config


@pytest.fixture(scope="module")
def pendulum():
    system = make_system("single_pendulum")
    data = simulate(system, n_trajectories=2, duration=2.0, seed=0)
    lib = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    return system, data, lib, RayleighLibrary(system.coordinates)


def test_wrong_shapes():
    with pytest.raises(ValueError, match=r"qd has shape"):
        Trajectories(t=np.arange(10.0), q=np.zeros((10, 2)), qd=np.zeros((10, 3)))
    with pytest.raises(ValueError, match=r"q must be"):
        Trajectories(t=np.arange(10.0), q=np.zeros(10))
    with pytest.raises(ValueError, match=r"t has shape"):
        Trajectories(t=np.arange(9.0), q=np.zeros((10, 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_or_inf_names_field_and_index(bad):
    q = np.zeros((10, 2))
    q[4, 1] = bad
    with pytest.raises(ValueError, match=r"q holds NaN or inf \(first at index \(0, 4, 1\)\)"):
        Trajectories(t=np.arange(10.0), q=q)


def test_non_increasing_time():
    with pytest.raises(ValueError, match="not increasing in trajectory 0 at sample 3"):
        Trajectories(t=np.array([0, 1, 2, 2, 3.0]), q=np.zeros((5, 1)))


def test_fewer_samples_than_terms(pendulum):
    system, data, lib, ray = pendulum
    tiny = data.select(slice(0, 1))
    tiny = Trajectories(t=tiny.t[:, :5], q=tiny.q[:, :5], qd=tiny.qd[:, :5], qdd=tiny.qdd[:, :5])
    with pytest.raises(ValueError, match="fewer samples than candidate terms: 5 equation rows"):
        fit(tiny, lib, ray, known={"theta_dot**2": 0.5})
    short = data.select(slice(0, 1))
    with pytest.raises(ValueError, match="fewer weak-form rows than candidate terms"):
        fit(short, lib, ray, known={"theta_dot**2": 0.5}, config=FitConfig(regression={"weak_window": 1.5}))


def test_anchor_not_in_library(pendulum):
    _, data, lib, ray = pendulum
    with pytest.raises(ValueError, match=r"anchor term 'theta_dot\*\*4' is not in the library"):
        fit(data, lib, ray, known={"theta_dot**4": 1.0})


def test_passive_without_anchor(pendulum):
    _, data, lib, ray = pendulum
    with pytest.raises(ValueError, match="only up to a scale"):
        fit(data, lib, ray)


def test_unknown_system_name():
    with pytest.raises(ValueError, match="triple_pendulum.*single_pendulum"):
        identify(run_config("triple_pendulum"))


def test_unknown_system_parameter():
    cfg = run_config("single_pendulum")
    cfg["system"]["params"] = {"mass": 2.0}
    with pytest.raises(ValueError, match="mass"):
        identify(cfg)


def test_bad_optimizer_settings():
    with pytest.raises(ValueError, match="optimizer.name"):
        FitConfig(optimizer={"name": "adam"})
    with pytest.raises(ValueError, match=r"^optimizer\.learning_rate is not an option"):
        identify(run_config("single_pendulum", optimizer={"name": "apgd", "learning_rate": 1}))


def test_negative_noise():
    with pytest.raises(ValueError, match="noise.sigma"):
        identify(run_config("single_pendulum", noise={"sigma": -1.0}))


def test_missing_derivatives(pendulum):
    _, data, lib, ray = pendulum
    no_qdd = Trajectories(t=data.t, q=data.q, qd=data.qd)
    with pytest.raises(ValueError, match="estimate them first"):
        fit(no_qdd, lib, ray, known={"theta_dot**2": 0.5},
            config=FitConfig(regression={"formulation": "strong"}))
    # the weak form needs no q̈, but it does need q̇
    fit(no_qdd, lib, ray, known={"theta_dot**2": 0.5},
        config=FitConfig(regression={"formulation": "weak", "weak_window": 0.2}))
    with pytest.raises(ValueError, match="estimate them first"):
        fit(Trajectories(t=data.t, q=data.q), lib, ray, known={"theta_dot**2": 0.5},
            config=FitConfig(regression={"formulation": "weak"}))
