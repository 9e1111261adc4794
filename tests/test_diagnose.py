"""The diagnosis loop on data with an undeclared effect, through the CSV path a user takes.

Each case simulates a system whose truth has an effect the declared model (L library +
viscous D) lacks, writes it to CSV (one trajectory column), and runs
:func:`~lsindy_torch.diagnosis.run.run_diagnosis` with a measured-data config. Oracle: the
simulator's known effect and coefficient. The control has nothing undeclared.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace

import numpy as np
import pytest
import sympy as sp

from lsindy_torch.diagnosis.run import run_diagnosis
from lsindy_torch.diagnosis.report import write_diagnosis
from lsindy_torch.data.forcing import Multisine
from lsindy_torch.data.noise import add_noise
from lsindy_torch.data.simulate import simulate
from lsindy_torch.systems import make_system
from lsindy_torch.systems.generic import SympySystem

PENDULUM_L = "0.5*theta_dot**2 + 9.81*cos(theta)"


# The cases with an undeclared effect: (system, anchor, true coefficient(s) of the effect,
# keyword arguments of run_case). scripts/diagnosis_noise.py measures them too.
def coulomb_single():
    return (make_system("single_pendulum", damping_kind="coulomb", damping=0.18),
            {"theta_dot**2": 0.5}, {"theta": 0.18}, {})


def biased(amplitude=5.0):
    system = SympySystem("biased", ["theta"], PENDULUM_L, "0.05*theta_dot**2", ["0.4"],
                         angles=[True], initial_conditions={"q": [[-2, 2]], "qd": [[-1, 1]]})
    return system, None, {"theta": 0.4}, {"forcing": Multisine(amplitude=amplitude),
                                          "inputs": {"tau": {"coordinate": "theta", "gain": 1.0}}}


def stiff():
    # Declared L: first-order trig terms only. With cos 2θ and sin²θ in the library, the
    # potential 3θ⁴/4 is nearly in its span over |θ| < 1.5 (cos 2θ = 1 − 2θ² + ⅔θ⁴ − ...),
    # so the fit absorbs the spring into wrong trig terms and the residual shows nothing.
    system = SympySystem("stiff", ["theta"], PENDULUM_L, "0.05*theta_dot**2",
                         ["-3.0*theta**3"], angles=[True],
                         initial_conditions={"q": [[-1.5, 1.5]], "qd": [[-1, 1]]})
    return system, {"theta_dot**2": 0.5}, {"theta": 3.0}, {"trig_order": 1}


def delayed():
    """A forced pendulum whose actuator acts ``COMMAND_DELAY`` samples after the recorded
    command (the CSV's input leads the applied force), declared without the delay."""
    system = SympySystem("delayed", ["theta"], PENDULUM_L, "0.05*theta_dot**2", None,
                         angles=[True], initial_conditions={"q": [[-2, 2]], "qd": [[-1, 1]]})
    return system, None, {"forcing": Multisine(amplitude=5.0), "command_delay": COMMAND_DELAY,
                          "inputs": {"tau": {"coordinate": "theta", "gain": 1.0}}}


COMMAND_DELAY = 2  # samples (40 ms at 50 Hz)
SATURATION = 2.5   # the actuator's force s·tanh(u/s)


@dataclass(frozen=True)
class _Saturated:
    """A forcing spec whose signal is ``s·tanh(inner(t)/s)``: the force of an actuator
    that saturates at ``s``, commanded with ``inner``."""

    inner: Multisine
    s: float

    def draw(self, rng, n_dof):
        signal = self.inner.draw(rng, n_dof)
        return lambda t: self.s * np.tanh(signal(t) / self.s)


def saturated():
    """A forced pendulum whose actuator saturates (force s·tanh(u/s), s = 2.5, for a
    command u of peak 5), declared with a linear input of known gain 1."""
    system, _, _ = delayed()
    return system, None, {"forcing": _Saturated(Multisine(amplitude=5.0), SATURATION),
                          "command": lambda tau: SATURATION * np.arctanh(tau / SATURATION),
                          "inputs": {"tau": {"coordinate": "theta", "gain": 1.0}}}


def coulomb_double():
    return (make_system("double_pendulum", damping_kind="coulomb", damping=(0.5, 0.5)),
            {"theta1_dot**2": 1.0}, {"theta1": 0.5, "theta2": 0.5}, {})


def coulomb_cart():
    """Both kinetic coefficients known (one per coordinate). With ẋ² alone, at σ = 1e-2 the
    fit drifts towards the centre-of-mass Lagrangian ¾ (ẋ + ⅓ θ̇ cos θ)², whose θ residual
    is cos θ times the x residual, and a −ẋ-on-θ coupling is ranked first (see
    lsindy_torch/regression/anchor.py and docs/robustness.md: the same degeneracy as
    anchor=masses)."""
    system = make_system("cart_pendulum", damping_kind="coulomb")
    L = sp.expand(system.lagrangian)
    x_dot, theta_dot = sp.Symbol("x_dot", real=True), sp.Symbol("theta_dot", real=True)
    anchor = {"x_dot**2": float(L.coeff(x_dot, 2)),
              "theta_dot**2": float(L.coeff(theta_dot, 2).subs(x_dot, 0))}
    return system, anchor, dict(zip(system.coordinates, system.damping)), {}


def _write_csv(data, path, input_name=None):
    cols = ["t", "traj", *data.coordinates]
    rows = []
    for k in range(data.n_trajectories):
        block = [data.t[k][:, None], np.full((data.n_samples, 1), k), data.q[k]]
        if input_name is not None:
            block.append(data.tau[k])
        rows.append(np.hstack(block))
    if input_name is not None:
        cols.append(input_name)
    np.savetxt(path, np.vstack(rows), delimiter=",", header=",".join(cols), comments="")


def _config(path, data, anchor, angles, n_val=3, inputs=None, trig_order=2, **diagnose):
    cfg = {
        "seed": 0, "anchor": anchor, "known": {},
        "data": {"kind": "measured", "path": str(path), "time": "t",
                 "coordinates": list(data.coordinates), "trajectory": "traj",
                 "angles": [c for c, a in zip(data.coordinates, angles) if a],
                 "inputs": list(inputs or {}),
                 "split": {"by": "trajectory",
                           "validation": list(range(data.n_trajectories - n_val,
                                                    data.n_trajectories))}},
        "system": {"library": {"poly_order": 2, "trig_order": trig_order}},
        "library": {"rayleigh": {"powers": [1], "rates": "absolute"}},
        "derivative": {"name": "savgol", "window": None, "order": 3},
        "optimizer": {"name": "apgd"},
        "inputs": inputs or {},
        "diagnose": {"max_steps": 2, "n_boot": 50, **diagnose},
    }
    return cfg


def simulate_case(system, sigma, n=11, forcing=None, seed=1):
    data = simulate(system, n_trajectories=n, duration=5.0, rate=50.0, seed=seed, forcing=forcing)
    return add_noise(data, sigma, "q", seed=seed + 1)


def delay_of(step) -> tuple[int, float] | None:
    """(d, k) of a step that added k·(tau_lag<d> − tau) on θ (the delay it implies is k·d
    samples), else None."""
    (name, k), = step["coefficient"].items()
    lag = re.fullmatch(r"-tau \+ tau_lag(\d+) @ theta", name)
    return (int(lag.group(1)), k) if step["effect"] == "input_delay" and lag else None


def saturation_of(step, train) -> tuple[float, float, float]:
    """(ℓ, k, error) of a step that added k·(ℓ·tanh(tau/ℓ) − tau) on θ: error is the RMS
    of the learned input map u + k·(ℓ·tanh(u/ℓ) − u) against the true SATURATION·tanh(u/
    SATURATION) over the recorded commands of ``train``, relative to the latter's RMS."""
    (name, k), = step["coefficient"].items()
    level = float(re.fullmatch(r"-tau \+ ([0-9.e+-]+)\*tanh\(.*\) @ theta", name).group(1))
    u = np.concatenate([s.u[..., 0].ravel() for s in train])
    learned = u + k * (level * np.tanh(u / level) - u)
    true = SATURATION * np.tanh(u / SATURATION)
    return level, k, float(np.sqrt(np.mean((learned - true) ** 2) / np.mean(true**2)))


def _command_leads(data, d):
    """``data`` with its input recorded ``d`` samples before it acts: u_k = τ_{k+d} (the
    last ``d`` samples, whose command is not known, dropped)."""
    n = data.n_samples - d
    cut = lambda a: None if a is None else a[:, :n]
    return replace(data, t=data.t[:, :n], q=data.q[:, :n], qd=cut(data.qd), qdd=cut(data.qdd),
                   tau=data.tau[:, d:])


def run_case(tmp_path, system, sigma, anchor, eiv=None, seed=1, fit=None, command_delay=0,
         **kw):
    """The diagnosis of ``system``'s simulated data through the CSV path; on noisy data
    with the errors-in-variables correction (``eiv`` draws, by default 10 where σ > 0), as
    a user with noisy data would run it; ``fit``: the fit's settings over the defaults,
    ``{group: {key: value}}``;
    ``command_delay``: samples by which the recorded input leads the applied force;
    ``command``: the recorded input as a function of the applied force."""
    forcing = kw.pop("forcing", None)
    command = kw.pop("command", None)
    data = simulate_case(system, sigma, forcing=forcing, seed=seed)
    if command_delay:
        data = _command_leads(data, command_delay)
    if command is not None:  # the recorded input: the command behind the applied force
        data = replace(data, tau=command(data.tau))
    path = tmp_path / "data.csv"
    _write_csv(data, path, "tau" if forcing is not None else None)
    cfg = _config(path, data, anchor, system.angles, **kw)
    for group, values in (fit or {}).items():
        cfg.setdefault(group, {}).update(values)
    draws = (10 if sigma else 0) if eiv is None else eiv
    if draws:
        cfg["eiv"] = {"draws": draws}
    return run_diagnosis(cfg)


# Within 10 % of the truth, on exact data and at σ = 1e-2 on q (with eiv.draws = 10). At
# σ = 1e-2 the first-step coefficients here are, without / with the correction: single
# pendulum Coulomb −11.9 % / −8.2 %, bias +1.1 / +3.7 %, cubic stiffness +7.1 / +6.7 %,
# double pendulum Coulomb −4.9 / −6.4 %, cart pendulum Coulomb −1.7 / −1.8 %. Over five
# noise and simulation seeds (1, 3, 5, 7, 9) the single pendulum's Coulomb term is within
# −10.4 % … +6.5 % with the correction (−11.9 % … +2.9 % without): one seed in five is just
# outside 10 %, a spread of about the bootstrap std (≈ 0.0095 of 0.18).
TOLERANCE = {0.0: 0.10, 1e-2: 0.10}


def check_first_step(run, effect, coordinate, term_value, rel, strong_slack=0.0):
    """``strong_slack``: how much the per-sample (strong-form) residual may rise where the
    weak-form residual the fit minimises falls. On noisy data the former is dominated by
    the error of the estimated q̈ (and the smoother's bias), not by the effect."""
    d = run.diagnosis
    assert d.steps, f"nothing added: {d.stopped_because}"
    first = d.steps[0]
    assert (first["effect"], first["coordinate"]) == (effect, coordinate), d.screens[0][:3]
    (value,) = first["coefficient"].values()
    assert value == pytest.approx(term_value, rel=rel), first
    # The reported (block-bootstrap) uncertainty must cover the truth.
    (std,) = first["coefficient_std"].values()
    assert abs(value - term_value) <= 3 * std + 1e-3 * abs(term_value), (value, std)
    # The residual falls where the effect acts, and over all coordinates together (an
    # effect on one joint of a chain may leave the other's residual a little higher).
    before, after = first["residual_rms_before"], first["residual_rms_after"]
    assert after[coordinate] < before[coordinate] * (1 + strong_slack), (before, after)
    assert sum(after[c] / before[c] for c in run.coordinates) < len(run.coordinates) * (
        1 + strong_slack)
    weak_before, weak_after = first["weak_residual_rms_before"], first["weak_residual_rms_after"]
    assert weak_after[coordinate] < weak_before[coordinate], (weak_before, weak_after)
    assert sum(first["rollout_rmse_after"].values()) < sum(
        first["rollout_rmse_before"].values()), (first["rollout_rmse_before"],
                                                  first["rollout_rmse_after"])
    return first


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_single_pendulum_coulomb_found(tmp_path, sigma):
    system, anchor, truth, kw = coulomb_single()
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    check_first_step(run, "coulomb", "theta", truth["theta"], TOLERANCE[sigma])
    paths = write_diagnosis(run, tmp_path / "out", command="test")
    payload = json.loads(paths["diagnosis"].read_text())
    for key in ("steps", "final_lagrangian", "final_dissipation", "added_effects",
                "stopped_because"):
        assert key in payload
    for key in ("effect", "coordinate", "coefficient", "residual_rms_before",
                "residual_rms_after", "rollout_rmse_before", "rollout_rmse_after"):
        assert key in payload["steps"][0]
    assert "Abs(theta_dot)" in payload["final_dissipation"] or "log" in payload["final_dissipation"]
    for png in ("residual_vs_velocity", "residual_vs_position", "residual_spectrum", "rollout"):
        assert (tmp_path / "out" / f"{png}.png").stat().st_size > 1000
    assert "Stopped because" in paths["report"].read_text()


def test_errors_in_variables_correction_in_the_loop(tmp_path):
    """eiv.draws > 0: every fit of the loop re-estimates its selected terms from corrected
    normal equations. Noise on q attenuates the Coulomb law sign(θ̇) built from the
    estimated θ̇; on this seed the correction moves its coefficient towards the truth
    (0.159 → 0.165 of 0.18; over five seeds the mean error goes from −5.8 % to −3.7 %)."""
    system, anchor, _, kw = coulomb_single()
    plain = run_case(tmp_path, system, 1e-2, anchor, eiv=0, **kw).diagnosis
    fixed = run_case(tmp_path, system, 1e-2, anchor, eiv=10, **kw).diagnosis
    assert plain.eiv == {} and fixed.eiv["draws"] == 10 and fixed.eiv["signals"] == "smoothed"
    assert fixed.eiv["sigma_q"][0] == pytest.approx(1e-2, rel=0.2)
    assert [s["effect"] for s in fixed.steps] == [s["effect"] for s in plain.steps] == ["coulomb"]
    (before,) = plain.steps[0]["coefficient"].values()
    (after,) = fixed.steps[0]["coefficient"].values()
    assert abs(after - 0.18) < abs(before - 0.18)
    assert fixed.fits[-1].eiv["applied"]
    assert fixed.to_json()["eiv"]["draws"] == 10


def test_output_error_refinement_of_the_final_model(tmp_path):
    """output_error.enabled: the loop selects on the regression fits, then the final
    model is refit with its coefficients refined on the model's trajectories against the
    measured q (the signals before smoothing). Where the regression leaves the Coulomb
    coefficient 8 % low at σ = 1e-2 on q (seed 1, with eiv), the final model's is within
    1 %, with a Gauss–Newton std of the right size (docs/diagnosis/noise.md has the
    chains, where an effect refined while another was still missing came out 11 % off)."""
    system, anchor, truth, kw = coulomb_single()
    run = run_case(tmp_path, system, 1e-2, anchor, fit={"output_error": {"enabled": True}}, **kw)
    d = run.diagnosis
    assert not any(f.output_error.get("applied") for f in d.fits[:-1])
    assert d.fits[-1].output_error["applied"] and d.output_error["kept"]
    first = check_first_step(run, "coulomb", "theta", truth["theta"], 0.10, strong_slack=0.05)
    (name, value), = first["coefficient_final"].items()
    std = first["coefficient_std_final"][name]
    assert value == pytest.approx(truth["theta"], rel=0.01)
    assert abs(value - truth["theta"]) < 4 * std and std < 0.01 * truth["theta"]
    assert d.final.dissipation_terms()[name] == value
    # the refined model rolls out no worse on the held-out trajectories
    before, after = (np.asarray(d.output_error[k]) for k in ("rollout_rmse_before",
                                                              "rollout_rmse_after"))
    assert np.sum(after / before) < len(before) * 1.02
    paths = write_diagnosis(run, tmp_path / "out")
    payload = json.loads(paths["diagnosis"].read_text())
    assert payload["output_error"]["kept"] is True
    assert payload["steps"][0]["coefficient_final"] == {name: value}
    report = paths["report"].read_text()
    assert "Output-error refinement of the final model" in report
    # the complete model follows whole trajectories to within the noise
    last = d.output_error["stages"][-1]
    assert last["kept"] and 0.8 < last["cost_per_sample"] < 1.2
    assert "follow the training data over windows of" in report and "misses" not in report


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_control_nothing_added(tmp_path, sigma):
    system = make_system("single_pendulum")  # viscous, as declared
    run = run_case(tmp_path, system, sigma, {"theta_dot**2": 0.5})
    assert run.diagnosis.steps == [], run.diagnosis.steps
    assert run.diagnosis.stopped_because.startswith("nothing missing")


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_forced_control_nothing_added(tmp_path, sigma):
    """The delayed case's system with the command acting at once: the input effects
    (delay, saturation, back-EMF) are screened, and none is added."""
    system, anchor, kw = delayed()
    kw["command_delay"] = 0
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    screened = {d["effect"] for d in run.diagnosis.screens[0]}
    assert {"input_delay", "input_saturation", "back_emf"} <= screened
    assert run.diagnosis.steps == [], run.diagnosis.steps
    assert run.diagnosis.stopped_because.startswith("nothing missing")


# The input fixes the scale of L. With the multisine at amplitude 1 its RMS (0.077) is a
# fifth of the undeclared bias (0.4); at amplitude 5 it is as large. At amplitude 1 and
# σ = 1e-2 the declared fit ends empty (the bias leaves a residual as large as the input,
# and backward elimination removes every term); the screen then scores each effect on the
# full refit of the declared library with it (0.413 for the bias).
@pytest.mark.parametrize("sigma, amplitude", [(0.0, 1.0), (1e-2, 5.0), (1e-2, 1.0)])
def test_forced_pendulum_bias_torque_found(tmp_path, sigma, amplitude):
    system, anchor, truth, kw = biased(amplitude)
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    # At σ = 1e-2 and amplitude 5 the declared fit already carries most of the bias in a
    # sin θ potential (0.46 cos θ ≈ 0.4 near θ = 0); taking it out for the bias leaves the
    # per-sample residual, 0.75 of q̈ noise, 1.7 % higher, while the weak-form residual
    # falls. At amplitude 1 nothing of the declared library survives the elimination but
    # the inertia the admissibility bound holds up (the empty L has no mass matrix): a
    # degenerate model, on the bound, said so in the repair record. Its per-sample residual
    # holds almost no q̈ noise (it is nearly the input alone, RMS 0.41) and the right
    # model's (0.47, the noise M·δq̈) cannot be lower; the weak-form residual and the
    # rollout error must fall.
    empty = sigma and amplitude == 1.0
    if empty:  # nothing but the known input: the screen scores each effect on its refit
        initial = run.diagnosis.initial
        assert set(initial.lagrangian_terms()) == {"theta_dot**2"}
        assert not initial.dissipation_terms()
        assert set(initial.force_terms()) == set(run.known)
        assert run.diagnosis.fits[0].admissibility["held_terms"] == ["theta_dot**2"]
        assert "held only by the admissibility" in run.diagnosis.repair["problem"]
    check_first_step(run, "bias", "theta", truth["theta"], TOLERANCE[sigma],
                      strong_slack=0.2 if empty else 0.05 if sigma else 0.0)


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_forced_pendulum_input_delay_found(tmp_path, sigma):
    """The declared input acts at once; in the data it acts 2 samples later. The delay
    candidates k·(u_lag<d> − u) for d = 1, 2, 3 are nearly proportional on a smooth input
    (u_lag<d> − u ≈ −d·δt·u̇), so the variant picked need not be d = 2, but the delay it
    implies, k·d samples, must be within 10 % of 2 (σ = 0: 1.97 with d = 3; σ = 1e-2: 1.85)."""
    system, anchor, kw = delayed()
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    assert run.diagnosis.steps, run.diagnosis.stopped_because
    delay = delay_of(run.diagnosis.steps[0])
    assert delay, run.diagnosis.steps[0]["coefficient"]
    d, _ = delay
    # the coefficient that makes k·d the true delay
    check_first_step(run, "input_delay", "theta", COMMAND_DELAY / d, TOLERANCE[sigma],
                      strong_slack=0.05 if sigma else 0.0)


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_forced_pendulum_input_saturation_found(tmp_path, sigma):
    """The recorded command u drives a force 2.5·tanh(u/2.5); declared: u itself. The
    saturation candidates k·(ℓ·tanh(u/ℓ) − u) have levels ℓ at fixed fractions of max |u|,
    none exactly 2.5, so the check is on the learned input map u + k·(ℓ·tanh(u/ℓ) − u):
    within 10 % of the true one (RMS over the recorded commands). σ = 0: ℓ = 2.27, k = 0.92,
    1.3 % off; σ = 1e-2: ℓ = 2.27, k = 0.88, 1.0 % off. (The declared fit scales L up to
    carry the saturated force with the linear input; the right law shrinks it back to 0.46
    of that, so for input effects on a known input the anchor check is on the input's own
    force, not on the model's terms.)"""
    system, anchor, kw = saturated()
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    d = run.diagnosis
    assert d.steps, d.stopped_because
    first = d.steps[0]
    assert (first["effect"], first["coordinate"]) == ("input_saturation", "theta"), d.screens[0][:3]
    level, k, error = saturation_of(first, run.train)
    assert error < 0.1, (level, k)
    before, after = first["weak_residual_rms_before"], first["weak_residual_rms_after"]
    assert after["theta"] < before["theta"]
    assert first["rollout_rmse_after"]["theta"] < first["rollout_rmse_before"]["theta"]


GAIN = 2.5  # the actuator's force per unit of command


@pytest.mark.parametrize("anchor", [{"theta_dot**2": 0.5}, "auto"])
def test_input_gain_is_learned(tmp_path, anchor):
    """A command u whose force is 2.5·u, declared as ``gain: learn``. With a known
    kinetic term the gain is learned (2.5); with no anchor the first gain is set to 1 and L
    comes out in units of the input, the truth divided by 2.5."""
    system, _, kw = delayed()
    kw.update(command_delay=0, command=lambda tau: tau / GAIN,
              inputs={"tau": {"coordinate": "theta", "gain": "learn"}})
    run = run_case(tmp_path, system, 0.0, anchor, max_steps=0, **kw)
    model = run.diagnosis.initial
    if isinstance(anchor, dict):
        scale = 1.0
        assert "tau @ theta" not in run.known
        assert model.force_terms()["tau @ theta"] == pytest.approx(GAIN, rel=1e-2)
    else:  # the first gain is the anchor
        scale = 1.0 / GAIN
        assert run.known == {"tau @ theta": 1.0}
    L = model.lagrangian_terms()
    assert L["theta_dot**2"] == pytest.approx(0.5 * scale, rel=1e-2)
    assert L["cos(theta)"] == pytest.approx(9.81 * scale, rel=1e-2)
    assert set(L) == {"theta_dot**2", "cos(theta)"}, L


@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_pendulum_cubic_stiffness_found(tmp_path, sigma):
    system, anchor, truth, kw = stiff()
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    check_first_step(run, "cubic_stiffness", "theta", truth["theta"], TOLERANCE[sigma])


@pytest.mark.slow
@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_double_pendulum_coulomb_found(tmp_path, sigma):
    system, anchor, truth, kw = coulomb_double()
    run = run_case(tmp_path, system, sigma, anchor, **kw)
    c = run.diagnosis.steps[0]["coordinate"]
    assert c in truth
    check_first_step(run, "coulomb", c, truth[c], TOLERANCE[sigma])


@pytest.mark.slow
@pytest.mark.parametrize("sigma", [0.0, 1e-2])
def test_cart_pendulum_coulomb_found(tmp_path, sigma):
    system, anchor, truth, kw = coulomb_cart()
    run = run_case(tmp_path, system, sigma, anchor, rollout_start="fitted", **kw)
    first = run.diagnosis.steps[0]
    check_first_step(run, "coulomb", first["coordinate"], truth[first["coordinate"]], TOLERANCE[sigma])
    # then the other coordinate's. On noisy data this needs the rollouts' fitted starts: the
    # cart sticks and slips, and from the smoother's q̇ (0.08 m/s off) the exact model's
    # held-out x rollout RMSE was 0.066 against 0.042 for the viscous stand-in; from
    # fitted starts 0.006 against 0.046 (diagnose.rollout_start=fitted)
    steps = run.diagnosis.steps
    assert len(steps) == 2, run.diagnosis.stopped_because
    second = steps[1]
    assert second["effect"] == "coulomb" and {first["coordinate"], second["coordinate"]} == {"x", "theta"}
    (value,) = second["coefficient"].values()
    assert abs(value / truth[second["coordinate"]] - 1) < TOLERANCE[sigma]
    c = second["coordinate"]
    assert second["rollout_rmse_after"][c] < second["rollout_rmse_before"][c]


def test_max_steps_zero_fits_the_declared_model_only(tmp_path):
    system = make_system("single_pendulum", damping_kind="coulomb", damping=0.18)
    run = run_case(tmp_path, system, 0.0, {"theta_dot**2": 0.5}, max_steps=0)
    assert run.diagnosis.steps == [] and run.diagnosis.screens == []
    assert "max_steps is 0" in run.diagnosis.stopped_because


@pytest.mark.parametrize("bad", [{"max_steps": -1}, {"min_gain": 1.5}, {"horizon": 0.0},
                                 {"rollout_edge": -0.1}, {"rollout_start": "exact"},
                                 {"rollout_start_window": 0.0},
                                 {"saturation_levels": (0.5, 0.0)},
                                 {"residual_tolerance": -0.1}])
def test_bad_diagnose_settings_are_rejected(bad):
    from lsindy_torch.diagnosis.loop import DiagnoseConfig
    key = next(iter(bad))
    with pytest.raises(ValueError, match=f"diagnose.{key}"):
        DiagnoseConfig(**bad).validate()
