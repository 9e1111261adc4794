"""Reference numbers from the paper (Table 1), in this package's term names.

Dissipation entries are coefficients e of ψ = q̇²/2 (the paper prints D, so its "0.090 θ̇²" is
e = 0.18). ``TABLE1[system][sigma]`` holds the paper's obtained coefficients at noise
``sigma`` (``"true"`` for the truth); rows the paper does not report are absent.
"""
from __future__ import annotations

import statistics

__all__ = ["TABLE1", "paper_relative_errors", "paper_median_error"]


def _row(names, values):
    return dict(zip(names, values))


_SP = ("theta_dot**2", "cos(theta)", "theta_dot**2/2")
_CP = ("theta_dot**2", "x_dot**2", "theta_dot*x_dot*cos(theta)", "cos(theta)",
       "theta_dot**2/2", "x_dot**2/2")
_DP = ("theta1_dot**2", "theta2_dot**2", "cos(theta1)", "cos(theta2)",
       "theta1_dot*theta2_dot*sin(theta1)*sin(theta2)",
       "theta1_dot*theta2_dot*cos(theta1)*cos(theta2)", "theta1_dot**2/2", "theta2_dot**2/2")
_SPH = ("theta_dot**2", "phi_dot**2*sin(theta)**2", "cos(theta)", "theta_dot**2/2",
        "phi_dot**2/2")

TABLE1: dict[str, dict[object, dict[str, float]]] = {
    "single_pendulum": {
        "true": _row(_SP, (0.5, 9.81, 0.18)),
        0.0: _row(_SP, (0.5, 9.81, 0.18)),
        1e-3: _row(_SP, (0.5, 9.61, 0.18)),
        2e-2: _row(_SP, (0.5, 9.87, 0.18)),
        6e-2: _row(_SP, (0.5, 9.49, 0.18)),
        1e-1: _row(_SP, (0.5, 9.79, 0.18)),
    },
    "cart_pendulum": {
        "true": _row(_CP, (0.25, 0.75, 0.5, 4.905, 0.5, 0.5)),
        0.0: _row(_CP, (0.250, 0.740, 0.495, 4.905, 0.500, 0.500)),
        1e-4: _row(_CP, (0.250, 0.736, 0.493, 4.905, 0.500, 0.502)),
        1e-3: _row(_CP, (0.245, 0.690, 0.461, 4.905, 0.498, 0.502)),
        2e-2: _row(_CP, (0.245, 0.678, 0.453, 4.905, 0.504, 0.470)),
        6e-2: _row(_CP, (0.245, 0.649, 0.436, 4.905, 0.482, 0.384)),
    },
    "double_pendulum": {
        "true": _row(_DP, (1.0, 0.5, 19.62, 9.81, 1.0, 1.0, 0.5, 0.5)),
        0.0: _row(_DP, (0.999, 0.500, 19.620, 9.794, 0.999, 1.000, 0.482, 0.488)),
        1e-3: _row(_DP, (0.998, 0.498, 19.620, 9.752, 0.998, 0.998, 0.502, 0.498)),
        2e-2: _row(_DP, (0.998, 0.498, 19.620, 9.764, 0.998, 0.998, 0.468, 0.480)),
        6e-2: _row(_DP, (0.999, 0.494, 19.620, 9.755, 0.995, 0.994, 0.438, 0.446)),
        1e-1: _row(_DP, (0.988, 0.488, 19.620, 9.608, 0.973, 0.983, 0.396, 0.422)),
    },
    "spherical_pendulum": {
        "true": _row(_SPH, (0.5, 0.5, 9.81, 0.1, 0.1)),
        0.0: _row(_SPH, (0.50, 0.50, 9.81, 0.100, 0.100)),
        1e-3: _row(_SPH, (0.51, 0.511, 9.79, 0.106, 0.098)),
        2e-2: _row(_SPH, (0.54, 0.44, 9.81, 0.092, 0.096)),
        6e-2: _row(_SPH, (0.48, 0.48, 9.81, 0.056, 0.084)),
    },
}


def paper_relative_errors(system: str, sigma: float) -> dict[str, float] | None:
    """The paper's relative coefficient errors per true term at ``sigma`` (None if absent).

    The paper scales each Lagrangian to one reference coefficient ("relative to the first
    coefficient"), so its errors are compared as printed, term by term.
    """
    rows = TABLE1[system]
    if sigma not in rows:
        return None
    true = rows["true"]
    return {k: abs(rows[sigma][k] - v) / abs(v) for k, v in true.items()}


def paper_median_error(system: str, sigma: float) -> float | None:
    errs = paper_relative_errors(system, sigma)
    return statistics.median(errs.values()) if errs else None
