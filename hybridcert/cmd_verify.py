"""``hybridcert verify``: simulate a scenario, run the gain file's observer on its sensor stream, and judge every
certificate by what it promises (:mod:`certificates.verification.verify`).

Exit codes: 1 when a certificate is ``violated`` or a ``--require`` is not met; 0 otherwise: ``assumption not met``
(the promise is not owed: an assumption of the record, the re-check, or the plant's parameters failed) and ``not
judged`` (the run cannot tell) are shown and written but do not fail the run, so ``make demo`` goes on; the
measured-only distinguishability never fails a run. With ``--strict`` every certified record must be judged and
hold: any ``assumption not met`` or ``not judged`` exits 1 as well (for a CI). 2 for bad input (one ``error:``
line). A Monte Carlo exits 1 when any run has a ``violated`` record, misses a ``--require`` or cannot be
completed (with ``--strict``: any record of any run not ``holds``).

``--require KEY=VALUE`` (repeatable) sets targets on what the run measured, judged by
:mod:`hybridcert.certificates.verification.requirements` on the verification document; ``verification.json``
gets their ``requirements`` list, and its ``passed`` (and ``passed_strict``) hold only when every requirement is
met (``certificates_passed`` keeps the certificates' own verdict). Every output names the gain file it judged by
the SHA-256 of its bytes (``gain_file_sha256``), which ``report`` checks.

``--engine`` chooses what runs the observer, as in ``replay``: ``numpy`` (the reference, the default), ``c`` (the
generated C step, :mod:`hybridcert.observer.c_engine`: compiled once per gain file and cached; in a Monte Carlo
compiled before any run and loaded by every worker from the cache; no compiler is an ``error:`` line and exit code
2) or ``auto`` (C where it can be built, else numpy, saying why). ``verification.json`` and ``monte_carlo.json``
record it (``engine``: ``numpy`` or ``c``; ``engine_note``: why ``auto`` ran numpy).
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
from hybridcert.cli import (
    EXIT_BAD_INPUT,
    EXIT_FAILURE,
    WorkProgress,
    _fail,
    _user_errors,
    app,
    simulation_inputs,
    staged_outputs,
)
from hybridcert.options import (
    DurationOption,
    EngineOption,
    GainFileArgument,
    NoiseOption,
    OutDirOption,
    ParamsOption,
    ScenarioOption,
    SchedulerOption,
    SeedOption,
    SetOption,
    WorkersOption,
)

if TYPE_CHECKING:
    from hybridcert.certificates.verification.requirements import Requirement, RequirementResult
    from hybridcert.observer.gainfile import GainDocument

REQUIRE_HELP = ("A requirement on the run (repeatable): T_hs_error=2% (max |T_hs^ - T_hs| of peak |T_hs|; or 5Nm), "
                "mode_sequence=exact, identification_delay=10ms (or =spec: the gain file's Delta), "
                "certificates=hold|strict. Exit 1 when one is not met.")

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
    gain_file: GainFileArgument,
    scenario_name: ScenarioOption,
    out: OutDirOption,
    params_file: ParamsOption = None,
    settings: SetOption = None,
    noise: NoiseOption = True,
    seed: SeedOption = 0,
    duration_s: DurationOption = None,
    require: Annotated[list[str] | None, typer.Option("--require", metavar="KEY=VALUE", help=REQUIRE_HELP)] = None,
    settle_s: Annotated[
        float, typer.Option("--settle-s", metavar="S", help="Excluded from the T_hs metrics after each transition.")
    ] = 0.015,
    monte_carlo: Annotated[
        int | None, typer.Option("--monte-carlo", metavar="N",
                                 help="Run N perturbed plants with noise (seeded by --seed) instead of one.")
    ] = None,
    fraction: Annotated[
        float | None, typer.Option("--fraction", metavar="F",
                                   help="Monte Carlo: +-fraction of each of the twelve perturbed parameters instead of "
                                        "the gain file's parameter box (default: the box; +-10 % without one).")
    ] = None,
    outside: Annotated[
        float | None, typer.Option("--outside", metavar="F",
                                   help="Monte Carlo: a share F of the runs with one random parameter 1.5 "
                                        "half-widths beyond its interval (outside the box; default: none).")
    ] = None,
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
    engine: EngineOption = "numpy",
    strict: Annotated[
        bool, typer.Option("--strict", help="Exit 1 unless every certified record is judged and holds ('assumption "
                                            "not met' and 'not judged' fail too).")
    ] = False,
) -> None:
    """Simulate a scenario with the gain file's observer; print and write a verdict for every certificate.

    Writes verification.json and estimates.csv to DIR (with --monte-carlo: monte_carlo.json and worst_run/).
    """
    from hybridcert.certificates.verification.requirements import all_met, evaluate_all, parse_requirements
    from hybridcert.certificates.verification.verify import verify
    from hybridcert.junit import file_sha256
    from hybridcert.models.parameters import load_params
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.observer.c_engine import CEngineError, choose_engine
    from hybridcert.observer.gainfile import read_gain_document

    stdout = Console(highlight=False)
    if not stdout.is_terminal:
        stdout = Console(highlight=False, width=TABLE_WIDTH)
    with _user_errors():
        if not (math.isfinite(settle_s) and settle_s >= 0):
            raise HybridcertInputError(f"--settle-s must be a finite number >= 0 (got {settle_s})")
        if out.exists() and not out.is_dir():
            raise HybridcertInputError(f"{out}: --out must be a folder")
        doc = read_gain_document(gain_file)
        gain_sha = file_sha256(gain_file)
        requirements = parse_requirements(require or [], doc.spec.detection_delay_s)
        if params_file is not None:
            base = load_params(params_file)
        else:
            base = load_params().with_overrides(doc.parameters.to_dict(), source=f"{gain_file}: parameters")
        params, overrides = simulation_inputs(base, settings, duration_s)
        scenario = get_scenario(scenario_name, **overrides)
        try:
            choose_engine(doc, engine)  # before any work: built (or compiled into the cache) once, here
        except CEngineError as err:
            raise _fail(f"--engine c: {err} (--engine numpy or auto runs without it)", EXIT_BAD_INPUT) from None
        if monte_carlo is not None:
            if monte_carlo < 1:
                raise HybridcertInputError(f"--monte-carlo must be a positive integer (got {monte_carlo})")
            if fraction is not None and not (0 <= fraction < 1):
                raise HybridcertInputError(f"--fraction must be in [0, 1) (got {fraction})")
            if outside is not None and not (math.isfinite(outside) and 0 <= outside <= 1):
                raise HybridcertInputError(f"--outside must be in [0, 1] (got {outside})")
            if any(r.key == "T_hs_error" and r.unit == "N m" for r in requirements):
                raise HybridcertInputError("--require T_hs_error in N m: a Monte Carlo records the error as a "
                                           "percentage of the peak per run (give e.g. T_hs_error=2%)")
            scenario_settings = {k: v for k, v in overrides.items()}
            failed = _monte_carlo(stdout, doc, params, scenario, monte_carlo, seed, fraction, noise, scheduler, workers,
                                  out, scenario_settings, strict, requirements, gain_sha, outside or 0.0, engine)
            if failed:
                raise typer.Exit(EXIT_FAILURE)
            return
        result = verify(doc, params, scenario, noise=noise, seed=seed, settle_s=settle_s, engine=engine)
        document = verification_document(result, gain_sha)
        judged = evaluate_all(requirements, document)
        add_requirements(document, judged)
        write_verification_folder(out, document, result.series)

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
    if engine != "numpy":
        stdout.print(engine_line(result.engine, result.engine_note), markup=False, soft_wrap=True)
    for c in result.violated:
        stdout.print(f"VIOLATED {c.id}: {c.note}", markup=False, soft_wrap=True)
    if judged:
        stdout.print(requirements_table(judged, "requirements"))
        for r in judged:
            if not r.met:
                stdout.print(f"REQUIREMENT NOT MET {r.requirement.label}: {r.note}", markup=False, soft_wrap=True)
    if result.violated or not all_met(judged):
        raise typer.Exit(EXIT_FAILURE)
    if strict and not result.passed_strict:
        stdout.print(f"--strict: {len(result.unsettled)} certified records not judged and held: "
                     + ", ".join(f"{c.id} ({c.verdict})" for c in result.unsettled), markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAILURE)


def engine_line(engine: str, note: str | None) -> str:
    """What ran the observer, in a few words: ``observer engine: c (the generated C step)``, or numpy and why."""
    return f"observer engine: {note or engine + (' (the generated C step)' if engine == 'c' else '')}"


def verification_document(result: Any, gain_sha256: str) -> dict[str, Any]:
    """``verification.json``'s content: the result's document and the SHA-256 of the gain file's bytes."""
    document = result.to_dict()
    document["gain_file_sha256"] = gain_sha256
    return document


