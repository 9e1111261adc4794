"""Thin Hydra entry points (the only modules that import Hydra)."""
from __future__ import annotations

import contextlib
import functools
import gc
import hashlib
import logging
import os
import sys
import warnings
from typing import Any, Callable, Iterator, Mapping, TextIO

from omegaconf import OmegaConf

from ..errors import ConfigError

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


# ---- user errors: one line, exit code 2 ------------------------------------------------
USER_ERROR_EXIT = 2
_TRUE = ("true", "1", "yes", "on")


def _debug_requested(argv) -> bool:
    """A traceback was asked for: ``HYDRA_FULL_ERROR=1`` or a ``debug=true`` override."""
    if os.environ.get("HYDRA_FULL_ERROR", "").lower() in _TRUE:
        return True
    for arg in argv:
        key, _, value = arg.lstrip("+~").partition("=")
        if key == "debug" and value.lower() in _TRUE:
            return True
    return False


def _is_user_error(exc: BaseException) -> bool:
    """Our :class:`~lsindy_torch.errors.UserError` and Hydra / OmegaConf config errors (a
    misspelt key, a missing ``???`` value, a bad override): all fixable by the user. Any
    other exception is a bug and keeps its traceback."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from ..errors import UserError
    return isinstance(exc, (UserError, HydraException, OmegaConfBaseException))


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` (and of the OmegaConf error Hydra wraps) on one line."""
    parts = [str(exc)]
    cause = exc.__cause__
    if cause is not None and str(cause) and str(cause) not in parts[0]:
        parts.append(str(cause))
    text = "\n".join(parts).split("Config search path:")[0]  # Hydra's: long, rarely useful
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return "; ".join(lines) or type(exc).__name__


def select_measured_data(argv: list[str]) -> list[str]:
    """``data.path=...`` without a ``data=`` choice means measured data: add ``data=measured``
    so that the measured keys exist (else Hydra refuses ``data.path`` as "not in struct")."""
    keys = [a.lstrip("+~").partition("=")[0] for a in argv]
    if "data.path" in keys and "data" not in keys:
        return [*argv, "data=measured"]
    return list(argv)


def renamed_overrides(argv: list[str]) -> list[str]:
    """The overrides with the deprecated flat ``optimizer.<key>`` (see
    :data:`lsindy_torch.identification.config.RENAMED`) written as their stage's key, each
    with a DeprecationWarning: ``optimizer.output_error=true`` is
    ``output_error.enabled=true``. A ``+`` (add) becomes a plain override, since the new key
    exists in its group's config."""
    from ..identification.config import renamed_key, warn_renamed

    out = []
    for arg in argv:
        stripped = arg.lstrip("+~")
        prefix = arg[:len(arg) - len(stripped)]
        key, eq, value = stripped.partition("=")
        new = renamed_key(key) if key.startswith("optimizer.") else None
        if new is not None:
            warn_renamed(key[len("optimizer."):], new)
            arg = f"{'' if prefix == '+' else prefix}{new}{eq}{value}"
        out.append(arg)
    return out


def check_removed(argv: list[str]) -> None:
    """An option removed from the fit (:data:`lsindy_torch.identification.config.REMOVED`)
    named in an override: its :class:`ConfigError` (what was removed and why), where Hydra
    would only say the key is not in its config."""
    from ..identification.config import reject_removed

    for arg in argv:
        key, eq, value = arg.lstrip("+~").partition("=")
        reject_removed(key, value if eq else None)


class _WithoutJobFailureLine:
    """``sys.stderr`` without Hydra's "Error executing job with overrides: [...]" line (it
    writes it straight to stderr above a failed job's error): the one-line error, or the
    traceback, below it says more, and the overrides are the command the user just typed."""

    PREFIX = "Error executing job with overrides"

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        if text.startswith(self.PREFIX):
            return len(text)
        return self._stream.write(text)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """``warning: <message>``: a console user needs the message, not the source line."""
    return f"warning: {message}\n"


