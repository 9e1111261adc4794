"""The camera cart-pole's command delay: the cart equation refit with the command delayed.

For each delay d (samples of the 15 ms grid) the cart's equation of motion, with the
declared model's terms (cart inertia, viscous damping, the pole's reaction, a centring
spring and a constant), is fitted by least squares, per sample, to the command d samples
earlier::

    m ẍ + b ẋ + c (θ̈ cos θ − θ̇² sin θ) + k x + f₀ = u(t − d·δt)

on the excited part of the recording (the data as ``conf/data/cartpole_real.yaml`` loads
them: resampled, unwrapped, intervals at rest kept), with q̇ and q̈ from the package's
Savitzky–Golay smoother. The command is smoothed by the same filter, so that a shift is
compared like with like. The table gives the residual RMS and the fitted coefficients per
delay; docs/diagnosis/README.md quotes it.

    python scripts/cartpole_delay_scan.py --out docs/diagnosis/cartpole_delay.md
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from lsindy_torch.differentiation import estimate_derivatives
from lsindy_torch.differentiation import from_config as derivative_from_config
from lsindy_torch.data.measured import load_measured

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "cartpole_real"


def rows(seg, d: int, smoother):
    """``(A (S', 5), y (S',))`` of one segment for delay ``d`` (its first d samples and
    the smoother's edges dropped)."""
    x, th = seg.q[0, :, 0], seg.q[0, :, 1]
    xd, thd = seg.qd[0, :, 0], seg.qd[0, :, 1]
    xdd, thdd = seg.qdd[0, :, 0], seg.qdd[0, :, 1]
    u = smoother.smooth_and_differentiate(seg.t[0], seg.u[0, :, 0])[0]
    window = smoother.window
    A = np.column_stack([xdd, xd, thdd * np.cos(th) - thd**2 * np.sin(th), x, np.ones_like(x)])
    edge = max(d, window // 2)
    y = np.concatenate([np.full(d, np.nan), u[: u.size - d]]) if d else u
    keep = slice(edge, u.size - window // 2)
    return A[keep], y[keep]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--max-delay", type=int, default=6)
    args = ap.parse_args()
    spec = yaml.safe_load((ROOT / "conf" / "data" / "cartpole_real.yaml").read_text())
    spec["path"] = str(DATA / Path(spec["path"]).name)
    md = load_measured(spec)
    diff, smooth = derivative_from_config({"name": "savgol", "window": None, "order": 3})
    segments = [estimate_derivatives(replace(s, qdd=None, qd=None), diff, smooth_positions=smooth,
                                     smooth_velocities=smooth) for s in md.train + md.validation]
    dt = float(np.median(np.diff(segments[0].t[0])))
    # the window the smoother picked for each segment's q, used on its command too
    smoothers = [diff.tuned(s.t[0], s.q[0]) for s in segments]
    windows = [sm.window for sm in smoothers]
    lines = ["# Camera cart-pole: the cart equation refit with the command delayed", "",
             "Made by `python scripts/cartpole_delay_scan.py --out "
             "docs/diagnosis/cartpole_delay.md`"
             f" (the script's docstring gives the equation). {sum(s.n_samples for s in segments)}"
             f" samples in {len(segments)} segments at δt = {dt * 1e3:.3g} ms; the command "
             f"smoothed by the same Savitzky–Golay filter as the segment's q (windows "
             f"{min(windows)}–{max(windows)} samples).", "",
             "| delay [samples] | delay [ms] | residual RMS [command units] | m (ẍ) | b (ẋ) |"
             " c (pole reaction) |", "|---|---|---|---|---|---|"]
    for d in range(args.max_delay + 1):
        parts = [rows(s, d, sm) for s, sm in zip(segments, smoothers)]
        A = np.vstack([p[0] for p in parts])
        y = np.concatenate([p[1] for p in parts])
        c, *_ = np.linalg.lstsq(A, y, rcond=None)
        rms = float(np.sqrt(np.mean((A @ c - y) ** 2)))
        lines.append(f"| {d} | {d * dt * 1e3:.0f} | {rms:.3f} | {c[0]:.2e} | {c[1]:.4f} | "
                     f"{c[2]:.4f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
