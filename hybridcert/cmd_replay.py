"""``hybridcert replay``: the runtime observer over a logged measurement CSV or MDF4 file, or a fleet of them
(registers itself on the app).

The replay path needs the gain file, the log and numpy: it imports the observer (numpy only) and its CSV edge
(:mod:`observer.logs`), never CasADi, cvxpy or the plant. An MDF log (``.mf4``/``.mdf``/``.dat`` or
``--format mdf``) is read by :mod:`observer.mdf` (asammdf, the optional ``mdf`` extra) with a mapping of channels
to the observer's signals, resampled onto the gain file's sample time; the resampling report is printed first. A
bus-logged MDF (raw CAN frames) is decoded with ``--dbc`` databases first (:mod:`observer.can_bus`).

``--engine`` chooses what runs the observer: ``numpy`` (the reference, the default), ``c`` (the generated C step,
compiled once per gain file and cached, the whole log in one call: :mod:`observer.c_engine`; no compiler is an
``error:`` line and exit code 2) or ``auto`` (C where it can be built, else numpy, saying why).

One log (``--log FILE``) writes ``DIR/estimates.csv`` (``--estimates-format parquet``: ``estimates.parquet``).
A folder or a glob pattern (``--log 'logs/**/*.MF4'``) is a fleet (:mod:`hybridcert.fleet`): every log runs on a
process pool (``--workers``) or a Dask cluster (``--scheduler``), each log's estimates go to their own file in DIR
(Parquet when pyarrow is installed, else CSV), and ``fleet_summary.json`` / ``fleet_summary.csv`` hold one row per
log; a log that fails is a row with its reason, and the exit code is 1.
"""

from __future__ import annotations

import math
import os
import secrets
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import (
    EXIT_BAD_INPUT,
    EXIT_FAILURE,
    TIMELINE_MAX_ROWS,
    WorkProgress,
    _fail,
    _user_errors,
    app,
    staged_outputs,
)
from hybridcert.fleet import (  # noqa: F401 - ENGINES, LOG_FORMATS, TRUTH_COLUMNS, unknown_truth: this command's names
    ENGINES,
    LOG_FORMATS,
    SUMMARY_CSV,
    SUMMARY_JSON,
    TRUTH_COLUMNS,
    FleetResult,
    ReadOptions,
    engine_choice,
    estimates_format,
    log_format,
    read_log,
    run_observer,
    unknown_truth,
)
from hybridcert.observer.gainfile import MODE_LABELS, GainFileError, read_gain_document
from hybridcert.observer.logs import DEFAULT_STEP_RTOL, ESTIMATE_SUFFIXES, LogError, mode_timeline, write_estimates
from hybridcert.options import (
    DbcOption,
    EngineOption,
    GainFileArgument,
    OutDirOption,
    SchedulerOption,
    WorkersOption,
)

# observer.mdf (the mapped-log reader), observer.c_engine (the C step and its code generator), the runtime
# observer and the executors are imported where they are used, so that loading the CLI for another command does
# not pay for them.

DEFAULT_GAP_STEPS = 3.0
"""Default of ``--gap-steps``: :data:`hybridcert.observer.mdf.DEFAULT_GAP_STEPS` (a test keeps the two equal)."""

ESTIMATES_FILE = "estimates.csv"
"""Name of the estimates file ``replay`` of one log writes into ``--out`` (``estimates.parquet`` for Parquet)."""

FLEET_TABLE_MAX_ROWS = 40
"""Logs in the fleet table on stderr before it elides the middle (failed logs are always shown)."""
PIPED_TABLE_WIDTH = 180
"""Width of the fleet table on stderr when it is not a terminal (a log file, CI)."""


def estimates_file_name(fmt: str) -> str:
    """The estimates file of a one-log replay: ``estimates.csv`` or ``estimates.parquet``."""
    return "estimates" + ESTIMATE_SUFFIXES[fmt]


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


def _rate(samples: int, seconds: float) -> str:
    return f"{samples / seconds:,.0f} samples/s" if seconds > 0 else "-"


