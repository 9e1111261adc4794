"""Thin Hydra entry points (the only modules that import Hydra)."""
from __future__ import annotations

from typing import Mapping


def apply_threads(container: Mapping) -> None:
    """``threads`` of a run config: torch's intra-op threads for this process (null: torch's
    default, one per core). The problems are small, so one thread is about as fast and much
    steadier when other jobs share the cores (see BENCHMARKS.md, "Variation and threads")."""
    threads = container.get("threads")
    if threads is not None:
        import torch
        torch.set_num_threads(int(threads))
