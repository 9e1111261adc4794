"""Mass anchors in the diagnosis: ``anchor={mass: {<coordinate>: <mean mass>}}`` fixes the
scale of every fit of the loop (a known total mass on a slide, a link's inertia about its
joint), for one coordinate or several; and every model the loop holds is admissible.

Oracle: the simulator's undeclared Coulomb friction and its coefficient; the anchors'
values are the true mean ∂²L/∂q̇² (constant for these systems: 2·the q̇² coefficient).
"""
from __future__ import annotations

import json

import pytest

from lsindy_torch.diagnosis.report import write_diagnosis
from lsindy_torch.systems import make_system
from test_diagnose import TOLERANCE, check_first_step, run_case


def test_one_mass_anchor_fixes_the_scale_of_the_loop(tmp_path):
    """Single pendulum (L = ½ θ̇² + g cos θ, so the mean ∂²L/∂θ̇² is 1), Coulomb 0.18
    undeclared: found first, within 10 %, with the mass anchor instead of a known term."""
    system = make_system("single_pendulum", damping_kind="coulomb", damping=0.18)
    run = run_case(tmp_path, system, 0.0, {"mass": {"theta": 1.0}})
    check_first_step(run, "coulomb", "theta", 0.18, TOLERANCE[0.0])
    d = run.diagnosis
    assert d.final.lagrangian_terms()["theta_dot**2"] == pytest.approx(0.5, rel=1e-6)
    paths = write_diagnosis(run, tmp_path / "out")
    payload = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    for key in ("admissibility_initial", "admissibility_final"):
        assert payload[key]["admissible"], payload[key]
        assert payload[key]["min_mass_eigenvalue"] >= 1e-3 * (1 - 1e-6)
    assert payload["steps"][0]["admissibility"]["admissible"]
    report = (tmp_path / "out" / "report.md").read_text()
    assert "mass anchors" in report and "admissible: least eigenvalue" in report
    assert paths  # written


@pytest.mark.slow
def test_a_mass_anchor_per_coordinate_on_the_cart_pendulum(tmp_path):
    """Cart pendulum, Coulomb on both joints undeclared, a mean mass per coordinate
    (1.5 on x, 2·0.25 = 0.5 on θ): Coulomb first, within 10 %."""
    system = make_system("cart_pendulum", damping_kind="coulomb")
    truth = dict(zip(system.coordinates, system.damping))
    run = run_case(tmp_path, system, 0.0, {"mass": {"x": 1.5, "theta": 0.5}},
               rollout_start="fitted")
    first = run.diagnosis.steps[0]
    c = first["coordinate"]
    check_first_step(run, "coulomb", c, truth[c], TOLERANCE[0.0])
