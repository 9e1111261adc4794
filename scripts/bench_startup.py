"""What a cold ``lsindy-train`` process costs before it fits anything (issue 22, point 2: the
3 s median per run includes the process): the interpreter, ``import torch``, the other
libraries a simulated run needs, and our entry point, each a fresh process, median of
``--repeat`` runs.

    python scripts/bench_startup.py --json docs/benchmarks.json

Our entry point is timed twice: as this checkout runs it (with whatever bytecode the
environment lets Python cache: ``PYTHONDONTWRITEBYTECODE=1`` makes every process compile
our sources again), and from a copy with its bytecode compiled beforehand (``compileall``,
what an installed package or any second run without that variable gets), and from that
copy as the console scripts import it (``entry_point_launched``: the garbage collector
paused, then what was imported frozen; ``lsindy_torch.cli.launch``).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _report import compile_package, merge_json

ROOT = Path(__file__).resolve().parents[1]
STEPS = {
    "python": "pass",
    "torch": "import torch",
    "libraries": "import torch, numpy, scipy.integrate, scipy.optimize, sympy, omegaconf, hydra",
    "entry_point": "import lsindy_torch.cli.train",
}
# the entry point as its console script imports it (lsindy_torch.cli.launch): the garbage
# collector paused, then what was imported frozen
LAUNCHED = ("from lsindy_torch.cli import collector_paused\n"
            "with collector_paused(freeze=True):\n    import lsindy_torch.cli.train")


def timed(code: str, env: dict, cwd: Path, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=cwd)
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", default=None, help="merge the record into this JSON file")
    ap.add_argument("--key", default="startup")
    args = ap.parse_args(argv)
    env = dict(os.environ)
    rec: dict = {"command": "python scripts/bench_startup.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), "load_before": os.getloadavg(),
        "PYTHONDONTWRITEBYTECODE": env.get("PYTHONDONTWRITEBYTECODE"), "steps": {}}
    for name, code in STEPS.items():
        rec["steps"][name] = timed(code, env, ROOT, args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "src"
        archive = subprocess.run(["git", "archive", "HEAD", "lsindy_torch"], cwd=ROOT,
                                 check=True, capture_output=True).stdout
        copy.mkdir()
        subprocess.run(["tar", "-x"], input=archive, cwd=copy, check=True)
        compile_package(copy)
        env_c = {**env, "PYTHONPATH": str(copy) + os.pathsep + env.get("PYTHONPATH", "")}
        rec["steps"]["entry_point_compiled"] = timed(STEPS["entry_point"], env_c, copy,
                                                     args.repeat)
        rec["steps"]["entry_point_launched"] = timed(LAUNCHED, env_c, copy, args.repeat)
    rec["median_s"] = {k: statistics.median(v) for k, v in rec["steps"].items()}
    rec["load_after"] = os.getloadavg()
    for k, v in rec["median_s"].items():
        print(f"{k:22s} {v:6.2f} s")
    merge_json(args.json, args.key, rec)


if __name__ == "__main__":
    main()
