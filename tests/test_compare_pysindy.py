"""Smoke test of scripts/compare_pysindy.py (the PySINDy comparison): its core on one system,
one noise level and one PySINDy method, in a few seconds. Skipped without the optional
``peers`` extra (pysindy)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("pysindy")

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "compare_pysindy.py"


@pytest.fixture(scope="module")
def compare():
    spec = importlib.util.spec_from_file_location("compare_pysindy", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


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
