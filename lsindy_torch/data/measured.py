"""Measured trajectories from CSV / NPZ files, for identification from real recordings.

A *measured* data config (see ``conf/data/measured.yaml``) names the file(s) and their
columns. :func:`load_measured` reads and checks them and returns the segments as
:class:`~lsindy_torch.data.trajectories.Trajectories`, one per segment (``T = 1``, ``t`` ``(1, S)``,
``q``/``qd`` ``(1, S, n)``, ``u`` ``(1, S, n_u)``). Real recordings differ in length, and
``Trajectories`` holds equal-length trajectories only, hence one container per segment.

Processing order (the reason for each step is in its function):

1. read the used columns of every file; check numbers, NaN/inf and (NPZ) array lengths;
2. ``(x + offset) * scale`` per column;
3. split each file into trajectories (contiguous runs of one ``trajectory`` value) and check
   that time increases strictly within each;
4. unwrap the ``angles`` (at the full rate, before anything thins the samples);
5. cut the ``windows`` (each window of each trajectory becomes its own segment);
6. ``resample`` onto a uniform grid (cubic spline for positions / velocities, linear for
   inputs);
7. ``downsample`` by an integer stride;
8. ``split`` into train / validation;
9. check every resulting segment against ``min_duration`` / ``derivative_window``.

Every error is a :class:`MeasuredDataError` (a ``ValueError``) naming the file, the column
and the row. Rows are **1-based data rows, the header not counted** (data row 1 is the first
line after the header, i.e. row 2 in a spreadsheet); CSV messages also give the file line.
NPZ rows are array index + 1.
"""
from __future__ import annotations

import csv
import keyword
import math
import re
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from ..errors import DataError
from .trajectories import Trajectories

__all__ = ["MeasuredData", "MeasuredDataError", "AngleWarning", "load_measured", "SPEC_KEYS"]

class MeasuredDataError(DataError):
    """A measured data file or its ``data`` config cannot be used; the message names the
    file, column and 1-based data row where they apply."""


#: Keys a measured ``data`` config may have (anything else is an error: a misspelt
#: ``angle:`` would otherwise silently leave an angle wrapped).
SPEC_KEYS = frozenset({
    "kind", "path", "time", "coordinates", "velocities", "inputs", "trajectory", "angles",
    "offset", "scale", "names", "windows", "split", "resample", "downsample",
    "min_duration", "derivative_window",
})
_SPLIT_KEYS = frozenset({"by", "validation"})
#: ``split.validation: auto`` (conf/data/measured.yaml's default) holds out this fraction:
#: the last segments where there are several, else the end of the one segment's time
AUTO_VALIDATION = 0.25
_AUTO_TOLERANCE = 0.01  # resample="auto" acts when a step differs from the median by > 1 %
_FILE_TYPES = (".csv", ".npz")


@dataclass
class MeasuredData:
    """Segments of measured data, ready for derivative estimation and the fit.

    ``train`` / ``validation``: one :class:`Trajectories` per segment (``T = 1``; ``S``
    differs between segments). ``coordinates``: the ``n`` coordinate names (``names`` or the
    column names); ``angles``: ``n`` flags, True for unwrapped angles; ``inputs``: the
    ``n_u`` input names (columns of ``u``). ``source``: plain (JSON-ready) record of what
    was read and done: files, columns, offset/scale, windows, resampling, downsampling, the
    split, and per segment its file, trajectory value, 1-based data rows, time span and size
    (``source["train"][k]`` describes ``train[k]``, likewise for validation).
    """

    train: list[Trajectories]
    validation: list[Trajectories]
    coordinates: tuple[str, ...]
    angles: tuple[bool, ...]
    inputs: tuple[str, ...]
    source: dict = field(default_factory=dict)

    @property
    def n_dof(self) -> int:
        return len(self.coordinates)


# --------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class _Spec:
    """The ``data`` mapping, checked and normalised."""

    paths: tuple[str, ...]
    time: str
    coordinates: tuple[str, ...]
    velocities: tuple[str, ...] | None
    inputs: tuple[str, ...]
    trajectory: str | None
    angles: tuple[bool, ...]
    offset: dict[str, float]
    scale: dict[str, float]
    names: tuple[str, ...]
    windows: tuple[tuple[float, float], ...] | None
    split_by: str | None
    validation: Any
    resample: float | str | None
    downsample: int
    min_duration: float

    @property
    def numeric(self) -> tuple[str, ...]:
        """Every column read as numbers: time, coordinates, velocities, inputs."""
        return (self.time, *self.coordinates, *(self.velocities or ()), *self.inputs)


