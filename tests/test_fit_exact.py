"""Exact simulated data (default protocol): each of the paper's four systems is identified
with the exact support of Table 1, passive and active, every coefficient within the
tolerance docs/results/README.md claims: 1e-4 in the weak form (the quadrature error of its
test-function integrals) and 1e-12 in the strong form (exact q̈: rounding only). Measured by
``python scripts/exact_data.py`` (docs/exact_data.md): at most 4.9e-5 weak, 3.2e-13 strong.

The oracle is the system's own sympy L and D, expressed on the cleaned library
(metrics.express_in_library) — independent of the fit.
"""
import pytest

from lsindy_torch.runs.pipeline import identify

from helpers import SYSTEM_NAMES, run_config

# Table 1 of the paper, as {term: coefficient} on our library (D written as e·q̇²/2).
# The claims (docs/results/README.md, "Exact data"), as relative coefficient errors
TOLERANCE = {"weak": 1e-4, "strong": 1e-12}

TABLE1 = {
    "single_pendulum": ({"theta_dot**2": 0.5, "cos(theta)": 9.81}, {"theta_dot**2/2": 0.18}),
    "cart_pendulum": ({"x_dot**2": 0.75, "theta_dot*x_dot*cos(theta)": 0.5,
                       "theta_dot**2": 0.25, "cos(theta)": 4.905},
                      {"x_dot**2/2": 0.5, "theta_dot**2/2": 0.5}),
    "double_pendulum": ({"theta1_dot**2": 1.0, "theta2_dot**2": 0.5, "cos(theta1)": 19.62,
                         "cos(theta2)": 9.81, "theta1_dot*theta2_dot*sin(theta1)*sin(theta2)": 1.0,
                         "theta1_dot*theta2_dot*cos(theta1)*cos(theta2)": 1.0},
                        {"theta1_dot**2/2": 0.5, "theta2_dot**2/2": 0.5}),
    "spherical_pendulum": ({"theta_dot**2": 0.5, "phi_dot**2*sin(theta)**2": 0.5,
                            "cos(theta)": 9.81},
                           {"theta_dot**2/2": 0.1, "phi_dot**2/2": 0.1}),
}


@pytest.mark.parametrize("formulation", ["weak", "strong"])
@pytest.mark.parametrize("mode", ["passive", "active"])
@pytest.mark.parametrize("system", SYSTEM_NAMES)
def test_exact_data_recovers_table1(system, mode, formulation):
    run = identify(run_config(system, mode=mode,
                              optimizer={"name": "apgd"}, regression={"formulation": formulation}))
    true_L, true_D = TABLE1[system]
    # The oracle agrees with Table 1 (the truth is in the library, on these very terms).
    assert run.truth.representable
    assert run.truth.lagrangian == pytest.approx(true_L, rel=1e-9)
    assert run.truth.dissipation == pytest.approx(true_D, rel=1e-9)
    learned_L = run.fit.model.lagrangian_terms()
    learned_D = run.fit.model.dissipation_terms()
    assert set(learned_L) == set(true_L), (learned_L, true_L)
    assert set(learned_D) == set(true_D), (learned_D, true_D)
    for learned, truth in ((learned_L, true_L), (learned_D, true_D)):
        for name, value in truth.items():
            assert learned[name] == pytest.approx(value, rel=TOLERANCE[formulation]), name
    if mode == "active":
        assert run.known == {}  # the known torque alone fixes the scale
    else:
        assert len(run.known) == 1
    m = run.metrics()
    assert m["false_positives"] == 0 and m["false_negatives"] == 0
    assert m["max_rel_coef_error"] < TOLERANCE[formulation]


def test_partial_prior_knowledge_moves_known_terms_right():
    """Eq. 15: known terms with known coefficients go to the right-hand side; the rest is
    identified around them (here gravity and the anchor known, passive double pendulum)."""
    known = {"theta1_dot**2": 1.0, "cos(theta1)": 19.62, "cos(theta2)": 9.81}
    run = identify(run_config("double_pendulum", anchor=None, known=known,
                              optimizer={"name": "apgd"}, regression={"formulation": "strong"}))
    true_L, true_D = TABLE1["double_pendulum"]
    assert run.known == known
    assert run.fit.model.lagrangian_terms() == pytest.approx(true_L, rel=1e-6)
    assert run.fit.model.dissipation_terms() == pytest.approx(true_D, rel=1e-6)


def test_wrong_prior_knowledge_shows_in_the_residual():
    """A wrong known coefficient cannot be absorbed: the fit residual is no longer ~0."""
    strong = {"formulation": "strong"}
    good = identify(run_config("single_pendulum", anchor=None, regression=strong,
                               known={"theta_dot**2": 0.5, "cos(theta)": 9.81}))
    bad = identify(run_config("single_pendulum", anchor=None, regression=strong,
                              known={"theta_dot**2": 0.5, "cos(theta)": 5.0}))
    assert good.fit.residual_rms < 1e-8
    assert bad.fit.residual_rms > 1e-2


def test_degenerate_data_warn_with_the_condition_number():
    """The paper's cart protocol (x = 0, at rest) makes the data degenerate: the fit warns,
    names the invisible combination and records the condition number; varied data do not."""
    import math
    import warnings

    from lsindy_torch.identification.problem import IllConditionedWarning

    cfg = run_config("cart_pendulum", optimizer={"name": "apgd"}, regression={"formulation": "strong"})
    cfg["system"]["initial_conditions"] = {"q": [[0, 0], [-math.pi, math.pi]],
                                           "qd": [[0, 0], [0, 0]]}
    with pytest.warns(IllConditionedWarning, match="condition number"):
        bad = identify(cfg)
    assert bad.to_json()["condition_number"] > 1e10
    with warnings.catch_warnings():
        warnings.simplefilter("error", IllConditionedWarning)
        good = identify(run_config("cart_pendulum",
                                   optimizer={"name": "apgd"}, regression={"formulation": "strong"}))
    assert good.to_json()["condition_number"] < 1e8
