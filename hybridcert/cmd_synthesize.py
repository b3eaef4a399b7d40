"""``hybridcert synthesize``: design the gains, certify them, write the gain file (registers itself on the app).

With ``--params`` the spec is derived from the car (:mod:`hybridcert.synthesis.derive`) and ``--spec`` merges over
it; without ``--params`` the bundled car keeps the shipped default spec. ``--explain`` prints the table of what the
spec holds and where each value comes from, and writes nothing.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import ParamsOption, _user_errors, app, certificate_table, stderr_console
from hybridcert.options import SpecOption

SHOWN_KEYS = (("detection_delay_s", "s"), ("min_dwell_s", "s"), ("convergence_rate_per_s", "1/s"),
              ("load_rate_bound_N_m_per_s", "N m/s"))
_ADVICE = re.compile(r"(;|,) (a|or a) (longer|lower|shorter|larger|smaller) [^;|]*(certify|feasible|shortens it)$")


def _without_advice(text: str) -> str:
    """The synthesis's message without its generic advice (a list of levers, some of which change nothing); the
    computed levers replace it."""
    return _ADVICE.sub("", text.strip())


def _table(choices: list[Any], title: str) -> Table:
    table = Table(title=title, title_justify="left", show_lines=False)
    for col in ("spec key", "value", "from", "margin"):
        table.add_column(col)
    for c in choices:
        value = c.unit if isinstance(c.value, float) and c.unit in ("off", "least_gain") else (
            f"{c.value * 1e3:.4g} ms" if c.unit == "s" else f"{c.value:.4g} {c.unit}")
        table.add_row(c.key, value, c.source, c.margin)
    return table


def _given_table(spec: Any, source: str) -> list[Any]:
    from hybridcert.synthesis.derive import ENVELOPE_UNITS, Choice

    rows = [Choice(f"envelope.{k}", float(getattr(spec.envelope, k)), u, source, "-")
            for k, u in ENVELOPE_UNITS.items()]
    rows += [Choice(k, float(getattr(spec, k)), u, source, "-") for k, u in SHOWN_KEYS]
    return rows


@app.command()
def synthesize(
    out: Annotated[Path | None, typer.Option("-o", "--out", metavar="FILE",
                                             help="The gain file to write (YAML); not with --explain.")] = None,
    params_file: ParamsOption = None,
    spec_file: SpecOption = None,
    delta_s: Annotated[
        float | None, typer.Option("--delta-s", metavar="S", help="Detection delay Delta (overrides the spec).")
    ] = None,
    dwell_s: Annotated[
        float | None, typer.Option("--dwell-s", metavar="S", help="Minimum dwell time D (overrides the spec).")
    ] = None,
    sample_time_s: Annotated[
        float | None, typer.Option("--sample-time-s", metavar="S", help="Observer sample time (overrides the spec).")
    ] = None,
    explain: Annotated[bool, typer.Option("--explain", help="Print what the spec holds and where each value comes "
                                                            "from (derived from --params), write nothing.")] = False,
) -> None:
    """Design detection and estimation gains (continuous and discrete), certify them, write the gain file.

    With --params the spec is derived from the car (envelope, load-rate bound, Delta, D and the highest rate that
    certifies) and printed as a table; --spec merges over it.
    """
    from hybridcert.models.parameters import load_params

    stdout = Console(highlight=False)
    with _user_errors():
        for name, value in (("--delta-s", delta_s), ("--dwell-s", dwell_s), ("--sample-time-s", sample_time_s)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise HybridcertInputError(f"{name} must be a finite number > 0 (got {value})")
        if out is None and not explain:
            raise HybridcertInputError("-o FILE is required (or --explain, which writes nothing)")
        if out is not None and out.exists() and out.is_dir():
            raise HybridcertInputError(f"{out}: -o must be a file, not a folder")
        params = load_params(params_file)
        from hybridcert.synthesis.derive import certifies_as_asked, derive_spec, nearest_feasible
        from hybridcert.synthesis.gainfile import synthesize as run_synthesis
        from hybridcert.synthesis.gainfile import write_gain_file
        from hybridcert.synthesis.spec import load_spec, read_spec_overrides

        cli = {k: v for k, v in (("detection_delay_s", delta_s), ("min_dwell_s", dwell_s),
                                 ("sample_time_s", sample_time_s)) if v is not None}
        if params_file is not None:
            given = read_spec_overrides(spec_file)
            given.update(cli)
            source = f"--spec {spec_file}" if spec_file is not None else "command line"
            derived = derive_spec(params, given, given_source=source,
                                  files={"params_file": params_file, "spec_file": spec_file})
            spec, result, choices = derived.spec, derived.synthesis, list(derived.choices)
            title = f"spec derived from {params_file} (--spec and options override)"
        else:
            spec = load_spec(spec_file, detection_delay_s=delta_s, min_dwell_s=dwell_s, sample_time_s=sample_time_s)
            result = None
            choices = _given_table(spec, f"--spec {spec_file}" if spec_file else "shipped default spec")
            title = "spec (the bundled car: the shipped default spec; --params derives one from the car)"
        stdout.print(_table(choices, title))
        if explain:
            if result is not None and not certifies_as_asked(result):
                stdout.print("note: this spec does not certify as asked: "
                             + "; ".join(nearest_feasible(params, spec, result)), markup=False, soft_wrap=True)
            return
        if result is None or result.gains is None:
            result = run_synthesis(params, spec, params_file=params_file, spec_file=spec_file)
        if result.failures:
            levers = nearest_feasible(params, spec, result)
            raise HybridcertInputError("spec infeasible: " + " | ".join(_without_advice(f) for f in result.failures)
                                       + ("; nearest feasible: " + "; ".join(levers) if levers else ""))
        write_gain_file(out, result.gains)
    gains = result.gains
    rows = [{"id": c.id, "lhs": c.lhs, "rhs": c.rhs, "margin": c.margin, "holds": c.holds}
            for c in gains.certificates]
    stdout.print(certificate_table(rows, f"certificates in {out}"))
    est = gains.estimation["discrete"]
    if est.note:
        levers = nearest_feasible(params, spec, result)
        stdout.print(f"warning: estimation gains (discrete): {_without_advice(est.note)}"
                     + ("; nearest feasible: " + "; ".join(levers) if levers else ""), markup=False, soft_wrap=True)
    for warning in result.warnings:  # what the file is written without (the band): on stderr, one line each
        stderr_console().print(f"warning: {warning}", markup=False, soft_wrap=True)
    if est.method:
        schedule = f" with an entry schedule of {est.entry_samples} samples" if est.entry_samples else ""
        load = gains.runtime.load_schedule_N_m
        if load:
            schedule += f", the steady gain scheduled on |T_load^| over {load[0]:g}-{load[1]:g} N m"
        stdout.print(f"estimation gains (discrete): {est.method}{schedule}", markup=False, soft_wrap=True)
    dwell = next((c for c in gains.certificates if c.id == "dwell_time/discrete"), None)
    if dwell is not None:
        from hybridcert.synthesis.certify import cycle_claim, in_stay_claim, in_stay_decay

        stay = in_stay_decay("discrete", dwell.data["P"], dwell.data["blocks"])
        stdout.print(f"dwell time (discrete): {cycle_claim(dwell.lhs, dwell.rhs)} = "
                     f"{gains.spec.min_dwell_s * 1e3:g} ms; {in_stay_claim('discrete', stay, gains.sample_time_s)}",
                     markup=False, soft_wrap=True)
    stdout.print(f"synthesized {len(rows)} certificates in {result.wall_time_s:.2f} s; wrote {out}",
                 markup=False, soft_wrap=True)
