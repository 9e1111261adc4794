"""Per-term results of a library computed part by part and remembered on each part.

A result with one slice per term along dimension ``dim`` (weak-form columns ``(..., p)``,
velocity Hessians ``(N, p, n, n)``, a mass row ``(p,)``) of a concatenation of libraries
is the concatenation of its parts' results. :func:`per_part` computes it that way and keeps
each part's result on the part, keyed by what was computed and the exact bytes of the
tensors it was computed from, so a part seen again on the same data is not recomputed.

Why: the diagnosis refits the declared libraries with one candidate effect added, dozens
of times on the same data (a degenerate declared model is refitted with every candidate of
the catalogue); the declared part's weak rows, velocity Hessians and mass rows are the same
in every one of those fits, and were most of each fit's problem construction.

The memory kept is bounded per part (:data:`MAX_BYTES`, :data:`MAX_ENTRIES`, least recently
used first out), so it does not grow with the number of fits or the recording's length.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Callable, Sequence

import torch

from .base import Library

__all__ = ["per_part", "fingerprint", "MAX_BYTES", "MAX_ENTRIES"]

MAX_BYTES = 64 * 2**20   # per part
MAX_ENTRIES = 64          # per part


def fingerprint(tensors: Sequence[torch.Tensor]) -> tuple | None:
    """A key that is equal only for tensors of equal shape, dtype, device and bytes; None
    for a tensor autograd tracks (its result must carry the graph, so nothing is kept)."""
    h = hashlib.blake2b(digest_size=16)
    meta = []
    for t in tensors:
        if t.requires_grad:
            return None
        meta.append((tuple(t.shape), str(t.dtype), str(t.device)))
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return tuple(meta), h.digest()


def _memo(part: Library) -> OrderedDict:
    # kept in the instance dict, like Library.names' cache: no field of the dataclass
    memo = part.__dict__.get("_per_part")
    if memo is None:
        memo = part.__dict__["_per_part"] = OrderedDict()
    return memo


def _keep(memo: OrderedDict, key, value: torch.Tensor) -> None:
    nbytes = lambda v: v.numel() * v.element_size()
    if nbytes(value) > MAX_BYTES:
        return  # kept, it would push out everything else and still not fit
    memo[key] = value
    while len(memo) > MAX_ENTRIES or sum(nbytes(v) for v in memo.values()) > MAX_BYTES:
        memo.popitem(last=False)


def per_part(library: Library, what: str, fn: Callable[[Library], torch.Tensor],
             tensors: Sequence[torch.Tensor], dim: int = -1) -> torch.Tensor:
    """``fn(library)``, as the concatenation along ``dim`` of ``fn(part)`` over the parts of
    ``library`` (:meth:`Library.leaves`), each part's result remembered for ``what`` and the
    ``tensors`` it is a function of (besides the part). ``fn`` must depend on nothing else
    that varies, and its result must have one slice per term of the part along ``dim``.
    The result is a fresh tensor (callers may modify it)."""
    key = fingerprint(tensors)
    outs = []
    for part in library.leaves():
        if key is None:
            outs.append(fn(part))
            continue
        memo = _memo(part)
        entry = (what, key)
        value = memo.get(entry)
        if value is None:
            value = fn(part)
            _keep(memo, entry, value)
        else:
            memo.move_to_end(entry)
        outs.append(value)
    return outs[0].clone() if len(outs) == 1 else torch.cat(outs, dim=dim)
