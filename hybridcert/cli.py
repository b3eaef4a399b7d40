"""The ``hybridcert`` command line (docs/design.md §6): thin wiring of the packages, Typer for arguments, Rich for
output.

Bad input (a missing or malformed file, an unknown key or scenario, an out-of-range value, bad option syntax) ends
the program with exactly one line ``error: <message>`` on stderr and exit code 2, and leaves no output file. The
options several commands share are declared once, in :mod:`hybridcert.options`.

What a command does not need is not imported. Typer, the shared options and the commands kept in their own
modules are loaded when :data:`app`, the Typer program, is first used (:func:`_commands`: the command modules
register themselves on it); Rich only where a table or a progress bar is drawn. A plain ``hybridcert check
GAINS.yaml [--params FILE] [--json] [--junit FILE.xml]`` runs the command's function without the Typer program
(:func:`main`): Typer converts every parameter through a pydantic adapter, about a quarter of a second that a
check does not need. Any other form of ``check`` (``--help``, an unknown option, a path Typer would refuse) goes
through Typer as before, with the same output and exit code.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Annotated, Any

import yaml  # the base layer reads YAML too: no cost of its own

from hybridcert.base import HybridcertInputError, file_mode, missing_folders, remove_folders
from hybridcert.models.errors import ScenarioError, SimulationError

if TYPE_CHECKING:
    import typer
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from hybridcert.models.mode_models import ModeModel
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.models.simulate import SimulationResult
    from hybridcert.options import (
        DurationOption,
        GainFileArgument,
        NoiseOption,
        OutDirOption,
        ParamsOption,
        ScenarioOption,
        SeedOption,
        SetOption,
        SpecOption,
    )

# Everything past PyYAML and the base layer is imported where it is used: Typer and the shared options with the
# Typer program (_commands), Rich, pydantic (models.parameters), the scenarios, CasADi (models.plant,
# models.simulate), cvxpy (synthesis), matplotlib and the other commands' modules. A plain `hybridcert check`
# needs numpy and PyYAML alone (and Rich for its table).

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILURE", "SCENARIO_NAMES", "ParamsOption", "app", "main"]

_OPTION_NAMES = ("EXIT_BAD_INPUT", "EXIT_CODES_HELP", "EXIT_FAILURE", "SCENARIO_NAMES", "DurationOption",
                 "GainFileArgument", "NoiseOption", "OutDirOption", "ParamsOption", "ScenarioOption", "SeedOption",
                 "SetOption", "SpecOption")
"""The names of :mod:`hybridcert.options` this module offers (and its commands' signatures use), read from there on
first use (it imports Typer)."""

EXIT_BAD_INPUT: int
EXIT_FAILURE: int
SCENARIO_NAMES: tuple[str, ...]

PROGRESS_AFTER_S = 0.5
"""Wall time after which a running simulation shows a progress bar (on a terminal only)."""

TIMELINE_MAX_ROWS = 40
"""Mode stays printed by ``simulate`` before the table elides the middle."""

FORMATS = ("json", "yaml")
COORDINATE_CHOICES = ("paper", "observer", "both")
"""``--coordinates``: one of :data:`models.mode_models.COORDINATES`, or both."""


def _group_class() -> type:
    """The program's command group (a ``TyperGroup``; Typer is imported here, with the program)."""
    from typer.core import TyperGroup

    class _Group(TyperGroup):
        """The program's command group: flags are shown without a ``<bool>`` type in every ``--help``.

        Typer (0.29) prints the type of a flag (``--strict <bool>``, ``--help <bool>``) although a flag takes no
        value; every command's flags, and its ``--help``, get an empty metavar when the command is looked up.
        """

        def get_command(self, ctx: Any, cmd_name: str) -> Any:
            command = super().get_command(ctx, cmd_name)
            if command is not None:
                _flags_without_type(command, ctx)
            return command

        def get_help_option(self, ctx: Any) -> Any:
            for param in self.params:
                if getattr(param, "is_flag", False) and param.metavar is None:
                    param.metavar = ""
            option = super().get_help_option(ctx)
            if option is not None:
                option.metavar = ""
            return option

    return _Group


def _flags_without_type(command: Any, ctx: Any) -> None:
    for param in command.params:
        if getattr(param, "is_flag", False) and param.metavar is None:
            param.metavar = ""
    option = command.get_help_option(ctx)
    if option is not None:
        option.metavar = ""


# ---------------------------------------------------------------------------------------------------------------
# errors


def _fail(message: str, code: int) -> typer.Exit:
    """Print ``error: <message>`` as one line on stderr and return the exit to raise."""
    import typer

    one_line = " ".join(str(message).split())
    typer.echo(f"error: {one_line}", err=True)
    return typer.Exit(code)


@contextlib.contextmanager
def _user_errors() -> Iterator[None]:
    """Turn domain errors into one stderr line and an exit code (no traceback)."""
    try:
        yield
    except HybridcertInputError as err:
        from hybridcert.options import EXIT_BAD_INPUT

        raise _fail(str(err), EXIT_BAD_INPUT) from None
    except SimulationError as err:
        from hybridcert.options import EXIT_FAILURE

        raise _fail(f"simulation failed: {err}", EXIT_FAILURE) from None


def _choice(value: str, choices: Sequence[str], option: str) -> str:
    """``value`` if it is one of ``choices`` (case-insensitive), else a one-line input error."""
    normalised = value.strip().lower()
    if normalised not in choices:
        raise HybridcertInputError(f"{option}: unknown value '{value}' (known: {', '.join(choices)})")
    return normalised


# ---------------------------------------------------------------------------------------------------------------
# output formats


class _Dumper(yaml.SafeDumper):
    """YAML dumper that writes matrix rows and name lists on one line each."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in data)
    words = all(isinstance(v, str) and v and not any(c.isspace() for c in v) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=bool(data) and (numbers or words))


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(tuple, lambda dumper, data: _represent_list(dumper, list(data)))


def render_document(document: dict[str, Any], fmt: str) -> str:
    """``document`` as JSON (strict: no NaN) or YAML text."""
    if fmt == "json":
        return json.dumps(document, indent=2, allow_nan=False) + "\n"
    return yaml.dump(document, Dumper=_Dumper, sort_keys=False, width=4096, allow_unicode=True)


def _mode_model_dict(model: ModeModel) -> dict[str, Any]:
    return {
        **model.matrices(),
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "disturbance_names": list(model.disturbance_names),
        "output_names": list(model.output_names),
    }


def model_document(params: PowertrainParams, coordinates: Sequence[str],
                   tyre_speed_m_s: float | None = None) -> dict[str, Any]:
    """Resolved parameters, the automaton and every mode's matrices in ``coordinates``, as plain data.

    Parameters
    ----------
    params
        The resolved parameter set.
    coordinates
        Any of :data:`models.mode_models.COORDINATES`, in the order to print them.

    Returns
    -------
    dict
        Keys ``parameters``, ``parameters_sha256``, ``automaton`` and ``modes``
        (``modes[<mode label>][<coordinates>]`` holds ``A, B, C, F`` and the state, input, disturbance and output
        names). Further sections (e.g. a structural analysis) are added as new top-level keys.
    """
    from hybridcert.models.automaton import MODES, describe_automaton
    from hybridcert.models.mode_models import mode_models  # python-control: imported only for this command

    models = {c: mode_models(params, c, tyre_speed_m_s=tyre_speed_m_s if c == "observer" else None)
              for c in coordinates}
    return {
        "observer_load_model": ("constant" if tyre_speed_m_s is None
                                else {"tyre_linearisation_speed_m_s": tyre_speed_m_s}),
        "parameters": params.to_dict(),
        "parameters_sha256": params.content_hash(),
        "automaton": describe_automaton(),
        "modes": {mode.label: {c: _mode_model_dict(models[c][mode]) for c in coordinates} for mode in MODES},
    }


# ---------------------------------------------------------------------------------------------------------------
# simulate helpers


def parse_settings(items: Sequence[str]) -> dict[str, float]:
    """``key=value`` strings (``--set``) as a mapping of float scenario settings (dotted keys refused)."""
    settings, overrides = split_settings(items)
    if overrides:
        raise ScenarioError(f"--set {next(iter(overrides))}: a parameter override is not accepted here")
    return settings


def split_settings(items: Sequence[str]) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """``--set KEY=VALUE`` strings as (scenario settings, parameter overrides).

    A key without a dot is a scenario setting (``tip_in_time_s=1.2``); ``group.key=value`` overrides a parameter of
    the simulated car (``driveline.gear_ratio=7.5``), as a nested mapping for
    :meth:`~hybridcert.models.parameters.PowertrainParams.with_overrides`. Values are numbers.

    Raises
    ------
    ScenarioError
        An item is not ``key=value``, a value is not a number, or a dotted key is not ``group.key``.
    """
    settings: dict[str, float] = {}
    overrides: dict[str, dict[str, float]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(f"--set '{item}': expected key=value (e.g. tip_in_time_s=1.2 or "
                                "driveline.gear_ratio=7.5)")
        try:
            number = float(value)
        except ValueError:
            raise ScenarioError(f"--set {key}: value must be a number (got '{value.strip()}')") from None
        if "." in key:
            group, _, name = key.partition(".")
            if not group or not name or "." in name:
                raise ScenarioError(f"--set {key}: a parameter is named group.key (e.g. driveline.gear_ratio)")
            overrides.setdefault(group, {})[name] = number
        else:
            settings[key] = number
    return settings, overrides


def simulation_inputs(params: PowertrainParams, settings: Sequence[str] | None, duration_s: float | None
                      ) -> tuple[PowertrainParams, dict[str, float]]:
    """The simulated car and the scenario settings of a simulating command's ``--set`` and ``--duration-s``.

    ``params`` is the car before the ``--set`` parameter overrides (from ``--params`` or the gain file); the
    returned settings hold ``duration_s`` when it is given.
    """
    scenario_settings, overrides = split_settings(settings or [])
    if duration_s is not None:
        scenario_settings["duration_s"] = duration_s
    if overrides:
        params = params.with_overrides(overrides, source="--set")
    return params, scenario_settings


class WorkProgress:
    """Progress of counted work on stderr (Monte Carlo runs, a report's verifications).

    On a terminal a transient Rich bar; otherwise (piped, captured, a CI log) one plain line each time another
    ~10 % of the work is done (``<label>: <done>/<total> <unit> (<percent> %), <elapsed> s``), so that a long
    run is never silent. Use as a context manager and call :meth:`update` with the count done.
    """

    def __init__(self, label: str, total: int, unit: str = "runs", console: Console | None = None,
                 step_fraction: float = 0.1) -> None:
        from rich.console import Console

        self.label = label
        self.total = max(int(total), 1)
        self.unit = unit
        self.console = console or Console(stderr=True, highlight=False)
        self.step_fraction = step_fraction
        self._started = time.perf_counter()
        self._progress: Progress | None = None
        self._task: Any = None
        self._printed_steps = 0

    def __enter__(self) -> WorkProgress:
        if self.console.is_terminal:
            from rich.markup import escape
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn(escape(self.label)), BarColumn(), MofNCompleteColumn(),
                                      TextColumn("{task.description}"), TimeElapsedColumn(),
                                      console=self.console, transient=True)
            self._progress.start()
            self._task = self._progress.add_task("", total=self.total)
        return self

    def update(self, done: int, what: str = "") -> None:
        """``done`` of the total are finished; ``what`` names the step under way (on the bar, and after the count
        on a printed line)."""
        if self._progress is not None:
            from rich.markup import escape

            self._progress.update(self._task, completed=done, description=escape(what))
            return
        steps = math.floor(done / self.total / self.step_fraction + 1e-9)
        if steps > self._printed_steps:
            self._printed_steps = steps
            elapsed = time.perf_counter() - self._started
            self.console.print(f"{self.label}: {done}/{self.total} {self.unit} ({100 * done / self.total:.0f} %), "
                               f"{elapsed:.1f} s" + (f"; {what}" if what else ""), markup=False, soft_wrap=True)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()


class SimulationProgress:
    """``progress`` callback of :func:`models.simulate.simulate`: a transient Rich bar for long runs.

    The bar appears only on a terminal and only once the run has taken ``show_after_s`` of wall time, so short
    runs and redirected output show nothing.
    """

    def __init__(self, console: Console, total_s: float, show_after_s: float = PROGRESS_AFTER_S) -> None:
        self.console = console
        self.total_s = total_s
        self.show_after_s = show_after_s
        self._started = time.perf_counter()
        self._progress: Progress | None = None
        self._task: Any = None

    def __call__(self, t_sim_s: float) -> None:
        if not self.console.is_terminal:
            return
        if self._progress is None:
            if time.perf_counter() - self._started < self.show_after_s:
                return
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("simulating"), BarColumn(), TextColumn("{task.completed:.2f} / {task.total:.2f} s"),
                TimeElapsedColumn(), console=self.console, transient=True,
            )
            self._progress.start()
            self._task = self._progress.add_task("simulate", total=self.total_s)
        self._progress.update(self._task, completed=float(t_sim_s))

    def __enter__(self) -> SimulationProgress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()


@contextlib.contextmanager
def staged_outputs(out_dir: Path) -> Iterator[Any]:
    """All-or-nothing output files in ``out_dir``.

    Yields ``stage(name) -> Path``: a temporary path in ``out_dir`` to write ``name`` to. When the block ends
    without error every staged file is renamed to its name; on any error the temporaries are removed, and so are
    the folders this created, so nothing is left that was not there before.
    """
    staged: dict[str, Path] = {}
    done = False
    created = missing_folders(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)

        def stage(name: str) -> Path:
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".staged", dir=out_dir)
            os.close(fd)
            staged[name] = Path(tmp)
            return staged[name]

        yield stage
        mode = file_mode()
        for tmp in staged.values():
            os.chmod(tmp, mode)  # temporaries are created 0600; results are ordinary files
        for name, tmp in staged.items():
            os.replace(tmp, out_dir / name)
        done = True
    except OSError as err:
        raise HybridcertInputError(f"{out_dir}: cannot write output ({err.strerror or err})") from None
    finally:
        if not done:
            for tmp in staged.values():
                with contextlib.suppress(OSError):
                    tmp.unlink()
            remove_folders(created)


def timeline_table(result: SimulationResult, max_rows: int = TIMELINE_MAX_ROWS) -> Table:
    """The plant's mode timeline as a Rich table (start, end, duration in ms, mode).

    With more than ``max_rows`` stays, the first and last ``max_rows // 2`` are shown around one row that says how
    many are left out (trajectory.csv has them all).
    """
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="mode timeline")
    table.add_column(escape("start [s]"), justify="right")
    table.add_column(escape("end [s]"), justify="right")
    table.add_column(escape("duration [ms]"), justify="right")
    table.add_column("mode")
    stays = result.mode_timeline()
    head, tail = (stays, []) if len(stays) <= max_rows else (stays[: max_rows // 2], stays[-(max_rows // 2):])
    for start_s, end_s, mode in head:
        table.add_row(f"{start_s:.6f}", f"{end_s:.6f}", f"{1e3 * (end_s - start_s):.3f}", mode.label)
    if tail:
        table.add_row("…", "…", "…", f"({len(stays) - len(head) - len(tail)} stays not shown)")
    for start_s, end_s, mode in tail:
        table.add_row(f"{start_s:.6f}", f"{end_s:.6f}", f"{1e3 * (end_s - start_s):.3f}", mode.label)
    return table


# ---------------------------------------------------------------------------------------------------------------
# commands


def _version(value: bool) -> None:
    import typer

    if value:
        # read from the installed metadata, not hybridcert.__version__: an editable install made before
        # hybridcert/__init__.py existed maps the package as a namespace, which never runs __init__.py
        from importlib import metadata

        try:
            version = metadata.version("hybridcert")
        except metadata.PackageNotFoundError:
            version = "0+unknown"
        typer.echo(f"hybridcert {version}")
        raise typer.Exit()


def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Certified hybrid-state observers for EV powertrains with gear backlash and flexible half-shafts."""


def stdout_console(width: int | None = None) -> Console:
    """The console for a command's human output on stdout (``width`` when stdout is not a terminal)."""
    from rich.console import Console

    console = Console(highlight=False)
    if width is not None and not console.is_terminal:
        console = Console(highlight=False, width=width)
    return console


def stderr_console(width: int | None = None) -> Console:
    """The console for human tables beside a machine-readable stdout, and for notes and progress."""
    from rich.console import Console

    console = Console(stderr=True, highlight=False)
    if width is not None and not console.is_terminal:
        console = Console(stderr=True, highlight=False, width=width)
    return console


def model(
    params_file: ParamsOption = None,
    fmt: Annotated[
        str | None, typer.Option("--format", metavar="json|yaml",
                                 help="Print the document in this format (default: yaml; with --analysis the "
                                      "table alone unless a format is given, the table then on stderr).")
    ] = None,
    schema: Annotated[bool, typer.Option("--schema", help="Print the JSON Schema of the parameter file.")] = False,
    coordinates: Annotated[
        str, typer.Option("--coordinates", metavar="paper|observer|both", help="Coordinate sets to print.")
    ] = "both",
    analysis: Annotated[
        bool, typer.Option("--analysis", help="Add the structural analysis (PBH, Kalman, mode pairs, scaling).")
    ] = False,
    spec_file: SpecOption = None,
) -> None:
    """Print the resolved parameters, the automaton and every mode's matrices (A, B, C, F).

    The observer coordinates use the load model of the design spec (--spec; default spec: the tyre linearised at
    40 km/h).

    With --analysis: the table of the structural analysis (PBH per mode); with --analysis --format json|yaml the
    whole document with its analysis on stdout and the table on stderr.
    """
    import typer

    from hybridcert.models.parameters import load_params, params_json_schema

    with _user_errors():
        if schema:
            typer.echo(json.dumps(params_json_schema(), indent=2))
            return
        document_wanted = fmt is not None or not analysis
        fmt = _choice(fmt or "yaml", FORMATS, "--format")
        chosen = _choice(coordinates, COORDINATE_CHOICES, "--coordinates")
        coords = ("paper", "observer") if chosen == "both" else (chosen,)
        params = load_params(params_file)
        from hybridcert.synthesis.spec import load_spec

        tyre_speed = load_spec(spec_file).tyre_speed_m_s
        document = model_document(params, coords, tyre_speed)
        if analysis:
            from rich.markup import escape
            from rich.table import Table

            from hybridcert.synthesis.structure import analyse

            result = analyse(params, coordinates=coords, tyre_speed_m_s=tyre_speed)
            document["analysis"] = result.to_dict()
            summary = Table(title="structural analysis (PBH per mode)")
            for column in ("mode", "coordinates", "rank", "observable", "detectable", "unobservable"):
                summary.add_column(column)
            for row in result.summary_rows():
                summary.add_row(*(escape(str(row[c])) for c in ("mode", "coordinates", "rank", "observable",
                                                                 "detectable", "unobservable")))
            if not document_wanted:
                stdout_console(140).print(summary)
                return
            stderr_console(140).print(summary)
        text = render_document(document, fmt)
    typer.echo(text, nl=False)


def simulate_command(
    scenario_name: ScenarioOption,
    out: OutDirOption,
    params_file: ParamsOption = None,
    duration_s: DurationOption = None,
    seed: SeedOption = 0,
    noise: NoiseOption = True,
    settings: SetOption = None,
) -> None:
    """Simulate a scenario: write trajectory.csv, measurements.csv and trajectory.png to DIR."""
    from rich.console import Console

    from hybridcert.models.parameters import load_params
    from hybridcert.models.scenarios import get_scenario

    stdout = Console(highlight=False)
    with _user_errors():
        params, overrides = simulation_inputs(load_params(params_file), settings, duration_s)
        scenario = get_scenario(scenario_name, **overrides)
        if out.exists() and not out.is_dir():
            raise HybridcertInputError(f"{out}: --out must be a folder")

        from hybridcert.models.plant import build_plant
        from hybridcert.models.sensors import measure
        from hybridcert.models.simulate import simulate
        from hybridcert.models.trajectory_io import write_measurements_csv, write_trajectory_csv

        plant = build_plant(params)
        started = time.perf_counter()
        with SimulationProgress(Console(stderr=True), scenario.duration_s) as progress:
            result = simulate(plant, scenario, progress=progress)
        wall_s = time.perf_counter() - started
        measurements = measure(result, params.sensors, seed=seed, noise=noise)

        from hybridcert.certificates.report.figures import figure_png_bytes, trajectory_figure  # matplotlib only here

        figure = trajectory_figure(result, params.driveline.backlash_half_gap_rad, params.driveline.gear_ratio,
                                   title=scenario.name)
        png = figure_png_bytes(figure)

        with staged_outputs(out) as stage:
            write_trajectory_csv(stage("trajectory.csv"), result, params.sensors.sample_time_s)
            write_measurements_csv(stage("measurements.csv"), measurements)
            stage("trajectory.png").write_bytes(png)

    stdout.print(timeline_table(result))
    noise_text = f"noise seed {seed}" if noise else "no noise"
    stdout.print(
        f"{scenario.name}: simulated {float(result.t_s[-1]):.3f} s in {wall_s:.2f} s wall time "
        f"({len(result.switches)} switches, {noise_text}); wrote {out}",
        markup=False, soft_wrap=True,
    )


def certificate_table(rows: Sequence[dict[str, Any]], title: str) -> Table:
    """Certificates with lhs, rhs, margin and verdict (rows: id, lhs, rhs, margin, holds)."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=title, show_lines=False)
    for column, justify in (("certificate", "left"), ("lhs", "right"), ("rhs", "right"), ("margin", "right"),
                            ("holds", "center")):
        table.add_column(column, justify=justify)  # type: ignore[arg-type]
    for r in rows:
        verdict = "[green]yes[/green]" if r["holds"] else "[red]NO[/red]"
        table.add_row(escape(str(r["id"])), f"{r['lhs']:.6g}", f"{r['rhs']:.6g}", f"{r['margin']:.4g}", verdict)
    return table


def check(
    gain_file: GainFileArgument,
    params_file: ParamsOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
    junit: Annotated[
        Path | None, typer.Option("--junit", metavar="FILE.xml",
                                  help="Also write the results as JUnit XML: one test case per record and per "
                                       "consistency check, a failure naming its inequality with lhs, rhs, margin.")
    ] = None,
) -> None:
    """Recheck every certificate from its stored matrices (numpy only). Exit 0 if all hold, 1 if any fails.

    With --params the models and runtime constants are checked against that car instead of the gain file's own
    parameters: a CI job turns red when the car no longer matches the gains.
    """
    from hybridcert.certificates.check import check_gain_file
    from hybridcert.observer.gainfile import read_gain_document

    with _user_errors():
        if junit is not None and (junit.is_dir() or junit.suffix.lower() != ".xml"):
            raise HybridcertInputError(f"{junit}: --junit must be a file ending in .xml")
        doc = read_gain_document(gain_file)
        if params_file is not None:
            from hybridcert.models.parameters import load_params  # pydantic: only to read a parameter file

            override = load_params(params_file).to_dict()
        else:
            override = None
        results = check_gain_file(doc, override)
        if junit is not None:
            from hybridcert.junit import write_check_junit

            write_check_junit(junit, gain_file, doc, results, params_file)
    rows = [r.to_dict() for r in results]
    failed = [r for r in results if not r.holds]
    if as_json:  # what typer.echo writes (one line, flushed), without importing Typer
        print(json.dumps({"gain_file": str(gain_file), "all_hold": not failed, "results": rows}, indent=2),
              flush=True)
    else:
        from rich.console import Console

        stdout = Console(highlight=False)
        stdout.print(certificate_table(rows, f"check {gain_file}"))
        for r in failed:
            stdout.print(f"FAILED {r.id}: {r.note}", markup=False, soft_wrap=True)
        stdout.print(f"{len(results) - len(failed)} of {len(results)} hold", markup=False)
    if failed:
        import typer

        from hybridcert.options import EXIT_FAILURE

        raise typer.Exit(EXIT_FAILURE)


# ---------------------------------------------------------------------------------------------------------------
# the program


_CHECK_FLAGS = {"--json": "as_json"}
_CHECK_OPTIONS = {"--params": "params_file", "--junit": "junit"}


def _plain_check(argv: Sequence[str]) -> dict[str, Any] | None:
    """The arguments of :func:`check` when ``argv`` (after the program name) is a plain ``check`` command line
    Typer would take as given: ``check GAINS.yaml`` with at most one each of ``--params FILE``, ``--json``,
    ``--junit FILE.xml`` (``--opt=value`` too), in any order, every path non-empty and readable if it exists
    (Typer's checks of a path). None for anything else (``--help``, another option, ``--``, a second argument, a
    repeated option), which then goes through Typer."""
    if not argv or argv[0] != "check":
        return None
    out: dict[str, Any] = {}
    positional: list[str] = []
    rest = list(argv[1:])
    while rest:
        token = rest.pop(0)
        name, eq, value = token.partition("=")
        if token in _CHECK_FLAGS:
            key = _CHECK_FLAGS[token]
            if key in out:
                return None
            out[key] = True
        elif name in _CHECK_OPTIONS:
            key = _CHECK_OPTIONS[name]
            if key in out:
                return None
            if not eq:
                if not rest:
                    return None
                value = rest.pop(0)
            out[key] = value
        elif token.startswith("-"):
            return None
        else:
            positional.append(token)
    if len(positional) != 1:
        return None
    out["gain_file"] = positional[0]
    for key in ("gain_file", "params_file", "junit"):
        if key not in out:
            continue
        path = out[key]
        if not path or "\0" in path or (os.path.exists(path) and not os.access(path, os.R_OK)):
            return None
        out[key] = Path(path)
    return out


def main() -> None:
    """Console-script entry point.

    A plain ``check`` command line (:func:`_plain_check`) calls :func:`check` directly; every other runs the Typer
    program, :data:`app`, with every command registered.
    """
    plain = _plain_check(sys.argv[1:])
    if plain is not None:  # ends as the Typer program does: SystemExit with its codes (130, and 1 on a closed pipe)
        try:
            check(**plain)
        except KeyboardInterrupt:
            sys.exit(130)
        except OSError as err:
            if err.errno != errno.EPIPE:
                raise
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing more to flush to the pipe
            sys.exit(1)
        except Exception as err:
            import typer  # loaded already if the command raised its exit

            if isinstance(err, typer.Exit):
                sys.exit(err.exit_code)
            raise
        sys.exit(0)
    _commands()()


app: typer.Typer
"""The Typer program with every command, built on first use (:func:`_commands`, through the module's
``__getattr__``)."""

_COMMAND_MODULES = ("cmd_channels", "cmd_codegen", "cmd_compare", "cmd_replay", "cmd_report", "cmd_synthesize",
                    "cmd_verify")
"""The modules of the commands kept in their own modules, in the order they register themselves on the app."""


def _commands() -> typer.Typer:
    """The Typer program with every command.

    The first call imports Typer and the shared options (into this module's namespace, where Typer reads the
    commands' annotations), builds the program with this module's commands, then imports the command modules,
    which register themselves on it.
    """
    if "app" in globals():
        return globals()["app"]
    import importlib

    import typer

    from hybridcert import options

    globals().update({name: getattr(options, name) for name in _OPTION_NAMES}, typer=typer)
    program = typer.Typer(
        name="hybridcert",
        cls=_group_class(),
        help="Certified hybrid-state observers for EV powertrains with gear backlash and flexible half-shafts.\n\n"
             + options.EXIT_CODES_HELP,
        add_completion=False,
        no_args_is_help=True,
        pretty_exceptions_show_locals=False,
    )
    program.callback()(_root)
    program.command()(model)
    program.command(name="simulate")(simulate_command)
    program.command()(check)
    globals()["app"] = program  # the command modules import it from here while they load
    for name in _COMMAND_MODULES:
        importlib.import_module(f"hybridcert.{name}")
    return program


def __getattr__(name: str) -> Any:
    """``app`` (:func:`_commands`) and the names of :mod:`hybridcert.options` this module offers, on first use."""
    if name == "app":
        return _commands()
    if name in _OPTION_NAMES:
        from hybridcert import options

        return getattr(options, name)
    raise AttributeError(f"module 'hybridcert.cli' has no attribute '{name}'")
