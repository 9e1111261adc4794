"""Stand-ins for two torch modules that some of our calls would import and never use.

A cold ``lsindy-train`` would otherwise spend about 2.7 s of CPU loading them: torch's
TorchScript decompositions for backward ops (first forward-mode call) and torch._dynamo
(first nested jvp with a constant, first optimizer). :func:`lean_forward_mode` wraps every
jvp of :mod:`lsindy_torch.library.base`, :func:`without_dynamo` every optimizer construction
of :mod:`lsindy_torch.optim.base`. Both leave no trace: afterwards, a user's own code in the
same process loads the real modules as usual.
"""
from __future__ import annotations

import contextlib
import importlib
import sys
import types

__all__ = ["lean_forward_mode", "without_dynamo"]

# torch's first forward-mode call imports ``torch._decomp.decompositions_for_jvp``, which
# compiles TorchScript decompositions of eleven ops (trace and the backward kernels of
# nll_loss, softmax, log_sigmoid, layer and batch norm): about 1.2 s of CPU, a third of a
# cold run of a small system, for ops no library term uses. While our own jvps run, that
# module is a placeholder; a jvp that needed one of those ops would fail loudly, not
# silently. Afterwards the placeholder is gone, so a user's own forward-mode code in the
# same process loads the real decompositions as usual.
_JVP_DECOMPOSITIONS = "torch._decomp.decompositions_for_jvp"
# Nested jvps (the Euler–Lagrange columns, mass matrices) run every op that mixes a tensor
# with tangents at one level and a tensor without (a constant, a unit tangent) through
# torch's Python references (torch._refs), each wrapped by ``torch._compile._disable_dynamo``,
# whose first call imports all of torch._dynamo: about 1.5 s of a cold start, to mark those
# functions as not to be traced by torch.compile, which none of our calls runs under.
# torch.optim.Optimizer.add_param_group (every optimizer's construction) is wrapped the
# same way. While our jvps and optimizer constructions run, ``torch._dynamo`` is a stand-in
# whose ``disable`` returns the function unchanged (any other attribute loads the real
# module); the functions it was asked about are reset afterwards, so outside those calls
# they are wrapped by the real torch._dynamo.
_DYNAMO = "torch._dynamo"


class _DynamoStandIn(types.ModuleType):
    """``torch._dynamo`` while our calls run: ``disable`` is the identity (see above)."""

    def __init__(self) -> None:
        super().__init__(_DYNAMO)
        self.asked: list = []

    def disable(self, fn=None, recursive=True, wrapping=True, reason=None):
        if fn is None:
            return self.disable
        self.asked.append(fn)
        return fn

    def __getattr__(self, name: str):
        if name.startswith("__"):  # the import system's questions (__path__, __spec__ ...)
            raise AttributeError(name)
        # anything beyond ``disable``: the real module, from then on for everyone
        _remove(_DYNAMO, self)
        return getattr(importlib.import_module(_DYNAMO), name)


def _remove(name: str, module: types.ModuleType) -> None:
    """Take ``module`` out of ``sys.modules`` and its parent, where it stands for ``name``."""
    if sys.modules.get(name) is module:
        del sys.modules[name]
    parent, _, child = name.rpartition(".")
    # the parent's __dict__, not getattr: torch's module __getattr__ would import the real
    # torch._dynamo to answer
    if vars(sys.modules[parent]).get(child) is module:
        delattr(sys.modules[parent], child)


def _placeholder(name: str, module: types.ModuleType):
    """Put ``module`` in place of ``name`` unless it is loaded already; returns an undo."""
    if name in sys.modules:  # loaded already, or ours (a nested jvp)
        return lambda: None
    sys.modules[name] = module
    return lambda: _remove(name, module)


@contextlib.contextmanager
def without_dynamo():
    """While it runs, ``torch._dynamo`` (unless loaded already) is a stand-in whose
    ``disable`` is the identity; afterwards no trace of it is left."""
    dynamo = _DynamoStandIn()
    undo = _placeholder(_DYNAMO, dynamo)
    try:
        yield
    finally:
        undo()
        for fn in dynamo.asked:  # torch caches the wrapper on the function; drop ours
            if getattr(fn, "__dynamo_disable", None) is fn:
                del fn.__dynamo_disable


@contextlib.contextmanager
def lean_forward_mode():
    """:func:`without_dynamo`, and torch's decompositions for backward ops a placeholder."""
    undo = _placeholder(_JVP_DECOMPOSITIONS, types.ModuleType(_JVP_DECOMPOSITIONS))
    try:
        with without_dynamo():
            yield
    finally:
        undo()
