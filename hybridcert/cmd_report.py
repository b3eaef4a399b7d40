"""``hybridcert report``: one self-contained HTML report of a gain file, and a Markdown summary beside it.

The report shows the plant and its parameters, the spec, the structural analysis, the certificates with an
independent re-check, the verification of each scenario with figures in the spirit of the paper's Figs. 11-12, and
a Monte Carlo summary when a Monte Carlo folder is given (:mod:`certificates.report`). Without ``--verification``
the command runs the verifications itself (tip-out and sine by default), with sensor noise (seed 0) and, unless
``--no-nominal``, once more without noise.

The folders given must come from the same gain file: each ``verification.json``, ``monte_carlo.json`` and
``compare.json`` names its gain file by the SHA-256 of its bytes (``gain_file_sha256``), and a folder from another
gain file is refused (a folder written before that field existed is taken, with a note on stderr). A run whose
time series holds a non-finite sample (an observer that diverged) is refused too, naming the run and the sample.

What the folders do not hold is simulated again (:mod:`certificates.report.rerun`): each run's measured inputs
(torque command, motor torque, brake pressure), kept when the re-simulated T_hs truth equals the run's
``estimates.csv``, and each comparison's per-sample errors, kept when the re-run estimators' errors equal its
``compare.json``; otherwise the figure says why it is missing.

Exit codes: 0 when the report was written (whatever its verdicts say), 2 for bad input (one ``error:`` line, no
output file).
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import WorkProgress, _user_errors, app, simulation_inputs
from hybridcert.options import (
    DurationOption,
    GainFileArgument,
    NoiseOption,
    ParamsOption,
    ReportOutOption,
    ScenariosOption,
    SeedOption,
    SetOption,
)

if TYPE_CHECKING:
    from collections.abc import Iterable

    from hybridcert.certificates.check import CheckResult
    from hybridcert.certificates.report import Headline, MonteCarloData, Report, ScenarioData
    from hybridcert.certificates.verification.verify import VerificationResult
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.observer.gainfile import GainDocument

DEFAULT_SCENARIOS = ("tip-out", "sine")
"""Scenarios the report verifies itself when no ``--verification`` folder is given."""
REPORT_WORKERS = 2
"""At most this many processes run the comparisons again and draw the figures (one per core, up to it)."""
REPORT_TABLE_WIDTH = 160
"""Console width when the output is not a terminal (the summary table must not be cut)."""


def summary_table(headlines: Iterable[Headline], title: str) -> Table:
    """Per scenario: verdict counts, the headline errors and whether the mode sequence was identified exactly.

    Parameters
    ----------
    headlines
        :class:`certificates.report.Headline` entries, one per verification.
    title
        The table title.

    Returns
    -------
    rich.table.Table
    """
    from hybridcert.certificates.report import fmt_number, fmt_percent

    table = Table(title=title)
    columns = (("scenario", "left"), ("holds", "right"), ("violated", "right"), ("assumption\nnot met", "right"),
               ("not\njudged", "right"), ("T_hs max err\n(of peak)", "right"), ("T_hs rms\n[N m]", "right"),
               ("theta_b max\nerr [rad]", "right"), ("worst detection\ndelay", "right"), ("mode seq.\nexact", "center"))
    for name, justify in columns:
        table.add_column(escape(name), justify=justify)  # type: ignore[arg-type]
    for h in headlines:
        violated = h.counts["violated"]
        unmet = h.counts["assumption not met"]
        table.add_row(
            escape(h.title),
            f"[green]{h.counts['holds']}[/green]/{h.certified_total}",
            f"[bold red]{violated}[/bold red]" if violated else "0",
            f"[yellow]{unmet}[/yellow]" if unmet else "0",
            str(h.counts.get("not judged", 0)),
            fmt_percent(h.T_hs_max_error_fraction_of_peak),
            fmt_number(h.T_hs_rms_error_N_m),
            fmt_number(h.theta_b_max_error_rad),
            escape(h.worst_delay_text()),
            "[green]yes[/green]" if h.mode_sequence_exact else "[red]no[/red]",
        )
    return table


def _scenario_names(names: list[str] | None) -> list[str]:
    from hybridcert.models.scenarios import SCENARIOS

    chosen = list(names) if names else list(DEFAULT_SCENARIOS)
    for name in chosen:
        if name not in SCENARIOS:
            raise HybridcertInputError(f"--scenario: unknown scenario '{name}' (known: {', '.join(sorted(SCENARIOS))})")
    return chosen


@app.command(name="report")
def report_command(
    gain_file: GainFileArgument,
    out: ReportOutOption,
    verification: Annotated[
        list[Path] | None,
        typer.Option("--verification", metavar="DIR",
                     help="A folder written by 'hybridcert verify' (repeatable); default: run the scenarios here."),
    ] = None,
    monte_carlo: Annotated[
        Path | None,
        typer.Option("--monte-carlo", metavar="DIR", help="A folder written by 'hybridcert verify --monte-carlo N'."),
    ] = None,
    compare: Annotated[
        list[Path] | None,
        typer.Option("--compare", metavar="DIR", help="A folder written by 'hybridcert compare' (repeatable)."),
    ] = None,
    scenario_names: ScenariosOption = None,
    params_file: ParamsOption = None,
    settings: SetOption = None,
    seed: SeedOption = 0,
    noise: NoiseOption = True,
    nominal: Annotated[
        bool, typer.Option("--nominal/--no-nominal",
                           help="Without --verification: also run each scenario without sensor noise.")
    ] = True,
    duration_s: DurationOption = None,
) -> None:
    """Write a self-contained HTML report of a gain file (and report.md beside it); print a summary table.

    Without --verification the report verifies the scenarios itself (--scenario, repeatable; default: tip-out and
    sine) on the gain file's car (or --params/--set): with sensor noise (--seed; --no-noise leaves it out) and,
    unless --no-nominal, once more without noise.
    """
    from hybridcert.certificates.report import (
        load_compare_dir,
        load_monte_carlo_dir,
        load_verification_dir,
        rerun,
        scenario_from_result,
        write_report,
    )
    from hybridcert.junit import file_sha256

    stdout = Console(highlight=False)
    if not stdout.is_terminal:
        stdout = Console(highlight=False, width=REPORT_TABLE_WIDTH)
    with _user_errors():
        # all input is validated before anything runs or is written
        names = _checked_options(out, verification, scenario_names, duration_s)
        simulating = (params_file is not None or bool(settings) or not noise or not nominal)
        if verification and simulating:
            raise HybridcertInputError("--params, --set, --no-noise and --no-nominal apply only without "
                                       "--verification")
        if not noise and not nominal:
            raise HybridcertInputError("--no-noise with --no-nominal leaves no run to report")
        doc, checks = _read_and_check(gain_file)
        gain_sha = file_sha256(gain_file)
        mc = load_monte_carlo_dir(monte_carlo) if monte_carlo is not None else None
        comparisons = [load_compare_dir(folder) for folder in (compare or [])]
        if verification:
            scenarios = [load_verification_dir(folder) for folder in verification]
        else:
            scenarios = []
        _same_gain_file(gain_file, gain_sha, scenarios, mc, compare or [])
        n_runs = 0 if verification else len(names or []) * (int(noise) + int(nominal))
        first = n_runs + 1 if n_runs else 0  # the runs and the plant, when the report verifies itself
        with WorkProgress("report", first + 2 + len(comparisons), unit="steps") as progress:
            plants = rerun.Plants()
            own_car = []
            if not verification:
                results, params = _run_scenarios(doc, gain_file, names or [], seed, noise, nominal, duration_s,
                                                 params_file, settings, progress)
                scenarios = [scenario_from_result(r) for r in results]
                own_car = [("the simulated car", params)]
            for data in [*scenarios, *([mc.worst] if mc is not None and mc.worst is not None else [])]:
                _finite_series(data)
            workers = min(REPORT_WORKERS, os.cpu_count() or 1, len(comparisons) + len(scenarios) + int(mc is not None))
            with ProcessPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as pool:
                # the comparisons first (the longest jobs), while the inputs are simulated here
                tables = [pool.submit(_compare_job, table, doc) for table in comparisons] if pool else comparisons
                progress.update(first, "simulating the runs' inputs again (verification folders do not hold them)")
                scenarios = [rerun.measured_inputs(data, doc, plants, own_car) for data in scenarios]
                if mc is not None and mc.worst is not None:
                    mc = replace(mc, worst=rerun.measured_inputs(mc.worst, doc, plants))
                if pool is None:
                    for k, table in enumerate(comparisons, start=1):
                        progress.update(first + k, f"running the comparison {table['title']} again for its "
                                                   "error traces")
                        tables[k - 1] = _compare_job(table, doc, plants)
                done = first + 1 + len(comparisons)
                where = f" ({workers} processes)" if pool else ""
                progress.update(done - (len(comparisons) if pool else 0),
                                f"{'running the comparisons again, ' if pool and comparisons else ''}drawing the "
                                f"figures{where} and writing the report")
                report = _render(doc, gain_file, scenarios, checks, mc, tables, pool)
            html_path, md_path = write_report(out, report)
            progress.update(done + 1)
    _print_summary(stdout, gain_file, report, html_path, md_path)


def _compare_job(table: dict[str, Any], doc: GainDocument, plants: Any = None) -> dict[str, Any]:
    """One compare folder run again for its per-sample errors (:func:`certificates.report.rerun.comparison_traces`),
    with its figure drawn: a job of the report's process pool."""
    from hybridcert.certificates.report import rerun
    from hybridcert.certificates.report.sections import compare_figure

    traces, note = rerun.comparison_traces(table, doc, plants)
    done = {**table, "traces": traces, "traces_note": note}
    return {**done, "figure": compare_figure(done)}


