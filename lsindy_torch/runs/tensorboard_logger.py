"""TensorBoard logging of one identification run: the fit's progress, the learned model, the
figures, and the hyperparameters with the final metrics (for the HParams view of a sweep).

A :class:`TensorBoardLogger` is itself the ``callback(phase, info)`` of
:func:`lsindy_torch.identification.fit.fit`. What it writes, all into one event file in ``log_dir``:

============================  =============================================================
tag                           what (x axis)
============================  =============================================================
``phase1/data_loss``          ½‖Θx − y‖²/R of the sparse phase (global APGD iteration)
``phase1/penalty``            λ Σ w|x|
``phase1/objective``          data loss + penalty
``phase1/active_terms``       number of nonzero free terms
``phase1/lambda``             the current λ of the path
``phase1/step_size``          the solver's step (``lr``)
``coef/<term>``               every coefficient, physical units, known terms included
``phase2/data_loss``          ½ RMS² of each candidate's refit (candidate number)
``phase2/active_terms``       terms in the refit
``phase2/bic``                its BIC
``phase2/lambda``             the λ the candidate came from (0: the least-squares end)
``refit_coef/<term>``         the refit's coefficients
``model/lagrangian``, ``model/dissipation``   text (:meth:`log_model`)
``<tag>``                     an image (:meth:`log_figure`), e.g. ``rollout``
``metrics/<name>``            final metrics, also the metric columns of the HParams view
============================  =============================================================

Phase-1 steps form one global counter across the whole λ path (the solver's ``iteration``
restarts at 1 for each λ), so the curves are continuous. A phase-1 call is logged when its
global step is a multiple of ``every``, when it is the first iteration of a λ, and when it
turns out to be the last iteration of a λ (known once the next λ starts, phase 2 is
reached, or the logger is flushed/closed). Other calls cost a counter increment: tensors are
converted to floats only for logged steps. All values of one step go into one event.

Wiring (what the pipeline / CLI does)::

    from lsindy_torch.runs.tensorboard_logger import make_logger
    logger = make_logger(cfg.get("logger"), run_dir)   # None for logger=none / no group
    try:
        result = fit(data, lagrangian, rayleigh, known=known, config=config, callback=logger)
        ...                                              # (or identify(cfg, callback=logger))
        if logger is not None:
            logger.log_run(run, figure=rollout_figure_or_png)   # model text, figure, hparams
    finally:
        if logger is not None:
            logger.close()

``tensorboard --logdir outputs`` then shows each run (``.../<run>/tb``) as one run and one
row of the HParams view.
"""
from __future__ import annotations

import io
import numbers
import re
import struct
from pathlib import Path
from typing import Any, Mapping

import torch

__all__ = ["TensorBoardLogger", "make_logger", "sanitize_tag", "flatten_dict"]

_TAG_REPLACEMENTS = (("**", "^"), ("*", "·"), ("/", "÷"))


def sanitize_tag(name: str) -> str:
    """A readable TensorBoard tag component for a term name: ``theta_dot**2*cos(theta)`` →
    ``theta_dot^2·cos(theta)``, ``theta_dot**2/2`` → ``theta_dot^2÷2`` (no ``/``, which
    TensorBoard reads as a group separator), spaces removed."""
    out = re.sub(r"\s+", "", str(name))
    for old, new in _TAG_REPLACEMENTS:
        out = out.replace(old, new)
    return out or "_"


def flatten_dict(d: Mapping, prefix: str = "", sep: str = ".") -> dict[str, Any]:
    """``{"system": {"name": "x"}, "seed": 0}`` → ``{"system.name": "x", "seed": 0}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{sep}{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten_dict(v, key, sep))
        else:
            out[key] = v
    return out


def _plain(v: Any) -> Any:
    """numpy scalars and one-element tensors to Python scalars; everything else as is."""
    if isinstance(v, torch.Tensor) and v.numel() == 1:
        return v.item()
    if hasattr(v, "item") and getattr(v, "shape", None) == ():  # numpy scalar / 0-d array
        return v.item()
    return v


def _hparam_value(v: Any) -> Any:
    """A value add_hparams accepts (bool, int, float, str), or None to drop it. Lists and
    tuples become their string, e.g. ``"[0, 1, 2, 3]"``; None is dropped (a column whose
    type changed from run to run would confuse the HParams view)."""
    v = _plain(v)
    if v is None:
        return None
    if isinstance(v, (bool, str)):
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        return float(v)
    if isinstance(v, (list, tuple)):
        return str([_plain(x) for x in v])
    return None


def _metric_value(v: Any) -> float | None:
    v = _plain(v)
    if isinstance(v, (bool, numbers.Real)):
        return float(v)
    return None


def _png_size(data: bytes) -> tuple[int, int]:
    """(height, width) from a PNG's IHDR chunk."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise ValueError("log_figure: not a PNG file")
    width, height = struct.unpack(">II", data[16:24])
    return height, width