def _plain(value: Any) -> Any:
    """Mappings → dicts and sequences → lists, recursively (DictConfig / ListConfig too,
    without importing omegaconf: both are collections.abc Mapping / Sequence)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return [_plain(v) for v in value]
    return value


def _str_list(spec: dict, key: str, required: bool = False) -> tuple[str, ...] | None:
    value = spec.get(key)
    if value is None:
        if required:
            raise MeasuredDataError(f"data.{key} is required (a list of column names)")
        return None
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise MeasuredDataError(f"data.{key} must be a list of column names, got {value!r}")
    if len(set(value)) != len(value):
        raise MeasuredDataError(f"data.{key} names a column twice: {value}")
    return tuple(value)


def _number(spec: dict, key: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MeasuredDataError(f"data.{key} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise MeasuredDataError(f"data.{key} must be positive, got {value!r}")
    return float(value)


def _column_map(spec: dict, key: str, allowed: Sequence[str]) -> dict[str, float]:
    """``offset`` / ``scale``: {column: number}, columns among those read as numbers."""
    value = spec.get(key) or {}
    if not isinstance(value, dict):
        raise MeasuredDataError(f"data.{key} must be a mapping {{column: value}}, got {value!r}")
    out = {}
    for col, v in value.items():
        if col not in allowed:
            raise MeasuredDataError(f"data.{key} names column {col!r}, which is not a column "
                                    f"the loader "
                                    f"reads; the columns read are {list(allowed)}")
        out[col] = _number(spec, f"{key}.{col}", v)
        if key == "scale" and out[col] == 0:
            raise MeasuredDataError(f"data.scale.{col} is 0, which would erase the column")
    return out


def _names(spec: dict, coordinates: tuple[str, ...]) -> tuple[str, ...]:
    """Coordinate names: they become sympy symbols ``name`` and ``name_dot`` and are parsed
    back from model strings, so they must be identifiers and must not clash."""
    names = _str_list(spec, "names")
    source = "data.names"
    if names is None:
        names, source = coordinates, "data.coordinates (no data.names given)"
    if len(names) != len(coordinates):
        raise MeasuredDataError(f"data.names has {len(names)} names for {len(coordinates)} "
                                f"coordinates {list(coordinates)}")
    for n in names:
        if not n.isidentifier() or keyword.iskeyword(n):
            raise MeasuredDataError(f"coordinate name {n!r} from {source} is not a valid Python "
                                    f"identifier; set data.names to rename the coordinates")
    if "t" in names:  # the package's time symbol (systems.base.TIME)
        raise MeasuredDataError(f"coordinate name 't' from {source} is the time symbol; rename it "
                                f"in data.names")
    clash = set(names) & {f"{n}_dot" for n in names}
    if clash:
        raise MeasuredDataError(f"coordinate names {sorted(clash)} clash with the velocity symbols "
                                f"(<name>_dot) of other coordinates; rename them in data.names")
    return tuple(names)


def _angles(spec: dict, coordinates: tuple[str, ...], names: tuple[str, ...]) -> tuple[bool, ...]:
    """Which coordinates are angles; given by column name (or by the new name)."""
    given = _str_list(spec, "angles") or ()
    flags = [False] * len(coordinates)
    for a in given:
        if a in coordinates:
            flags[coordinates.index(a)] = True
        elif a in names:
            flags[names.index(a)] = True
        else:
            raise MeasuredDataError(f"data.angles names {a!r}, which is not one of the coordinates "
                                    f"{list(coordinates)}")
    return tuple(flags)


def _windows(spec: dict) -> tuple[tuple[float, float], ...] | None:
    value = spec.get("windows")
    if value is None:
        return None
    if not isinstance(value, list) or not value:
        raise MeasuredDataError(f"data.windows must be a non-empty list of [t_start, t_end], "
                                f"got {value!r}")
    out = []
    for w in value:
        if not isinstance(w, list) or len(w) != 2:
            raise MeasuredDataError(f"data.windows entry {w!r} must be [t_start, t_end]")
        a, b = (_number(spec, "windows", x) for x in w)
        if not a < b:
            raise MeasuredDataError(f"data.windows entry {w!r}: t_start must be below t_end")
        out.append((a, b))
    return tuple(out)


def _resample_mode(spec: dict) -> float | str | None:
    value = spec.get("resample")
    if value is None or value == "auto":
        return value
    if isinstance(value, str):
        raise MeasuredDataError(f"data.resample must be null, a time step in seconds or 'auto', "
                                f"got {value!r}")
    return _number(spec, "resample", value, positive=True)


def _downsample(spec: dict) -> int:
    value = spec.get("downsample")
    if value is None:
        return 1
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise MeasuredDataError(f"data.downsample must be an integer stride >= 1, got {value!r}")
    return value


def _split(spec: dict) -> tuple[str | None, Any]:
    value = spec.get("split") or {}
    if not isinstance(value, dict):
        raise MeasuredDataError(f"data.split must be a mapping {{by, validation}}, got {value!r}")
    unknown = set(value) - _SPLIT_KEYS
    if unknown:
        raise MeasuredDataError(f"data.split has unknown keys {sorted(unknown)}; "
                                f"allowed: {sorted(_SPLIT_KEYS)}")
    validation = value.get("validation")
    # only null / [] mean "no validation": a bare 0 could be meant as segment 0 or t = 0
    if validation is None or validation == []:
        return None, None
    by = value.get("by")
    if validation == "auto" or by == "auto":
        # by auto: trajectories where there are several, else time (see _split_validation)
        fraction = AUTO_VALIDATION if validation == "auto" else _fraction(validation)
        if fraction is None:
            raise MeasuredDataError(f"data.split.validation for by=auto must be auto or a "
                                    f"fraction in (0, 1), got {validation!r}")
        return "auto", fraction
    if by not in ("trajectory", "time"):
        raise MeasuredDataError(f"data.split.by must be 'trajectory' or 'time', got {by!r}")
    return by, validation


def _parse_spec(spec: Mapping) -> _Spec:
    if not isinstance(spec, Mapping):
        raise MeasuredDataError(f"the data config must be a mapping, got {type(spec).__name__}")
    s = _plain(spec)
    unknown = set(s) - SPEC_KEYS
    if unknown:
        raise MeasuredDataError(f"data has unknown keys {sorted(unknown)}; allowed: "
                                f"{sorted(SPEC_KEYS)}")
    if s.get("kind", "measured") != "measured":
        raise MeasuredDataError(f"data.kind must be 'measured' for load_measured, got "
                                f"{s['kind']!r}")
    paths = s.get("path")
    paths = [paths] if isinstance(paths, str) else paths
    if not paths or not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        raise MeasuredDataError(f"data.path must be a file name or a list of them, got "
                                f"{s.get('path')!r}")
    time = s.get("time")
    if not isinstance(time, str):
        raise MeasuredDataError(f"data.time must be the name of the time column, got {time!r}")
    coordinates = _str_list(s, "coordinates", required=True)
    if not coordinates:
        raise MeasuredDataError("data.coordinates is empty: name at least one position column")
    velocities = _str_list(s, "velocities")
    if velocities is not None and len(velocities) != len(coordinates):
        raise MeasuredDataError(f"data.velocities has {len(velocities)} columns for "
                                f"{len(coordinates)} coordinates (same order as coordinates)")
    inputs = _str_list(s, "inputs") or ()
    trajectory = s.get("trajectory")
    if trajectory is not None and not isinstance(trajectory, str):
        raise MeasuredDataError(f"data.trajectory must be a column name or null, got "
                                f"{trajectory!r}")
    used = [time, *coordinates, *(velocities or ()), *inputs]
    used += [trajectory] if trajectory else []
    dup = sorted({c for c in used if used.count(c) > 1})
    if dup:
        raise MeasuredDataError(f"columns {dup} are used for two roles (time, coordinates, "
                                f"velocities, inputs, trajectory must be distinct)")
    names = _names(s, coordinates)
    numeric = (time, *coordinates, *(velocities or ()), *inputs)
    min_duration = max(_number(s, "min_duration", s.get("min_duration") or 0.0),
                       _number(s, "derivative_window", s.get("derivative_window") or 0.0))
    split_by, validation = _split(s)
    return _Spec(paths=tuple(paths), time=time, coordinates=coordinates, velocities=velocities,
                 inputs=inputs, trajectory=trajectory, angles=_angles(s, coordinates, names),
                 offset=_column_map(s, "offset", numeric), scale=_column_map(s, "scale", numeric),
                 names=names, windows=_windows(s), split_by=split_by, validation=validation,
                 resample=_resample_mode(s), downsample=_downsample(s), min_duration=min_duration)


# --------------------------------------------------------------------------- reading files


@dataclass(frozen=True)
class _Rows:
    """How to name a row of one file in messages (see the module docstring)."""

    file: str
    kind: str                       # "csv" | "npz"
    lines: np.ndarray | None = None  # CSV: 1-based file line of each data row

    def one(self, i: int, column: str) -> str:
        """``i``: 0-based data row."""
        if self.kind == "csv":
            return (f"{self.file}: column {column!r}, data row {i + 1} (1-based, header not "
                    f"counted; file line {int(self.lines[i])})")
        return f"{self.file}: array {column!r}, row {i + 1} (1-based; array index {i})"

    def span(self, i: int, j: int) -> str:
        """``i``..``j``: 0-based first and last data rows."""
        if self.kind == "csv":
            return f"data rows {i + 1}-{j + 1} (1-based, header not counted)"
        return f"rows {i + 1}-{j + 1} (1-based: array index + 1)"


@dataclass
class _Table:
    """The used columns of one file: numbers ``(N,)`` float64 and trajectory labels ``(N,)``."""

    rows: _Rows
    columns: dict[str, np.ndarray]
    labels: np.ndarray | None
    n_rows: int


def _check_path(path: Path, label: str) -> None:
    if not path.exists():
        raise MeasuredDataError(f"{label}: data file does not exist (relative paths are "
                                f"relative to "
                                f"the working directory {Path.cwd()})")
    if not path.is_file():
        raise MeasuredDataError(f"{label}: is not a file")
    if path.suffix.lower() not in _FILE_TYPES:
        raise MeasuredDataError(f"{label}: unknown file type {path.suffix!r}; supported: "
                                f"{', '.join(_FILE_TYPES)} (CSV with a header row, or NPZ of "
                                f"1-D arrays "
                                f"named like columns)")
    if path.stat().st_size == 0:
        raise MeasuredDataError(f"{label}: file is empty")


def _missing(rows: _Rows, wanted: Sequence[str], available: Sequence[str]) -> None:
    missing = [c for c in wanted if c not in available]
    if missing:
        what = "column" if rows.kind == "csv" else "array"
        raise MeasuredDataError(f"{rows.file}: missing {what}(s) {missing}; the file has "
                                f"{list(available)}")


def _to_float(values: Sequence[str], rows: _Rows, column: str) -> np.ndarray:
    """Strings → ``(N,)`` float64, naming the first value that is not a number."""
    try:
        return np.array([float(v) for v in values], dtype=np.float64)
    except ValueError:
        pass
    for i, v in enumerate(values):
        try:
            float(v)
        except ValueError:
            what = "is empty" if not str(v).strip() else f"holds {v!r}, which is not a number"
            raise MeasuredDataError(f"{rows.one(i, column)} {what}") from None
    raise AssertionError("unreachable")  # pragma: no cover


def _check_finite(table: _Table, names: Sequence[str]) -> None:
    for name in names:
        bad = np.flatnonzero(~np.isfinite(table.columns[name]))
        if bad.size:
            i = int(bad[0])
            raise MeasuredDataError(f"{table.rows.one(i, name)} is "
                                    f"{float(table.columns[name][i])} (NaN and inf are not "
                                    f"allowed)")


#: largest |value| accepted (after offset / scale): beyond it a value is a logging, unit or
#: parsing error, and would otherwise poison the fit or pass for a signal at rest
PLAUSIBLE_MAX = 1e12


def _check_range(table: _Table, names: Sequence[str], spec: _Spec) -> None:
    for name in names:
        bad = np.flatnonzero(np.abs(table.columns[name]) > PLAUSIBLE_MAX)
        if bad.size:
            i = int(bad[0])
            scaled = " after data.offset / data.scale" if (name in spec.offset
                                                            or name in spec.scale) else ""
            raise MeasuredDataError(
                f"{table.rows.one(i, name)} is {float(table.columns[name][i]):.6g}{scaled}, "
                f"beyond the plausible range |x| <= {PLAUSIBLE_MAX:.0e}: a logging, unit or "
                f"parsing error? Fix or drop the row (or rescale the column with data.scale)")


#: leading bytes of compressed / binary / UTF-16 files that a .csv name sometimes hides
_MAGIC = {b"\x1f\x8b": "gzip-compressed data (gunzip it first)", b"PK\x03\x04": "a zip archive",
          b"BZh": "bzip2-compressed data (bunzip2 it first)",
          b"\xfd7zXZ\x00": "xz-compressed data (unxz it first)",
          b"\x28\xb5\x2f\xfd": "zstd-compressed data (unzstd it first)",
          b"\xff\xfe": "UTF-16 text (save it as UTF-8)",
          b"\xfe\xff": "UTF-16 text (save it as UTF-8)"}


def _check_text(path: Path, label: str) -> None:
    """A CSV must be UTF-8 text: name a compressed or binary file instead of letting the
    CSV reader fail with a raw UnicodeDecodeError."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    for magic, what in _MAGIC.items():
        if head.startswith(magic):
            raise MeasuredDataError(f"{label}: is not UTF-8 text: it looks like {what}; a CSV "
                                    f"must be plain UTF-8 text")
    if b"\x00" in head:
        raise MeasuredDataError(f"{label}: is not UTF-8 text (it holds NUL bytes: a binary "
                                f"file?); a CSV must be plain text")


