"""Saving and loading learned models (``model.pt``) with a format version.

A checkpoint holds everything needed to rebuild the model without re-running anything:
the coefficients C, E and F as tensors, and as one JSON string the library specs, the anchor
/ known terms, the coordinates and angle flags, the run config, and the package and format
versions. It is written atomically (temporary file, then rename) so an interrupted run
never leaves a truncated ``model.pt``.

Checkpoints get shared, so loading one must be as safe as reading a CSV: it is read with
``torch.load(weights_only=True)``, which unpickles only tensors and plain containers and
refuses anything that could run code. A file holding other objects is refused with a
:class:`CheckpointError` that says how to write it anew (re-run the training).
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from ..errors import UserError
from ..library.forces import ForceLibrary
from ..library.lagrangian import library_from_spec
from ..version import __version__
from .model import LagrangianModel

__all__ = ["FORMAT_VERSION", "save_checkpoint", "load_checkpoint", "CheckpointError"]

# 2: metadata as one JSON string next to the tensors (1: metadata as pickled containers)
FORMAT_VERSION = 2
_READABLE = (1, 2)
_TENSORS = ("C", "E", "F")
_RESAVE = ("re-run the training that wrote it (its run directory's .hydra/config.yaml holds "
           "the config) to write a safe model.pt; lsindy_torch never unpickles objects from a "
           "checkpoint, so it cannot convert this file itself")


class CheckpointError(UserError):
    """A checkpoint is missing, unreadable, unsafe, or from an incompatible format version."""


def atomic_write_bytes(path: Path, write) -> None:
    """Call ``write(file_object)`` on a temporary file next to ``path``, then rename it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _json_value(obj):
    """What json cannot write itself (NumPy / sympy scalars, sets) as plain values."""
    if hasattr(obj, "item") and callable(obj.item):
        return obj.item()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if hasattr(obj, "__float__"):  # a sympy number, say
        return float(obj)
    raise TypeError(f"{type(obj).__name__} is not a plain value")


def _metadata(model: LagrangianModel, angles, known, config, extra) -> dict[str, Any]:
    return {
        "package_version": __version__,
        "coordinates": list(model.coordinates),
        "angles": [bool(a) for a in angles],
        "lagrangian_library": model.lagrangian_library.to_spec(),
        "rayleigh_library": model.rayleigh_library.to_spec()
        if model.rayleigh_library is not None else None,
        "force_library": model.force_library.to_spec()
        if model.force_library is not None else None,
        "lagrangian_names": model.lagrangian_names,
        "dissipation_names": model.dissipation_names,
        "known": {str(k): float(v) for k, v in dict(known).items()},
        "config": config or {},
        "extra": extra or {},
    }


def save_checkpoint(path: str | Path, model: LagrangianModel, angles, known: dict[str, float],
                    config: dict[str, Any] | None = None, extra: dict[str, Any] | None = None) -> None:
    """Write ``model`` and its metadata to ``path``: tensors and one JSON string only, so
    that :func:`load_checkpoint` can read it without unpickling any object."""
    meta = json.dumps(_metadata(model, angles, known, config, extra), default=_json_value)
    payload = {"format_version": FORMAT_VERSION, "metadata_json": meta,
               **{k: getattr(model, k).detach().cpu().clone() for k in _TENSORS}}
    atomic_write_bytes(Path(path), lambda fh: torch.save(payload, fh))


def _unsafe(exc: Exception) -> bool:
    """True when ``torch.load(weights_only=True)`` refused an object it would have to
    import (a class or function: what can run code), not a damaged file."""
    text = str(exc)
    return "Unsupported global" in text or "not an allowed global" in text


def _reason(exc: Exception) -> str:
    """The useful line of a load error (torch's weights-only message starts with advice to
    load unsafely, which is the opposite of what to do here)."""
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[0] if lines else ''}"


def _read_payload(path: Path):
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- classified below, never re-raised raw
        if _unsafe(exc):
            raise CheckpointError(
                f"checkpoint {path} holds Python objects other than tensors and plain values, "
                f"and loading those could run code from the file, so it is refused. A "
                f"model.pt written by lsindy_torch before format version {FORMAT_VERSION} "
                f"may be such a file: " + _RESAVE.format(path=path)) from None
        raise CheckpointError(f"checkpoint {path} cannot be read ({_reason(exc)}); it may be "
                              f"truncated or not a model.pt") from None


def _metadata_of(payload: dict, path: Path) -> dict[str, Any]:
    """The metadata of a format-2 (JSON string) or format-1 (plain containers) payload."""
    if payload["format_version"] == 1:
        return {k: v for k, v in payload.items() if k not in _TENSORS}
    try:
        meta = json.loads(payload["metadata_json"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} has no readable metadata ({exc}); it is "
                              f"damaged or not a model.pt") from None
    return {"format_version": payload["format_version"], **meta}


def _check_tensors(payload: dict, path: Path) -> None:
    for k in ("C", "E"):
        if not isinstance(payload.get(k), torch.Tensor):
            raise CheckpointError(f"checkpoint {path} lacks the coefficient tensor {k}; it is "
                                  f"damaged or not a model.pt")


def load_checkpoint(path: str | Path) -> tuple[LagrangianModel, dict[str, Any]]:
    """Rebuild the model saved at ``path`` (a ``model.pt`` or its run directory); returns
    ``(model, metadata)``. Never executes code from the file (see the module docstring)."""
    path = Path(path)
    if path.is_dir():
        path = path / "model.pt"
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    payload = _read_payload(path)
    if not isinstance(payload, dict) or "format_version" not in payload:
        raise CheckpointError(f"checkpoint {path} is not an lsindy_torch model (no format_version)")
    if payload["format_version"] not in _READABLE:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload['format_version']}, this "
            f"lsindy_torch {__version__} reads version {FORMAT_VERSION}")
    _check_tensors(payload, path)
    meta = _metadata_of(payload, path)
    try:
        model = _model(meta, payload)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} cannot be rebuilt into a model "
                              f"({type(exc).__name__}: {exc}); it is damaged or not a "
                              f"model.pt") from None
    return model, meta


def _model(meta: dict, payload: dict) -> LagrangianModel:
    lag = library_from_spec(meta["lagrangian_library"])
    ray = library_from_spec(meta["rayleigh_library"]) if meta.get("rayleigh_library") else None
    forces = meta.get("force_library")
    forces = ForceLibrary.from_spec(forces) if forces else None
    return LagrangianModel(lag, ray, payload["C"], payload["E"], forces=forces,
                           F=payload.get("F") if forces is not None else None)