def add_requirements(document: dict[str, Any], judged: list[RequirementResult]) -> None:
    """Record the judged requirements in the document: ``requirements``, and ``passed``/``passed_strict`` only
    when every one is met (``certificates_passed`` keeps the certificates' own verdict)."""
    met = all(r.met for r in judged)
    document["certificates_passed"] = document["passed"]
    document["requirements"] = [r.to_dict() for r in judged]
    document["requirements_met"] = met
    document["passed"] = bool(document["passed"] and met)
    document["passed_strict"] = bool(document["passed_strict"] and met)


def write_verification_folder(out: Path, document: dict[str, Any], series: dict[str, Any]) -> None:
    """``verification.json`` (``document``) and ``estimates.csv`` (``series``) in ``out``: both or neither."""
    import json

    from hybridcert.certificates.verification.verify import estimates_csv_text

    json_text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    csv_text = estimates_csv_text(series)
    with staged_outputs(out) as stage:
        stage("verification.json").write_text(json_text, encoding="utf-8")
        stage("estimates.csv").write_text(csv_text, encoding="utf-8")


def requirements_table(judged: list[RequirementResult], title: str) -> Table:
    """One row per requirement: the requirement, what was measured, the verdict and why."""
    table = Table(title=title)
    for column, justify in (("requirement", "left"), ("measured", "right"), ("verdict", "left"), ("why", "left")):
        table.add_column(column, justify=justify)  # type: ignore[arg-type]
    for r in judged:
        verdict = "[green]met[/green]" if r.met else "[bold red]NOT MET[/bold red]"
        table.add_row(escape(r.requirement.label), escape(r.measured_text), verdict, escape(r.note))
    return table


