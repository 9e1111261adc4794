"""Shared by the reproduction scripts: print a report and, if asked, write it to a file;
merge a benchmark record into a JSON file; byte-compile a copy of the package before its
cold processes are timed; the environment of a process that runs another copy of it."""
from __future__ import annotations

import compileall
import json
import os
from pathlib import Path


def emit(text: str, out: str | None) -> None:
    """Print ``text``; with ``out`` also write it there (creating the folder)."""
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)


def merge_json(path: str | Path | None, key: str, record: dict) -> None:
    """With ``path``, set ``record`` under ``key`` in that JSON file (made if missing)."""
    if not path:
        return
    p = Path(path)
    data = json.loads(p.read_text()) if p.exists() else {}
    data[key] = record
    p.write_text(json.dumps(data, indent=1) + "\n")


def compile_package(src: Path | None) -> str:
    """Byte-compile the package that ``src`` holds (None: this checkout's) before cold
    processes are timed, and say so for the record. Python caches a module's bytecode at its
    first import, so a user's second run and any installed package start from it; a host
    that sets ``PYTHONDONTWRITEBYTECODE`` (this one does) would otherwise have every timed
    process compile our 18k lines again (about 0.2 s; ``bench_startup.py``). Stale files
    are harmless: Python checks each against its source."""
    pkg = (src if src is not None else Path(__file__).resolve().parents[1]) / "lsindy_torch"
    if not compileall.compile_dir(str(pkg), quiet=1):
        raise SystemExit(f"error: {pkg}: compileall failed")
    return "compiled beforehand (compileall)"


def package_env(src: Path | None) -> dict:
    """This process's environment, with the package found in ``src`` (e.g. a ``git archive``
    of another commit) first on PYTHONPATH; None: unchanged (the installed package)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    return env
