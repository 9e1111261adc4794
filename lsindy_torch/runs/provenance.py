"""Where a result came from: the source commit, the package versions and the machine.

:func:`provenance` returns a JSON-ready dict for ``result.json``::

    {"git": {"commit": "<40 hex>" | None, "dirty": bool | None},
     "versions": {"lsindy_torch": "0.1.0", "torch": "...", ..., "torchdiffeq": "not installed"},
     "python": "3.12.3", "platform": "Linux-...-x86_64", "machine": "x86_64"}

The commit is that of the git work tree holding the package's own source files (so a run
from an installed wheel, or a copy without ``.git``, or a machine without git gives
``commit=None``); ``dirty`` says whether ``git status --porcelain`` lists any change. Nothing
here raises: provenance must never be the reason a finished run loses its outputs. The git
query runs once per process and source directory (:func:`git_state` is cached).
"""
from __future__ import annotations

import functools
import importlib.metadata
import platform
import subprocess
from pathlib import Path

__all__ = ["PACKAGES", "provenance", "git_state", "package_versions"]

#: Distributions whose versions are recorded (importlib.metadata names).
PACKAGES = ("lsindy_torch", "torch", "numpy", "scipy", "sympy", "hydra-core", "omegaconf",
            "torchdiffeq")

# The package's own directory (lsindy_torch/); a module attribute so tests can point it
# elsewhere.
SOURCE_DIR = Path(__file__).resolve().parents[1]


def _git(args: list[str], cwd: str) -> str | None:
    """stdout of ``git <args>`` run in ``cwd``, or None on any failure (no git, not a
    repository, a timeout, ...)."""
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return out.stdout if out.returncode == 0 else None


@functools.lru_cache(maxsize=None)
def git_state(source_dir: str) -> dict:
    """``{"commit", "dirty"}`` of the git work tree that tracks ``source_dir``'s files.

    A directory inside some other repository without being tracked by it (a virtual
    environment inside a project, say) counts as outside: ``{"commit": None, "dirty": None}``.
    """
    unknown = {"commit": None, "dirty": None}
    try:
        if not Path(source_dir).is_dir():
            return unknown
        # the package must be tracked by that repository, not merely lie under it
        if _git(["ls-files", "--error-unmatch", "--", "__init__.py"], source_dir) is None:
            return unknown
        commit = (_git(["rev-parse", "HEAD"], source_dir) or "").strip()
        if len(commit) != 40 or any(c not in "0123456789abcdef" for c in commit):
            return unknown
        status = _git(["status", "--porcelain"], source_dir)
        return {"commit": commit, "dirty": None if status is None else bool(status.strip())}
    except Exception:  # noqa: BLE001 -- provenance never raises (see module doc)
        return unknown


def package_versions(names=PACKAGES) -> dict[str, str]:
    """``{distribution: version}``; ``"not installed"`` for one that is missing."""
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except Exception:  # noqa: BLE001 -- PackageNotFoundError, or broken metadata
            out[name] = "not installed"
    return out


def provenance() -> dict:
    """The run's provenance (see the module docstring); safe to call anywhere, never raises."""
    try:
        plat, machine = platform.platform(), platform.machine()
    except Exception:  # noqa: BLE001
        plat, machine = "unknown", "unknown"
    return {"git": dict(git_state(str(SOURCE_DIR))), "versions": package_versions(),
            "python": platform.python_version(), "platform": plat, "machine": machine}
