"""``hybridcert synthesize``: design the gains, certify them, write the gain file (registers itself on the app)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from hybridcert.base import HybridcertInputError
from hybridcert.cli import ParamsOption, _user_errors, app, certificate_table

SpecOption = Annotated[
    Path | None, typer.Option("--spec", metavar="FILE", help="Design spec YAML (partial; overrides the default).")
]


@app.command()
def synthesize(
    out: Annotated[Path, typer.Option("-o", "--out", metavar="FILE", help="The gain file to write (YAML).")],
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
) -> None:
    """Design detection and estimation gains (continuous and discrete), certify them, write the gain file."""
    from hybridcert.models.parameters import load_params

    stdout = Console(highlight=False)
    with _user_errors():
        for name, value in (("--delta-s", delta_s), ("--dwell-s", dwell_s), ("--sample-time-s", sample_time_s)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise HybridcertInputError(f"{name} must be a finite number > 0 (got {value})")
        params = load_params(params_file)
        from hybridcert.synthesis.gainfile import synthesize as run_synthesis
        from hybridcert.synthesis.gainfile import write_gain_file
        from hybridcert.synthesis.spec import load_spec

        spec = load_spec(spec_file, detection_delay_s=delta_s, min_dwell_s=dwell_s, sample_time_s=sample_time_s)
        if out.exists() and out.is_dir():
            raise HybridcertInputError(f"{out}: -o must be a file, not a folder")
        result = run_synthesis(params, spec, params_file=params_file, spec_file=spec_file)
        if result.failures:
            raise HybridcertInputError("spec infeasible: " + " | ".join(result.failures))
        write_gain_file(out, result.gains)
    gains = result.gains
    rows = [{"id": c.id, "lhs": c.lhs, "rhs": c.rhs, "margin": c.margin, "holds": c.holds}
            for c in gains.certificates]
    stdout.print(certificate_table(rows, f"certificates in {out}"))
    est = gains.estimation["discrete"]
    if est.note:
        stdout.print(f"warning: estimation gains (discrete): {est.note}", markup=False, soft_wrap=True)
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
