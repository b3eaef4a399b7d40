"""Replay of measurement logs: one log (``hybridcert replay --log FILE``) or a fleet of them (a folder or a glob).

Everything here is a plain function of its arguments; the CLI (:mod:`hybridcert.cmd_replay`) parses options,
prints and sets the exit code. A fleet replay is:

1. :func:`fleet_logs`: the log files of a folder (every ``.csv``, ``.mf4``, ``.mdf``, ``.dat`` below it) or of a
   glob pattern (``logs/**/*.MF4``; ``**`` crosses folders), sorted; hidden files and the output folder are left
   out;
2. :func:`estimates_names`: one estimates file name per log, from its path below the folder (or below the glob's
   fixed leading folders), so that logs of one stem in different folders do not collide:
   ``2024/run1.MF4`` → ``2024__run1.estimates.parquet``;
3. :func:`prepare_engine` (in the parent process, once): the C engine is compiled into its on-disk cache before
   any log is submitted, so the workers load it from there;
4. :func:`replay_log` per log, in a worker (a process pool or a Dask cluster: :mod:`hybridcert.executors`): read,
   run the observer, write the estimates to a staged name, and return the log's summary row
   (:data:`SUMMARY_COLUMNS`). A log that cannot be replayed (unreadable, a missing channel, bad timestamps) is a
   row with status ``failed`` and the one-line reason; the other logs go on;
5. :func:`run_fleet`: submits every log, collects the rows in the logs' order, renames the staged estimates of
   the logs that succeeded into place, and writes ``fleet_summary.json`` and ``fleet_summary.csv`` (the same
   rows). Nothing is left half-written: an error or an interrupt removes every staged file.

The workers need the logs and the output folder at the same paths as the parent (on a Dask cluster: a shared file
system). This module imports no CLI and no design-time package: a worker loads numpy, the runtime observer and
its log readers only.
"""

from __future__ import annotations

import contextlib
import csv
import glob
import io
import json
import math
import os
import secrets
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hybridcert.base import HybridcertInputError, atomic_write, missing_folders, remove_folders
from hybridcert.observer.gainfile import MODE_LABELS, GainDocument
from hybridcert.observer.logs import (
    ESTIMATE_FORMATS,
    ESTIMATE_SUFFIXES,
    PARQUET_EXTRA,
    MeasurementLog,
    mode_timeline,
    parquet_available,
    read_measurement_log,
    write_estimates,
)

TRUTH_COLUMNS = ("mode", "T_hs_N_m", "theta_b_rad")
"""The columns of :data:`~hybridcert.observer.logs.ESTIMATE_COLUMNS` only a simulation knows (nan in a replay)."""

ENGINES = ("numpy", "c", "auto")
"""``--engine``: the numpy observer (the reference), the compiled C step, or C where it can be built."""

LOG_FORMATS = ("auto", "csv", "mdf")
"""``--format``: by the file's suffix (auto), or forced."""

ESTIMATES_FORMAT_CHOICES = ("csv", "parquet", "auto")
"""``--estimates-format``: CSV, Parquet, or Parquet when pyarrow is installed (else CSV)."""

LOG_SUFFIXES = (".csv", ".mf4", ".mdf", ".dat")
"""The files of a folder given as ``--log`` that are replayed (any case)."""

SUMMARY_JSON = "fleet_summary.json"
SUMMARY_CSV = "fleet_summary.csv"
ESTIMATES_INFIX = ".estimates"
"""A fleet's estimates file is ``<name>.estimates.csv`` or ``<name>.estimates.parquet``."""

TRAVERSE = "traverse"
assert TRAVERSE in MODE_LABELS

