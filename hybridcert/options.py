"""The command line's shared grammar: every option that more than one command takes, declared once.

Each name is an ``Annotated`` type for a Typer command parameter; a command uses it as
``seed: SeedOption = 0``. The same option therefore has the same flag, short form, type, metavar, help text and
validation in every command. Validation that belongs to the option itself (a seed is >= 0, a duration finite and
> 0, at least one worker, the suffix of an output file) runs while the command line is parsed and ends the program
with one ``error: ...`` line on stderr and exit code 2, before any work is done.

The module imports Typer and the standard library only (it is loaded for every command). The grammar:

- inputs: ``GAINS.yaml`` (argument), ``--params FILE``, ``--scenario NAME``, ``--set KEY=VALUE`` (repeatable),
  ``--seed N``, ``--noise/--no-noise``, ``--duration-s S``;
- outputs: ``-o/--out``: a folder (``DIR``) for a command that writes several files; a file for a command that
  writes one (its suffix is checked);
- ``--workers W``: processes, at least 1;
- ``--engine numpy|c|auto``: what runs the observer (``replay`` and ``verify``);
- exit codes: :data:`EXIT_OK`, :data:`EXIT_FAILURE`, :data:`EXIT_BAD_INPUT` (:data:`EXIT_CODES_HELP`);
- machine-readable output (``--format json|yaml``, ``--json``) goes to stdout alone; human tables then go to
  stderr; progress and notes always go to stderr.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

EXIT_OK = 0
"""Exit code: the command did what it was asked and every guarantee or requirement it judged holds."""
EXIT_FAILURE = 1
"""Exit code: valid input, but a guarantee or requirement fails (a record does not hold, a certificate is violated,
a ``--require`` is not met), or the simulator could not continue."""
EXIT_BAD_INPUT = 2
"""Exit code: bad input (a missing or malformed file, an unknown key or scenario, an out-of-range value, bad option
syntax); one ``error:`` line on stderr and no output file."""

EXIT_CODES_HELP = ("Exit codes: 0 fine; 1 a guarantee or requirement fails (check, verify); 2 bad input (one "
                   "'error:' line on stderr, nothing written).")
"""The exit codes in one sentence (the top-level ``--help`` and the README say it)."""

ENGINE_NAMES = ("numpy", "c", "auto")
"""The values of ``--engine``: :data:`hybridcert.observer.c_engine.ENGINES`, for the option without importing the
observer (a test keeps the two equal)."""

SCENARIO_NAMES = ("sine", "tip-in", "tip-in-out", "tip-out")
"""The names of :data:`hybridcert.models.scenarios.SCENARIOS`, sorted, for help texts without importing the
scenarios (a test keeps the two equal)."""


def refuse(message: str) -> typer.Exit:
    """Print ``error: <message>`` as one line on stderr and return the exit (code 2) to raise."""
    typer.echo("error: " + " ".join(str(message).split()), err=True)
    return typer.Exit(EXIT_BAD_INPUT)


# ---------------------------------------------------------------------------------------------------------------
# validation while parsing


def _seed(value: int | None) -> int | None:
    if value is not None and value < 0:
        raise refuse(f"--seed must be a non-negative integer (got {value})")
    return value


def _duration(value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise refuse(f"--duration-s must be a finite number > 0 (got {value})")
    return value


def _workers(value: int | None) -> int | None:
    if value is not None and value < 1:
        raise refuse(f"--workers must be an integer >= 1 (got {value})")
    return value


def _engine(value: str | None) -> str | None:
    if value is None:
        return value
    normalised = value.strip().lower()
    if normalised not in ENGINE_NAMES:
        raise refuse(f"--engine: unknown value '{value}' (known: {', '.join(ENGINE_NAMES)})")
    return normalised


def _suffix_check(option: str, suffixes: tuple[str, ...], what: str):
    def check(value: Path | None) -> Path | None:
        if value is None:
            return value
        if value.suffix.lower() not in suffixes:
            raise refuse(f"{value}: {option} must be {what} ending in {' or '.join(suffixes)}"
                         f" (got {value.suffix or 'no suffix'})")
        if value.is_dir():
            raise refuse(f"{value}: {option} must be a file ({what}), not a folder")
        return value

    return check


# ---------------------------------------------------------------------------------------------------------------
# inputs

GainFileArgument = Annotated[Path, typer.Argument(metavar="GAINS.yaml", help="A gain file written by synthesize.")]
"""The gain file a command reads (positional)."""

PARAMS_HELP = ("Parameter YAML of the car (a partial file merges onto the bundled defaults); default: the gain "
               "file's own parameters when the command reads a gain file, else the bundled car.")
ParamsOption = Annotated[Path | None, typer.Option("--params", metavar="FILE", help=PARAMS_HELP)]

SCENARIO_HELP = f"Scenario to simulate: one of {', '.join(SCENARIO_NAMES)}."
ScenarioOption = Annotated[str, typer.Option("--scenario", metavar="NAME", help=SCENARIO_HELP)]
"""One scenario, required."""
ScenariosOption = Annotated[list[str] | None, typer.Option("--scenario", metavar="NAME", help=SCENARIO_HELP)]
"""Scenarios of a command that runs several (repeatable; the command says its default)."""

SET_HELP = ("Override a scenario setting (e.g. tip_in_time_s=1.2) or, with a dotted key, a parameter of the "
            "simulated car (e.g. driveline.gear_ratio=7.5); repeatable.")
SetOption = Annotated[list[str] | None, typer.Option("--set", metavar="KEY=VALUE", help=SET_HELP)]

SeedOption = Annotated[int, typer.Option("--seed", metavar="N", callback=_seed,
                                         help="Seed of the sensor noise (an integer >= 0).")]

NoiseOption = Annotated[bool, typer.Option("--noise/--no-noise", help="Sensor noise and quantisation.")]

DurationOption = Annotated[
    float | None, typer.Option("--duration-s", metavar="S", callback=_duration,
                               help="Simulated time in seconds (default: the scenario's).")
]

SpecOption = Annotated[
    Path | None, typer.Option("--spec", metavar="FILE",
                              help="Design spec YAML (partial: merges over the default spec, or in synthesize "
                                   "with --params over the spec derived from the car).")
]
"""A design spec file (``model`` and ``synthesize``)."""

DbcOption = Annotated[
    list[Path] | None, typer.Option("--dbc", metavar="FILE.dbc",
                                    help="Decode the CAN frames of a bus-logged MDF file with this DBC (repeatable).")
]

# ---------------------------------------------------------------------------------------------------------------
# outputs

OUT_DIR_HELP = "Output folder (created if missing; its files are written all or nothing)."
OutDirOption = Annotated[Path, typer.Option("-o", "--out", metavar="DIR", help=OUT_DIR_HELP)]
"""The output of a command that writes several files: a folder (the command's docstring names the files)."""

ReportOutOption = Annotated[
    Path, typer.Option("-o", "--out", metavar="FILE.html", callback=_suffix_check("-o/--out", (".html",),
                                                                                   "an HTML file"),
                       help="The HTML report to write (.html; report.md goes beside it).")
]

GainOutOption = Annotated[
    Path, typer.Option("-o", "--out", metavar="FILE.yaml", callback=_suffix_check("-o/--out", (".yaml", ".yml"),
                                                                                   "a YAML gain file"),
                       help="The gain file to write (.yaml or .yml).")
]
"""The output of ``synthesize`` (offered to its module: not yet used there)."""

# ---------------------------------------------------------------------------------------------------------------
# execution

SchedulerOption = Annotated[
    str | None, typer.Option("--scheduler", metavar="ADDRESS",
                             help="Run on the Dask cluster at ADDRESS instead of local worker processes (--workers).")
]

WorkersOption = Annotated[
    int | None, typer.Option("--workers", metavar="W", callback=_workers,
                             help="Worker processes, at least 1 (default: all cores).")
]

ENGINE_HELP = ("What runs the observer: numpy (the reference), c (the generated C step, compiled once per gain file "
               "and cached), auto (c where a compiler exists, else numpy).")
EngineOption = Annotated[str, typer.Option("--engine", metavar="numpy|c|auto", callback=_engine, help=ENGINE_HELP)]
"""What runs the observer (``replay``, ``verify`` and its Monte Carlo): the value normalised (lower case), an
unknown one refused; ``c`` without a compiler is the command's one ``error:`` line, exit code 2."""
