"""``hybridcert replay``: the runtime observer over a logged measurement CSV or MDF4 file (registers itself on the app).

The replay path needs the gain file, the log and numpy: it imports the observer (numpy only) and its CSV edge
(:mod:`observer.logs`), never CasADi, cvxpy or the plant. An MDF log (``.mf4``/``.mdf``/``.dat`` or
``--format mdf``) is read by :mod:`observer.mdf` (asammdf, the optional ``mdf`` extra) with a mapping of channels
to the observer's signals, resampled onto the gain file's sample time; the resampling report is printed first. A
bus-logged MDF (raw CAN frames) is decoded with ``--dbc`` databases first (:mod:`observer.can_bus`).

``--engine`` chooses what runs the observer: ``numpy`` (the reference, the default), ``c`` (the generated C step,
compiled once per gain file and cached, the whole log in one call: :mod:`observer.c_engine`; no compiler is an
``error:`` line and exit code 2) or ``auto`` (C where it can be built, else numpy, saying why).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import EXIT_BAD_INPUT, TIMELINE_MAX_ROWS, _fail, _user_errors, app, staged_outputs
from hybridcert.observer.gainfile import MODE_LABELS, GainDocument, GainFileError, read_gain_document
from hybridcert.observer.logs import (
    DEFAULT_STEP_RTOL,
    LogError,
    MeasurementLog,
    mode_timeline,
    read_measurement_log,
    write_estimates_csv,
)

# observer.mdf (the mapped-log reader), observer.c_engine (the C step and its code generator) and the runtime
# observer are imported where they are used, so that loading the CLI for another command does not pay for them.

DEFAULT_GAP_STEPS = 3.0
"""Default of ``--gap-steps``: :data:`hybridcert.observer.mdf.DEFAULT_GAP_STEPS` (a test keeps the two equal)."""

ESTIMATES_FILE = "estimates.csv"
"""Name of the estimates file ``replay`` writes into ``--out``."""

TRUTH_COLUMNS = ("mode", "T_hs_N_m", "theta_b_rad")
"""The columns of :data:`~hybridcert.observer.logs.ESTIMATE_COLUMNS` only a simulation knows (nan in a replay)."""


def unknown_truth(n: int) -> dict[str, np.ndarray]:
    """The truth columns of ``n`` replayed samples: unknown (nan), so that a replay's estimates.csv has the one
    column set of every estimates file."""
    return {name: np.full(n, np.nan) for name in TRUTH_COLUMNS}


ENGINES = ("numpy", "c", "auto")
"""``--engine``: the numpy observer (the reference), the compiled C step, or C where it can be built."""

LOG_FORMATS = ("auto", "csv", "mdf")
"""``--format``: by the file's suffix (auto), or forced."""