SUMMARY_COLUMNS: tuple[str, ...] = (
    "file", "status", "reason", "estimates", "engine", "duration_s", "samples", "held_samples", "traverses",
    "traverse_min_s", "traverse_median_s", "traverse_max_s", "peak_abs_T_hs_hat_N_m",
    *(f"time_{mode}_s" for mode in MODE_LABELS), "identification_events", "J_m_hat_final_kg_m2",
)
"""One row of the fleet summary per log, in this order (``fleet_summary.csv``'s header). ``duration_s`` is the
last minus the first sample time; ``held_samples`` the samples with a missing value (held by the observer);
``traverses`` the estimated traverse stays, with their shortest, median and longest duration; ``time_<mode>_s``
the estimated time in each mode (the stays' durations, as in the mode timeline); ``identification_events`` the
identified mode switches; ``J_m_hat_final_kg_m2`` the motor inertia the estimators run at the last sample (the
runtime's ``J_m_hat_kg_m2``: the gain file's nominal inertia until a traverse's fit moves it; empty, ``null`` in
the JSON, when the gain file identifies none). A failed log has its ``reason`` and no numbers (empty, ``null`` in
the JSON)."""


# ---------------------------------------------------------------------------------------------------------------
# one log: options, reading, the observer


def unknown_truth(n: int) -> dict[str, np.ndarray]:
    """The truth columns of ``n`` replayed samples: unknown (nan), so that a replay's estimates file has the one
    column set of every estimates file."""
    return {name: np.full(n, np.nan) for name in TRUTH_COLUMNS}


def _choice(value: str, choices: Sequence[str], option: str) -> str:
    normalised = value.strip().lower()
    if normalised not in choices:
        raise HybridcertInputError(f"{option}: unknown value '{value}' (known: {', '.join(choices)})")
    return normalised


def engine_choice(name: str) -> str:
    """``--engine``'s value, normalised (one of :data:`ENGINES`), or a one-line input error."""
    return _choice(name, ENGINES, "--engine")


def estimates_format(name: str | None, default: str) -> str:
    """``--estimates-format`` resolved to ``csv`` or ``parquet`` (``auto``: Parquet when pyarrow is installed).

    ``default`` (one of :data:`ESTIMATES_FORMAT_CHOICES`) stands for an absent option. Parquet without pyarrow is
    a one-line input error.
    """
    chosen = _choice(name if name is not None else default, ESTIMATES_FORMAT_CHOICES, "--estimates-format")
    if chosen == "auto":
        return "parquet" if parquet_available() else "csv"
    if chosen == "parquet" and not parquet_available():
        raise HybridcertInputError(f"--estimates-format parquet needs pyarrow, which is not installed "
                                   f"({PARQUET_EXTRA}; --estimates-format csv writes CSV)")
    assert chosen in ESTIMATE_FORMATS
    return chosen


def log_format(log_file: Path, fmt: str) -> str:
    """``csv`` or ``mdf`` for ``--format`` (``auto``: MDF by suffix, else CSV)."""
    from hybridcert.observer.mdf import is_mdf_path

    normalised = _choice(fmt, LOG_FORMATS, "--format")
    if normalised == "auto":
        return "mdf" if is_mdf_path(log_file) else "csv"
    return normalised


@dataclass(frozen=True)
class ReadOptions:
    """How to read a log: the options of ``replay`` that apply to reading (picklable)."""

    fmt: str = "auto"
    step_rtol: float = 0.01
    mapping_file: Path | None = None
    maps: tuple[str, ...] = ()
    resample: str | None = None
    gap_steps: float = 3.0
    start_s: float | None = None
    end_s: float | None = None
    databases: tuple[Path, ...] = ()
    separator: str | None = None
    decimal: str | None = None

    @property
    def mapped(self) -> bool:
        """Whether a mapping of channels to signals is given (``--mapping`` or ``--map``)."""
        return self.mapping_file is not None or bool(self.maps)


