"""Thin Hydra entry points (the only modules that import Hydra)."""
from __future__ import annotations

import hashlib
from typing import Mapping

from omegaconf import OmegaConf

# A file name may have 255 bytes on common file systems; a sweep with many overrides makes
# a longer ``override_dirname``, so the run directory is capped (see ``capped_dirname``).
DIRNAME_MAX = 200


def capped_dirname(name: str, limit: int = DIRNAME_MAX) -> str:
    """``name`` itself when it has at most ``limit`` bytes; else its start, a hash of the
    whole (so that distinct runs keep distinct directories) and its end, ``limit`` bytes in
    all. Hydra sorts the overrides by key, so the end keeps the last ones (``seed=``,
    ``system=``); all of them are in the run's ``.hydra/overrides.yaml`` either way."""
    raw = name.encode()
    if len(raw) <= limit:
        return name
    digest = hashlib.sha1(raw).hexdigest()[:12]
    keep = limit - len(digest) - 4
    head = raw[:keep // 2].decode(errors="ignore")
    tail = raw[len(raw) - (keep - keep // 2):].decode(errors="ignore")
    return f"{head}__{digest}__{tail}"


if not OmegaConf.has_resolver("capped_dirname"):
    OmegaConf.register_new_resolver("capped_dirname", capped_dirname)


def apply_threads(container: Mapping) -> None:
    """``threads`` of a run config: torch's intra-op threads for this process (null: torch's
    default, one per core). The problems are small, so one thread is about as fast and much
    steadier when other jobs share the cores (see BENCHMARKS.md, "Variation and threads")."""
    threads = container.get("threads")
    if threads is not None:
        import torch
        torch.set_num_threads(int(threads))
