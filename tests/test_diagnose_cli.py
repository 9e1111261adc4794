"""``lsindy-diagnose``, the Hydra app: the installed console script on simulated data
(``system=...``), its run directory, and user effects from config."""
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lsindy_torch.dynamics.checkpoint import load_checkpoint
from test_diagnose import run_case, stiff


def test_console_script_simulated_run(tmp_path):
    """The README's simulated command: a Coulomb pendulum (μ = 0.18) declared with viscous
    damping, noise σ = 1e-2 on q; the run directory holds the documented outputs."""
    exe = Path(sys.executable).parent / "lsindy-diagnose"
    cmd = [str(exe), "system=single_pendulum", "system.params.damping_kind=coulomb",
           "noise.sigma=0.01", "noise.on=q", "threads=1", f"hydra.run.dir={tmp_path}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    payload = json.loads((tmp_path / "diagnosis.json").read_text())
    assert payload["truth"]["dissipation_expr"] == "0.18*Abs(theta_dot)"
    first = payload["steps"][0]
    assert (first["effect"], first["coordinate"]) == ("coulomb", "theta")
    (value,) = first["coefficient"].values()
    assert value == pytest.approx(0.18, rel=0.1)
    assert payload["stopped_because"].startswith("nothing missing")
    report = (tmp_path / "report.md").read_text()
    assert report.startswith("# Residual diagnosis")
    assert "lsindy-diagnose system=single_pendulum" in report
    for png in ("residual_vs_velocity", "residual_vs_position", "residual_spectrum", "rollout"):
        assert (tmp_path / f"{png}.png").stat().st_size > 1000
    # the saved final model holds the added law with its coefficient
    model, _ = load_checkpoint(tmp_path)
    (name,) = first["coefficient"]
    assert model.dissipation_terms()[name] == pytest.approx(value)
    assert "coulomb on theta" in out.stdout
    # progress on stderr: the stage, the candidate refitted, the time so far, in order
    lines = [ln for ln in out.stderr.splitlines() if re.match(r"\[ *\d+\.\d s\] ", ln)]
    assert "fitting the declared model" in lines[0]
    assert any("step 1: screening" in ln for ln in lines)
    refit = next(ln for ln in lines if "step 1: refitting with coulomb on theta" in ln)
    assert lines.index(refit) < lines.index(next(ln for ln in lines if ": accepted" in ln))
    assert lines[-1].split("] ", 1)[1].startswith("done: nothing missing")
    seconds = [float(ln[1:ln.index(" s]")]) for ln in lines]
    assert seconds == sorted(seconds)


def test_user_effect_from_config(tmp_path):
    """With the catalogue's cubic stiffness left out (``diagnose.effects``), the same
    spring given as a user effect (a sympy force on θ) is found first, within 10 %."""
    from lsindy_torch.diagnosis.catalogue import EFFECT_NAMES
    system, anchor, truth, kw = stiff()
    spring = {"name": "my_spring", "coordinate": "theta", "kind": "force", "expr": "-theta**3",
              "description": "a hardening spring"}
    effects = [e for e in EFFECT_NAMES if e != "cubic_stiffness"]
    run = run_case(tmp_path, system, 0.0, anchor, effects=effects, user_effects=[spring], **kw)
    first = run.diagnosis.steps[0]
    assert (first["effect"], first["coordinate"]) == ("my_spring", "theta")
    (value,) = first["coefficient"].values()
    assert value == pytest.approx(truth["theta"], rel=0.1)
    assert sum(first["rollout_rmse_after"].values()) < sum(first["rollout_rmse_before"].values())