def check_read_values(options: ReadOptions) -> None:
    """The values of the read options, whatever the log: ``--step-rtol``, ``--resample``, ``--gap-steps``,
    ``--start-s``/``--end-s``, the mapping (loaded), ``--separator``/``--decimal``. A one-line input error."""
    from hybridcert.observer.mdf import RESAMPLE_METHODS, _csv_char, load_mapping_and_csv_options

    if not (math.isfinite(options.step_rtol) and options.step_rtol >= 0):
        raise HybridcertInputError(f"--step-rtol must be a finite number >= 0 (got {options.step_rtol})")
    method = (options.resample or "linear").strip().lower()
    if method not in RESAMPLE_METHODS:
        raise HybridcertInputError(f"--resample: unknown value '{options.resample}' "
                                   f"(known: {', '.join(RESAMPLE_METHODS)})")
    if not (math.isfinite(options.gap_steps) and options.gap_steps >= 1):
        raise HybridcertInputError(f"--gap-steps must be a finite number >= 1 (got {options.gap_steps})")
    for name, value in (("--start-s", options.start_s), ("--end-s", options.end_s)):
        if value is not None and not math.isfinite(value):
            raise HybridcertInputError(f"{name} must be finite (got {value})")
    if options.mapped:
        load_mapping_and_csv_options(options.mapping_file, list(options.maps))
    if options.separator is not None:
        _csv_char(options.separator, "--separator", "separator")
    if options.decimal is not None:
        _csv_char(options.decimal, "--decimal", "decimal")


def read_log(log_file: Path, fmt: str, sample_time_s: float, options: ReadOptions, *,
             threads: bool = True) -> MeasurementLog:
    """The log as a :class:`~hybridcert.observer.logs.MeasurementLog`: a CSV of our columns unchanged; a CSV with
    a mapping, or an MDF log, mapped and resampled (``fmt``: ``csv`` or ``mdf``, from :func:`log_format`).
    ``threads``: let the CSV reader use several threads (not in a worker among others).

    Raises
    ------
    HybridcertInputError
        An option that does not apply to this log, a bad option value, or the log's own defect
        (:class:`~hybridcert.observer.logs.LogError`).
    """
    from hybridcert.observer.mdf import _csv_char, load_mapping_and_csv_options, read_mapped_csv_log, read_mdf_log

    if fmt == "csv" and not options.mapped:
        needs_mapping = [name for name, given in (("--resample", options.resample is not None),
                                                  ("--start-s", options.start_s is not None),
                                                  ("--end-s", options.end_s is not None),
                                                  ("--separator", options.separator is not None),
                                                  ("--decimal", options.decimal is not None)) if given]
        if options.databases:
            raise HybridcertInputError(f"{log_file}: --dbc applies to MDF bus logs only (this is read as CSV)")
        if needs_mapping:
            raise HybridcertInputError(f"{log_file}: {', '.join(needs_mapping)} apply to mapped logs only (a CSV of "
                                       f"our columns is read as it is; give --mapping FILE.yaml for other columns)")
        return read_measurement_log(log_file, sample_time_s, step_rtol=options.step_rtol, threads=threads)
    if fmt == "mdf" and (options.separator is not None or options.decimal is not None):
        raise HybridcertInputError(f"{log_file}: --separator and --decimal apply to CSV logs only")
    if fmt == "csv" and options.databases:
        raise HybridcertInputError(f"{log_file}: --dbc applies to MDF bus logs only (this is read as CSV)")
    check_read_values(ReadOptions(step_rtol=options.step_rtol, resample=options.resample,
                                  gap_steps=options.gap_steps, start_s=options.start_s, end_s=options.end_s))
    method = (options.resample or "linear").strip().lower()
    if not options.mapped:
        raise HybridcertInputError(f"{log_file}: an MDF log needs a mapping of channels to signals "
                                   f"(--mapping FILE.yaml and/or --map SIGNAL=CHANNEL[*SCALE[+OFFSET]])")
    mapping, csv_options = load_mapping_and_csv_options(options.mapping_file, list(options.maps))
    if fmt == "csv":
        sep = _csv_char(options.separator, "--separator", "separator") if options.separator is not None else None
        dec = _csv_char(options.decimal, "--decimal", "decimal") if options.decimal is not None else None
        return read_mapped_csv_log(log_file, mapping, sample_time_s, separator=sep or csv_options.get("separator"),
                                   decimal=dec or csv_options.get("decimal"), method=method,  # type: ignore[arg-type]
                                   start_s=options.start_s, end_s=options.end_s, gap_steps=options.gap_steps)
    return read_mdf_log(log_file, mapping, sample_time_s, method=method,  # type: ignore[arg-type]
                        start_s=options.start_s, end_s=options.end_s, gap_steps=options.gap_steps,
                        databases=list(options.databases))


