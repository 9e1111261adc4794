"""Loading ``model.pt`` never runs code from the file (issue 20, point 2): the payload is
tensors plus one JSON string, read with ``torch.load(weights_only=True)``; anything else is
refused with a CheckpointError that says how to re-save an old file."""
import json

import pytest
import sympy as sp
import torch

from lsindy_torch.dynamics.checkpoint import (FORMAT_VERSION, CheckpointError, load_checkpoint,
                                     save_checkpoint)
from lsindy_torch.library import PolynomialTrigLibrary, RayleighLibrary
from lsindy_torch.dynamics.model import LagrangianModel


class _WritesAFile:
    """Unpickling this calls ``open(path, "w")``: the file appearing means code ran."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def _model():
    lag = PolynomialTrigLibrary(("theta",), (True,), 2, 1)
    ray = RayleighLibrary(("theta",))
    C = torch.zeros(len(lag), dtype=torch.float64)
    C[lag.index("theta_dot**2")] = 0.5
    C[lag.index("cos(theta)")] = 9.81
    return LagrangianModel(lag, ray, C, torch.full((len(ray),), 0.1, dtype=torch.float64))


def test_saved_payload_is_tensors_and_json(tmp_path):
    path = tmp_path / "model.pt"
    save_checkpoint(path, _model(), (True,), {"theta_dot**2": 0.5}, config={"seed": 3})
    payload = torch.load(path, weights_only=True)  # would raise on any pickled object
    assert payload["format_version"] == FORMAT_VERSION
    assert {type(v) for k, v in payload.items() if k in ("C", "E", "F")} == {torch.Tensor}
    meta = json.loads(payload["metadata_json"])
    assert meta["config"] == {"seed": 3} and meta["known"] == {"theta_dot**2": 0.5}
    model, meta = load_checkpoint(path)
    assert model.lagrangian_terms() == _model().lagrangian_terms()
    assert meta["angles"] == [True] and meta["format_version"] == FORMAT_VERSION


def test_malicious_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "pwned.txt"
    bad = tmp_path / "model.pt"
    torch.save({"format_version": FORMAT_VERSION, "C": torch.zeros(1), "E": torch.zeros(1),
                "evil": _WritesAFile(marker)}, bad)
    # sanity: an unrestricted load would run it
    torch.load(bad, weights_only=False)
    assert marker.exists()
    marker.unlink()
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(bad)
    assert not marker.exists()
    msg = str(err.value)
    assert str(bad) in msg and "could run code" in msg and "re-run the training" in msg
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_old_unsafe_checkpoint_is_refused_with_the_way_to_write_it_anew(tmp_path):
    """A format-1 file that pickled an object (here a sympy number) is refused, never
    unpickled, with the way to write a safe one: re-run the training."""
    model = _model()
    old = {"format_version": 1, "package_version": "0.0.9", "coordinates": ["theta"],
           "angles": [True], "lagrangian_library": model.lagrangian_library.to_spec(),
           "rayleigh_library": model.rayleigh_library.to_spec(), "force_library": None,
           "C": model.C.detach(), "E": model.E.detach(), "F": model.F.detach(),
           "lagrangian_names": model.lagrangian_names,
           "dissipation_names": model.dissipation_names,
           "known": {"theta_dot**2": sp.Float(0.5)}, "config": {}, "extra": {}}
    path = tmp_path / "model.pt"
    torch.save(old, path)
    with pytest.raises(CheckpointError, match="before format version 2") as err:
        load_checkpoint(path)
    assert "re-run the training" in str(err.value)


def test_old_plain_checkpoint_still_loads(tmp_path):
    """Format 1 without pickled objects is safe to read: it loads as before."""
    model = _model()
    old = {"format_version": 1, "coordinates": ["theta"], "angles": [True],
           "lagrangian_library": model.lagrangian_library.to_spec(),
           "rayleigh_library": model.rayleigh_library.to_spec(), "force_library": None,
           "C": model.C.detach(), "E": model.E.detach(), "F": model.F.detach(),
           "known": {}, "config": {"seed": 1}, "extra": {}}
    torch.save(old, tmp_path / "model.pt")
    loaded, meta = load_checkpoint(tmp_path)
    assert meta["config"] == {"seed": 1}
    assert loaded.lagrangian_terms() == model.lagrangian_terms()
