"""Smoke test of scripts/compare_pysindy.py (the PySINDy comparison): its core on one system,
one noise level and one PySINDy method, in a few seconds. Skipped without the optional
``peers`` extra (pysindy)."""
from __future__ import annotations


import pytest

from helpers import load_script

pytest.importorskip("pysindy")



@pytest.fixture(scope="module")
def compare():
    return load_script("compare_pysindy")


def test_library_sizes(compare):
    from lsindy_torch.systems import make_system
    sizes = {name: len(compare.PolyTrigFeatures(make_system(name).coordinates,
                                                make_system(name).angles))
             for name in compare.SYSTEMS}
    assert sizes == {"single_pendulum": 15, "cart_pendulum": 50, "double_pendulum": 78,
                     "spherical_pendulum": 50}


def test_one_cell_stlsq(compare):
    (rec,) = compare.run_cell("single_pendulum", 1e-3, 0, ["stlsq"], n_trajectories=5,
                              log=lambda *_: None)
    assert rec["status"] == "ok", rec["message"]
    # the single pendulum's q̈ = −(g/l) sin θ − b θ̇ lies in the library: STLSQ finds it
    assert rec["support_text"] == "exact"
    assert rec["qdd_error"]["max"] < 1e-2
    assert not rec["rollout"]["diverged"]
    assert rec["rollout"]["rmse_max"] < 1e-2
    assert rec["fit_time"] > 0 and rec["fit_and_selection_time"] >= rec["fit_time"]
