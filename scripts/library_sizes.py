"""Candidate-library sizes of the four systems before and after hygiene, next to the paper's.

    python scripts/library_sizes.py [--out docs/library_sizes.md]
"""
from __future__ import annotations

import argparse

from _report import emit

from lsindy_torch.regression.hygiene import clean_library
from lsindy_torch.runs.setup import build_libraries, build_system

PAPER = {"single_pendulum": 17, "cart_pendulum": 61, "double_pendulum": 95,
         "spherical_pendulum": 65}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lines = ["| system | paper (total) | ours: L + D candidates | after hygiene: L + D | "
             "removed: EL-null | removed: dependent |", "|---|---|---|---|---|---|"]
    for name, paper in PAPER.items():
        cfg = {"system": {"name": name, "params": {}, "library": {"poly_order": 2,
                                                                  "trig_order": 2}}}
        system = build_system(cfg)
        lag, ray = build_libraries(cfg, system)
        lag2, ray2, rep = clean_library(lag, ray)
        null = sum(r.reason == "el_null" for r in rep.removed)
        dep = sum(r.reason == "dependent" for r in rep.removed)
        lines.append(f"| {name} | {paper} | {len(lag)} + {len(ray)} = {len(lag) + len(ray)} | "
                     f"{len(lag2)} + {len(ray2)} = {len(lag2) + len(ray2)} | {null} | {dep} |")
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