def _read_csv(path: Path, label: str, spec: _Spec) -> _Table:
    _check_text(path, label)
    try:
        return _parse_csv(path, label, spec)
    except UnicodeDecodeError as err:
        raise MeasuredDataError(f"{label}: is not UTF-8 text (byte {err.start} cannot be "
                                f"decoded: {err.reason}); save the CSV as UTF-8, or check that "
                                f"it is not compressed or binary") from None


def _parse_csv(path: Path, label: str, spec: _Spec) -> _Table:
    # utf-8-sig: spreadsheets often write a byte-order mark before the header
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = None
        for header in reader:
            if header:  # leading blank lines are skipped
                break
        if not header:
            raise MeasuredDataError(f"{label}: file is empty (no header row)")
        header = [h.strip() for h in header]
        dup = sorted({h for h in header if header.count(h) > 1})
        if dup:
            raise MeasuredDataError(f"{label}: the header names columns {dup} more than once")
        data, lines = [], []
        for row in reader:
            if not row:  # a blank line (e.g. at the end of the file) holds no data
                continue
            if len(row) != len(header):
                raise MeasuredDataError(f"{label}: data row {len(data) + 1} (1-based, header not "
                                        f"counted; file line {reader.line_num}) has {len(row)} "
                                        f"fields, "
                                        f"the header has {len(header)}")
            data.append(row)
            lines.append(reader.line_num)
    if not data:
        raise MeasuredDataError(f"{label}: file has a header but no data rows")
    rows = _Rows(label, "csv", np.asarray(lines))
    _missing(rows, [*spec.numeric, *([spec.trajectory] if spec.trajectory else [])], header)
    index = {h: k for k, h in enumerate(header)}
    columns = {c: _to_float([r[index[c]].strip() for r in data], rows, c) for c in spec.numeric}
    labels = None
    if spec.trajectory:
        labels = np.array([r[index[spec.trajectory]].strip() for r in data])
        empty = np.flatnonzero(labels == "")
        if empty.size:
            raise MeasuredDataError(f"{rows.one(int(empty[0]), spec.trajectory)} is empty "
                                    f"(every row needs a trajectory value)")
    return _Table(rows, columns, labels, len(data))


