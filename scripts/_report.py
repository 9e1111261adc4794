"""Shared by the reproduction scripts: print a report and, if asked, write it to a file;
merge a benchmark record into a JSON file; the environment of a process that runs another
copy of the package."""
from __future__ import annotations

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


def package_env(src: Path | None) -> dict:
    """This process's environment, with the package found in ``src`` (e.g. a ``git archive``
    of another commit) first on PYTHONPATH; None: unchanged (the installed package)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    return env