def _same_gain_file(gain_file: Path, gain_sha: str, scenarios: list[ScenarioData], mc: MonteCarloData | None,
                    compare_dirs: list[Path]) -> None:
    """Refuse a folder written for another gain file (``gain_file_sha256`` differs); note one that names none.

    Raises
    ------
    ReportInputError
        One line naming the folder's file and the gain file.
    """
    from hybridcert.base import read_mapping
    from hybridcert.certificates.report import ReportInputError

    written: list[tuple[str, Any]] = [(str(Path(s.source) / "verification.json"), s.summary.get("gain_file_sha256"))
                                      for s in scenarios]
    if mc is not None:
        written.append((str(Path(mc.source) / "monte_carlo.json"), mc.summary.get("gain_file_sha256")))
        if mc.worst is not None:
            written.append((str(Path(mc.worst.source) / "verification.json"),
                            mc.worst.summary.get("gain_file_sha256")))
    for folder in compare_dirs:
        data = read_mapping(folder / "compare.json", "compare.json", ReportInputError)
        written.append((str(folder / "compare.json"), data.get("gain_file_sha256")))
    unnamed = []
    for path, sha in written:
        if sha is None:
            unnamed.append(path)
        elif sha != gain_sha:
            raise ReportInputError(f"{path} was written for another gain file than {gain_file} (gain_file_sha256 "
                                   f"{str(sha)[:12]}... there, {gain_sha[:12]}... here): re-run it with this gain "
                                   "file or report the gain file it was written for")
    if unnamed:
        Console(stderr=True, highlight=False).print(
            f"note: {', '.join(unnamed)} name no gain_file_sha256 (written by an older hybridcert or the Python API): "
            f"not checked against {gain_file}", markup=False, soft_wrap=True)


