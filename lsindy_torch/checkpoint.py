"""Saving and loading learned models (``model.pt``) with a format version.

A checkpoint holds everything needed to rebuild the model without re-running anything:
the library specs, the coefficients C and E, the anchor / known terms, the coordinates and
angle flags, the run config, and the package and format versions. It is written atomically
(temporary file, then rename) so an interrupted run never leaves a truncated ``model.pt``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from . import __version__
from .library.forces import ForceLibrary
from .library.lagrangian import library_from_spec
from .model import LagrangianModel

__all__ = ["FORMAT_VERSION", "save_checkpoint", "load_checkpoint", "CheckpointError"]

FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, or from an incompatible format version."""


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


def save_checkpoint(path: str | Path, model: LagrangianModel, angles, known: dict[str, float],
                    config: dict[str, Any] | None = None, extra: dict[str, Any] | None = None) -> None:
    """Write ``model`` and its metadata to ``path``."""
    payload = {
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "coordinates": list(model.coordinates),
        "angles": [bool(a) for a in angles],
        "lagrangian_library": model.lagrangian_library.to_spec(),
        "rayleigh_library": model.rayleigh_library.to_spec()
        if model.rayleigh_library is not None else None,
        "C": model.C.detach().cpu().clone(),
        "E": model.E.detach().cpu().clone(),
        "force_library": model.force_library.to_spec()
        if model.force_library is not None else None,
        "F": model.F.detach().cpu().clone(),
        "lagrangian_names": model.lagrangian_names,
        "dissipation_names": model.dissipation_names,
        "known": dict(known),
        "config": config or {},
        "extra": extra or {},
    }
    atomic_write_bytes(Path(path), lambda fh: torch.save(payload, fh))


def load_checkpoint(path: str | Path) -> tuple[LagrangianModel, dict[str, Any]]:
    """Rebuild the model saved at ``path``; returns ``(model, metadata)``."""
    path = Path(path)
    if path.is_dir():
        path = path / "model.pt"
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # truncated or not a torch file
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(exc).__name__}: "
                              f"{exc}); it may be truncated or not a model.pt") from exc
    if not isinstance(payload, dict) or "format_version" not in payload:
        raise CheckpointError(f"checkpoint {path} is not an lsindy_torch model (no format_version)")
    if payload["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload['format_version']}, this "
            f"lsindy_torch {__version__} reads version {FORMAT_VERSION}")
    lag = library_from_spec(payload["lagrangian_library"])
    ray = library_from_spec(payload["rayleigh_library"]) if payload["rayleigh_library"] else None
    forces = payload.get("force_library")
    forces = ForceLibrary.from_spec(forces) if forces else None
    model = LagrangianModel(lag, ray, payload["C"], payload["E"], forces=forces,
                            F=payload.get("F") if forces is not None else None)
    meta = {k: v for k, v in payload.items() if k not in ("C", "E", "F")}
    return model, meta
