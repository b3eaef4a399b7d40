"""Measurement logs in, estimates out: the CSV edge of the runtime observer (numpy and the standard library only).

A measurement log is the simulator's ``measurements.csv`` (docs/design.md §6) or any CSV with the same columns: a header
row naming at least :data:`LOG_COLUMNS` (further columns are allowed and ignored), then one row per sample, on the
gain file's sample time. An empty or non-finite cell in a signal column is a missing sample (the observer holds the
last valid value and flags the row); the time column must be finite and increase by one sample time per row.

Every defect is a :class:`LogError`: one line that names the file and the column or the row (``row k`` counts
samples from 1; ``line n`` is the line of the file, the header being line 1).

The estimates file (:data:`ESTIMATE_COLUMNS`) is written atomically (a temporary name in the same folder, then a
rename), as CSV or as Parquet (:data:`ESTIMATE_FORMATS`), and reading it back gives the observer's output bit for
bit: in the CSV every float is in its shortest round-trip form, in Parquet every float is stored as it is.

pyarrow (the optional ``parquet`` extra) is used when it is installed, never required: it writes Parquet, and it
reads the measurement CSV and writes the estimates CSV several times faster than numpy's text routines (its
parser rounds correctly like them; its float text, e.g. ``1`` and ``0.00001`` where Python writes ``1.0`` and
``1e-05``, is just as short and exact). Without it the CSV is read by ``np.loadtxt`` and written with ``repr``,
and Parquet is unavailable (:class:`LogError`).
"""

from __future__ import annotations

import csv
import ctypes
import io
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hybridcert.base import HybridcertInputError, atomic_write

LOG_COLUMNS: tuple[str, ...] = ("t_s", "T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
"""Columns a measurement log must have (those of the simulator's measurements.csv, in its order)."""

SIGNAL_COLUMNS: tuple[str, ...] = LOG_COLUMNS[1:]
"""The columns in which an empty or non-finite cell is a missing sample."""

ESTIMATE_COLUMNS: tuple[str, ...] = (
    "t_s", "mode", "mode_hat", "T_hs_N_m", "T_hs_hat_N_m", "T_hs_band_N_m", "T_hs_std_N_m", "J_m_hat_kg_m2",
    "theta_b_rad", "theta_b_hat_rad", "residual_contact", "residual_traverse", "held",
)
"""Columns of every estimates file, ``replay``'s and ``verify``'s, in order (``held`` is 1 where a missing sample
was held, else 0). ``mode``, ``T_hs_N_m`` and ``theta_b_rad`` are the simulated truth in ``verify``; a replayed
log has none, and they are ``nan`` there. ``T_hs_band_N_m`` is the certified bound on ``|T_hs - T_hs^|`` at the
sample, ``T_hs_std_N_m`` the filter's standard deviation of that error (docs/certificates.md). ``J_m_hat_kg_m2``
is the motor inertia the estimators run at the sample (the gain file's nominal inertia until a traverse's fit
moves it; ``nan`` throughout when the gain file identifies none)."""

DEFAULT_STEP_RTOL = 0.01
"""Allowed relative deviation of each time step from the sample time (timestamp jitter and CSV rounding)."""

ESTIMATE_FORMATS: tuple[str, ...] = ("csv", "parquet")
"""Formats of an estimates file: CSV (any machine) or Parquet (needs pyarrow)."""

ESTIMATE_SUFFIXES: dict[str, str] = {"csv": ".csv", "parquet": ".parquet"}
"""File suffix of each of :data:`ESTIMATE_FORMATS`."""

PARQUET_MAGIC = b"PAR1"
"""The first (and last) four bytes of every Parquet file: how the estimates reader tells Parquet from CSV."""

PARQUET_EXTRA = "pip install 'hybridcert[parquet]'"
"""What to install for pyarrow (named in the error of a Parquet file without it)."""

_MISSING_TOKEN = "nan"
_HEADER_NAMES_SHOWN = 20


def pyarrow_modules() -> Any | None:
    """pyarrow with its ``csv`` and ``parquet`` modules imported, or None when pyarrow is not installed.

    Returns
    -------
    module or None
            ``pyarrow`` (use ``pyarrow.compute``, ``pyarrow.csv`` and ``pyarrow.parquet`` from it).
    """
    try:
        import pyarrow
        import pyarrow.compute
        import pyarrow.csv
        import pyarrow.parquet
    except ImportError:
        return None
    return pyarrow


def parquet_available() -> bool:
    """Whether Parquet estimates can be written and read here (pyarrow is installed)."""
    return pyarrow_modules() is not None


# Between numpy and pyarrow, data goes through buffers (``Array.from_buffers``, ``Array.buffers``): pyarrow's own
# conversions (``pa.array``, ``to_numpy``, ``pyarrow.parquet.read_table``) import pandas when it is installed, a
# second of start-up that a replay need not pay.


def _arrow_array(pa: Any, values: np.ndarray, arrow_type: Any) -> Any:
    """A pyarrow array of a contiguous numpy array of fixed-width numbers (no copy; no nulls)."""
    values = np.ascontiguousarray(values)
    return pa.Array.from_buffers(arrow_type, values.size, [None, pa.py_buffer(values)])


def _arrow_bools(pa: Any, values: np.ndarray) -> Any:
    """A pyarrow boolean array (bit-packed) of a numpy bool array."""
    values = np.asarray(values, dtype=bool)
    return pa.Array.from_buffers(pa.bool_(), values.size, [None, pa.py_buffer(np.packbits(values, bitorder="little"))])


def _arrow_strings(pa: Any, labels: list[str]) -> Any:
    """A pyarrow string array of a few labels."""
    encoded = [label.encode("utf-8") for label in labels]
    offsets = np.cumsum([0, *map(len, encoded)], dtype=np.int64).astype(np.int32)
    buffers = [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))]
    return pa.Array.from_buffers(pa.string(), len(labels), buffers)


