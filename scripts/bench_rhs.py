"""The output-error integrator's cost per right-hand side, this package against another,
interleaved (issue 22 point 2: what one RK4 stage of the refinement costs).

    git archive 565a358 | tar -x -C /tmp/base
    python scripts/bench_rhs.py --baseline /tmp/base --json docs/benchmarks.json --key rhs

1. capture: one run of ``lsindy-train`` (by default the spherical pendulum at 1e-1 on q,
   seed 0) with :func:`lsindy_torch.identification.output_error._simulate` wrapped, which
   keeps the arguments of its first integration of a small batch (200–600 members: one
   fit's difference members) and of a large one (over 3000: a joint chunk of trials), then
   stops the run;
2. timing: per round, one fresh process per package (``--baseline``, then this one)
   integrates both captures again, ``--repeat`` times each, and reports its best time per
   right-hand side; the best over ``--rounds`` rounds is recorded. The processes of the
   two packages alternate, so a host whose speed drifts over minutes slows both alike;
3. the states each package simulates are compared: ``identical`` says whether they are
   equal bit for bit.

The captured equations are kept as their terms' sympy expressions (``srepr``) and rebuilt
by each package's own ``TermDynamics``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _report import merge_json, package_env

ROOT = Path(__file__).resolve().parents[1]
RUN = ["system=spherical_pendulum", "noise.on=q", "noise.sigma=1e-1", "seed=0", "logger=none",
       "rollout_after_train=false", "threads=1", "anchor=mass"]
CASES = {"small": (200, 600), "large": (3000, 1 << 30)}


def capture(path: Path, overrides: list[str], run_dir: Path) -> None:
    """Run ``lsindy-train`` until both cases are captured; save them to ``path``."""
    import sympy as sp
    import torch
    from lsindy_torch.cli import train
    from lsindy_torch.identification import output_error as oe

    seen: dict = {}
    inner = oe._simulate

    def spy(dyn, forces, coef, z0, rel, tau, u, t0, substeps):
        B = z0.shape[0]
        for name, (lo, hi) in CASES.items():
            if name not in seen and lo <= B <= hi and forces is None:
                lagrangian, rayleigh = dyn.exprs
                seen[name] = {"lagrangian": [sp.srepr(e) for e in lagrangian],
                              "rayleigh": [sp.srepr(e) for e in rayleigh],
                              "coordinates": list(dyn.coordinates), "coef": coef.clone(),
                              "z0": z0.clone(), "rel": list(rel), "tau": tau, "u": u,
                              "t0": t0.clone(), "substeps": substeps}
        if len(seen) == len(CASES):
            raise SystemExit(0)  # the run has given what is timed
        return inner(dyn, forces, coef, z0, rel, tau, u, t0, substeps)

    oe._simulate = spy
    sys.argv = ["lsindy-train", *overrides, f"hydra.run.dir={run_dir}", "resume=false"]
    try:
        train.main()
    except SystemExit:
        pass
    if len(seen) != len(CASES):
        raise SystemExit(f"error: the run made no integration of every case ({sorted(seen)})")
    torch.save(seen, path)


def time_cases(path: Path, out: Path, repeat: int) -> None:
    """Integrate the captured cases with the package on ``sys.path``; print the best
    µs per right-hand side as JSON, save the states to ``out``."""
    import time

    import sympy as sp
    import torch
    from lsindy_torch.dynamics.terms import TermDynamics
    from lsindy_torch.identification import output_error as oe

    torch.set_num_threads(1)
    cases = torch.load(path, weights_only=False)  # our own capture, written just before
    best, states = {}, {}
    for name, c in cases.items():
        dyn = TermDynamics([sp.sympify(e) for e in c["lagrangian"]],
                           [sp.sympify(e) for e in c["rayleigh"]], c["coordinates"])
        args = (dyn, None, c["coef"], c["z0"], c["rel"], c["tau"], c["u"], c["t0"],
                c["substeps"])
        states[name] = oe._simulate(*args)
        n_rhs = 4 * (len(c["rel"]) - 1) * c["substeps"]
        t = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            oe._simulate(*args)
            t.append(time.perf_counter() - t0)
        best[name] = {"members": int(c["z0"].shape[0]), "us_per_rhs": min(t) / n_rhs * 1e6}
    torch.save(states, out)
    print(json.dumps(best))


def _child(src: Path | None, args: list[str]) -> subprocess.CompletedProcess:
    env = package_env(src)
    return subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                          env=env, cwd=src or ROOT)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("overrides", nargs="*", help="the captured run's lsindy-train overrides")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="also time the package in this directory, interleaved")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=5, help="integrations per case a round")
    ap.add_argument("--json", default=None, help="merge the record into this JSON file")
    ap.add_argument("--key", default="rhs")
    ap.add_argument("--capture", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--time", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.capture:
        capture(args.capture, args.overrides or RUN, Path(tempfile.mkdtemp()))
        return
    if args.time:
        time_cases(args.time, args.out, args.repeat)
        return
    packages = {"baseline": args.baseline.resolve()} if args.baseline else {}
    packages["this"] = None
    with tempfile.TemporaryDirectory() as tmp:
        cap = Path(tmp) / "capture.pt"
        got = _child(None, ["--capture", str(cap), *args.overrides])
        if got.returncode != 0:
            raise SystemExit(got.stderr.strip().splitlines()[-1] if got.stderr else "capture")
        best: dict = {name: {} for name in packages}
        for _ in range(args.rounds):
            for name, src in packages.items():
                got = _child(src, ["--time", str(cap), "--out", str(Path(tmp) / f"{name}.pt"),
                                   "--repeat", str(args.repeat)])
                if got.returncode != 0:
                    raise SystemExit(f"error: {name}: " + got.stderr.strip().splitlines()[-1])
                for case, v in json.loads(got.stdout.strip().splitlines()[-1]).items():
                    old = best[name].get(case)
                    if old is None or v["us_per_rhs"] < old["us_per_rhs"]:
                        best[name][case] = v
        rec = {"command": "python scripts/bench_rhs.py " + " ".join(
            argv if argv is not None else sys.argv[1:]), "run": args.overrides or RUN,
            "baseline": str(packages.get("baseline")) if args.baseline else None,
            "rounds": args.rounds, "repeat": args.repeat, "best": best,
            "load": os.getloadavg()}
        if args.baseline:
            import torch
            a, b = (torch.load(Path(tmp) / f"{n}.pt") for n in ("baseline", "this"))
            rec["identical"] = all(torch.equal(a[k], b[k]) for k in a)
    for case in CASES:
        line = "  ".join(f"{name} {best[name][case]['us_per_rhs']:.1f} µs"
                         for name in packages)
        print(f"{case:6s} ({best['this'][case]['members']} members): {line}")
    if "identical" in rec:
        print("states bit-identical" if rec["identical"] else "states differ")
    merge_json(args.json, args.key, rec)


if __name__ == "__main__":
    main()
