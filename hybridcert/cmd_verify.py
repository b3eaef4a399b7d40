"""``hybridcert verify``: simulate a scenario, run the gain file's observer on its sensor stream, and judge every
certificate by what it promises (:mod:`certificates.verification.verify`).

Exit codes: 1 when a certificate is ``violated``; 0 otherwise: ``assumption not met`` (the promise is not owed:
an assumption of the record, the re-check, or the plant's parameters failed) and ``not judged`` (the run cannot
tell) are shown and written but do not fail the run, so ``make demo`` goes on; the measured-only
distinguishability never fails a run. With ``--strict`` every certified record must be judged and hold: any
``assumption not met`` or ``not judged`` exits 1 as well (for a CI). 2 for bad input (one ``error:`` line). A Monte
Carlo exits 1 when any run has a ``violated`` record (with ``--strict``: any record of any run not ``holds``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import EXIT_FAILURE, SCENARIO_NAMES, _user_errors, app

if TYPE_CHECKING:
    from hybridcert.observer.gainfile import GainDocument

VERDICT_STYLE = {"holds": "green", "violated": "bold red", "assumption not met": "yellow", "not judged": "cyan"}
TABLE_WIDTH = 160
"""Console width when the output is not a terminal (certificate ids must not be cut)."""


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        return f"{value:.{digits}g}" if math.isfinite(value) else str(value)
    return str(value)


def verdict_table(result: Any, title: str) -> Table:
    """One row per verified entry: id, verdict, measured, bound, and the assumptions that were not met."""
    table = Table(title=title)
    for column, justify in (("certificate", "left"), ("verdict", "left"), ("measured", "right"),
                            ("bound", "right"), ("assumptions not met", "left")):
        table.add_column(column, justify=justify)  # type: ignore[arg-type]
    for c in result.certificates:
        style = VERDICT_STYLE.get(c.verdict, "default") if c.certified else "dim"  # measured only: never fails
        name = c.id if c.certified else f"{c.id} (measured)"
        failed = "; ".join(f"{a.name} {_fmt(a.measured)} vs {_fmt(a.bound)}" if a.measured is not None
                           else f"{a.name}: {a.how}" for a in c.failed_assumptions)
        table.add_row(escape(name), f"[{style}]{escape(c.verdict)}[/{style}]", _fmt(c.measured), _fmt(c.bound),
                      escape(failed))
    return table


def _ms(value: float | None) -> str:
    return "never" if value is None else f"{1e3 * value:.3f} ms"


def _delay(transition: dict[str, Any]) -> str:
    text = f"{transition['target']} {_ms(transition['identification_delay_s'])}"
    if transition.get("carried_over"):
        text += " (the estimate was already there: the previous stay was missed)"
    elif transition.get("early"):
        text += " (early)"
    return text


def metrics_lines(result: Any) -> list[str]:
    """The headline metrics as short lines of text."""
    m = result.metrics
    frac = m["T_hs_max_error_fraction_of_peak"]
    return [
        f"modes (true):      {' -> '.join(m['mode_sequence_true'])}",
        f"modes (estimated): {' -> '.join(m['mode_sequence_estimated'])}",
        "identification delays: " + (", ".join(_delay(t) for t in result.transitions) or "no transitions"),
        f"T_hs max error {_fmt(m['T_hs_max_error_N_m'])} N m = "
        f"{'-' if frac is None else f'{100 * frac:.3g} %'} of peak {_fmt(m['T_hs_peak_N_m'])} N m "
        f"(at {_fmt(m['T_hs_max_error_time_s'], 6)} s), rms {_fmt(m['T_hs_rms_error_N_m'])} N m; "
        f"theta_b max error {_fmt(m['theta_b_max_error_rad'])} rad "
        f"(outside the first {_fmt(result.options.startup_s)} s and {_fmt(1e3 * result.options.settle_s)} ms after "
        "each true transition)",
        "T_hs convergence to 2 % of peak: " + (_ms(m["convergence_time_s"]) if m["convergence_time_s"] is not None
                                               else "not within every stay")
        + " (per transition: " + (", ".join(_ms(c) for c in m["convergence_times_s"]) or "-") + ")",
    ]


@app.command(name="verify")
def verify_command(
    gain_file: Annotated[Path, typer.Argument(metavar="GAINS.yaml", help="A gain file written by synthesize.")],
    scenario_name: Annotated[
        str, typer.Option("--scenario", metavar="NAME", help=f"One of: {', '.join(SCENARIO_NAMES)}.")
    ],
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Folder for verification.json, estimates.csv.")],
    params_file: Annotated[
        Path | None,
        typer.Option("--params", metavar="FILE",
                     help="Plant parameters to simulate (partial files merge onto the defaults); default: the gain "
                          "file's own."),
    ] = None,
    noise: Annotated[bool, typer.Option("--noise/--no-noise", help="Sensor noise and quantisation.")] = True,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the sensor noise.")] = 0,
    duration_s: Annotated[
        float | None, typer.Option("--duration-s", metavar="S", help="Simulated time (default: the scenario's).")
    ] = None,
    settle_s: Annotated[
        float, typer.Option("--settle-s", metavar="S", help="Excluded from the T_hs metrics after each transition.")
    ] = 0.015,
    monte_carlo: Annotated[
        int | None, typer.Option("--monte-carlo", metavar="N",
                                 help="Run N perturbed plants with noise (seeded by --seed) instead of one.")
    ] = None,
    fraction: Annotated[
        float, typer.Option("--fraction", metavar="F", help="Monte Carlo: +-fraction of each perturbed parameter.")
    ] = 0.10,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", metavar="ADDRESS", help="Monte Carlo on a Dask cluster at ADDRESS.")
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", metavar="W", help="Monte Carlo: processes (default: all cores).")
    ] = None,
    strict: Annotated[
        bool, typer.Option("--strict", help="Exit 1 unless every certified record is judged and holds ('assumption "
                                            "not met' and 'not judged' fail too).")
    ] = False,
) -> None:
    """Simulate a scenario with the gain file's observer; print and write a verdict for every certificate."""
    from hybridcert.certificates.verification.verify import verify, write_verification
    from hybridcert.models.parameters import load_params
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.observer.gainfile import read_gain_document

    stdout = Console(highlight=False)
    if not stdout.is_terminal:
        stdout = Console(highlight=False, width=TABLE_WIDTH)
    with _user_errors():
        overrides: dict[str, float] = {}
        if duration_s is not None:
            if not (math.isfinite(duration_s) and duration_s > 0):
                raise HybridcertInputError(f"--duration-s must be a finite number > 0 (got {duration_s})")
            overrides["duration_s"] = duration_s
        if seed < 0:
            raise HybridcertInputError(f"--seed must be a non-negative integer (got {seed})")
        if not (math.isfinite(settle_s) and settle_s >= 0):
            raise HybridcertInputError(f"--settle-s must be a finite number >= 0 (got {settle_s})")
        if out.exists() and not out.is_dir():
            raise HybridcertInputError(f"{out}: --out must be a folder")
        scenario = get_scenario(scenario_name, **overrides)
        doc = read_gain_document(gain_file)
        if params_file is not None:
            params = load_params(params_file)
        else:
            params = load_params().with_overrides(doc.parameters.to_dict(), source=f"{gain_file}: parameters")
        if monte_carlo is not None:
            if monte_carlo < 1:
                raise HybridcertInputError(f"--monte-carlo must be a positive integer (got {monte_carlo})")
            if not (0 <= fraction < 1):
                raise HybridcertInputError(f"--fraction must be in [0, 1) (got {fraction})")
            failed = _monte_carlo(stdout, doc, params, scenario, monte_carlo, seed, fraction, noise, scheduler, workers,
                                  out, overrides, strict)
            if failed:
                raise typer.Exit(EXIT_FAILURE)
            return
        result = verify(doc, params, scenario, noise=noise, seed=seed, settle_s=settle_s)
        write_verification(out, result)

    noise_text = f"noise seed {seed}" if noise else "no noise"
    stdout.print(verdict_table(result, f"verify {gain_file} on {scenario.name} ({noise_text})"))
    for line in metrics_lines(result):
        stdout.print(line, markup=False, soft_wrap=True)
    pre = result.preconditions
    if not result.parameters_match:
        diffs = pre.get("plant_parameter_differences") or []
        stdout.print("note: the simulated plant's parameters differ from the gain file's ("
                     + ", ".join(d["name"] for d in diffs) + "): every certified record is 'assumption not met'",
                     markup=False, soft_wrap=True)
    for f in pre.get("global_failures") or []:
        stdout.print(f"ASSUMPTION NOT MET (all records) {f['id']}: {f['note']}", markup=False, soft_wrap=True)
    for f in pre.get("record_failures") or []:
        stdout.print(f"ASSUMPTION NOT MET {f['id']}: its re-check fails: {f['note']}", markup=False, soft_wrap=True)
    counts = result.verdict_counts()
    stdout.print(f"{counts['holds']} hold, {counts['violated']} violated, {counts['assumption not met']} with an "
                 f"assumption not met, {counts['not judged']} not judged; {len(result.not_verified)} records not "
                 f"simulated (see not_verified); wrote {out}",
                 markup=False, soft_wrap=True)
    for c in result.violated:
        stdout.print(f"VIOLATED {c.id}: {c.note}", markup=False, soft_wrap=True)
    if result.violated:
        raise typer.Exit(EXIT_FAILURE)
    if strict and not result.passed_strict:
        stdout.print(f"--strict: {len(result.unsettled)} certified records not judged and held: "
                     + ", ".join(f"{c.id} ({c.verdict})" for c in result.unsettled), markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAILURE)


