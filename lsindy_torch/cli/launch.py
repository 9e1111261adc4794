"""The installed console scripts (``[project.scripts]`` in pyproject.toml): each imports its
entry point's module with the garbage collector paused and what it imported then frozen
(:func:`~lsindy_torch.cli.collector_paused`), and runs its ``console``. ``python -m
lsindy_torch.cli.train`` (and ``.rollout``, ``.diagnose``) starts the same way from the
module itself."""
from __future__ import annotations

import importlib

from . import collector_paused

__all__ = ["train", "rollout", "diagnose"]


def _run(module: str) -> None:
    with collector_paused(freeze=True):
        console = importlib.import_module(module).console
    console()


def train() -> None:
    """``lsindy-train``: :mod:`lsindy_torch.cli.train`."""
    _run("lsindy_torch.cli.train")


def rollout() -> None:
    """``lsindy-rollout``: :mod:`lsindy_torch.cli.rollout`."""
    _run("lsindy_torch.cli.rollout")


def diagnose() -> None:
    """``lsindy-diagnose``: :mod:`lsindy_torch.cli.diagnose`."""
    _run("lsindy_torch.cli.diagnose")
