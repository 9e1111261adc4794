"""``lsindy-summary <sweep dir> [--out DIR]``: tabulate and plot a sweep's runs.

Writes summary.md, summary.csv, support_recovery.png and coefficient_error.png (into the
sweep directory unless ``--out`` is given) and prints the Markdown table. Exit status 0 even
when some runs failed (they are listed: a sweep with failures is still worth reading); 2, with
one line ``error: <message>`` on stderr, when the directory is missing, holds no run at all,
or the arguments are wrong (as for the other console scripts). Plain argparse: no Hydra
composition is needed to read finished runs.
"""
from __future__ import annotations

import argparse
import os
import sys

from ..runs.summary import (NoRunsError, rollout_note, count_failures, format_failures,
                       format_table, write_summary)
from . import USER_ERROR_EXIT


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line ``error: <message>`` with exit code 2 (the
    usage itself is under ``--help``), like every user error of the console scripts."""

    def error(self, message: str):
        print(f"error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="lsindy-summary",
        description="Gather every result.json under a sweep directory (lsindy-train -m) "
                    "into summary.md, summary.csv and plots; list the failed runs.")
    parser.add_argument("sweep_dir", help="the sweep directory (hydra.sweep.dir), searched "
                                          "recursively")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="where to write the files (default: the sweep directory)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        summary = write_summary(args.sweep_dir, args.out)
    except (NoRunsError, NotADirectoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return USER_ERROR_EXIT
    try:
        _report(summary)
    except BrokenPipeError:  # `lsindy-summary DIR | head`: the files are written, stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # as the Python docs advise
    return 0


def _report(summary) -> None:
    """The Markdown table, the failed runs and where the files went, on stdout."""
    n_failed = len(summary.failures)
    counts = count_failures(summary.failures)
    print(f"{len(summary.rows)} finished runs{rollout_note(counts)}, "
          f"{counts['failed'] + counts['incomplete']} failed or incomplete "
          f"under {summary.sweep_dir}\n")
    print(format_table(summary.groups) if summary.groups else "(no finished runs)")
    if n_failed:
        print(f"\nFailed runs ({n_failed}):")
        print(format_failures(summary.failures))
    print("\nwrote " + ", ".join(str(p) for p in summary.paths.values()))


if __name__ == "__main__":
    sys.exit(main())