def _npz_column(arrays: dict, name: str, rows: _Rows) -> np.ndarray:
    """One NPZ array as ``(N,)``: 1-D or ``(N, 1)``."""
    a = np.asarray(arrays[name])
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 1:
        raise MeasuredDataError(f"{rows.file}: array {name!r} has shape {a.shape}, expected 1-D "
                                f"(N,)")
    return a


def _read_npz(path: Path, label: str, spec: _Spec) -> _Table:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        raise MeasuredDataError(f"{label}: cannot be read as an NPZ archive ({err})") from None
    if not arrays:
        raise MeasuredDataError(f"{label}: file is empty (the archive holds no arrays)")
    rows = _Rows(label, "npz")
    used = [*spec.numeric, *([spec.trajectory] if spec.trajectory else [])]
    _missing(rows, used, list(arrays))
    cols = {c: _npz_column(arrays, c, rows) for c in used}
    lengths = {c: len(a) for c, a in cols.items()}
    if len(set(lengths.values())) > 1:
        raise MeasuredDataError(f"{label}: arrays have mismatched lengths {lengths}; every used "
                                f"array "
                                f"must have one entry per row")
    n = next(iter(lengths.values()))
    if n == 0:
        raise MeasuredDataError(f"{label}: file is empty (the arrays have no rows)")
    columns = {}
    for c in spec.numeric:
        a = cols[c]
        if a.dtype.kind in "biuf":
            columns[c] = a.astype(np.float64)
        elif a.dtype.kind in "US":
            columns[c] = _to_float([str(v, "utf-8") if isinstance(v, bytes) else str(v)
                                    for v in a.tolist()], rows, c)
        else:
            raise MeasuredDataError(f"{label}: array {c!r} has dtype {a.dtype}, which is not "
                                    f"numeric")
    labels = cols[spec.trajectory] if spec.trajectory else None
    if labels is not None and labels.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(labels))
        if bad.size:
            raise MeasuredDataError(f"{rows.one(int(bad[0]), spec.trajectory)} is "
                                    f"{labels[bad[0]]!r} "
                                    f"(a trajectory value must be finite)")
    return _Table(rows, columns, labels, n)