def run_observer(gains: GainDocument, columns: dict[str, np.ndarray], mode: str | None, engine: str
                 ) -> tuple[dict[str, np.ndarray], str]:
    """The observer's estimates over a log by ``engine`` (one of :data:`ENGINES`), and what ran them.

    Parameters
    ----------
    gains : GainDocument
        The gain file's document.
    columns : dict of str to array
        The log's columns (:data:`~hybridcert.observer.logs.LOG_COLUMNS`).
    mode : str or None
        The initial mode (default: from the sign of the first T_m).
    engine : str
        ``numpy``, ``c`` or ``auto``.

    Returns
    -------
    (dict, str)
        ``HybridStateObserver.run``'s result, and a few words on the engine that ran (``numpy``, ``C (cached
        library)``, ``numpy (C engine unavailable: ...)``, ...).

    Raises
    ------
    CEngineError
        With ``engine="c"``: the C engine cannot be built or loaded here.
    """
    from hybridcert.observer.c_engine import CEngineError, CObserverEngine
    from hybridcert.observer.runtime import HybridStateObserver

    if engine in ("c", "auto"):
        try:
            c_engine = CObserverEngine(gains)
        except CEngineError as err:
            if engine == "c":
                raise
            fallback = f"numpy ({err})"
        else:
            build = c_engine.build
            how = f"compiled in {build.compile_s:.2f} s" if build.compiled else "cached library"
            return c_engine.run(columns, mode=mode), f"C ({how})"
    else:
        fallback = "numpy"
    observer = HybridStateObserver(gains)
    observer.reset(mode=mode)
    return observer.run(columns), fallback


_C_ENGINES: dict[str, Any] = {}
"""The C engines this process has loaded, by fleet key (:attr:`FleetSettings.key`): one per fleet and process,
not one per log (building an engine generates its C source again, ~30 ms, before it finds the cached library)."""
_C_ENGINES_KEPT = 4


def _keep_engine(key: str, engine: Any) -> None:
    while len(_C_ENGINES) >= _C_ENGINES_KEPT:
        _C_ENGINES.pop(next(iter(_C_ENGINES)))
    _C_ENGINES[key] = engine


def prepare_engine(gains: GainDocument, engine: str, key: str | None = None) -> tuple[str, str | None]:
    """Resolve ``--engine`` for a fleet, once, in the parent process: ``c`` and ``auto`` build the C engine here
    (compiled into the on-disk cache, from which every worker then loads it; with ``key``, kept in this process
    too, so that a forked worker starts with it loaded).

    Returns
    -------
    (str, str or None)
        The engine the workers run (``numpy`` or ``c``), and for ``auto`` without a C engine the words that say why
        (``numpy (the C engine is unavailable: ...)``), else None.

    Raises
    ------
    CEngineError
        ``engine="c"`` and the C engine cannot be built here.
    """
    if engine == "numpy":
        return "numpy", None
    from hybridcert.observer.c_engine import CEngineError, CObserverEngine

    try:
        built = CObserverEngine(gains)
    except CEngineError as err:
        if engine == "c":
            raise
        return "numpy", f"numpy ({err})"
    if key is not None:
        _keep_engine(key, built)
    return "c", None


