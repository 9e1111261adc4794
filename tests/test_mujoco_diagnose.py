"""Issue 19, point 6: ``lsindy-diagnose`` on data from an independent engine (MuJoCo).

Each case of scripts/mujoco_sets.py (16 trajectories × 10 s at 50 Hz, seed 0) at σ = 0 and
1e-2, run through the installed console script with the commands of
scripts/mujoco_diagnose.py (its first anchor variant: a mass anchor for the passive cases,
the known input gain for the forced ones). Each must meet the issue's criteria
(``mujoco_diagnose.verdict``): the right effect first, on the right coordinate, its
coefficient within 10 %, the final model admissible (λ_min of M over the data ≥ 1e-3 × the
mass scale), the held-out rollout error falling; nothing added to a control.

The passive multi-DOF cases fail at the current code (docs/diagnosis/mujoco_baseline.md:
the mass anchor raises TypeError, and with kinetic anchors M is indefinite) and are marked
xfail (not strict) until issue 19's points 1-4 land. Slow: about 30 s per run."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("mujoco", reason="mujoco is not installed (it is in the dev extra)")

pytestmark = pytest.mark.slow

DRIVER = Path(__file__).resolve().parents[1] / "scripts" / "mujoco_diagnose.py"
ISSUE = "issue 19: the passive multi-DOF cases fail at the current code (mujoco_baseline.md)"
CASES = [pytest.param(name, marks=pytest.mark.xfail(reason=ISSUE, strict=False))
         for name in ("cartpole_coulomb", "cartpole_clean", "double_coulomb", "double_clean")]
CASES += ["pendulum_bias", "pendulum_delay", "pendulum_forced"]


@pytest.fixture(scope="module")
def driver():
    spec = importlib.util.spec_from_file_location("mujoco_diagnose", DRIVER)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
@pytest.mark.parametrize("name", CASES)
def test_diagnose_mujoco_case(driver, tmp_path, name, sigma):
    ms = driver.ms
    built = ms.build_case(name, sigma=sigma, seed=0, out_dir=tmp_path / "sets")
    label, extra = driver.variants(name)[0]
    rec = driver.run_one(name, sigma, built.path, tmp_path, label, extra)
    assert rec["returncode"] == 0, rec.get("error")
    assert driver.verdict(rec) == "meets", (rec["first"], rec["stopped_because"],
                                            rec["lambda_min_final"])