class TensorBoardLogger:
    """TensorBoard event writer for one run; the fit callback itself (``__call__``).

    Args:
        log_dir: directory of this run's event file (created if missing).
        every: log phase-1 steps whose global step is a multiple of ``every`` (besides the
            first and last iteration of each λ); ``every <= 0`` logs only those.
        coefficients: also log every coefficient (``coef/*``, ``refit_coef/*``).
        flush_secs: passed to ``SummaryWriter``.
    """

    def __init__(self, log_dir: str | Path, every: int = 10, coefficients: bool = True,
                 flush_secs: int = 30):
        from torch.utils.tensorboard import SummaryWriter  # tensorboard only when used

        self.log_dir = Path(log_dir)
        self.every = int(every)
        self.coefficients = bool(coefficients)
        self.writer = SummaryWriter(log_dir=str(self.log_dir), flush_secs=flush_secs)
        self.step1 = 0            # phase-1 calls so far (global across the λ path)
        self.step2 = 0            # phase-2 calls so far
        self.logged_phase1 = 0    # phase-1 steps written
        self._pending: tuple[int, dict] | None = None  # last phase-1 call, if not logged
        self._tags: dict[str, str] = {}   # term name → tag component (unique)
        self._used: set[str] = set()
        self._closed = False

    # ---- the fit callback -----------------------------------------------------------------
    def __call__(self, phase: int, info: Mapping) -> None:
        if phase == 1:
            self.step1 += 1
            first = int(info.get("iteration", 0)) == 1
            if first:  # a new λ: the previous call was the last iteration of the last one
                self._flush_pending()
            if first or (self.every > 0 and self.step1 % self.every == 0):
                self._pending = None
                self._write_phase1(self.step1, info)
            else:
                self._pending = (self.step1, info)
        elif phase == 2:
            self._flush_pending()
            self._write_phase2(self.step2, info)
            self.step2 += 1
        else:
            raise ValueError(f"TensorBoardLogger: unknown phase {phase!r}")

    def _flush_pending(self) -> None:
        if self._pending is not None:
            step, info = self._pending
            self._pending = None
            self._write_phase1(step, info)

    def _term_tag(self, name: str) -> str:
        tag = self._tags.get(name)
        if tag is None:
            base = tag = sanitize_tag(name)
            k = 2
            while tag in self._used:
                tag = f"{base}~{k}"
                k += 1
            self._used.add(tag)
            self._tags[name] = tag
        return tag

    def _coefficient_values(self, prefix: str, info: Mapping) -> list[tuple[str, float]]:
        if not self.coefficients or info.get("coefficients") is None:
            return []
        coef = info["coefficients"]
        values = (coef.detach().cpu().tolist() if isinstance(coef, torch.Tensor)
                  else [float(c) for c in coef])
        return [(f"{prefix}/{self._term_tag(n)}", v) for n, v in zip(info["names"], values)]

    def _write(self, values: list[tuple[str, float]], step: int) -> None:
        from tensorboard.compat.proto.summary_pb2 import Summary

        summary = Summary(value=[Summary.Value(tag=t, simple_value=float(v)) for t, v in values])
        self.writer._get_file_writer().add_summary(summary, step)

    def _write_phase1(self, step: int, info: Mapping) -> None:
        f = lambda k: float(_plain(info[k]))
        values = [("phase1/data_loss", f("data_loss")), ("phase1/penalty", f("penalty")),
                  ("phase1/objective", f("objective")), ("phase1/active_terms", f("active")),
                  ("phase1/lambda", f("lam")), ("phase1/step_size", f("lr"))]
        self._write(values + self._coefficient_values("coef", info), step)
        self.logged_phase1 += 1

    def _write_phase2(self, step: int, info: Mapping) -> None:
        f = lambda k: float(_plain(info[k]))
        values = [("phase2/data_loss", f("data_loss")), ("phase2/active_terms", f("active")),
                  ("phase2/bic", f("bic")), ("phase2/lambda", f("lam"))]
        self._write(values + self._coefficient_values("refit_coef", info), step)

    # ---- model, figures, hparams ----------------------------------------------------------
    def log_model(self, model, digits: int = 4, step: int = 0) -> None:
        """Text ``model/lagrangian`` and ``model/dissipation`` (Markdown): the rounded sympy
        expression, its LaTeX in a code block, and a table of the nonzero terms."""
        import sympy as sp

        latex = model.latex(digits)
        parts = (("lagrangian", "L", model.lagrangian_expr(digits), model.lagrangian_terms()),
                 ("dissipation", "D", model.dissipation_expr(digits), model.dissipation_terms()))
        for key, symbol, expr, terms in parts:
            lines = [f"**{symbol}** = `{sp.sstr(expr, full_prec=False)}`", "",
                     "```latex", latex[key], "```", ""]
            if terms:
                lines += ["| term | coefficient |", "|---|---|"]
                lines += ["| `" + n.replace("|", r"\|") + f"` | {c:.{digits + 2}g} |"
                          for n, c in terms.items()]
            else:
                lines.append("(no terms)")
            self.writer.add_text(f"model/{key}", "\n".join(lines), global_step=step)

    def log_figure(self, tag: str, figure, step: int = 0, dpi: int | None = None) -> None:
        """An image: a matplotlib ``Figure`` (rendered to PNG; the figure is left open) or
        the path of a PNG file (its bytes are stored as they are)."""
        from tensorboard.compat.proto.summary_pb2 import Summary

        if isinstance(figure, (str, Path)):
            data = Path(figure).read_bytes()
        elif isinstance(figure, (bytes, bytearray)):
            data = bytes(figure)
        elif hasattr(figure, "savefig"):
            buf = io.BytesIO()
            figure.savefig(buf, format="png", dpi=dpi)
            data = buf.getvalue()
        else:
            raise TypeError(f"log_figure: expected a matplotlib Figure or a PNG path, got "
                            f"{type(figure).__name__}")
        height, width = _png_size(data)
        # PNG colour type → Summary.Image colorspace (1 grey, 2 grey+alpha, 3 RGB, 4 RGBA)
        colorspace = {0: 1, 4: 2, 2: 3, 3: 3, 6: 4}.get(data[25], 3)
        image = Summary.Image(height=height, width=width, colorspace=colorspace,
                              encoded_image_string=data)
        self.writer._get_file_writer().add_summary(
            Summary(value=[Summary.Value(tag=tag, image=image)]), step)

    def log_hparams(self, hparams: Mapping, metrics: Mapping,
                    metric_prefix: str = "metrics/") -> tuple[dict, dict]:
        """Hyperparameters and final metrics, for the HParams view (one row per run).

        Nested mappings are flattened (``{"system": {"name": ..}}`` → ``system.name``);
        hparam values other than bool/int/float/str are dropped (lists and tuples are kept as
        their string), metric values other than numbers/bools are dropped. Each metric is
        also written as the scalar ``<metric_prefix><name>`` (at the last phase-1 step),
        which is where the HParams view reads it. Everything goes into this run's own event
        file (no sub-run, unlike ``SummaryWriter.add_hparams``).

        Returns the (hparams, metrics) actually written, metrics keyed by tag.
        """
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        hp = {k: v for k, v in ((k, _hparam_value(v)) for k, v in flatten_dict(hparams).items())
              if v is not None}
        mt = {}
        for k, v in flatten_dict(metrics).items():
            value = _metric_value(v)
            if value is not None:
                mt[metric_prefix + sanitize_tag(k)] = value
        exp, ssi, sei = hparams_summary(hp, mt)
        fw = self.writer._get_file_writer()
        for s in (exp, ssi, sei):
            fw.add_summary(s)
        step = self.step1
        self._write(list(mt.items()), step)
        return hp, mt

    def log_run(self, run, figure=None, figure_tag: str = "rollout") -> None:
        """Everything after the fit, from a :class:`lsindy_torch.runs.result.RunResult`: the
        model text, ``figure`` (Figure or PNG path, optional) under ``figure_tag``, and the
        config (less ``logger`` and ``hydra``) as hparams with the run's scalar metrics
        (support counts, coefficient errors, ``exact_support``, ``residual_rms``, ``lambda``,
        ``sigma_hat``, ``n_terms``, ``time_total``)."""
        self.log_model(run.fit.model)
        if figure is not None:
            self.log_figure(figure_tag, figure)
        metrics = {k: v for k, v in run.metrics().items() if not isinstance(v, Mapping)}
        metrics.update(residual_rms=run.fit.residual_rms, sigma_hat=run.fit.sigma_hat,
                       n_terms=len(run.fit.support))
        metrics["lambda"] = run.fit.lam
        if "total" in (run.timings or {}):
            metrics["time_total"] = run.timings["total"]
        hparams = {k: v for k, v in run.config.items() if k not in ("logger", "hydra")}
        self.log_hparams(hparams, metrics)

    # ---- lifetime -------------------------------------------------------------------------
    def flush(self) -> None:
        self._flush_pending()
        self.writer.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._flush_pending()
        self.writer.close()
        self._closed = True

    def __enter__(self) -> "TensorBoardLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_logger(cfg: Mapping | None, run_dir: str | Path) -> TensorBoardLogger | None:
    """The logger the ``logger`` config group asks for: None for ``name: none`` (or no
    group), else a :class:`TensorBoardLogger` in ``run_dir/<subdir>`` (``subdir: tb``)."""
    if not cfg:
        return None
    cfg = dict(cfg)
    name = cfg.pop("name", "none")
    if name in (None, "none"):
        return None
    if name != "tensorboard":
        raise ValueError(f"logger.name must be 'tensorboard' or 'none', got {name!r}")
    subdir = cfg.pop("subdir", "tb")
    known = {"every", "coefficients", "flush_secs"}
    unknown = sorted(set(cfg) - known)
    if unknown:
        raise ValueError(f"unknown logger option(s) {unknown}; known: {sorted(known | {'name', 'subdir'})}")
    log_dir = Path(run_dir) / subdir if subdir else Path(run_dir)
    return TensorBoardLogger(log_dir, **cfg)