FEW_LABELS = 64
"""Up to this many distinct label objects, :func:`label_codes` finds them with vectorised comparisons."""


def _few_label_codes(values: np.ndarray) -> tuple[np.ndarray, list[str]] | None:
    """:func:`label_codes` with one vectorised comparison per distinct element, or None past :data:`FEW_LABELS`.

    A numpy string array is compared by value. An object array (what the observers return: every element one of
    a few label objects) is compared by the elements' addresses, read as integers from the array's own pointer
    buffer (never dereferenced), and objects of equal text share their code.
    """
    if values.dtype.kind in "US":
        keys = values
    elif values.dtype == object and values.flags.c_contiguous:
        keys = np.ctypeslib.as_array((ctypes.c_ssize_t * values.size).from_address(values.ctypes.data))
    else:
        return None
    codes = np.full(values.size, -1, dtype=np.int32)
    labels: dict[str, int] = {}
    for _ in range(FEW_LABELS):
        todo = np.flatnonzero(codes < 0)
        if not todo.size:
            return codes, list(labels)
        first = int(todo[0])
        code = labels.setdefault(str(values[first]), len(labels))
        codes[keys == keys[first]] = code
    return None


def label_codes(values: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The distinct labels of a 1-d array and each element's index among them (int32).

    Parameters
    ----------
    values : numpy.ndarray
        Labels: a numpy string array, or an object array of ``str``.

    Returns
    -------
    (numpy.ndarray, list of str)
        ``codes`` with ``labels[codes[k]] == str(values[k])``; the labels in the order they first occur.
    """
    values = np.asarray(values)
    found = _few_label_codes(values) if values.ndim == 1 else None
    if found is not None:
        return found
    texts = [str(value) for value in values.ravel()]
    index: dict[str, int] = {}
    for text in texts:
        index.setdefault(text, len(index))
    return np.fromiter(map(index.__getitem__, texts), dtype=np.int32, count=len(texts)), list(index)


def _arrow_labels(pa: Any, values: np.ndarray) -> Any:
    """A dictionary-encoded pyarrow array of a sequence of labels (each distinct label stored once)."""
    codes, labels = label_codes(values)
    if len(labels) < 128:
        return pa.DictionaryArray.from_arrays(_arrow_array(pa, codes.astype(np.int8), pa.int8()),
                                              _arrow_strings(pa, labels))
    return pa.DictionaryArray.from_arrays(_arrow_array(pa, codes, pa.int32()), _arrow_strings(pa, labels))


def _valid(chunk: Any) -> np.ndarray | None:
    """The validity of each value of a pyarrow array (None: no nulls)."""
    if not chunk.null_count:
        return None
    bits = np.frombuffer(chunk.buffers()[0], dtype=np.uint8)
    return np.unpackbits(bits, bitorder="little", count=chunk.offset + len(chunk))[chunk.offset:].astype(bool)


def _numpy_floats(chunk: Any) -> np.ndarray:
    """A pyarrow float64 array as numpy (a null as NaN)."""
    data = np.frombuffer(chunk.buffers()[1], dtype=np.float64, count=chunk.offset + len(chunk))[chunk.offset:]
    valid = _valid(chunk)
    return data if valid is None else np.where(valid, data, np.nan)


def _numpy_column(pa: Any, column: Any, kind: str) -> np.ndarray:
    """A pyarrow (chunked) column as numpy: ``float`` (float64, a null as NaN), ``bool`` or ``label`` (str)."""
    parts = []
    for chunk in column.chunks:
        if kind == "label":
            if pa.types.is_dictionary(chunk.type):
                labels = np.asarray(chunk.dictionary.to_pylist(), dtype=str)
                indices = chunk.indices
                dtype = np.dtype(f"{'u' if pa.types.is_unsigned_integer(indices.type) else ''}int"
                                 f"{indices.type.bit_width}")
                codes = np.frombuffer(indices.buffers()[1], dtype=dtype,
                                      count=indices.offset + len(indices))[indices.offset:]
                parts.append(labels[codes])
            else:
                parts.append(np.asarray(chunk.to_pylist(), dtype=str))
        elif kind == "bool":
            if pa.types.is_boolean(chunk.type):
                bits = np.frombuffer(chunk.buffers()[1], dtype=np.uint8)
                parts.append(np.unpackbits(bits, bitorder="little",
                                           count=chunk.offset + len(chunk))[chunk.offset:].astype(bool))
            else:
                parts.append(_numpy_floats(chunk.cast(pa.float64())) != 0)
        else:
            parts.append(_numpy_floats(chunk if pa.types.is_float64(chunk.type) else chunk.cast(pa.float64())))
    if not parts:
        return np.array([], dtype=str if kind == "label" else bool if kind == "bool" else np.float64)
    return np.concatenate(parts)


class LogError(HybridcertInputError):
    """A measurement log that cannot be replayed: one line naming the file and the column or row."""


@dataclass(frozen=True)
class MeasurementLog:
    """A validated measurement log.

    Attributes
    ----------
    path
        The file it was read from.
    columns
        One float64 array per name of :data:`LOG_COLUMNS` (missing samples as NaN), ready for
        :meth:`observer.runtime.HybridStateObserver.run`.
    sample_time_s
        The sample time the time steps were checked against.
    step_rtol
        The relative step tolerance they were checked with.
    max_step_deviation
        Largest ``|t[k+1] - t[k] - sample_time_s| / sample_time_s`` in the log (0 for a single sample).
    """

    path: Path
    columns: dict[str, np.ndarray]
    sample_time_s: float
    step_rtol: float
    max_step_deviation: float

    @property
    def n_samples(self) -> int:
        """Number of samples (rows)."""
        return int(self.columns["t_s"].size)

    @property
    def t_s(self) -> np.ndarray:
        """Sample times."""
        return self.columns["t_s"]

    def missing(self) -> dict[str, int]:
        """Number of missing (non-finite) samples per signal column."""
        return {name: int(np.count_nonzero(~np.isfinite(self.columns[name]))) for name in SIGNAL_COLUMNS}


# ---------------------------------------------------------------------------------------------------------------
# reading


def _where(row: int, line: int) -> str:
    return f"row {row} (line {line})"


def _read_text(path: Path) -> str:
    """The file's text (UTF-8, a byte-order mark dropped)."""
    return _read_bytes_and_text(path)[1]


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise LogError(f"{path}: log file not found") from None
    except IsADirectoryError:
        raise LogError(f"{path}: is a folder, not a log file") from None
    except OSError as err:
        raise LogError(f"{path}: cannot read log file ({err.strerror or err.__class__.__name__})") from None


def _decode(path: Path, raw: bytes) -> str:
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text (UTF-8) CSV file") from None


def _read_bytes_and_text(path: Path) -> tuple[bytes, str]:
    """The file's bytes and its text (UTF-8, a byte-order mark dropped)."""
    raw = _read_bytes(path)
    return raw, _decode(path, raw)


def _header(path: Path, header_line: str) -> list[str]:
    if not header_line.strip():
        raise LogError(f"{path}: line 1 must be the header row naming the columns (it is empty)")
    names = [name.strip() for name in next(csv.reader([header_line]))]
    seen: set[str] = set()
    for name in names:
        if name in LOG_COLUMNS and name in seen:
            raise LogError(f"{path}: column '{name}' appears more than once in the header")
        seen.add(name)
    for name in LOG_COLUMNS:
        if name not in seen:
            shown = ", ".join(names[:_HEADER_NAMES_SHOWN]) + (", ..." if len(names) > _HEADER_NAMES_SHOWN else "")
            raise LogError(f"{path}: missing column '{name}' (the header has: {shown})")
    return names


def _fill_empty_cells(body: str) -> str:
    """``body`` with every empty cell written as ``nan`` (a missing sample), for the C parser of np.loadtxt."""
    if body.startswith(","):
        body = _MISSING_TOKEN + body
    if body.endswith(","):
        body = body + _MISSING_TOKEN
    for empty, filled in ((",,", f",{_MISSING_TOKEN},"), ("\n,", f"\n{_MISSING_TOKEN},"),
                          (",\n", f",{_MISSING_TOKEN}\n")):
        while empty in body:  # ",,," needs two passes: str.replace does not rescan what it wrote
            body = body.replace(empty, filled)
    return body


def _parse_arrow(raw: bytes, start: int, n_fields: int, usecols: list[int], threads: bool = True
                 ) -> np.ndarray | None:
    """The data block (the file's bytes ``raw`` from offset ``start``) by pyarrow's CSV reader (multi-threaded), or
    None: no pyarrow, or a file it must leave to np.loadtxt and the csv module (which then read it as without
    pyarrow, and word any error).

    Taken only when nothing is quoted and every line has the header's number of fields (pyarrow checks that; an
    empty line is a short one here), so row ``k`` (from 0) is line ``k + 2`` and each used column is the one the
    header names. Only the used columns are converted; an empty cell is a missing sample (NaN); any other cell
    that is not a number ends the attempt. pyarrow accepts exactly the number forms np.loadtxt accepts (``nan``,
    ``inf``, signs, exponents, surrounding spaces) and rounds them correctly like it, so the doubles are the same.

    Returns
    -------
    numpy.ndarray or None
        ``(rows, len(usecols))``, column-major (each column contiguous).
    """
    pa = pyarrow_modules()
    if pa is None or raw.find(b'"', start) >= 0:
        return None
    end = len(raw)
    while end > start and raw[end - 1] == 0x0A:  # trailing newlines, as the text path's rstrip("\n")
        end -= 1
    if end <= start:
        return None
    names = [f"f{i}" for i in range(n_fields)]
    wanted = [names[i] for i in usecols]
    try:
        table = pa.csv.read_csv(
            pa.BufferReader(pa.py_buffer(raw)[start:end]),
            read_options=pa.csv.ReadOptions(column_names=names, use_threads=threads),
            parse_options=pa.csv.ParseOptions(quote_char=False, ignore_empty_lines=False),
            convert_options=pa.csv.ConvertOptions(include_columns=wanted if len(wanted) < n_fields else [],
                                                  column_types={name: pa.float64() for name in wanted},
                                                  null_values=[""], strings_can_be_null=False,
                                                  quoted_strings_can_be_null=False),
        )
    except (pa.ArrowException, ValueError):
        return None
    data = np.empty((table.num_rows, len(wanted)), dtype=np.float64, order="F")
    for j, name in enumerate(wanted):
        row = 0
        for chunk in table.column(name).chunks:
            data[row:row + len(chunk), j] = _numpy_floats(chunk)
            row += len(chunk)
    return data


def _parse_fast(path: Path, body: str, n_fields: int, usecols: list[int]) -> np.ndarray | None:
    """The data block by np.loadtxt, or None when it needs the careful parser (which also words the error).

    Taken only when every line has exactly the header's number of fields and nothing is quoted, so row ``k``
    (from 0) is line ``k + 2`` and each used column is the one the header names. With no further columns,
    np.loadtxt itself rejects a row with a different number of fields; with further columns (which it is told
    to skip) the fields of every line are counted first.
    """
    if '"' in body:
        return None
    n_lines = body.count("\n") + 1
    if body.count(",") != n_lines * (n_fields - 1):
        return None  # a blank, short or long line
    only_used = n_fields == len(usecols)
    if not only_used:
        raw = np.frombuffer(body.encode("utf-8"), dtype=np.uint8)
        bounds = np.concatenate(([0], np.flatnonzero(raw == ord("\n")), [raw.size]))
        if np.any(np.diff(np.searchsorted(np.flatnonzero(raw == ord(",")), bounds)) != n_fields - 1):
            return None
    columns = None if only_used else usecols
    try:  # the file itself first (the quickest); with empty cells (missing samples) that fails, so fill them in
        data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=columns, dtype=np.float64, comments=None,
                          ndmin=2, encoding="utf-8-sig")
    except ValueError:
        try:
            data = np.loadtxt(io.StringIO(_fill_empty_cells(body)), delimiter=",", usecols=columns,
                              dtype=np.float64, comments=None, ndmin=2)
        except ValueError:
            return None
    if data.shape[0] != n_lines:
        return None
    return data[:, usecols] if only_used else data