def _read(path_str: str, spec: _Spec) -> _Table:
    """Read, check and scale one file's used columns."""
    path = Path(path_str)
    _check_path(path, path_str)
    reader = _read_csv if path.suffix.lower() == ".csv" else _read_npz
    table = reader(path, path_str, spec)
    _check_finite(table, spec.numeric)
    for col in spec.numeric:  # after the finiteness check, so a bad raw value is named as is
        if col in spec.offset or col in spec.scale:
            table.columns[col] = ((table.columns[col] + spec.offset.get(col, 0.0))
                                  * spec.scale.get(col, 1.0))
    _check_range(table, spec.numeric, spec)
    return table


# --------------------------------------------------------------------------- segments


@dataclass
class _Segment:
    """One contiguous piece of one file.

    ``t`` ``(S,)``, ``q`` / ``qd`` ``(S, n)``, ``u`` ``(S, n_u)`` are the samples (possibly
    resampled / thinned); ``src_t`` / ``src_rows`` ``(N,)`` are the stamps and 0-based data
    rows of the file rows it came from, so messages and ``source`` can name rows after
    resampling too.
    """

    rows: _Rows
    label: Any
    window: tuple[float, float] | None
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None
    u: np.ndarray | None
    src_t: np.ndarray
    src_rows: np.ndarray

    def take(self, index) -> "_Segment":
        """The samples at ``index`` (a mask or slice); the source rows are kept."""
        pick = lambda a: None if a is None else a[index]
        return replace(self, t=self.t[index], q=self.q[index], qd=pick(self.qd), u=pick(self.u))

    def row_range(self) -> tuple[int, int]:
        """0-based first and last file rows behind the samples (those bracketing them)."""
        lo = max(int(np.searchsorted(self.src_t, self.t[0], "right")) - 1, 0)
        hi = min(int(np.searchsorted(self.src_t, self.t[-1], "left")), len(self.src_t) - 1)
        return int(self.src_rows[lo]), int(self.src_rows[hi])

    def describe(self) -> str:
        i, j = self.row_range()
        parts = [self.rows.span(i, j)]
        if self.label is not None:
            parts.append(f"trajectory {self.label!r}")
        if self.window is not None:
            parts.append(f"window {list(self.window)}")
        return f"{self.rows.file}: segment at {', '.join(parts)}"


def _label(value: Any) -> Any:
    """A trajectory value as a plain Python scalar (for messages and ``source``)."""
    value = value.item() if isinstance(value, np.generic) else value
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else value


