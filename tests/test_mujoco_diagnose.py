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

import json
import subprocess
import sys
from pathlib import Path

import pytest
import sympy as sp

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


def _diagnose_with_absolute_rates(driver, name, path, extra, tmp_path) -> Path:
    """``lsindy-diagnose`` on case ``name``'s set at ``path`` as the driver runs it, but
    with the dissipation declared on the absolute rates; the run directory."""
    declared = [o for o in driver.base_overrides(name, path)
                if o != "library.rayleigh.rates=relative"]
    run_dir = tmp_path / "run"
    proc = subprocess.run([str(Path(sys.executable).parent / "lsindy-diagnose"), *declared,
                           *extra, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, cwd=driver.ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return run_dir


def test_a_degenerate_double_pendulum_is_repaired_before_the_screen(driver, tmp_path):
    """Issue 19 point 3: the MuJoCo double pendulum (clean: viscous 0.1 in the shoulder,
    0.05 in the elbow on the relative rate θ̇2 − θ̇1), 4 × 5 s, σ = 0, one kinetic anchor,
    declared with dissipation on the absolute rates only. Its declared fit has no θ̇2
    inertia but the admissibility bound's: the report says so first, and the loop widens
    the dissipation to the chain's relative rates before it screens, which gives the
    physical L and D (b/2 = 0.05 and 0.025 within 2 %), and then adds nothing."""
    ms = driver.ms
    built = ms.build_case("double_clean", sigma=0.0, seed=0, n_traj=4, duration=5.0,
                          out_dir=tmp_path / "sets")
    label, extra = driver.variants("double_clean")[1]
    assert extra[0].startswith("anchor={theta1_dot**2:")
    run_dir = _diagnose_with_absolute_rates(driver, "double_clean", built.path, extra, tmp_path)
    d = json.loads((run_dir / "diagnosis.json").read_text())
    repair = d["repair"]
    assert "admissibility bound" in repair["problem"], repair
    assert repair["repaired"] and repair["tried"][0]["lifted"], repair
    assert repair["by"] == repair["tried"][0]["what"]
    assert "relative rates of the chain" in repair["by"]
    assert not d["admissibility_initial"]["admissible"] or d["admissibility_initial"]["on_bound"]
    assert d["admissibility_final"]["admissible"]
    assert not d["admissibility_final"]["on_bound"]
    assert d["steps"] == [], d["steps"]
    assert d["stopped_because"].startswith("nothing missing")
    D = sp.sympify(d["final_dissipation"])
    a, b = sp.symbols("theta1_dot theta2_dot")
    poly = sp.Poly(sp.expand(D), a, b)
    # D = c1 θ̇1² + c2 (θ̇2 − θ̇1)²: the θ̇1θ̇2 coefficient is −2 c2, θ̇2²'s is c2
    c2 = float(poly.coeff_monomial(b**2))
    c1 = float(poly.coeff_monomial(a**2)) - c2
    assert abs(c1 - 0.05) < 0.02 * 0.05 and abs(c2 - 0.025) < 0.02 * 0.025, (c1, c2)
    assert float(poly.coeff_monomial(a * b)) == pytest.approx(-2 * c2, rel=1e-3)
    report = (run_dir / "report.md").read_text()
    assert report.index("The declared model is degenerate") < report.index("## Declared model")
    assert "Repair: the declared dissipation widened to the relative rates" in report


@pytest.mark.slow
def test_a_degenerate_double_pendulum_with_elbow_friction_is_said_to_stay_so(driver, tmp_path):
    """The MuJoCo double pendulum with an undeclared elbow Coulomb friction (0.3 N·m), 8 ×
    6 s, σ = 0, one kinetic anchor and dissipation declared on the absolute rates only:
    the widening to the chain does not lift the degeneracy (the missing friction does not
    go through D's rates), and no effect's refit makes the model physical (each stays on
    the bound, or gives the elbow a negative friction). So nothing is accepted, and the
    report says the model is still degenerate, never "nothing missing"; a mass anchor
    finds the friction (docs/diagnosis/mujoco.md)."""
    built = driver.ms.build_case("double_coulomb", sigma=0.0, seed=0, n_traj=8,
                                 duration=6.0, out_dir=tmp_path / "sets")
    _, extra = driver.variants("double_coulomb")[1]
    run_dir = _diagnose_with_absolute_rates(driver, "double_coulomb", built.path, extra,
                                            tmp_path)
    d = json.loads((run_dir / "diagnosis.json").read_text())
    repair = d["repair"]
    assert repair["tried"] and not repair["repaired"], repair
    assert "relative rates of the chain" in repair["kept"]
    assert d["steps"] == [], [s["effect"] for s in d["steps"]]
    assert d["stopped_because"].startswith("the model is still degenerate")
    report = (run_dir / "report.md").read_text()
    assert "did not lift the degeneracy" in report
    assert "no accepted effect lifted the degeneracy" in report