def _monte_carlo(stdout: Console, doc: GainDocument, params: Any, scenario: Any, n: int, seed: int, fraction: float,
                 noise: bool, scheduler: str | None, workers: int | None, out: Path,
                 settings: dict[str, float], strict: bool = False) -> bool:
    """Run the Monte Carlo, write DIR/monte_carlo.json and the worst run (verification + parameters to replay).

    Returns True when the command must exit 1: a run with a ``violated`` record (``strict``: any record of any run
    not ``holds``).
    """
    import json

    import yaml
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from hybridcert.base import atomic_write
    from hybridcert.certificates.verification.montecarlo import default_executor, monte_carlo
    from hybridcert.certificates.verification.verify import verify, write_verification

    executor = default_executor(workers, scheduler)
    import time

    started = time.perf_counter()
    with Progress(TextColumn("Monte Carlo"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("runs", total=n)
        try:
            result = monte_carlo(doc, params, scenario.name, n, seed=seed, fraction=fraction, noise=noise,
                                 scenario_settings=settings, executor=executor,
                                 progress=lambda done, total: bar.update(task, completed=done))
        finally:
            executor.shutdown()
    wall = time.perf_counter() - started
    summary = result.to_dict()
    summary["wall_time_s"] = wall
    summary["executor"] = f"dask at {scheduler}" if scheduler else f"process pool ({workers or 'all'} workers)"
    worst = result.worst
    if worst:
        worst_params = params.with_overrides(worst["overrides"], source="worst run")
        replay = verify(doc, worst_params, scenario, noise=noise, seed=worst["noise_seed"])
        write_verification(out / "worst_run", replay)
        with atomic_write(out / "worst_run" / "parameters.yaml") as handle:
            yaml.safe_dump(worst_params.to_dict(), handle, sort_keys=False)
    with atomic_write(out / "monte_carlo.json") as handle:
        json.dump(summary, handle, indent=2, default=float)
    p = result.percentiles
    table = Table(title=f"Monte Carlo: {n} runs of {scenario.name}, +-{fraction:.0%} parameters, "
                        f"{'noise' if noise else 'no noise'}, seed {seed}")
    for column in ("metric", "p5", "p50", "p95", "max"):
        table.add_column(column, justify="left" if column == "metric" else "right")
    for key in ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m", "theta_b_max_error_rad",
                "convergence_time_s", "detection_delay_s"):
        row = p[key]
        table.add_row(key, *(_fmt(row[c]) for c in ("p5", "p50", "p95", "max")))
    stdout.print(table)
    from hybridcert.certificates.verification.verify import VERDICTS

    counts = Table(title="verdicts over the runs (measured: what the measurement alone said, before the plant's "
                         "parameters and the re-check were taken into account)")
    for column in ("certificate", *VERDICTS, "measured: holds", "measured: violated", "measured: not judged"):
        counts.add_column(column)
    for cid, c in sorted(result.verdict_counts.items()):
        m = result.measured_verdict_counts.get(cid, {})
        counts.add_row(escape(cid), *(str(c.get(v, 0)) for v in VERDICTS),
                       *(str(m.get(v, 0)) for v in ("holds", "violated", "not judged")))
    stdout.print(counts)
    stdout.print(
        f"mode sequence exact in {p['mode_sequence_exact_fraction']['value']:.1%} of runs; "
        f"{p['never_identified_transitions']['count']} transitions never identified; wrong contact side after a "
        f"traverse: {result.wrong_side_after_settled_traverse} samples; {len(result.failed_runs)} runs failed; "
        f"{wall:.1f} s wall; worst run #{worst.get('index')} in {out / 'worst_run'}; wrote {out / 'monte_carlo.json'}",
        markup=False, soft_wrap=True)
    certified = [cid for cid in result.verdict_counts if not cid.startswith("distinguishability/")]
    bad = ("violated",) if not strict else ("violated", "assumption not met", "not judged")
    return any(result.verdict_counts[cid].get(v, 0) for cid in certified for v in bad)