def _finite_series(data: ScenarioData) -> None:
    """Refuse a run with a non-finite sample in its time series (the figures cannot be drawn), naming the run, the
    column and the first such sample."""
    import numpy as np

    from hybridcert.certificates.report import ReportInputError

    t = np.asarray(data.series.get("t_s", []), dtype=float)
    first: tuple[int, str] | None = None
    for name, values in data.series.items():
        column = np.asarray(values)
        if column.dtype.kind not in "fiu":
            continue
        bad = np.flatnonzero(~np.isfinite(column.astype(float)))
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name)
    if first is not None:
        k, name = first
        when = f"t = {t[k]:.6g} s" if k < t.size and np.isfinite(t[k]) else "its time is not finite"
        value = np.asarray(data.series[name])[k]
        raise ReportInputError(f"{data.source} ({data.title}): {name} is {value} at sample {k} ({when}), the first "
                               "non-finite sample of the run (the observer diverged?): cannot plot it")


def _checked_options(out: Path, verification: list[Path] | None, scenario_names: list[str] | None,
                     duration_s: float | None) -> list[str] | None:
    """The scenarios to run (None with ``--verification``), once the options are known to fit together (the seed,
    the duration and the suffix of ``--out`` are checked while the command line is parsed).

    Raises
    ------
    HybridcertInputError
        ``--out`` is a folder or ends in ``.md``, ``--scenario`` or ``--duration-s`` is given with
        ``--verification``, or a scenario is unknown.
    """
    from hybridcert.certificates.report import markdown_path

    if out.exists() and out.is_dir():
        raise HybridcertInputError(f"{out}: --out must be a file (e.g. report.html), not a folder")
    if markdown_path(out) == out:
        raise HybridcertInputError(f"{out}: --out must not end in .md (the Markdown summary goes beside it)")
    if verification and (scenario_names or duration_s is not None):
        raise HybridcertInputError("--scenario and --duration-s apply only without --verification")
    return None if verification else _scenario_names(scenario_names)


