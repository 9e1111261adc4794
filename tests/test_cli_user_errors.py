"""User errors from the user's side (issue 20, points 1 and 5): the console scripts run as
subprocesses on bad inputs must exit with code 2, print no traceback, and name the problem
in one line ``error: <message>`` on stderr. A traceback comes only on request (debug=true,
HYDRA_FULL_ERROR=1); a bug (not a user error) keeps its traceback.

Each Hydra subprocess costs a few seconds, so the cases are few and cover one kind each."""
import gzip
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lsindy_torch.dynamics.checkpoint import FORMAT_VERSION

BIN = Path(sys.executable).parent


class _WritesAFile:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Bad inputs of every kind, built from a swinging pendulum (t, theta at 50 Hz)."""
    d = tmp_path_factory.mktemp("bad")
    t = np.arange(300) / 50.0
    theta = 0.3 * np.cos(2 * np.pi * 0.5 * t) * np.exp(-0.1 * t)
    def csv(name, th, tt=t):
        np.savetxt(d / name, np.stack([tt, th], 1), delimiter=",", header="t,theta",
                   comments="")
        return d / name
    good = csv("good.csv", theta)
    (d / "gz.csv").write_bytes(gzip.compress(good.read_bytes()))
    csv("const.csv", np.full_like(theta, 0.5))
    huge = theta.copy()
    huge[10] = 1e300
    csv("huge.csv", huge)
    csv("short.csv", theta[:20], t[:20])
    (d / "corrupt.pt").write_bytes(b"PK\x03\x04 not really a checkpoint")
    torch.save({"format_version": FORMAT_VERSION, "C": torch.zeros(1), "E": torch.zeros(1),
                "evil": _WritesAFile(d / "pwned.txt")}, d / "evil.pt")
    (d / "empty_sweep").mkdir()
    return d


def _run(script: str, *args: str, env=None, cwd=None):
    base = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env = {**base, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([str(BIN / script), *args], capture_output=True, text=True,
                          timeout=300, env=env, cwd=cwd)


def _assert_user_error(out, *named: str) -> None:
    text = out.stdout + out.stderr
    assert out.returncode == 2, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1, out.stderr[-3000:]
    for word in named:
        assert word in lines[0], lines[0]


MEASURED = ["data.coordinates=[theta]", "data.angles=[theta]", "anchor={theta_dot**2: 0.5}",
            "threads=1", "diagnose.max_steps=0"]

# (file, extra overrides, words the message must hold): lsindy-diagnose data.path=... without
# data=measured, as a user with a CSV would type it
DIAGNOSE_CASES = {
    "gzip": ("gz.csv", [], ["gz.csv", "not UTF-8 text", "gzip"]),
    "constant": ("const.csv", [], ["'theta'", "constant"]),
    "implausible": ("huge.csv", [], ["data row 11", "1e+300", "plausible range"]),
    "too_short": ("short.csv", [], ["too short for the window", "weak_window"]),
    "no_validation": ("good.csv", ["data.split.validation=null"], ["no validation data",
                                                                  "data.split"]),
    "missing_file": ("nope.csv", [], ["nope.csv", "does not exist"]),
}


SLOW = {"missing_file"}  # the same kind as a missing checkpoint; -m slow runs it


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c
                                  for c in DIAGNOSE_CASES])
def test_diagnose_bad_data(files, tmp_path, case):
    name, extra, named = DIAGNOSE_CASES[case]
    out = _run("lsindy-diagnose", f"data.path={files / name}", *MEASURED, *extra,
               f"hydra.run.dir={tmp_path}")
    _assert_user_error(out, *named)


def test_missing_anchor_lists_the_choices(files, tmp_path):
    out = _run("lsindy-train", f"data.path={files / 'good.csv'}", "data.coordinates=[theta]",
               "data.angles=[theta]", "logger=none", "threads=1", f"hydra.run.dir={tmp_path}")
    _assert_user_error(out, "anchor='{theta_dot**2: 0.5}'", "anchor='{mass: {theta: 1.5}}'",
                       "gain")


@pytest.mark.parametrize("script,args,named", [
    ("lsindy-train", ["optimizer.nope=1", "logger=none"], ["optimizer.nope"]),
    pytest.param("lsindy-train", ["noise.sigma=-0.1", "logger=none"], ["noise.sigma", "-0.1"],
                 marks=pytest.mark.slow),
    ("lsindy-train", ["progress=no", "logger=none"], ["progress", "true or false", "'no'"]),
    ("lsindy-diagnose", ["derivative.name=nope"], ["derivative.name", "'nope'"]),
    ("lsindy-rollout", ["checkpoint=x.pt", "rollout.method=nope"], ["rollout.method"]),
], ids=["unknown_key", "bad_value", "bad_switch", "diagnose_bad_value", "rollout_bad_value"])
def test_bad_config(tmp_path, script, args, named):
    out = _run(script, *args, f"hydra.run.dir={tmp_path}")
    _assert_user_error(out, *named)


@pytest.mark.parametrize("name,named", [
    ("corrupt.pt", ["corrupt.pt", "cannot be read"]),
    pytest.param("nope.pt", ["nope.pt", "does not exist"], marks=pytest.mark.slow),
], ids=["corrupt", "missing"])
def test_rollout_bad_checkpoint(files, tmp_path, name, named):
    out = _run("lsindy-rollout", f"checkpoint={files / name}", f"hydra.run.dir={tmp_path}")
    _assert_user_error(out, *named)


def test_rollout_refuses_a_malicious_checkpoint(files, tmp_path):
    out = _run("lsindy-rollout", f"checkpoint={files / 'evil.pt'}", f"hydra.run.dir={tmp_path}")
    _assert_user_error(out, "evil.pt", "could run code")
    assert not (files / "pwned.txt").exists()


def test_summary_bad_directories(files):
    _assert_user_error(_run("lsindy-summary", str(files / "nope")), "not a directory")
    _assert_user_error(_run("lsindy-summary", str(files / "empty_sweep")), "no runs found")
    _assert_user_error(_run("lsindy-summary"), "sweep_dir", "--help")


@pytest.mark.parametrize("how", ["debug", pytest.param("env", marks=pytest.mark.slow)])
def test_traceback_on_request(files, tmp_path, how):
    args = ["lsindy-rollout", f"checkpoint={files / 'nope.pt'}", f"hydra.run.dir={tmp_path}"]
    out = _run(*args, "debug=true") if how == "debug" else \
        _run(*args, env={"HYDRA_FULL_ERROR": "1"})
    assert out.returncode == 1 and "Traceback" in out.stderr
    assert "CheckpointError" in out.stderr and "does not exist" in out.stderr


# ---- the wrapper itself, in process -----------------------------------------------------
def test_wrapper_keeps_the_traceback_of_a_bug(monkeypatch, capsys):
    from lsindy_torch.cli import report_user_errors
    from lsindy_torch.errors import UserError

    monkeypatch.setattr(sys, "argv", ["prog"])
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    def user():
        raise UserError("data.path: bad\nsecond line")
    with pytest.raises(SystemExit) as exit_:
        report_user_errors(user)()
    assert exit_.value.code == 2
    assert capsys.readouterr().err == "error: data.path: bad; second line\n"

    def bug():
        raise ZeroDivisionError("a bug")
    with pytest.raises(ZeroDivisionError):
        report_user_errors(bug)()


@pytest.mark.parametrize("arg,named", [
    ("optimizer.path_patience=2", "error: optimizer.path_patience was removed "),
    ("+optimizer.scaled_lasso_iters=8", "error: optimizer.scaled_lasso_iters was removed "),
    ("optimizer.penalty=scaled_lasso", "error: optimizer.penalty = 'scaled_lasso' was removed "),
])
def test_a_removed_option_is_named_with_why_before_hydra_runs(monkeypatch, capsys, arg, named):
    """A removed option (``REMOVED``) on the command line is one line naming it and
    docs/robustness.md, before Hydra (which would only say the key is not in its config);
    a kept value of the same key goes through."""
    from lsindy_torch.cli import report_user_errors

    ran = []
    monkeypatch.setattr(sys, "argv", ["prog", "logger=none", arg])
    with pytest.raises(SystemExit) as exit_:
        report_user_errors(lambda: ran.append(1))()
    assert exit_.value.code == 2 and not ran
    err = capsys.readouterr().err
    assert err.startswith(named) and "(docs/robustness.md, 'Options removed')" in err
    assert err.count("\n") == 1
    monkeypatch.setattr(sys, "argv", ["prog", "optimizer.penalty=path"])
    report_user_errors(lambda: ran.append(1))()
    assert ran == [1]