def _run_settings_observer(settings: FleetSettings, columns: dict[str, np.ndarray]
                           ) -> tuple[dict[str, np.ndarray], str]:
    """:func:`run_observer` for a fleet's log: the C engine built once per process and fleet (by its key)."""
    if settings.engine != "c" or settings.key is None:
        return run_observer(settings.gains, columns, settings.mode, settings.engine)
    engine = _C_ENGINES.get(settings.key)
    how = "cached library"
    if engine is None:
        from hybridcert.observer.c_engine import CObserverEngine

        engine = CObserverEngine(settings.gains)
        if engine.build.compiled:
            how = f"compiled in {engine.build.compile_s:.2f} s"
        _keep_engine(settings.key, engine)
    return engine.run(columns, mode=settings.mode), f"C ({how})"


def warm_up() -> None:
    """Import, in the parent process, what every worker needs (the runtime observer, the C engine, the log
    readers, pyarrow when installed): a forked worker then starts with them loaded instead of importing them
    itself, and the workers do not import the same modules at the same time on the same cores."""
    from hybridcert.observer import c_engine, mdf, runtime  # noqa: F401 - loaded for the workers

    parquet_available()


# ---------------------------------------------------------------------------------------------------------------
# a fleet: which logs, their output names


def _is_hidden(parts: Sequence[str]) -> bool:
    return any(part.startswith(".") and part not in (".", "..") for part in parts)


def _inside(path: Path, folder: Path | None) -> bool:
    if folder is None:
        return False
    try:
        path.resolve().relative_to(folder.resolve())
    except ValueError:
        return False
    return True


def glob_base(pattern: str) -> Path:
    """The leading folders of a glob pattern that hold no wildcard (``logs/**/*.MF4`` → ``logs``)."""
    parts = Path(pattern).parts
    fixed = []
    for part in parts[:-1]:
        if glob.has_magic(part):
            break
        fixed.append(part)
    return Path(*fixed) if fixed else Path(".")


def fleet_logs(spec: str, exclude: Path | None = None) -> tuple[Path, list[Path]] | None:
    """The logs of ``--log`` when it names a fleet: a folder or a glob pattern; None for one file.

    Parameters
    ----------
    spec : str
        ``--log``'s value. An existing file is one log (None); an existing folder gives every file below it with a
        suffix of :data:`LOG_SUFFIXES`; anything else with a wildcard (``*``, ``?``, ``[``) is a glob pattern
        (``**`` crosses folders) and gives the files it matches, whatever their suffix. Anything else is one log
        (None: its replay says that it does not exist).
    exclude : pathlib.Path, optional
        A folder whose files are left out (the output folder, when it is inside the logs' folder).

    Returns
    -------
    (pathlib.Path, list of pathlib.Path) or None
        The folder the logs' names are taken relative to (the folder, or the pattern's leading folders without a
        wildcard), and the logs, sorted; hidden files and folders are left out.

    Raises
    ------
    HybridcertInputError
        The folder holds no log, or the pattern matches no file.
    """
    path = Path(spec)
    if path.is_file():
        return None
    if path.is_dir():
        base = path
        logs = sorted(p for p in path.rglob("*") if p.suffix.lower() in LOG_SUFFIXES
                      and not _is_hidden(p.relative_to(path).parts) and p.is_file() and not _inside(p, exclude))
        if not logs:
            raise HybridcertInputError(f"--log {spec}: the folder holds no log file "
                                       f"({', '.join(LOG_SUFFIXES)}, in any case, below it)")
        return base, logs
    if not glob.has_magic(spec):
        return None
    base = glob_base(spec)
    logs = sorted(Path(p) for p in glob.glob(spec, recursive=True))
    logs = [p for p in logs if p.is_file() and not _is_hidden(p.parts) and not _inside(p, exclude)]
    if not logs:
        raise HybridcertInputError(f"--log {spec}: no file matches the pattern")
    return base, logs