def _read_and_check(gain_file: Path) -> tuple[GainDocument, list[CheckResult]]:
    """The typed gain document and the independent re-check of its certificates (a failing re-check is bad input).

    Raises
    ------
    HybridcertInputError
        The gain file is missing, not of the current schema or malformed (a ``GainFileError`` naming the field), or
        its certificates cannot be re-checked.
    """
    from hybridcert.certificates.check import check_gain_file
    from hybridcert.certificates.report import ReportInputError
    from hybridcert.observer.gainfile import read_gain_document

    doc = read_gain_document(gain_file)
    try:
        checks = check_gain_file(doc)
    except (KeyError, TypeError, IndexError, ValueError) as err:
        if isinstance(err, HybridcertInputError):
            raise
        raise ReportInputError(f"{gain_file}: cannot re-check the certificates ({err.__class__.__name__}: "
                               f"{err})") from None
    return doc, checks


def _render(doc: GainDocument, gain_file: Path, scenarios: list[ScenarioData], checks: list[CheckResult],
            mc: MonteCarloData | None, comparisons: list[Any], executor: Executor | None = None) -> Report:
    """:func:`certificates.report.build_report`, a malformed input (a missing key, a wrong type) as bad input."""
    from hybridcert.certificates.report import ReportInputError, build_report

    try:
        return build_report(doc, str(gain_file), scenarios, checks, mc, comparisons=comparisons, executor=executor)
    except (KeyError, TypeError, AttributeError, IndexError, ValueError) as err:
        if isinstance(err, HybridcertInputError):
            raise
        raise ReportInputError(f"cannot render the report: a malformed input ({err.__class__.__name__}: "
                               f"{err})") from None


def _print_summary(stdout: Console, gain_file: Path, report: Report, html_path: Path, md_path: Path) -> None:
    """The terminal summary: the table of headlines, the certificate counts, Monte Carlo, what was written."""
    stdout.print(summary_table(report.headlines, f"report on {gain_file}"))
    stdout.print(f"certificates: {report.n_hold} of {report.n_records} hold in the gain file; independent re-check: "
                 f"{report.n_check_hold} of {report.n_checks} hold", markup=False, soft_wrap=True)
    if report.monte_carlo is None:
        stdout.print("Monte Carlo: not run (give --monte-carlo DIR)", markup=False)
    else:
        m = report.monte_carlo
        stdout.print(f"Monte Carlo: {m['runs']} runs of {m['scenario']}, mode sequence exact in {m['exact']} of runs, "
                     f"{len(m['failed'])} failed", markup=False, soft_wrap=True)
    size_kb = html_path.stat().st_size / 1024
    stdout.print(f"wrote {html_path} ({size_kb:,.0f} KiB) and {md_path}", markup=False, soft_wrap=True)


def _run_scenarios(doc: GainDocument, gain_file: Path, names: list[str], seed: int, noise: bool, nominal: bool,
                   duration_s: float | None, params_file: Path | None = None,
                   settings: list[str] | None = None, progress: WorkProgress | None = None
                   ) -> tuple[list[VerificationResult], PowertrainParams]:
    """Verify each scenario on the gain file's own plant (or ``params_file``, with the ``--set`` overrides): with
    noise (``seed``) when ``noise``, then without when ``nominal``. Progress on stderr, one step per run. Returns
    the results and the simulated car's parameters."""
    from hybridcert.certificates.verification.verify import verify
    from hybridcert.models.parameters import load_params
    from hybridcert.models.plant import build_plant
    from hybridcert.models.scenarios import get_scenario

    if params_file is not None:
        base = load_params(params_file)
    else:
        base = load_params().with_overrides(doc.parameters.to_dict(), source=f"{gain_file}: parameters")
    params, overrides = simulation_inputs(base, settings, duration_s)
    scenarios = [get_scenario(name, **overrides) for name in names]
    runs = [(s, n) for s in scenarios for n in ((True,) if noise else ()) + ((False,) if nominal else ())]
    results = []
    step = progress.update if progress is not None else (lambda done, what="": None)
    step(0, "building the plant")
    plant = build_plant(params)
    for k, (scenario, with_noise) in enumerate(runs, start=1):
        what = f"noise seed {seed}" if with_noise else "no noise"
        step(k, f"verifying {scenario.name} ({what})")
        results.append(verify(doc, params, scenario, noise=with_noise, seed=seed, plant=plant))
    return results, params
