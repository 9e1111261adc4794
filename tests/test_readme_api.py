"""The README's "Python API" block runs as written, and what it prints is what the README says.

The block is taken from README.md itself (the ```python fence under "## Python API"), so a
change to either the README or the API that breaks the example fails here. Oracle: the
single pendulum's true coefficients (m = l = 1, g = 9.81, viscous damping 0.18: L = θ̇²/2 +
9.81 cos θ, D = 0.18 θ̇²/2) and the README's own output comments.
"""
import contextlib
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def api_block() -> str:
    text = README.read_text()
    section = text[text.index("## Python API"):]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "no ```python block under ## Python API in README.md"
    return match.group(1)


def test_readme_python_api_block_identifies_the_single_pendulum(tmp_path, monkeypatch):
    code = api_block()
    monkeypatch.chdir(tmp_path)  # whatever the example might write stays out of the repo
    namespace: dict = {"__name__": "readme_api"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), namespace)
    printed = out.getvalue().splitlines()

    model = namespace["model"]
    assert model.lagrangian_terms() == pytest.approx({"theta_dot**2": 0.5, "cos(theta)": 9.81},
                                                     rel=1e-3)
    assert model.dissipation_terms() == pytest.approx({"theta_dot**2/2": 0.18}, rel=1e-3)
    assert namespace["result"].support  # the selected support is reported

    learned, exact = namespace["learned"], namespace["exact"]
    assert learned.ok and exact.ok and learned.q.shape == exact.q.shape == (1, 501, 1)
    err = float((learned.q - exact.q).abs().max())
    assert err < 5e-3  # rad, over 10 s from a state (θ = 2 rad) outside the fitted data

    # the README's output comments are what the block prints: the line after the first
    # print, and the trailing comment of the last
    lines = code.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("print("))
    assert printed[0] == lines[first + 1].removeprefix("# "), (printed, lines[first + 1])
    status, value = printed[1].split()
    documented = re.search(r"# ok ([0-9.e-]+) \(rad\)$", lines[-1]).group(1)
    assert status == "ok" and float(value) == pytest.approx(float(documented), rel=0.05)