def _percent(count: int, total: int) -> str:
    return f"{100 * count / total:.1f} %" if total else "-"


def run_document(run: dict[str, Any]) -> dict[str, Any]:
    """A Monte Carlo run's summary (``per_run`` entry) in the shape the requirements read: its metrics, mode
    sequences, identification delays and verdicts."""
    delays = run.get("detection_delays_s") or []
    return {
        "metrics": {**(run.get("metrics") or {}), "mode_sequence_true": run.get("mode_sequence_true"),
                    "mode_sequence_estimated": run.get("mode_sequence_estimated")},
        "transitions": [{"identification_delay_s": d, "target": "?", "time_s": float("nan")} for d in delays],
        "certificates": [{"id": cid, "verdict": v, "certified": not cid.startswith("distinguishability/"),
                          "assumptions": [{"name": n, "holds": False}
                                          for n in (run.get("assumptions_not_met") or {}).get(cid, [])]}
                         for cid, v in (run.get("verdicts") or {}).items()],
    }


def _monte_carlo(stdout: Console, doc: GainDocument, params: Any, scenario: Any, n: int, seed: int,
                 fraction: float | None, noise: bool, scheduler: str | None, workers: int | None, out: Path,
                 settings: dict[str, float], strict: bool = False, requirements: list[Requirement] | None = None,
                 gain_sha256: str | None = None, outside: float = 0.0, engine: str = "numpy") -> bool:
    """Run the Monte Carlo, write DIR/monte_carlo.json and the worst run (verification + parameters to replay),
    every observer run by ``engine``.

    Returns True when the command must exit 1: a run with a ``violated`` record, a requirement not met, or a run
    that could not be completed (``strict``: any record of any run not ``holds``).
    """
    import json
    import time

    import yaml

    from hybridcert.base import atomic_write
    from hybridcert.certificates.verification.montecarlo import default_executor, draw_intervals, draw_runs, monte_carlo
    from hybridcert.certificates.verification.requirements import evaluate_all
    from hybridcert.certificates.verification.verify import VERDICTS, verify

    requirements = list(requirements or [])
    intervals, _ = draw_intervals(doc, params, fraction)
    draw_runs(params, 1, fraction, seed, intervals=intervals, outside=outside)  # bad input before any work
    executor = default_executor(workers, scheduler)
    started = time.perf_counter()
    with WorkProgress("Monte Carlo", n, unit="runs") as bar:
        try:
            result = monte_carlo(doc, params, scenario.name, n, seed=seed, fraction=fraction, noise=noise,
                                 scenario_settings=settings, executor=executor,
                                 progress=lambda done, total: bar.update(done), outside=outside, engine=engine)
        finally:
            executor.shutdown()
    wall = time.perf_counter() - started
    summary = result.to_dict()
    summary["gain_file_sha256"] = gain_sha256
    summary["wall_time_s"] = wall
    summary["executor"] = f"dask at {scheduler}" if scheduler else f"process pool ({workers or 'all'} workers)"
    ok_runs = [r for r in summary["per_run"] if "error" not in r]
    # which assumption was not met, in how many runs (for at least one certified record of the run)
    unmet: dict[str, int] = {}
    for r in ok_runs:
        for name in sorted({a for names in (r.get("assumptions_not_met") or {}).values() for a in names}):
            unmet[name] = unmet.get(name, 0) + 1
    summary["assumptions_not_met_runs"] = dict(sorted(unmet.items(), key=lambda kv: (-kv[1], kv[0])))
    req_rows = []
    if requirements:
        met_counts = [0] * len(requirements)
        for r in ok_runs:
            judged = evaluate_all(requirements, run_document(r))
            r["requirements"] = [{"key": j.requirement.key, "required": j.requirement.text, "met": j.met,
                                  "measured_text": j.measured_text} for j in judged]
            r["requirements_met"] = all(j.met for j in judged)
            for k, j in enumerate(judged):
                met_counts[k] += int(j.met)
        for req, met in zip(requirements, met_counts, strict=True):
            req_rows.append({"requirement": req.label, "runs_met": met, "runs": len(ok_runs),
                             "fraction_met": met / len(ok_runs) if ok_runs else None})
        summary["requirements"] = req_rows
    worst = result.worst
    if worst:
        worst_params = params.with_overrides(worst["overrides"], source="worst run")
        replay = verify(doc, worst_params, scenario, noise=noise, seed=worst["noise_seed"], engine=engine)
        document = verification_document(replay, gain_sha256 or "")
        add_requirements(document, evaluate_all(requirements, document))
        write_verification_folder(out / "worst_run", document, replay.series)
        with atomic_write(out / "worst_run" / "parameters.yaml") as handle:
            yaml.safe_dump(worst_params.to_dict(), handle, sort_keys=False)
    with atomic_write(out / "monte_carlo.json") as handle:
        json.dump(summary, handle, indent=2, default=float)
    p = result.percentiles
    drawn = result.draw.get("source", "")
    beyond = f", {outside:.0%} of the runs beyond it" if outside else ""
    table = Table(title=f"Monte Carlo: {n} runs of {scenario.name}, parameters in {drawn}{beyond}, "
                        f"{'noise' if noise else 'no noise'}, seed {seed}")
    for column in ("metric", "p5", "p50", "p95", "max"):
        table.add_column(column, justify="left" if column == "metric" else "right")
    for key, label, scale in (("T_hs_max_error_fraction_of_peak", "T_hs max error [% of peak]", 100.0),
                              ("T_hs_rms_error_N_m", "T_hs rms error [N m]", 1.0),
                              ("theta_b_max_error_rad", "theta_b max error [rad]", 1.0),
                              ("convergence_time_s", "T_hs convergence [ms]", 1e3),
                              ("detection_delay_s", "identification delay [ms]", 1e3),
                              ("J_m_nominal_error", "|J_m file / plant - 1| [%]", 100.0),
                              ("J_m_estimate_error_after_first_update", "|J_m^ / J_m - 1| after 1 traverse [%]",
                               100.0),
                              ("J_m_estimate_error_final", "|J_m^ / J_m - 1| at the end [%]", 100.0)):
        if key not in p:
            continue
        row = p[key]
        table.add_row(escape(label), *(_fmt(None if row[c] is None else scale * row[c]) for c in
                                       ("p5", "p50", "p95", "max")))
    stdout.print(table)
    n_ok = len(ok_runs)
    counts = Table(title=f"verdicts over the {n_ok} completed runs, % of runs (measured: what the measurement alone "
                         "said, before the plant's parameters and the re-check were taken into account)")
    counts.add_column("certificate", no_wrap=True)
    for column in (*VERDICTS, "measured: holds", "measured: violated", "measured: not judged"):
        counts.add_column(column, justify="right")
    for cid, c in sorted(result.verdict_counts.items()):
        m = result.measured_verdict_counts.get(cid, {})
        counts.add_row(escape(cid), *(_percent(c.get(v, 0), n_ok) for v in VERDICTS),
                       *(_percent(m.get(v, 0), n_ok) for v in ("holds", "violated", "not judged")))
    stdout.print(counts)
    if unmet:
        shares = ", ".join(f"{name} {_percent(k, n_ok)}" for name, k in summary["assumptions_not_met_runs"].items())
        stdout.print(f"assumptions not met (share of runs in which a certified record had it): {shares} (per run "
                     "and record: per_run[].assumptions_not_met in monte_carlo.json)", markup=False, soft_wrap=True)
    box = result.box
    if box:
        def _group(label: str) -> str:
            g = box[label]
            pct = g["T_hs_max_error_fraction_of_peak"]
            err = ("-" if pct["p50"] is None else
                   f"T_hs error p50 {100 * pct['p50']:.3g} %, p95 {100 * pct['p95']:.3g} %")
            tot = g["verdict_totals"]
            unmet = g["assumptions_not_met_runs"].get("plant_parameters_in_box", 0)
            return (f"{err}; verdicts " + ", ".join(f"{v} {tot.get(v, 0)}" for v in VERDICTS)
                    + f"; plant_parameters_in_box not met in {unmet}")

        names = ", ".join(f"{k} {v}" for k, v in box["outside_parameters"].items()) or "-"
        stdout.print(f"parameter box of the gain file: {box['runs_inside']} of {n_ok} runs inside "
                     f"({_group('inside')}); {box['runs_outside']} outside ({_group('outside')}; parameters "
                     f"outside: {names}); per run: "
                     "per_run[].inside_box, outside_parameters in monte_carlo.json", markup=False, soft_wrap=True)
    exact = p["mode_sequence_exact_fraction"]["value"]
    stdout.print(
        f"mode sequence exact in {'-' if exact is None else f'{100 * exact:.1f} %'} of runs; "
        f"{p['never_identified_transitions']['count']} transitions never identified; wrong contact side after a "
        f"traverse: {result.wrong_side_after_settled_traverse} samples; {len(result.failed_runs)} runs failed; "
        f"{wall:.1f} s wall; worst run #{worst.get('index')} in {out / 'worst_run'}; wrote {out / 'monte_carlo.json'}",
        markup=False, soft_wrap=True)
    if engine != "numpy":
        stdout.print(engine_line(result.engine, result.engine_note) + " in every run", markup=False,
                     soft_wrap=True)
    band = result.error_band
    if band:
        bt, cov = band["bounds"]["T_hs_error_N_m"], band["coverage"]
        ratio = "-" if bt["ratio"] is None else f"{bt['ratio']:.1f}"
        std_in = "-" if cov["std3_fraction_inside"] is None else f"{100 * cov['std3_fraction_inside']:.2f} %"
        stdout.print(
            f"T_hs error band: certified {bt['certified']:.4g} N m against the worst error {bt['measured_max']:.4g} "
            f"N m of {band['runs']} runs (ratio {ratio}); {cov['runs_all_inside']} of {band['runs']} runs entirely "
            f"inside the band; 3 std: {std_in} of the samples inside, median 3 std "
            f"{_fmt(cov['std3_median_N_m'])} N m against the 99.7th percentile of |error| "
            f"{_fmt(cov['abs_error_p99_7_N_m'])} N m ({'calibrated' if cov['std3_calibrated'] else 'not calibrated'})",
            markup=False, soft_wrap=True)
        rb = band.get("robust")
        if rb:
            rbt = rb["bounds"]["T_hs_error_N_m"]
            verdicts = ", ".join(f"{k} {v}" for k, v in sorted(rb["verdicts"].items()))
            r_ratio = "-" if rbt["ratio"] is None else f"{rbt['ratio']:.1f}"
            stdout.print(
                f"T_hs error band over the parameter box: certified {rbt['certified']:.4g} N m against the worst error "
                f"{rbt['measured_max']:.4g} N m of {rb['runs']} runs (ratio {r_ratio}); {rb['runs_all_inside']} of "
                f"{rb['runs']} runs entirely inside it; {rb['runs_inside_box']} runs "
                f"inside the box; error_band/robust: {verdicts}", markup=False, soft_wrap=True)
    if req_rows:
        rt = Table(title="requirements over the runs")
        for column, justify in (("requirement", "left"), ("runs met", "right"), ("share", "right")):
            rt.add_column(column, justify=justify)  # type: ignore[arg-type]
        for row in req_rows:
            style = "green" if row["runs_met"] == row["runs"] else "bold red"
            rt.add_row(escape(row["requirement"]), f"{row['runs_met']} of {row['runs']}",
                       f"[{style}]{_percent(row['runs_met'], row['runs'])}[/{style}]")
        stdout.print(rt)
    certified = [cid for cid in result.verdict_counts if not cid.startswith("distinguishability/")]
    bad = ("violated",) if not strict else ("violated", "assumption not met", "not judged")
    missed = any(row["runs_met"] < row["runs"] for row in req_rows)
    if result.failed_runs:  # a run that could not be completed is a failure, never a pass
        first = result.failed_runs[0]
        stdout.print(f"FAILED RUNS {len(result.failed_runs)} of {n}: run #{first['index']} (noise seed "
                     f"{first['noise_seed']}): {first['error']}", markup=False, soft_wrap=True)
    return missed or bool(result.failed_runs) or any(result.verdict_counts[cid].get(v, 0) for cid in certified
                                                     for v in bad)