@app.command()
def replay(
    gain_file: GainFileArgument,
    log_spec: Annotated[
        str, typer.Option("--log", metavar="FILE|DIR|GLOB",
                          help="Measurement CSV (columns of measurements.csv; empty cells are missing samples), "
                               "or an ASAM MDF file (.mf4/.mdf/.dat; needs --mapping and/or --map); or a fleet: a "
                               "folder (every .csv/.mf4/.mdf/.dat below it) or a quoted glob pattern "
                               "('logs/**/*.MF4').")
    ],
    out: OutDirOption,
    mode_init: Annotated[
        str | None, typer.Option("--mode-init", metavar="NAME",
                                 help=f"Initial mode ({', '.join(MODE_LABELS)}; default: from the sign of T_m).")
    ] = None,
    step_rtol: Annotated[
        float, typer.Option("--step-rtol", metavar="R",
                            help="Allowed relative deviation of each time step from the gain file's sample time.")
    ] = DEFAULT_STEP_RTOL,
    log_format_name: Annotated[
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
    dbc: DbcOption = None,
    engine: EngineOption = "numpy",
    estimates_format_name: Annotated[
        str | None, typer.Option("--estimates-format", metavar="csv|parquet|auto",
                                 help="Format of the estimates: csv, parquet (needs pyarrow) or auto (parquet when "
                                      "pyarrow is installed, else csv); default csv for one log, auto for a fleet.")
    ] = None,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
) -> None:
    """Run the observer over a measurement log: write DIR/estimates.csv, print the estimated mode timeline.

    A fleet (a folder or glob as --log): one estimates file per log and fleet_summary.json/.csv in DIR.
    """
    from hybridcert.fleet import fleet_logs

    with _user_errors():
        start_mode = _mode_init(mode_init)
        engine_name = engine_choice(engine)
        if not (math.isfinite(step_rtol) and step_rtol >= 0):
            raise HybridcertInputError(f"--step-rtol must be a finite number >= 0 (got {step_rtol})")
        if out.exists() and not out.is_dir():
            raise HybridcertInputError(f"{out}: --out must be a folder")
        if scheduler is not None and workers is not None:
            raise HybridcertInputError("--workers applies to the process pool; with --scheduler the Dask cluster's "
                                       "workers run the logs (give one of the two)")
        options = ReadOptions(fmt=log_format_name, step_rtol=step_rtol, mapping_file=mapping_file,
                              maps=tuple(maps or ()), resample=resample, gap_steps=gap_steps, start_s=start_s,
                              end_s=end_s, databases=tuple(dbc or ()), separator=separator, decimal=decimal)
        fleet = fleet_logs(log_spec, exclude=out)
        fmt = estimates_format(estimates_format_name, "auto" if fleet is not None else "csv")
    if fleet is not None:
        base, logs = fleet
        _replay_fleet(gain_file, log_spec, base, logs, out, start_mode, engine_name, options, fmt, workers, scheduler)
        return
    _replay_one(gain_file, Path(log_spec), out, start_mode, engine_name, options, fmt)


def _replay_one(gain_file: Path, log_file: Path, out: Path, start_mode: str | None, engine_name: str,
                options: ReadOptions, fmt: str) -> None:
    """One log: DIR/estimates.csv (or .parquet), the timeline and the timings on stdout."""
    from hybridcert.observer.c_engine import CEngineError
    from hybridcert.observer.mdf import MdfMeasurementLog

    stdout = Console(highlight=False)
    name = estimates_file_name(fmt)
    with _user_errors():
        try:
            log_kind = log_format(log_file, options.fmt)
            started = time.perf_counter()
            gains = read_gain_document(gain_file)  # the schema checks sample_time_s > 0
            log = read_log(log_file, log_kind, gains.sample_time_s, options)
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
                write_estimates(stage(name), estimates, fmt)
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
        f"({_rate(n, run_s)}; engine {engine_used}), write {write_s:.2f} s; wrote {out / name}",
        markup=False, soft_wrap=True,
    )


