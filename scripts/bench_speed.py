"""Speed of the core stages on the paper's double pendulum (20 × 5 s at 50 Hz, 97 candidates).

Times, as the median of ``--repeat`` runs after one warm-up run (the first forward-mode AD
call of a process loads torch's jvp decompositions, about a second, once):

* Θ: the regression matrix of the full library (89 Lagrangian + 8 Rayleigh terms) and of
  the cleaned one, 5 000 samples × 2 coordinates;
* hygiene: removal of null and dependent terms;
* identification: ``fit`` from exact trajectories to the model (hygiene, Θ as normal
  equations, sparse phase on the λ path, refits, selection), with the default weak form
  and with the strong (per-sample, paper) form.

    python scripts/bench_speed.py [--repeat 7] [--threads 2] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch

from lsindy_torch.euler_lagrange import regression_matrix
from lsindy_torch.fit import FitConfig, fit
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.library.hygiene import clean_library
from lsindy_torch.simulate import simulate
from lsindy_torch.systems import make_system


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def timed(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    system = make_system("double_pendulum")
    data = simulate(system, seed=0)
    lag = PolynomialTrigLibrary(system.coordinates, system.angles, 2, 2)
    ray = RayleighLibrary(system.coordinates)
    lag_c, ray_c, _ = clean_library(lag, ray)
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float64)
    q, qd, qdd = (as_t(data.flat(k)) for k in ("q", "qd", "qdd"))
    known = {"theta1_dot**2": 1.0}
    res = {
        "theta_full_s": timed(lambda: regression_matrix(lag, ray, q, qd, qdd), args.repeat),
        "theta_clean_s": timed(lambda: regression_matrix(lag_c, ray_c, q, qd, qdd), args.repeat),
        "hygiene_s": timed(lambda: clean_library(lag, ray), args.repeat),
        "identification_s": timed(lambda: fit(data, lag, ray, known=known, config=FitConfig()),
                                  args.repeat),
        "identification_strong_form_s": timed(
            lambda: fit(data, lag, ray, known=known, config=FitConfig(formulation="strong")),
            args.repeat),
    }
    r = fit(data, lag, ray, known=known, config=FitConfig())
    res.update({"stages_s": r.timings, "samples": int(q.shape[0]),
                "candidates": len(lag) + len(ray),
                "candidates_after_hygiene": len(lag_c) + len(ray_c),
                "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                "machine": _cpu_name(), "cpus": os.cpu_count(),
                "python": platform.python_version()})
    print(json.dumps(res, indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