def estimates_names(logs: Sequence[Path], base: Path, fmt: str) -> list[str]:
    """One estimates file name per log, distinct (also to a case-insensitive file system).

    The name is the log's path below ``base`` without its suffix, the folders joined by ``__``, then
    ``.estimates.csv`` or ``.estimates.parquet`` (``a/run1.MF4`` → ``a__run1.estimates.parquet``). Logs whose names
    would still be equal (``run1.csv`` and ``run1.mf4`` side by side) keep their suffix (``run1.csv.estimates...``);
    any left equal after that are numbered (``~1``, ``~2``) in the logs' order.
    """
    suffix = ESTIMATES_INFIX + ESTIMATE_SUFFIXES[fmt]
    relative = [Path(os.path.relpath(p, base)) for p in logs]
    stems = ["__".join(r.with_suffix("").parts) if r.suffix else "__".join(r.parts) for r in relative]
    counts = Counter(stem.casefold() for stem in stems)
    stems = ["__".join(r.parts) if counts[stem.casefold()] > 1 else stem
             for stem, r in zip(stems, relative, strict=True)]
    counts = Counter(stem.casefold() for stem in stems)
    seen: Counter = Counter()
    names = []
    for stem in stems:
        key = stem.casefold()
        if counts[key] > 1:
            seen[key] += 1
            stem = f"{stem}~{seen[key]}"
        names.append(stem + suffix)
    return names


# ---------------------------------------------------------------------------------------------------------------
# a fleet: the per-log worker and its summary row


@dataclass(frozen=True)
class FleetSettings:
    """What every log of a fleet is replayed with (picklable: sent to each worker).

    Attributes
    ----------
    gains
        The gain file's document.
    mode
        The initial mode (None: from the sign of the first T_m).
    engine
        ``numpy`` or ``c`` (:func:`prepare_engine`'s choice).
    read
        How to read each log.
    estimates_format
        ``csv`` or ``parquet``.
    engine_note
        For ``--engine auto`` without a C engine, what each row's ``engine`` says instead of ``numpy``.
    threads
        Whether one log may use several threads to read and write (only when the logs run one at a time: with
        several workers the cores are theirs).
    key
        Names this fleet in a worker's cache of loaded C engines (one per fleet and process); None: no cache.
    """

    gains: GainDocument
    mode: str | None
    engine: str
    read: ReadOptions
    estimates_format: str = "csv"
    engine_note: str | None = None
    threads: bool = False
    key: str | None = None


@dataclass(frozen=True)
class LogTask:
    """One log of a fleet: its file, the estimates file name in the output folder, and the staged (temporary)
    path the worker writes that file to."""

    path: Path
    name: str
    staged: Path


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def failed_row(path: Path, reason: str) -> dict[str, Any]:
    """The summary row of a log that could not be replayed: its file, ``failed`` and the one-line reason (without
    the file's name in front, which the row already has)."""
    reason = _one_line(reason)
    prefix = f"{path}: "
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(file=str(path), status="failed", reason=reason[len(prefix):] if reason.startswith(prefix) else reason)
    return row


def final_motor_inertia(J_m_hat: np.ndarray) -> float | None:
    """The motor inertia the estimators run at the last sample of a log, or None.

    Parameters
    ----------
    J_m_hat : array
        The runtime's ``J_m_hat_kg_m2`` per sample (nan throughout when the gain file identifies none).

    Returns
    -------
    float or None
        Its last value [kg m^2]; None for an empty log or a non-finite last value (no inertia identified).
    """
    J = np.asarray(J_m_hat, dtype=np.float64)
    return float(J[-1]) if J.size and math.isfinite(J[-1]) else None