def _number(value: Any, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def fleet_table(rows: list[dict[str, Any]], base: Path | None = None, max_rows: int = FLEET_TABLE_MAX_ROWS) -> Table:
    """The fleet summary as a Rich table, one row per log, named below ``base`` (more than ``max_rows`` logs: the
    first and last halves and every failed log, around rows that say how many are left out; fleet_summary.csv
    has them all)."""
    table = Table(title="fleet replay")
    for column, justify in (("log", "left"), ("status", "left"), (escape("duration [s]"), "right"),
                            ("samples", "right"), ("held", "right"), ("traverses", "right"),
                            (escape("traverse min / median / max [ms]"), "right"),
                            (escape("peak |T_hs^| [N m]"), "right"), ("switches", "right"), ("reason", "left")):
        table.add_column(column, justify=justify)  # type: ignore[arg-type]
    keep = set(range(len(rows))) if len(rows) <= max_rows else (
        set(range(max_rows // 2)) | set(range(len(rows) - max_rows // 2, len(rows)))
        | {k for k, row in enumerate(rows) if row["status"] != "ok"})
    left_out = 0
    for k, row in enumerate(rows):
        if k not in keep:
            left_out += 1
            continue
        if left_out:
            table.add_row("…", f"({left_out} logs not shown)", *[""] * 8)
            left_out = 0
        name = escape(os.path.relpath(row["file"], base) if base is not None else row["file"])
        if row["status"] != "ok":
            table.add_row(name, "[red]failed[/red]", *[""] * 7, escape(row["reason"]))
            continue
        spread = ("-" if not row["traverses"] else
                  " / ".join(_number(1e3 * row[key], ".1f") for key in
                             ("traverse_min_s", "traverse_median_s", "traverse_max_s")))
        table.add_row(name, "ok", _number(row["duration_s"], ".3f"), str(row["samples"]),
                      str(row["held_samples"]), str(row["traverses"]), spread,
                      _number(row["peak_abs_T_hs_hat_N_m"], ".1f"), str(row["identification_events"]), "")
    if left_out:
        table.add_row("…", f"({left_out} logs not shown)", *[""] * 8)
    return table


def _replay_fleet(gain_file: Path, log_spec: str, base: Path, logs: list[Path], out: Path, start_mode: str | None,
                  engine_name: str, options: ReadOptions, fmt: str, workers: int | None,
                  scheduler: str | None) -> None:
    """A fleet: every log on the executor, the estimates files and the summary in DIR; the table on stderr, a
    short text on stdout; exit code 1 if a log failed."""
    from hybridcert.executors import default_executor, describe_executor
    from hybridcert.fleet import FleetSettings, check_read_values, estimates_names, prepare_engine, run_fleet, warm_up
    from hybridcert.observer.c_engine import CEngineError

    stdout = Console(highlight=False)
    stderr = Console(stderr=True, highlight=False)
    if not stderr.is_terminal:
        stderr = Console(stderr=True, highlight=False, width=PIPED_TABLE_WIDTH)
    with _user_errors():
        try:
            check_read_values(options)
            if options.fmt != "auto":
                log_format(logs[0], options.fmt)  # the value itself; each log's own format is judged per log
            gains = read_gain_document(gain_file)
            key = secrets.token_hex(8)
            engine_used, note = prepare_engine(gains, engine_name, key)  # built here; workers load it from the cache
        except GainFileError as err:
            raise _fail(str(err), EXIT_BAD_INPUT) from None
        except CEngineError as err:
            raise _fail(f"--engine c: {err} (--engine numpy or auto runs without it)", EXIT_BAD_INPUT) from None
        pool_size = min(workers or os.cpu_count() or 1, len(logs))
        settings = FleetSettings(gains=gains, mode=start_mode, engine=engine_used, read=options,
                                 estimates_format=fmt, engine_note=note,
                                 threads=scheduler is None and pool_size == 1,  # else the cores are the workers'
                                 key=key)
        names = estimates_names(logs, base, fmt)
        warm_up()
        executor_text = describe_executor(pool_size if scheduler is None else None, scheduler)
        executor = default_executor(pool_size if scheduler is None else None, scheduler)
        context = {"gain_file": str(gain_file), "log": log_spec, "engine": engine_name, "executor": executor_text,
                   "estimates_format": fmt}
        try:
            with WorkProgress("replay", len(logs), unit="logs", console=stderr) as bar:
                def progress(done: int, total: int, row: dict[str, Any]) -> None:
                    bar.update(done, os.path.relpath(row["file"], base))

                result = run_fleet(settings, logs, names, out, executor, context=context, progress=progress)
        finally:
            executor.shutdown()
    _print_fleet(stdout, stderr, result, base, out, fmt, engine_used if note is None else note, executor_text)
    if result.failed:
        raise typer.Exit(EXIT_FAILURE)


def _print_fleet(stdout: Console, stderr: Console, result: FleetResult, base: Path, out: Path, fmt: str,
                 engine: str, executor: str) -> None:
    rows = list(result.rows)
    stderr.print(fleet_table(rows, base))
    ok = len(rows) - len(result.failed)
    hours = result.log_duration_s / 3600
    per_minute = hours / (result.wall_s / 60) if result.wall_s > 0 else math.inf
    stdout.print(f"fleet: {len(rows)} logs, {ok} ok, {len(result.failed)} failed; {hours:.3f} h of log "
                 f"({result.samples:,} samples) in {result.wall_s:.2f} s = {per_minute:.2f} h of log per minute; "
                 f"engine {engine}; {executor}", markup=False, soft_wrap=True)
    for row in result.failed:
        stdout.print(f"FAILED {row['file']}: {row['reason']}", markup=False, soft_wrap=True)
    stdout.print(f"wrote {ok} estimates files ({fmt}), {out / SUMMARY_JSON} and {out / SUMMARY_CSV}",
                 markup=False, soft_wrap=True)