def report_user_errors(main: Callable[[], Any], measured_by_path: bool = False
                       ) -> Callable[[], Any]:
    """Wrap a console script's ``main``: a user error is printed as ``error: <message>`` on
    stderr with exit code 2, without a traceback (unless asked for, see
    :func:`_debug_requested`); anything else propagates with its full traceback.

    Hydra is told to re-raise (``HYDRA_FULL_ERROR=1`` for this process) so that its own
    config errors reach this wrapper instead of being printed by Hydra with exit code 1.
    ``measured_by_path``: see :func:`select_measured_data`. Deprecated keys are renamed
    first (:func:`renamed_overrides`)."""
    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        stderr, sys.stderr = sys.stderr, _WithoutJobFailureLine(sys.stderr)
        formatwarning, warnings.formatwarning = warnings.formatwarning, _one_line_warning
        debug = _debug_requested(sys.argv[1:])
        # the renamed keys' warnings reach a console user (Python hides DeprecationWarning
        # outside __main__)
        warnings.filterwarnings("default", message=r"optimizer\..* is deprecated",
                                category=DeprecationWarning)
        sys.argv[1:] = renamed_overrides(sys.argv[1:])
        if measured_by_path:
            sys.argv[1:] = select_measured_data(sys.argv[1:])
        full_error = os.environ.get("HYDRA_FULL_ERROR")
        os.environ["HYDRA_FULL_ERROR"] = "1"
        try:
            check_removed(sys.argv[1:])
            return main(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 -- sorted into user errors and bugs
            if debug or not _is_user_error(exc):
                raise
            print(f"error: {one_line(exc)}", file=stderr)
            sys.exit(USER_ERROR_EXIT)
        finally:
            sys.stderr, warnings.formatwarning = stderr, formatwarning
            if full_error is None:
                os.environ.pop("HYDRA_FULL_ERROR", None)
            else:
                os.environ["HYDRA_FULL_ERROR"] = full_error
    return wrapped


# ---- the console scripts' start ------------------------------------------------------
# Importing torch, scipy, sympy, Hydra and the pipeline makes some 250 000 objects that the
# cyclic garbage collector tracks and that live as long as the process; it traverses them
# again and again while they are made (four full collections and some 600 young ones):
# about 0.4 s of a 2 s import, a tenth of a small system's cold run (BENCHMARKS.md, "The
# default fit's cost"). None of it is garbage, so an entry point imports its libraries with
# the collector paused, and its console script then moves what was imported out of the
# collector's sight (``gc.freeze``): later collections see only what the run itself makes.
@contextlib.contextmanager
def collector_paused(freeze: bool) -> Iterator[None]:
    """The cyclic garbage collector off for the block (reference counting frees as usual),
    then as it was. ``freeze``: before that, every object so far is moved to the permanent
    generation, which no collection traverses; for a process's own start only (a console
    script, ``python -m``), never for a module that a test or a user's program imports."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if freeze:
            gc.freeze()
        if enabled:
            gc.enable()


# ---- the console scripts' exit ---------------------------------------------------------
# A process that imported torch, sympy, scipy and our pipeline spends about 1.3 s of a cold
# run tearing them down at exit (BENCHMARKS.md, "The default fit's cost"): more than a
# small system's fit. A single run has written and closed every output by then, so its
# console script ends the process at once. A sweep exits as usual: its launcher's worker
# processes (joblib) are shut down by the interpreter's exit handlers.
_single_job = {"ran": False}


def switch(container: Mapping, key: str, default: bool) -> bool:
    """The on/off key ``key`` of a run config (``default`` where absent); a
    :class:`~lsindy_torch.errors.ConfigError` naming it for anything but true or false
    (``progress=no`` is the string 'no' to Hydra, which would read as on)."""
    value = container.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(key, f"must be true or false, got {value!r}")
    return value


def printed_lines(stream: TextIO) -> Callable[[str], None]:
    """``line ↦ None``: the line on ``stream``, flushed at once (the progress of a long
    run, shown as it happens)."""
    return lambda line: print(line, file=stream, flush=True)


def ran_single_job() -> None:
    """Called by an entry point's job when Hydra runs it as a single run (not a sweep):
    its console script may then end the process without the interpreter's teardown
    (:func:`console_script`)."""
    _single_job["ran"] = True


def note_single_run() -> None:
    """Called first by each entry point's Hydra job: :func:`ran_single_job` where Hydra
    runs it as a single run (``RunMode.RUN``), nothing in a sweep."""
    # imported here: the rest of this module is used without Hydra's config (tests, helpers)
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    if HydraConfig.get().mode == RunMode.RUN:
        ran_single_job()


def console_script(main: Callable[[], Any]) -> Callable[[], None]:
    """The console script of ``main`` (an entry point, :func:`report_user_errors`): its
    exit status is main's (``SystemExit``'s code; 0 on return), and where the process ran
    a single job (:func:`ran_single_job`) it ends without the interpreter's teardown, after
    flushing the standard streams and the logging handlers (Hydra's run log). An exception
    that is not ``SystemExit`` (a bug) propagates with its traceback, as usual."""
    @functools.wraps(main)
    def script() -> None:
        try:
            main()
            code: Any = 0
        except SystemExit as exc:
            code = exc.code
        if not _single_job["ran"]:
            sys.exit(code)
        _exit_now(code)
    return script


def _exit_now(code: Any) -> None:
    """``sys.exit(code)``'s status and message, without the interpreter's teardown."""
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
            pass
    logging.shutdown()
    os._exit(code)