def log_summary(path: Path, estimates: dict[str, np.ndarray], engine: str, name: str | None) -> dict[str, Any]:
    """The summary row (:data:`SUMMARY_COLUMNS`) of one replayed log, from its estimates.

    Parameters
    ----------
    path : pathlib.Path
        The log.
    estimates : dict of str to array
        The observer's output over it (``t_s``, ``mode_hat``, ``T_hs_hat_N_m``, ``held``, ``J_m_hat_kg_m2``).
    engine : str
        What ran the observer.
    name : str or None
        Its estimates file in the output folder.
    """
    t = np.asarray(estimates["t_s"], dtype=np.float64)
    stays = mode_timeline(t, estimates["mode_hat"])
    traverses = np.array([end - start for start, end, mode in stays if mode == TRAVERSE], dtype=np.float64)
    time_in = dict.fromkeys(MODE_LABELS, 0.0)
    for start, end, mode in stays:
        time_in[mode] = time_in.get(mode, 0.0) + (end - start)
    torque = np.abs(np.asarray(estimates["T_hs_hat_N_m"], dtype=np.float64))
    finite = torque[np.isfinite(torque)]
    row: dict[str, Any] = {
        "file": str(path), "status": "ok", "reason": "", "estimates": name, "engine": engine,
        "duration_s": float(t[-1] - t[0]) if t.size else 0.0,
        "samples": int(t.size),
        "held_samples": int(np.count_nonzero(estimates["held"])),
        "traverses": int(traverses.size),
        "traverse_min_s": float(traverses.min()) if traverses.size else None,
        "traverse_median_s": float(np.median(traverses)) if traverses.size else None,
        "traverse_max_s": float(traverses.max()) if traverses.size else None,
        "peak_abs_T_hs_hat_N_m": float(finite.max()) if finite.size else None,
        **{f"time_{mode}_s": float(time_in[mode]) for mode in MODE_LABELS},
        "identification_events": max(len(stays) - 1, 0),
        "J_m_hat_final_kg_m2": final_motor_inertia(estimates["J_m_hat_kg_m2"]),
    }
    return {name: row[name] for name in SUMMARY_COLUMNS}


def replay_log(settings: FleetSettings, task: LogTask) -> dict[str, Any]:
    """Replay one log of a fleet (run in a worker): read it, run the observer, write its estimates to
    ``task.staged``; its summary row, or a ``failed`` row with the reason (never raises for a bad log)."""
    from hybridcert.observer.c_engine import CEngineError

    try:
        log = read_log(task.path, log_format(task.path, settings.read.fmt), settings.gains.sample_time_s,
                       settings.read, threads=settings.threads)
        estimates, engine_used = _run_settings_observer(settings, log.columns)
        estimates.update(unknown_truth(len(estimates["t_s"])))
        write_estimates(task.staged, estimates, settings.estimates_format, threads=settings.threads)
    except (HybridcertInputError, CEngineError) as err:
        return failed_row(task.path, str(err))
    except OSError as err:
        return failed_row(task.path, f"{task.path}: {err.strerror or err}")
    except Exception as err:  # a log that cannot be replayed is reported, not hidden, and the others go on
        return failed_row(task.path, f"{task.path}: {err.__class__.__name__}: {err}")
    return log_summary(task.path, estimates, settings.engine_note or engine_used, task.name)


# ---------------------------------------------------------------------------------------------------------------
# a fleet: running it, the summary files


@dataclass(frozen=True)
class FleetResult:
    """A fleet's rows (in the logs' order), its wall time and the files written."""

    rows: tuple[dict[str, Any], ...]
    wall_s: float
    written: tuple[Path, ...] = field(default_factory=tuple)

    @property
    def failed(self) -> tuple[dict[str, Any], ...]:
        return tuple(row for row in self.rows if row["status"] != "ok")

    @property
    def log_duration_s(self) -> float:
        """Total duration of the replayed (ok) logs."""
        return math.fsum(row["duration_s"] for row in self.rows if row["status"] == "ok")

    @property
    def samples(self) -> int:
        return sum(row["samples"] for row in self.rows if row["status"] == "ok")


