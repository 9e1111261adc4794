"""Issue 19, point 6: ``lsindy-diagnose`` on data from an independent engine (MuJoCo).

Each case of scripts/mujoco_sets.py (16 trajectories × 10 s at 50 Hz, seed 0) at σ = 0 and
1e-2, run through the installed console script with the commands of
scripts/mujoco_diagnose.py (its first anchor variant: a mass anchor for the passive cases,
the known input gain for the forced ones). Each must meet the issue's criteria
(``mujoco_diagnose.verdict``): the right effect first, on the right coordinate, its
coefficient within 10 %, the final model admissible (λ_min of M over the data ≥ 1e-3 × the
mass scale), the held-out rollout error falling; nothing added to a control.

Before the admissibility constraint the passive multi-DOF cases failed
(docs/diagnosis/mujoco_baseline.md: the mass anchor raised TypeError, and with kinetic
anchors M was indefinite); docs/diagnosis/mujoco.md has the runs at the current code.
Slow: about 30 s to 2 min per run; one small cart-pole set runs in the default suite."""
from __future__ import annotations


import pytest

from helpers import load_script

pytest.importorskip("mujoco", reason="mujoco is not installed (it is in the dev extra)")

CASES = ["cartpole_coulomb", "cartpole_clean", "double_coulomb", "double_clean",
         "pendulum_bias", "pendulum_delay", "pendulum_forced"]


@pytest.fixture(scope="module")
def driver():
    return load_script("mujoco_diagnose")


def test_a_small_stuck_cart_through_the_console_script(driver, tmp_path):
    """The passive MuJoCo cart-pole whose cart sticks (Coulomb 0.4 N on the slide,
    undeclared), 8 × 6 s at σ = 1e-2, one mass anchor (1.5 kg on x): Coulomb on x first,
    within 10 %, the final model admissible, the held-out rollout error falling."""
    ms = driver.ms
    built = ms.build_case("cartpole_coulomb", sigma=1e-2, seed=0, n_traj=8, duration=6.0,
                          out_dir=tmp_path / "sets")
    label, extra = driver.variants("cartpole_coulomb")[0]
    assert extra == ["anchor={mass: {x: 1.5}}"]
    rec = driver.run_one("cartpole_coulomb", 1e-2, built.path, tmp_path, label, extra)
    assert rec["returncode"] == 0, rec.get("error")
    assert driver.verdict(rec) == "meets", (rec["first"], rec["stopped_because"])


@pytest.mark.slow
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