def _parse_careful(path: Path, body: str, names: list[str], usecols: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The data block by the csv module, with the file line of each row; raises the :class:`LogError` of a defect.

    Blank lines are skipped; a whitespace-only cell is a missing sample like an empty one.
    """
    rows: list[list[float]] = []
    lines: list[int] = []
    reader = csv.reader(io.StringIO(body))
    for fields in reader:
        line = reader.line_num + 1  # the header is line 1
        if not fields or (len(fields) == 1 and not fields[0].strip()):
            continue
        if len(fields) != len(names):
            raise LogError(f"{path}: {_where(len(rows) + 1, line)} has {len(fields)} fields, the header {len(names)}")
        values = []
        for i in usecols:
            cell = fields[i].strip()
            if not cell:
                values.append(math.nan)
                continue
            try:
                values.append(float(cell))
            except ValueError:
                raise LogError(f"{path}: {_where(len(rows) + 1, line)}, column '{names[i]}': "
                               f"'{cell[:40]}' is not a number") from None
        rows.append(values)
        lines.append(line)
    data = np.array(rows, dtype=np.float64).reshape(len(rows), len(usecols))
    return data, np.array(lines, dtype=np.int64)


def _check_time(path: Path, t: np.ndarray, lines: np.ndarray | None, sample_time_s: float,
                step_rtol: float) -> float:
    """Check the time column; return the largest relative step deviation."""

    def where(k: int) -> str:
        return _where(k + 1, int(lines[k]) if lines is not None else k + 2)

    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise LogError(f"{path}: {where(int(bad[0]))}: t_s is missing or not finite "
                       f"(the time of every row must be given; only signal cells may be empty)")
    if t.size < 2:
        return 0.0
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        what = "repeats" if dt[k - 1] == 0 else "goes backwards from"
        raise LogError(f"{path}: {where(k)}: t_s = {float(t[k])!r} s {what} the previous row's {float(t[k - 1])!r} s "
                       f"(time must increase)")
    deviation = np.abs(dt - sample_time_s) / sample_time_s
    bad = np.flatnonzero(deviation > step_rtol)
    if bad.size:
        k = int(bad[0]) + 1
        raise LogError(f"{path}: {where(k)}: time step {dt[k - 1]:.6g} s from the previous row, expected the gain "
                       f"file's sample time {sample_time_s:.6g} s (relative tolerance {step_rtol:g}; steps off: "
                       f"{bad.size}; log missing samples as rows with empty cells)")
    return float(deviation.max())


def read_measurement_log(path: str | Path, sample_time_s: float, *, step_rtol: float = DEFAULT_STEP_RTOL,
                         threads: bool = True) -> MeasurementLog:
    """Read and validate a measurement CSV for replay on an observer of sample time ``sample_time_s``.

    Parameters
    ----------
    path
        The CSV: a header row naming at least :data:`LOG_COLUMNS` (any order; further columns are ignored), then
        one row per sample. Empty or non-finite cells in :data:`SIGNAL_COLUMNS` are missing samples.
    sample_time_s
        The gain file's sample time :math:`T_s`; every time step must match it.
    step_rtol
        Relative step tolerance: each step must satisfy
        :math:`|t_{k+1} - t_k - T_s| \\le \\mathrm{step\\_rtol} \\cdot T_s` (default :data:`DEFAULT_STEP_RTOL`;
        it absorbs timestamp jitter and the rounding of times written to CSV).
    threads
        Let pyarrow parse on several threads (default); False for a worker process among others (a fleet).

    Returns
    -------
    MeasurementLog
        The columns as float64 arrays, and the step check's tolerance and largest deviation.

    Raises
    ------
    LogError
        One line naming the file and the defect: missing or unreadable file, no header, a missing column (named),
        a short or long row, a non-numeric cell (row, line and column), a non-finite time, time repeating or going
        backwards (row and line), a time step off the sample time (the measured and the expected step).

    Notes
    -----
    The common case (no quotes, every line with the header's number of fields) is parsed by pyarrow's CSV reader
    when pyarrow is installed, else (or where it declines) by the C reader of ``np.loadtxt``; anything else, and
    every error message, goes through the ``csv`` module. All three convert with correctly rounded
    decimal-to-binary conversion, so they give identical numbers.
    """
    path = Path(path)
    if not (math.isfinite(sample_time_s) and sample_time_s > 0):
        raise ValueError(f"sample_time_s must be a finite number > 0 (got {sample_time_s})")
    if not (math.isfinite(step_rtol) and step_rtol >= 0):
        raise ValueError(f"step_rtol must be a finite number >= 0 (got {step_rtol})")
    raw = _read_bytes(path)
    text = None if raw.isascii() else _decode(path, raw)  # ASCII (the common case) is UTF-8: no text needed yet
    if text is None:
        newline = raw.find(b"\n")
        header_line = (raw if newline < 0 else raw[:newline]).decode("ascii")
    else:
        newline = text.find("\n")
        header_line = text if newline < 0 else text[:newline]
    names = _header(path, header_line)
    usecols = [names.index(name) for name in LOG_COLUMNS]
    lines: np.ndarray | None = None
    data = None if newline < 0 else _parse_arrow(raw, raw.find(b"\n") + 1, len(names), usecols, threads)
    if data is None:
        if text is None:
            text = raw.decode("ascii")
        body = "" if newline < 0 else text[newline + 1:].rstrip("\n")
        if not body.strip():
            raise LogError(f"{path}: no samples (the file has only a header row)")
        data = _parse_fast(path, body, len(names), usecols)
        if data is None:
            data, lines = _parse_careful(path, body, names, usecols)
            if data.shape[0] == 0:
                raise LogError(f"{path}: no samples (the file has only a header row)")
    columns = {name: np.ascontiguousarray(data[:, j]) for j, name in enumerate(LOG_COLUMNS)}
    max_dev = _check_time(path, columns["t_s"], lines, float(sample_time_s), float(step_rtol))
    return MeasurementLog(path=path, columns=columns, sample_time_s=float(sample_time_s), step_rtol=float(step_rtol),
                          max_step_deviation=max_dev)


# ---------------------------------------------------------------------------------------------------------------
# writing


DEDUPLICATE_MIN_ROWS = 4096
"""From this many values on, :func:`_float_texts` formats each distinct value once (see there)."""


def _float_texts(values: np.ndarray) -> list[str]:
    """Shortest round-trip text of each value (``repr``: reading it back gives the same double).

    ``repr`` is the costly part of writing estimates (about 1 us a value); a column of few distinct values (the
    truth columns of a replay, all nan; theta_b^ at a flank through every contact stay) is formatted once per
    distinct value. Values are told apart by their bits, so 0.0 and -0.0 keep their own texts.
    """
    array = np.ascontiguousarray(values, dtype=np.float64).ravel()
    if array.size >= DEDUPLICATE_MIN_ROWS:
        bits = array.view(np.int64)
        first = bits[0]
        if np.all(bits == first):
            return [repr(float(array[0]))] * array.size
        sample = bits[:: array.size // DEDUPLICATE_MIN_ROWS]  # a cheap look first: mostly distinct, no sort
        if np.unique(sample).size <= sample.size // 4:
            distinct, inverse = np.unique(bits, return_inverse=True)
            if distinct.size <= array.size // 4:
                texts = np.array(list(map(repr, distinct.view(np.float64).tolist())), dtype=object)
                return texts[inverse.ravel()].tolist()
    return list(map(repr, array.tolist()))


def _estimate_columns(estimates: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The columns of :data:`ESTIMATE_COLUMNS` from ``estimates``, checked: every one there, all of one length."""
    missing = [name for name in ESTIMATE_COLUMNS if name not in estimates]
    if missing:
        raise KeyError(f"estimates lack column(s) {', '.join(missing)}")
    n = len(estimates["t_s"])
    for name in ESTIMATE_COLUMNS:
        if len(estimates[name]) != n:
            raise ValueError(f"estimates column '{name}' has {len(estimates[name])} rows, t_s has {n}")
    return {name: estimates[name] for name in ESTIMATE_COLUMNS}


def estimates_lines(estimates: Mapping[str, np.ndarray]) -> list[str]:
    """The rows of the estimates CSV (no header, no newlines), from the output of ``HybridStateObserver.run``,
    every float as its ``repr`` (the writer without pyarrow)."""
    columns = _estimate_columns(estimates)
    texts: list[list[str]] = []
    for name, values in columns.items():
        if name == "mode_hat":
            texts.append([str(m) for m in values])
        elif name == "held":
            texts.append(np.where(np.asarray(values, dtype=bool), "1", "0").tolist())
        else:
            texts.append(_float_texts(values))
    return list(map(",".join, zip(*texts, strict=True)))


def estimates_table(estimates: Mapping[str, np.ndarray], *, for_csv: bool = False) -> Any:
    """The estimates as a ``pyarrow.Table`` of :data:`ESTIMATE_COLUMNS` (needs pyarrow).

    ``mode_hat`` is a dictionary-encoded string column, ``held`` a bool column (for the CSV an int8 of 0 and 1,
    the CSV's text), every other column float64.
    """
    pa = pyarrow_modules()
    if pa is None:
        raise LogError(f"writing Parquet needs pyarrow, which is not installed ({PARQUET_EXTRA})")
    arrays = []
    for name, values in _estimate_columns(estimates).items():
        if name == "mode_hat":
            arrays.append(_arrow_labels(pa, values))
        elif name == "held":
            held = np.asarray(values, dtype=bool)
            arrays.append(_arrow_array(pa, held.view(np.int8), pa.int8()) if for_csv else _arrow_bools(pa, held))
        else:
            arrays.append(_arrow_array(pa, np.asarray(values, dtype=np.float64), pa.float64()))
    return pa.Table.from_arrays(arrays, names=list(ESTIMATE_COLUMNS))


ARROW_CSV_PARTS = 4
"""The estimates CSV is formatted by pyarrow in up to this many slices on as many threads (it releases the GIL)."""
ARROW_CSV_PART_MIN_ROWS = 50_000
"""... each of at least this many rows."""


def _arrow_csv_body(estimates: Mapping[str, np.ndarray], threads: bool = True) -> list[Any]:
    """The CSV rows (no header) as pyarrow buffers, formatted on several threads for long logs."""
    pa = pyarrow_modules()
    table = estimates_table(estimates, for_csv=True)
    options = pa.csv.WriteOptions(include_header=False, quoting_style="none")
    n = table.num_rows
    parts = max(1, min(ARROW_CSV_PARTS, os.cpu_count() or 1, n // ARROW_CSV_PART_MIN_ROWS)) if threads else 1
    bounds = [n * k // parts for k in range(parts + 1)]

    def part(k: int) -> Any:
        sink = pa.BufferOutputStream()
        pa.csv.write_csv(table.slice(bounds[k], bounds[k + 1] - bounds[k]), sink, options)
        return sink.getvalue()

    if parts == 1:
        return [part(0)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=parts) as pool:
        return list(pool.map(part, range(parts)))


def write_estimates_csv(path: str | Path, estimates: Mapping[str, np.ndarray], *, threads: bool = True) -> None:
    """Write the observer's output as a CSV of :data:`ESTIMATE_COLUMNS`, atomically.

    Parameters
    ----------
    path
        The file to write (its folder must exist). A temporary file in the same folder is renamed over it once
        complete; on any error nothing is left.
    estimates
        ``HybridStateObserver.run``'s result: arrays named by :data:`ESTIMATE_COLUMNS`, of equal length.
    threads
        Format long logs on several threads (pyarrow) or in a second process (without it), the default; False
        for a worker among others (a fleet).

    Notes
    -----
    The header names the columns; ``mode_hat`` is the mode's label, ``held`` 0 or 1, every other cell the
    shortest decimal that reads back as the same double (``nan`` for a NaN). With pyarrow it formats the cells
    (on several threads); without it, ``repr`` does. The texts of a float may differ between the two (``1`` or
    ``1.0``, ``0.00001`` or ``1e-05``), the numbers read back never do.
    """
    path = Path(path)
    header = ",".join(ESTIMATE_COLUMNS) + "\n"
    if pyarrow_modules() is not None:
        parts = _arrow_csv_body(estimates, threads)
        with atomic_write(path, "wb") as handle:
            handle.write(header.encode("utf-8"))
            for part in parts:
                handle.write(memoryview(part))
        return
    body = _estimates_body(estimates) if threads else _estimates_text(estimates)
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(header)
        handle.write(body)


PARQUET_COMPRESSION = "snappy"
"""Compression of a Parquet estimates file (pyarrow's default codec: about half the CSV's size for the time of a
copy)."""


def write_estimates_parquet(path: str | Path, estimates: Mapping[str, np.ndarray]) -> None:
    """Write the observer's output as a Parquet file of :data:`ESTIMATE_COLUMNS`, atomically (needs pyarrow).

    Parameters
    ----------
    path
        The file to write (its folder must exist); as :func:`write_estimates_csv`, nothing is left on an error.
    estimates
        ``HybridStateObserver.run``'s result: arrays named by :data:`ESTIMATE_COLUMNS`, of equal length.

    Raises
    ------
    LogError
        pyarrow is not installed.

    Notes
    -----
    One row group; ``mode_hat`` dictionary-encoded, ``held`` boolean, the floats as they are (float64,
    ``PLAIN`` encoding: dictionary-encoding them costs more than it saves), snappy-compressed.
    """
    pa = pyarrow_modules()
    table = estimates_table(estimates)
    with atomic_write(Path(path), "wb") as handle:
        pa.parquet.write_table(table, handle, compression=PARQUET_COMPRESSION, use_dictionary=["mode_hat"])


def write_estimates(path: str | Path, estimates: Mapping[str, np.ndarray], fmt: str = "csv", *,
                    threads: bool = True) -> None:
    """Write the estimates as ``fmt`` (one of :data:`ESTIMATE_FORMATS`): :func:`write_estimates_csv` or
    :func:`write_estimates_parquet`."""
    if fmt == "csv":
        write_estimates_csv(path, estimates, threads=threads)
    elif fmt == "parquet":
        write_estimates_parquet(path, estimates)
    else:
        raise ValueError(f"unknown estimates format {fmt!r} (known: {', '.join(ESTIMATE_FORMATS)})")


PARALLEL_FORMAT_MIN_ROWS = 100_000
"""Without pyarrow, from this many rows on, the second half of the estimates is formatted in a forked worker
process (the shortest round-trip text of every float is the costly part of a long replay: ~4.5 us a row)."""


def _estimates_text(estimates: Mapping[str, np.ndarray]) -> str:
    rows = estimates_lines(estimates)
    return "\n".join(rows) + "\n" if rows else ""


def _estimates_body(estimates: Mapping[str, np.ndarray]) -> str:
    """The rows as one text: in two halves on two cores for long logs (identical text), else in this process."""
    n = len(estimates["t_s"]) if "t_s" in estimates else 0
    if n < PARALLEL_FORMAT_MIN_ROWS or (os.cpu_count() or 1) < 2 or "fork" not in _start_methods():
        return _estimates_text(estimates)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    half = n // 2
    columns = {name: estimates[name] for name in ESTIMATE_COLUMNS if name in estimates}
    first = {name: values[:half] for name, values in columns.items()}
    second = {name: values[half:] for name, values in columns.items()}
    try:
        with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork")) as pool:
            later = pool.submit(_estimates_text, second)
            text = _estimates_text(first)
            return text + later.result()
    except (OSError, RuntimeError):  # no worker process here (BrokenProcessPool is a RuntimeError): do it in this one
        return _estimates_text(estimates)


def _start_methods() -> list[str]:
    import multiprocessing

    return multiprocessing.get_all_start_methods()


def _is_parquet(path: Path) -> bool:
    try:
        with path.open("rb") as handle:
            return handle.read(len(PARQUET_MAGIC)) == PARQUET_MAGIC
    except OSError as err:
        raise LogError(f"{path}: cannot read estimates file ({err.strerror or err.__class__.__name__})") from None


def _read_estimates_parquet(path: Path) -> dict[str, np.ndarray]:
    pa = pyarrow_modules()
    if pa is None:
        raise LogError(f"{path}: reading Parquet needs pyarrow, which is not installed ({PARQUET_EXTRA})")
    try:
        table = pa.parquet.ParquetFile(path).read()
    except (pa.ArrowException, OSError) as err:
        raise LogError(f"{path}: cannot read estimates file ({' '.join(str(err).split())})") from None
    if tuple(table.column_names) != ESTIMATE_COLUMNS:
        raise LogError(f"{path}: not an estimates file (columns {', '.join(table.column_names)})")
    kinds = {"mode_hat": "label", "held": "bool"}
    return {name: _numpy_column(pa, table.column(name), kinds.get(name, "float")) for name in ESTIMATE_COLUMNS}


def read_estimates(path: str | Path) -> dict[str, np.ndarray]:
    """Read an estimates file written by :func:`write_estimates_csv` or :func:`write_estimates_parquet` (told
    apart by the Parquet magic bytes, not the suffix): ``mode_hat`` as str, ``held`` as bool, the rest float64."""
    path = Path(path)
    if _is_parquet(path):
        return _read_estimates_parquet(path)
    try:
        with path.open(encoding="utf-8-sig") as handle:
            names = handle.readline().strip().split(",")
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else err.__class__.__name__
        raise LogError(f"{path}: cannot read estimates file ({reason})") from None
    if tuple(names) != ESTIMATE_COLUMNS:
        raise LogError(f"{path}: not an estimates file (header {', '.join(names)})")
    numeric = [i for i, name in enumerate(names) if name != "mode_hat"]
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=numeric, dtype=np.float64, comments=None, ndmin=2)
    mode = np.loadtxt(path, delimiter=",", skiprows=1, usecols=[names.index("mode_hat")], dtype=str,
                      comments=None, ndmin=1)
    out: dict[str, np.ndarray] = {names[i]: data[:, j] for j, i in enumerate(numeric)}
    out["held"] = out["held"] != 0
    out["mode_hat"] = np.atleast_1d(mode)
    return {name: out[name] for name in ESTIMATE_COLUMNS}


def read_estimates_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read an estimates file: the CSV of :func:`write_estimates_csv` or, as :func:`read_estimates`, a Parquet
    file of :func:`write_estimates_parquet` (``mode_hat`` as str, ``held`` as bool)."""
    return read_estimates(path)


# ---------------------------------------------------------------------------------------------------------------
# summaries


def mode_timeline(t_s: np.ndarray, mode_hat: np.ndarray) -> list[tuple[float, float, str]]:
    """The stays of an estimated mode sequence: ``(start_s, end_s, mode)``, each ending where the next starts.

    The last stay ends at the last sample time.
    """
    t = np.asarray(t_s, dtype=np.float64)
    mode = np.asarray(mode_hat)
    if t.size == 0:
        return []
    starts = np.concatenate(([0], np.flatnonzero(mode[1:] != mode[:-1]) + 1))
    ends = np.concatenate((starts[1:], [t.size - 1]))
    return [(float(t[s]), float(t[e]), str(mode[s])) for s, e in zip(starts, ends, strict=True)]