def summary_document(result: FleetResult, **context: Any) -> dict[str, Any]:
    """``fleet_summary.json``: ``context`` (gain file, log pattern, engine, executor, format), the counts and
    totals, then ``rows``."""
    ok = len(result.rows) - len(result.failed)
    return {**context, "logs": len(result.rows), "ok": ok, "failed": len(result.failed),
            "log_duration_s": result.log_duration_s, "samples": result.samples, "wall_time_s": result.wall_s,
            "columns": list(SUMMARY_COLUMNS), "rows": list(result.rows)}


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def summary_csv_text(rows: Sequence[dict[str, Any]]) -> str:
    """``fleet_summary.csv``: a header of :data:`SUMMARY_COLUMNS`, one row per log (an empty cell where the JSON
    has ``null``; floats in their shortest round-trip form)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    for row in rows:
        writer.writerow([_cell(row[name]) for name in SUMMARY_COLUMNS])
    return buffer.getvalue()


def run_fleet(settings: FleetSettings, logs: Sequence[Path], names: Sequence[str], out_dir: Path,
              executor: Executor, *, context: dict[str, Any] | None = None,
              progress: Callable[[int, int, dict[str, Any]], None] | None = None) -> FleetResult:
    """Replay every log on ``executor``; write the estimates of each that succeeded and the summary into
    ``out_dir``.

    Parameters
    ----------
    settings : FleetSettings
        The gain file and options (sent to every worker).
    logs, names : sequences
        The logs (:func:`fleet_logs`) and their estimates file names (:func:`estimates_names`).
    out_dir : pathlib.Path
        The output folder (created if missing; removed again if this created it and the run fails).
    executor : concurrent.futures.Executor
        Where the logs run (:func:`hybridcert.executors.default_executor`); shut down here only when the run is
        interrupted (its pending logs cancelled, its running ones waited for, so that no staged file is written
        after the staged files are removed).
    context : dict, optional
        Written at the top of ``fleet_summary.json``.
    progress : callable, optional
        ``progress(done, total, row)`` after each log.

    Returns
    -------
    FleetResult

    Raises
    ------
    HybridcertInputError
        The output folder cannot be written.
    """
    started = time.perf_counter()
    token = secrets.token_hex(4)
    tasks = [LogTask(path, name, out_dir / f".{name}.{token}.staged") for path, name in zip(logs, names, strict=True)]
    summaries = {SUMMARY_JSON: out_dir / f".{SUMMARY_JSON}.{token}.staged",
                 SUMMARY_CSV: out_dir / f".{SUMMARY_CSV}.{token}.staged"}
    created = missing_folders(out_dir)
    done = False
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        futures = {executor.submit(replay_log, settings, task): k for k, task in enumerate(tasks)}
        rows: list[dict[str, Any]] = [{} for _ in tasks]
        try:
            for count, future in enumerate(as_completed(futures), start=1):
                k = futures[future]
                try:
                    rows[k] = future.result()
                except Exception as err:  # the worker itself died (a crashed process, a lost Dask worker)
                    rows[k] = failed_row(tasks[k].path, f"{tasks[k].path}: the worker failed "
                                                         f"({err.__class__.__name__}: {err})")
                if progress is not None:
                    progress(count, len(tasks), rows[k])
        except BaseException:  # an interrupt: no worker may write a staged file after they are removed below
            executor.shutdown(wait=True, cancel_futures=True)
            raise
        ok = [task for task, row in zip(tasks, rows, strict=True) if row["status"] == "ok"]
        result = FleetResult(rows=tuple(rows), wall_s=time.perf_counter() - started,
                             written=(*(out_dir / task.name for task in ok), *(out_dir / n for n in summaries)))
        document = summary_document(result, **(context or {}))
        with atomic_write(summaries[SUMMARY_JSON], "w", encoding="utf-8") as handle:
            handle.write(json.dumps(document, indent=2, allow_nan=False) + "\n")
        with atomic_write(summaries[SUMMARY_CSV], "w", encoding="utf-8", newline="") as handle:
            handle.write(summary_csv_text(result.rows))
        for task in ok:
            os.replace(task.staged, out_dir / task.name)
        for name, staged in summaries.items():
            os.replace(staged, out_dir / name)
        done = True
        return result
    except OSError as err:
        raise HybridcertInputError(f"{out_dir}: cannot write output ({err.strerror or err})") from None
    finally:
        for staged in (*(task.staged for task in tasks), *summaries.values()):
            with contextlib.suppress(OSError):
                staged.unlink()  # a failed log's, or every one after an error (a renamed one is gone)
        if not done:
            remove_folders(created)