def _runs(labels: np.ndarray | None, n: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of each contiguous run of one trajectory value."""
    if labels is None:
        return [(0, n)]
    cuts = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    edges = [0, *cuts.tolist(), n]
    return list(zip(edges[:-1], edges[1:]))


def _check_time(t: np.ndarray, start: int, rows: _Rows, column: str) -> None:
    """Time must increase strictly within a trajectory (``start``: row of ``t[0]``)."""
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        what = "duplicates" if step[k - 1] == 0 else "is below"
        raise MeasuredDataError(f"{rows.one(start + k, column)}: time {float(t[k])!r} {what} the "
                                f"previous row's {float(t[k - 1])!r}; time must increase "
                                f"strictly within "
                                f"a trajectory (mark separate trajectories with data.trajectory)")


def _segments(table: _Table, spec: _Spec) -> list[_Segment]:
    """One segment per trajectory of one file, angles unwrapped."""
    c = table.columns
    out = []
    for a, b in _runs(table.labels, table.n_rows):
        t = c[spec.time][a:b]
        _check_time(t, a, table.rows, spec.time)
        q = np.stack([c[k][a:b] for k in spec.coordinates], axis=1)
        # Unwrap here, at the recorded rate and per trajectory: a jump of π between two
        # samples is only recognisable before thinning, and must not join trajectories.
        for i, is_angle in enumerate(spec.angles):
            if is_angle:
                q[:, i] = np.unwrap(q[:, i])
        qd = (None if spec.velocities is None
              else np.stack([c[k][a:b] for k in spec.velocities], axis=1))
        u = np.stack([c[k][a:b] for k in spec.inputs], axis=1) if spec.inputs else None
        label = None if table.labels is None else _label(table.labels[a])
        out.append(_Segment(table.rows, label, None, t, q, qd, u, t, np.arange(a, b)))
    return out


def _check_moving(segments: list[_Segment], spec: _Spec) -> None:
    """A coordinate with one value in every row carries no dynamics: the fit would only
    meet an all-zero regression (and fail with an obscure numerical message)."""
    for i, (column, name) in enumerate(zip(spec.coordinates, spec.names)):
        values = np.concatenate([seg.q[:, i] for seg in segments])
        if values.size and float(np.ptp(values)) == 0.0:
            files = sorted({seg.rows.file for seg in segments})
            raise MeasuredDataError(
                f"{', '.join(files)}: coordinate column {column!r} is constant ({values[0]:.6g} "
                f"in every row): a constant signal carries no dynamics to identify; check the "
                f"column, or drop it from data.coordinates")


class AngleWarning(UserWarning):
    """A coordinate that looks like an angle is not listed in ``data.angles``."""


_ANGLE_WORD = re.compile(r"(theta|th|phi|psi|alpha|beta|gamma|angle|ang|yaw|pitch|roll)\d*")
_ANGLE_UNIT = frozenset({"rad", "deg", "radian", "radians", "degree", "degrees"})


def _looks_like_angle(name: str) -> bool:
    """theta, th1, phi_2, arm_angle, q1_rad, ...: a word of the name is an angle's name or
    an angle's unit."""
    words = [w for w in re.split(r"[^a-z0-9]+", name.lower()) if w]
    return any(_ANGLE_WORD.fullmatch(w) or w in _ANGLE_UNIT for w in words)


def _warn_angles(segments: list[_Segment], spec: _Spec) -> None:
    """An angle not declared in ``data.angles`` is fitted with polynomials in it instead of
    sin / cos terms (and is not unwrapped): on a pendulum that shows up as a spurious cubic
    stiffness. A name that looks like an angle, or a range beyond 2π (an unwrapped
    rotation), gets a warning; declared angles and lengths are left alone."""
    for i, (column, is_angle) in enumerate(zip(spec.coordinates, spec.angles)):
        if is_angle:
            continue
        span = float(np.ptp(np.concatenate([seg.q[:, i] for seg in segments])))
        why = ("its name looks like an angle" if _looks_like_angle(column) else
               f"its range {span:.3g} exceeds 2π" if span > 2 * math.pi else None)
        if why is not None:
            warnings.warn(f"data.coordinates: {column!r} is not in data.angles but {why}; if "
                          f"it is an angle, add it (data.angles=[{column}]) so that it is "
                          f"unwrapped and fitted with sin / cos terms", AngleWarning,
                          stacklevel=3)


def _cut_windows(segments: list[_Segment], windows) -> list[_Segment]:
    """Each window of each segment becomes its own segment (windows outside a segment give
    nothing there; a window matching no sample anywhere is an error)."""
    if windows is None:
        return segments
    out, used = [], set()
    for seg in segments:
        for w in windows:
            mask = (seg.t >= w[0]) & (seg.t <= w[1])
            if mask.any():
                piece = seg.take(mask)
                out.append(replace(piece, window=w, src_t=piece.t, src_rows=seg.src_rows[mask]))
                used.add(w)
    empty = [list(w) for w in windows if w not in used]
    if empty:
        spans = sorted({(float(s.t[0]), float(s.t[-1])) for s in segments})
        raise MeasuredDataError(f"data.windows {empty} contain no samples of any trajectory; the "
                                f"trajectories span t = {spans}")
    return out


def _uniform(t: np.ndarray, dt: float) -> np.ndarray:
    """``t[0] + k dt`` up to ``t[-1]`` ``(S',)`` (a hair of slack so the end stamp is kept)."""
    n = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    return t[0] + dt * np.arange(n)


def _interpolate(seg: _Segment, grid: np.ndarray) -> _Segment:
    """Positions and velocities by cubic spline (smooth signals); inputs linearly, since
    they are often piecewise constant and a spline would ring at every switch."""
    if seg.t.size < 2:  # nothing to interpolate; the duration check reports it
        return seg
    spline = lambda a: None if a is None else CubicSpline(seg.t, a, axis=0)(grid)
    u = None if seg.u is None else np.stack(
        [np.interp(grid, seg.t, seg.u[:, k]) for k in range(seg.u.shape[1])], axis=1)
    return replace(seg, t=grid, q=spline(seg.q), qd=spline(seg.qd), u=u)


def _resample(segments: list[_Segment], mode) -> tuple[list[_Segment], dict]:
    """Resample per ``mode`` (None / dt / "auto"); return the segments and a record.

    "auto" pools the time steps of all segments: when any step differs from the pooled
    median by more than 1 %, every segment is resampled at that median, so all share one dt.
    """
    steps = np.concatenate([np.diff(s.t) for s in segments])
    record: dict[str, Any] = {"requested": mode, "done": False}
    if steps.size:
        median = float(np.median(steps))
        deviation = float(np.max(np.abs(steps - median)) / median)
        record.update(median_dt=median, max_relative_step_deviation=deviation)
    if mode is None or not steps.size:
        return segments, record
    if mode == "auto":
        if deviation <= _AUTO_TOLERANCE:
            return segments, record
        dt = median
    else:
        dt = float(mode)
    record.update(done=True, dt=dt,
                  method="cubic spline (positions, velocities), linear (inputs)")
    return [_interpolate(s, _uniform(s.t, dt)) for s in segments], record


def _split_validation(segments: list[_Segment], spec: _Spec
                      ) -> tuple[list[_Segment], list[_Segment]]:
    """Train and validation segments per ``split`` (see :func:`load_measured`)."""
    by, v = spec.split_by, spec.validation
    if by is None:
        return segments, []
    if by == "auto":
        # Whole trajectories held out test the model on new initial conditions; with one
        # recording only, its end is the only data the fit has not seen.
        if len(segments) > 1:
            return _split_by_segment(segments, v)
        return _split_by_time(segments, {"fraction": v})
    if by == "trajectory":
        return _split_by_segment(segments, v)
    return _split_by_time(segments, v)


def _fraction(v: Any) -> float | None:
    """``v`` as a fraction in (0, 1) when given as ``{fraction: f}`` (or a bare float for
    the trajectory split); None when ``v`` is not a fraction."""
    if isinstance(v, dict):
        if set(v) != {"fraction"}:
            return None
        v = v["fraction"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
        raise MeasuredDataError(f"data.split.validation fraction must lie in (0, 1), got {v!r}")
    return float(v)


def _split_by_segment(segments: list[_Segment], v: Any) -> tuple[list[_Segment], list[_Segment]]:
    n = len(segments)
    if isinstance(v, list):
        if not all(isinstance(i, int) and not isinstance(i, bool) for i in v):
            raise MeasuredDataError(f"data.split.validation must list segment indices, got {v!r}")
        bad = [i for i in v if not -n <= i < n]
        if bad:
            raise MeasuredDataError(f"data.split.validation indices {bad} are out of range for "
                                    f"{n} segments")
        chosen = {i % n for i in v}
    elif isinstance(v, float) or isinstance(v, dict):
        f = _fraction(v)
        if f is None:
            raise MeasuredDataError(f"data.split.validation for by=trajectory must be a list of "
                                    f"segment indices, a fraction or {{fraction: f}}, got {v!r}")
        k = max(1, round(f * n))  # at least one segment, the last ones
        chosen = set(range(n - k, n))
    else:
        raise MeasuredDataError(f"data.split.validation for by=trajectory must be a list of "
                                f"segment "
                                f"indices (e.g. [{v!r}]) or a fraction in (0, 1), got {v!r}")
    if len(chosen) >= n:
        raise MeasuredDataError(f"data.split.validation takes all {n} segments; none is left to "
                                f"train on")
    train = [s for i, s in enumerate(segments) if i not in chosen]
    return train, [s for i, s in enumerate(segments) if i in chosen]


def _split_by_time(segments: list[_Segment], v: Any) -> tuple[list[_Segment], list[_Segment]]:
    """A bare number (or ``{time: t}``) is a time: a fraction must be ``{fraction: f}``, since
    0.5 could mean either."""
    if isinstance(v, dict) and set(v) == {"time"}:
        v = v["time"]
    if isinstance(v, dict):
        f = _fraction(v)
        if f is None:
            raise MeasuredDataError(f"data.split.validation for by=time must be a time, "
                                    f"{{time: t}} "
                                    f"or {{fraction: f}}, got {v!r}")
        cut = lambda s: s.t[-1] - f * (s.t[-1] - s.t[0])
    elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        cut = lambda s: float(v)
    else:
        raise MeasuredDataError(f"data.split.validation for by=time must be a time, {{time: t}} or "
                                f"{{fraction: f}}, got {v!r}")
    train, validation = [], []
    for s in segments:
        late = s.t >= cut(s)
        if (~late).any():
            train.append(s.take(~late))
        if late.any():
            validation.append(s.take(late))
    if not train or not validation:
        spans = [(float(s.t[0]), float(s.t[-1])) for s in segments]
        part = "training" if not train else "validation"
        raise MeasuredDataError(f"data.split.validation = {v!r} leaves no {part} data; the "
                                f"segments "
                                f"span t = {spans}")
    return train, validation


def _check_duration(seg: _Segment, minimum: float, part: str) -> None:
    """Each segment is differentiated on its own, so it needs a few samples and, for a
    windowed smoother / weak form, at least the window's length."""
    duration = float(seg.t[-1] - seg.t[0])
    if seg.t.size < 2 or duration < minimum:
        raise MeasuredDataError(f"{seg.describe()} ({part}) is too short: {seg.t.size} sample(s), "
                                f"{duration:.6g} s (t = "
                                f"{float(seg.t[0]):.6g}-{float(seg.t[-1]):.6g} s); "
                                f"it needs at least 2 samples and {minimum:.6g} s "
                                f"(data.min_duration / "
                                f"data.derivative_window). Widen or drop the window, or change "
                                f"the split")


def _record(seg: _Segment) -> dict:
    i, j = seg.row_range()
    return {"file": seg.rows.file, "trajectory": seg.label,
            "window": None if seg.window is None else list(seg.window),
            "rows": [i + 1, j + 1], "t": [float(seg.t[0]), float(seg.t[-1])],
            "n_samples": int(seg.t.size)}


def _trajectories(seg: _Segment, spec: _Spec) -> Trajectories:
    pack = lambda a: None if a is None else a[None]
    return Trajectories(t=seg.t[None], q=seg.q[None], qd=pack(seg.qd), coordinates=spec.names,
                        u=pack(seg.u), inputs=spec.inputs)


# --------------------------------------------------------------------------- entry point


def load_measured(spec: Mapping) -> MeasuredData:
    """Load measured trajectories described by a ``data`` config mapping.

    Keys (the public interface; see ``conf/data/measured.yaml`` for a commented template):

    * ``path``: a file or a list of files, CSV (header row) or NPZ (arrays named like
      columns); relative to the working directory.
    * ``time``: the time column [s]. ``coordinates``: position columns (``n``).
      ``velocities``: velocity columns in the same order, or null (estimate them later).
      ``inputs``: input columns → ``u`` ``(S, n_u)``.
    * ``trajectory``: column whose contiguous runs of one value are separate trajectories.
    * ``angles``: coordinate columns to unwrap and mark as angles.
    * ``offset`` / ``scale``: {column: value}, applied as ``(x + offset) * scale``.
    * ``names``: new names of the coordinates (Python identifiers).
    * ``windows``: [[t_start, t_end], ...] kept (inclusive); each window of each trajectory is
      a segment.
    * ``resample``: null, a dt [s], or "auto" (resample at the median dt when a step differs
      from it by more than 1 %). Cubic spline for q / q̇, linear for u.
    * ``downsample``: integer stride, applied after resampling.
    * ``split``: ``{by: trajectory, validation: [indices] | fraction | {fraction: f}}`` (a
      fraction takes the last segments, at least one) or ``{by: time, validation: t |
      {time: t} | {fraction: f}}`` (samples at ``t >= t_split`` are validation; a fraction is
      the end of each segment's duration). Default: no validation.
    * ``min_duration`` / ``derivative_window`` [s]: every segment (train and validation)
      must last at least the larger of the two, and have at least 2 samples.
    * ``kind``: "measured" (optional; lets the pipeline tell measured from simulated data).

    Returns a :class:`MeasuredData`. Raises ValueError (naming file, column and 1-based data
    row where they apply) for a bad spec, a missing / empty / unreadable file, an unknown
    file type, a missing column, a non-numeric, NaN or inf value, a non-increasing or
    duplicate time stamp, NPZ arrays of different lengths, and a segment too short.
    """
    s = _parse_spec(spec)
    segments = [seg for p in s.paths for seg in _segments(_read(p, s), s)]
    _check_moving(segments, s)
    _warn_angles(segments, s)
    segments = _cut_windows(segments, s.windows)
    segments, resample_record = _resample(segments, s.resample)
    if s.downsample > 1:
        segments = [seg.take(slice(None, None, s.downsample)) for seg in segments]
    train, validation = _split_validation(segments, s)
    for part, group in (("train", train), ("validation", validation)):
        for seg in group:
            _check_duration(seg, s.min_duration, part)
    source = {
        "files": [str(Path(p).resolve()) for p in s.paths],
        "columns": {"time": s.time, "coordinates": list(s.coordinates),
                    "velocities": None if s.velocities is None else list(s.velocities),
                    "inputs": list(s.inputs), "trajectory": s.trajectory},
        "offset": dict(s.offset), "scale": dict(s.scale),
        "windows": None if s.windows is None else [list(w) for w in s.windows],
        "resample": resample_record, "downsample": s.downsample,
        "split": {"by": s.split_by, "validation": s.validation},
        "rows": "1-based data rows, header not counted (first and last behind each segment)",
        "train": [_record(seg) for seg in train],
        "validation": [_record(seg) for seg in validation],
    }
    return MeasuredData(train=[_trajectories(seg, s) for seg in train],
                        validation=[_trajectories(seg, s) for seg in validation],
                        coordinates=s.names, angles=s.angles, inputs=s.inputs, source=source)