def estimate_timeline_table(stays: list[tuple[float, float, str]], max_rows: int = TIMELINE_MAX_ROWS) -> Table:
    """The estimated mode timeline as a Rich table (start, end, duration in ms, mode).

    With more than ``max_rows`` stays, the first and last ``max_rows // 2`` are shown around one row that says how
    many are left out (estimates.csv has them all).
    """
    table = Table(title="estimated mode timeline")
    table.add_column(escape("start [s]"), justify="right")
    table.add_column(escape("end [s]"), justify="right")
    table.add_column(escape("duration [ms]"), justify="right")
    table.add_column("mode")
    head, tail = (stays, []) if len(stays) <= max_rows else (stays[: max_rows // 2], stays[-(max_rows // 2):])
    for start_s, end_s, mode in head:
        table.add_row(f"{start_s:.6f}", f"{end_s:.6f}", f"{1e3 * (end_s - start_s):.3f}", mode)
    if tail:
        table.add_row("…", "…", "…", f"({len(stays) - len(head) - len(tail)} stays not shown)")
    for start_s, end_s, mode in tail:
        table.add_row(f"{start_s:.6f}", f"{end_s:.6f}", f"{1e3 * (end_s - start_s):.3f}", mode)
    return table


def _mode_init(name: str | None) -> str | None:
    if name is None:
        return None
    normalised = name.strip().lower()
    if normalised not in MODE_LABELS:
        raise HybridcertInputError(f"--mode-init: unknown mode '{name}' (known: {', '.join(MODE_LABELS)})")
    return normalised


def _log_format(log_file: Path, fmt: str) -> str:
    """``csv`` or ``mdf`` for ``--format`` (``auto``: MDF by suffix, else CSV)."""
    from hybridcert.observer.mdf import is_mdf_path

    normalised = fmt.strip().lower()
    if normalised not in LOG_FORMATS:
        raise HybridcertInputError(f"--format: unknown value '{fmt}' (known: {', '.join(LOG_FORMATS)})")
    if normalised == "auto":
        return "mdf" if is_mdf_path(log_file) else "csv"
    return normalised


def _read_log(log_file: Path, fmt: str, sample_time_s: float, *, step_rtol: float, mapping_file: Path | None,
              maps: list[str], resample: str | None, gap_steps: float, start_s: float | None,
              end_s: float | None, databases: list[Path], separator: str | None = None,
              decimal: str | None = None) -> MeasurementLog:
    """The log as a :class:`MeasurementLog`: a CSV of our columns unchanged; a CSV with a mapping, or an MDF
    log, mapped and resampled."""
    from hybridcert.observer.mdf import (
        RESAMPLE_METHODS,
        _csv_char,
        load_mapping_and_csv_options,
        read_mapped_csv_log,
        read_mdf_log,
    )

    mapped = mapping_file is not None or bool(maps)
    if fmt == "csv" and not mapped:
        needs_mapping = [name for name, given in (("--resample", resample is not None),
                                                  ("--start-s", start_s is not None), ("--end-s", end_s is not None),
                                                  ("--separator", separator is not None),
                                                  ("--decimal", decimal is not None)) if given]
        if databases:
            raise HybridcertInputError(f"{log_file}: --dbc applies to MDF bus logs only (this is read as CSV)")
        if needs_mapping:
            raise HybridcertInputError(f"{log_file}: {', '.join(needs_mapping)} apply to mapped logs only (a CSV of "
                                       f"our columns is read as it is; give --mapping FILE.yaml for other columns)")
        return read_measurement_log(log_file, sample_time_s, step_rtol=step_rtol)
    if fmt == "mdf" and (separator is not None or decimal is not None):
        raise HybridcertInputError(f"{log_file}: --separator and --decimal apply to CSV logs only")
    if fmt == "csv" and databases:
        raise HybridcertInputError(f"{log_file}: --dbc applies to MDF bus logs only (this is read as CSV)")
    method = (resample or "linear").strip().lower()
    if method not in RESAMPLE_METHODS:
        raise HybridcertInputError(f"--resample: unknown value '{resample}' (known: {', '.join(RESAMPLE_METHODS)})")
    if not (math.isfinite(gap_steps) and gap_steps >= 1):
        raise HybridcertInputError(f"--gap-steps must be a finite number >= 1 (got {gap_steps})")
    for name, value in (("--start-s", start_s), ("--end-s", end_s)):
        if value is not None and not math.isfinite(value):
            raise HybridcertInputError(f"{name} must be finite (got {value})")
    if mapping_file is None and not maps:
        raise HybridcertInputError(f"{log_file}: an MDF log needs a mapping of channels to signals "
                                   f"(--mapping FILE.yaml and/or --map SIGNAL=CHANNEL[*SCALE[+OFFSET]])")
    mapping, csv_options = load_mapping_and_csv_options(mapping_file, maps)
    if fmt == "csv":
        sep = _csv_char(separator, "--separator", "separator") if separator is not None else None
        dec = _csv_char(decimal, "--decimal", "decimal") if decimal is not None else None
        return read_mapped_csv_log(log_file, mapping, sample_time_s, separator=sep or csv_options.get("separator"),
                                   decimal=dec or csv_options.get("decimal"), method=method,  # type: ignore[arg-type]
                                   start_s=start_s, end_s=end_s, gap_steps=gap_steps)
    return read_mdf_log(log_file, mapping, sample_time_s, method=method,  # type: ignore[arg-type]
                        start_s=start_s, end_s=end_s, gap_steps=gap_steps, databases=databases)


def _engine(name: str) -> str:
    normalised = name.strip().lower()
    if normalised not in ENGINES:
        raise HybridcertInputError(f"--engine: unknown value '{name}' (known: {', '.join(ENGINES)})")
    return normalised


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


def _rate(samples: int, seconds: float) -> str:
    return f"{samples / seconds:,.0f} samples/s" if seconds > 0 else "-"


@app.command()
def replay(
    gain_file: Annotated[Path, typer.Argument(metavar="GAINS.yaml", help="A gain file written by synthesize.")],
    log_file: Annotated[
        Path, typer.Option("--log", metavar="FILE",
                           help="Measurement CSV (columns of measurements.csv; empty cells are missing samples), "
                                "or an ASAM MDF file (.mf4/.mdf/.dat; needs --mapping and/or --map).")
    ],
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help=f"Folder for {ESTIMATES_FILE}.")],
    mode_init: Annotated[
        str | None, typer.Option("--mode-init", metavar="NAME",
                                 help=f"Initial mode ({', '.join(MODE_LABELS)}; default: from the sign of T_m).")
    ] = None,
    step_rtol: Annotated[
        float, typer.Option("--step-rtol", metavar="R",
                            help="Allowed relative deviation of each time step from the gain file's sample time.")
    ] = DEFAULT_STEP_RTOL,
    log_format: Annotated[
        str, typer.Option("--format", metavar="auto|csv|mdf",
                          help="Log format (auto: MDF for .mf4/.mdf/.dat, else CSV).")
    ] = "auto",
    mapping_file: Annotated[
        Path | None, typer.Option("--mapping", metavar="FILE.yaml",
                                  help="Mapped log: YAML of observer signal to channel, e.g. "
                                       "'omega_w_rad_s: {channel: WheelSpeedFL, scale: 0.10472}'.")
    ] = None,
    maps: Annotated[
        list[str] | None, typer.Option("--map", metavar="SIGNAL=CHANNEL[*SCALE[+OFFSET]]",
                                       help="Mapped log: one signal's channel (repeatable; overrides --mapping).")
    ] = None,
    resample: Annotated[
        str | None, typer.Option("--resample", metavar="linear|zoh",
                                 help="Mapped log: resampling onto the sample time (default linear; zoh holds).")
    ] = None,
    gap_steps: Annotated[
        float, typer.Option("--gap-steps", metavar="N",
                            help="Mapped log: grid points in a native step longer than N median steps are missing.")
    ] = DEFAULT_GAP_STEPS,
    start_s: Annotated[float | None, typer.Option("--start-s", metavar="S", help="Mapped log: window start.")] = None,
    end_s: Annotated[float | None, typer.Option("--end-s", metavar="S", help="Mapped log: window end.")] = None,
    separator: Annotated[
        str | None, typer.Option("--separator", metavar="CHAR",
                                 help="Mapped CSV: field separator (',' ';' '\\t' '|'; default: detected).")
    ] = None,
    decimal: Annotated[
        str | None, typer.Option("--decimal", metavar="CHAR",
                                 help="Mapped CSV: decimal mark ('.' or ','; default: detected).")
    ] = None,
    dbc: Annotated[
        list[Path] | None, typer.Option("--dbc", metavar="FILE.dbc",
                                        help="MDF bus log (raw CAN frames): decode with this DBC first (repeatable); "
                                             "the mapping then names decoded signals.")
    ] = None,
    engine: Annotated[
        str, typer.Option("--engine", metavar="numpy|c|auto",
                          help="What runs the observer: numpy (the reference), c (the generated C step, compiled "
                               "once per gain file and cached), auto (c where a compiler exists, else numpy).")
    ] = "numpy",
) -> None:
    """Run the observer over a measurement log: write DIR/estimates.csv, print the estimated mode timeline."""
    from hybridcert.observer.c_engine import CEngineError
    from hybridcert.observer.mdf import MdfMeasurementLog

    stdout = Console(highlight=False)
    with _user_errors():
        try:
            start_mode = _mode_init(mode_init)
            engine_name = _engine(engine)
            if not (math.isfinite(step_rtol) and step_rtol >= 0):
                raise HybridcertInputError(f"--step-rtol must be a finite number >= 0 (got {step_rtol})")
            fmt = _log_format(log_file, log_format)
            if out.exists() and not out.is_dir():
                raise HybridcertInputError(f"{out}: --out must be a folder")
            started = time.perf_counter()
            gains = read_gain_document(gain_file)  # the schema checks sample_time_s > 0
            log = _read_log(log_file, fmt, gains.sample_time_s, step_rtol=step_rtol, mapping_file=mapping_file,
                            maps=list(maps or []), resample=resample, gap_steps=gap_steps, start_s=start_s,
                            end_s=end_s, databases=list(dbc or []),
                            separator=separator, decimal=decimal)
            read_s = time.perf_counter() - started
            if isinstance(log, MdfMeasurementLog):
                for line in log.report.lines():
                    stdout.print(line, markup=False, soft_wrap=True)

            t0 = time.perf_counter()
            estimates, engine_used = run_observer(gains, log.columns, start_mode, engine_name)
            run_s = time.perf_counter() - t0
            estimates.update(unknown_truth(len(estimates["t_s"])))

            t0 = time.perf_counter()
            with staged_outputs(out) as stage:
                write_estimates_csv(stage(ESTIMATES_FILE), estimates)
            write_s = time.perf_counter() - t0
        except (GainFileError, LogError) as err:
            raise _fail(str(err), EXIT_BAD_INPUT) from None
        except CEngineError as err:
            raise _fail(f"--engine c: {err} (--engine numpy or auto runs without it)", EXIT_BAD_INPUT) from None
    total_s = time.perf_counter() - started

    n = log.n_samples
    n_held = int(np.count_nonzero(estimates["held"]))
    stays = mode_timeline(estimates["t_s"], estimates["mode_hat"])
    stdout.print(estimate_timeline_table(stays))
    if isinstance(log, MdfMeasurementLog):
        steps = f"resampled ({log.report.method}) onto a uniform {gains.sample_time_s:g} s grid"
    else:
        steps = (f"time steps within {100 * log.max_step_deviation:.3g}% of {gains.sample_time_s:g} s "
                 f"(tolerance {100 * log.step_rtol:g}%)")
    stdout.print(
        f"replay: {n} samples, t_s {float(log.t_s[0]):.6g} to {float(log.t_s[-1]):.6g} s; {n_held} held (a missing "
        f"value); {len(stays)} mode stays; {steps}",
        markup=False, soft_wrap=True,
    )
    stdout.print(
        f"wall time {total_s:.2f} s ({_rate(n, total_s)}): read {read_s:.2f} s, observer {run_s:.2f} s "
        f"({_rate(n, run_s)}; engine {engine_used}), write {write_s:.2f} s; wrote {out / ESTIMATES_FILE}",
        markup=False, soft_wrap=True,
    )
