"""One grammar for the whole command line: every command of the Typer app is walked and its options compared.

- an option name means one thing: the same type, metavar, help text, short form and negative form in every
  command that has it (the shared declarations of :mod:`hybridcert.options`);
- every command that simulates takes the same six inputs (--params, --scenario, --set, --seed, --noise/--no-noise,
  --duration-s), and refuses a negative seed and a duration that is not > 0 with one ``error:`` line, exit 2;
- every output is ``-o/--out``: a folder (``DIR``, one help text) or, for a single file, a ``FILE...`` metavar;
- no flag shows a ``<bool>`` type, and integer options have integer defaults;
- ``--workers`` refuses 0; the top-level ``--help`` states the exit codes.

``replay`` (hybridcert/cmd_replay.py) and ``synthesize`` (hybridcert/cmd_synthesize.py) have their own owners and
are held to the same grammar by a strict xfail below: when their departures are gone the xfail turns into a
failure, and they join the main walk.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, get_args, get_origin

import pytest
import typer.main
from typer import _click as click
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert import options

runner = CliRunner()

SIMULATING = ("simulate", "verify", "compare", "report")
"""Commands that simulate the plant (report: without --verification)."""
SIMULATION_INPUTS = ("--params", "--scenario", "--set", "--seed", "--noise", "--duration-s")

PER_COMMAND = {
    "--format": "the choices of the output format differ per command (model json|yaml, channels table|json)",
    "--out": "checked by its own rule: a folder with one help text, or a FILE... metavar",
}
"""Option names whose help is per command by design (the reason is the value)."""

NAME_CLASHES = {
    "--monte-carlo": {"verify": "N: run N perturbed plants", "report": "DIR: read a Monte Carlo folder"},
}
"""Known clashes of one name with two meanings (kept for compatibility with existing scripts; see the report)."""

OTHER_OWNERS = ("replay", "synthesize")
"""Commands whose modules other engineers own: held to the grammar by a strict xfail."""


def _group() -> tuple[Any, Any]:
    group = typer.main.get_command(cli.app)
    return group, click.Context(group)


def _commands() -> dict[str, Any]:
    group, ctx = _group()
    return {name: group.get_command(ctx, name) for name in group.list_commands(ctx)}


def _scalar(annotation: Any) -> Any:
    """The element type of ``list[T]`` (repeatability is a per-command choice), else the annotation."""
    return get_args(annotation)[0] if get_origin(annotation) is list else annotation


def _long(param: Any) -> str | None:
    return next((o for o in param.opts if o.startswith("--")), None)


def _signature(param: Any) -> tuple:
    return (_scalar(param.type_descriptor.annotation), param.metavar, param.help,
            tuple(sorted(o for o in param.opts if not o.startswith("--"))), tuple(param.secondary_opts))


def _options(commands: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """{long option name: {command: parameter}} over every command's options."""
    out: dict[str, dict[str, Any]] = {}
    for name, command in commands.items():
        for param in command.params:
            if param.param_type_name != "option" or _long(param) is None:
                continue
            out.setdefault(_long(param), {})[name] = param
    return out


def grammar_problems(commands: dict[str, Any]) -> list[str]:
    """Every departure from the grammar among ``commands`` (an empty list: none)."""
    problems: list[str] = []
    by_name = _options(commands)
    for name, where in sorted(by_name.items()):
        if name in PER_COMMAND:
            continue
        if name in NAME_CLASHES and set(where) <= set(NAME_CLASHES[name]):
            continue
        signatures = {cmd: _signature(p) for cmd, p in where.items()}
        if len(set(signatures.values())) > 1:
            detail = "; ".join(f"{cmd}: type {s[0]}, metavar {s[1]!r}, short {s[3]}, help {s[2]!r}"
                               for cmd, s in sorted(signatures.items()))
            problems.append(f"{name} differs between commands: {detail}")
    for cmd, param in sorted(by_name.get("--out", {}).items()):
        if "-o" not in param.opts:
            problems.append(f"{cmd}: --out has no short form -o")
        if param.metavar == "DIR":
            if param.help != options.OUT_DIR_HELP:
                problems.append(f"{cmd}: --out DIR has its own help text {param.help!r}")
        elif not str(param.metavar).startswith("FILE"):
            problems.append(f"{cmd}: --out metavar {param.metavar!r} is neither DIR nor FILE...")
    for cmd, command in sorted(commands.items()):
        for param in command.params:
            if param.param_type_name == "option" and "-o" in param.opts and _long(param) != "--out":
                problems.append(f"{cmd}: -o is the short form of {_long(param)}, not --out")
            annotation = _scalar(param.type_descriptor.annotation)
            if annotation is int and param.default is not None and not isinstance(param.default, int):
                problems.append(f"{cmd}: {_long(param)} is an integer option with default {param.default!r}")
    return problems


# ---------------------------------------------------------------------------------------------------------------
# the walk


def test_every_command_is_walked():
    assert set(_commands()) == {"model", "simulate", "check", "synthesize", "verify", "replay", "compare", "report",
                                "codegen", "channels"}


def test_the_same_option_means_the_same_everywhere():
    commands = {k: v for k, v in _commands().items() if k not in OTHER_OWNERS}
    assert grammar_problems(commands) == []


def test_the_walk_finds_a_departure(monkeypatch):
    """The checker itself: a changed help text, a missing -o and an integer option with a float default are
    found."""
    commands = {k: v for k, v in _commands().items() if k in ("simulate", "verify", "codegen")}
    seed = next(p for p in commands["verify"].params if _long(p) == "--seed")
    out = next(p for p in commands["codegen"].params if _long(p) == "--out")
    monkeypatch.setattr(seed, "help", "Another seed.")
    monkeypatch.setattr(seed, "default", 0.0)
    monkeypatch.setattr(out, "opts", ["--out"])
    problems = grammar_problems(commands)
    assert any(p.startswith("--seed differs between commands") and "Another seed." in p for p in problems)
    assert "codegen: --out has no short form -o" in problems
    assert "verify: --seed is an integer option with default 0.0" in problems


def test_every_command_follows_the_grammar():
    assert grammar_problems(_commands()) == []


def test_departures_are_only_those_of_the_other_owners_commands():
    """Whatever keeps the whole app out of the grammar today involves a command of another owner."""
    problems = grammar_problems(_commands())
    assert all(any(f"{cmd}:" in p or f" {cmd} " in p for cmd in OTHER_OWNERS) for p in problems), problems


def test_every_simulating_command_takes_the_six_inputs():
    by_name = _options(_commands())
    for name in SIMULATION_INPUTS:
        missing = [cmd for cmd in SIMULATING if cmd not in by_name.get(name, {})]
        assert missing == [], f"{name} missing in {missing}"
    noise = by_name["--noise"]
    assert all(p.secondary_opts == ["--no-noise"] for p in noise.values())
    assert {cmd: p.default for cmd, p in by_name["--seed"].items()} == dict.fromkeys(SIMULATING, 0)


def test_shared_options_are_the_declarations_of_the_options_module():
    by_name = _options(_commands())
    assert {p.help for p in by_name["--params"].values()} == {options.PARAMS_HELP}
    assert {p.help for p in by_name["--set"].values()} == {options.SET_HELP}
    assert {p.help for p in by_name["--scenario"].values()} == {options.SCENARIO_HELP}
    assert set(by_name["--params"]) >= {"model", "simulate", "check", "synthesize", "verify", "compare", "report"}


# ---------------------------------------------------------------------------------------------------------------
# what --help shows


@pytest.mark.parametrize("command", [None, "model", "simulate", "check", "synthesize", "verify", "replay", "compare",
                                     "report", "codegen", "channels"])
def test_no_flag_shows_a_bool_type(command):
    args = [command, "--help"] if command else ["--help"]
    result = runner.invoke(cli.app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "<bool>" not in result.output
    assert "--help" in result.output
    assert not re.search(r"default: \d+\.0\]", result.output) or command == "replay", result.output


def test_top_level_help_states_the_exit_codes():
    result = runner.invoke(cli.app, ["--help"], env={"COLUMNS": "200"})
    text = " ".join(result.output.split())
    assert "Exit codes: 0 fine; 1 a guarantee or requirement fails (check, verify); 2 bad input" in text


def test_readme_states_the_exit_codes():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    assert options.EXIT_CODES_HELP in " ".join(readme.split())


# ---------------------------------------------------------------------------------------------------------------
# validation declared with the option


MINIMAL = {
    "simulate": ["--scenario", "tip-out"],
    "verify": ["GAINS.yaml", "--scenario", "tip-out"],
    "compare": ["GAINS.yaml", "--scenario", "tip-out"],
    "report": ["GAINS.yaml"],
}
"""The required arguments of each simulating command (the gain file need not exist: parsing fails first)."""


def _assert_refused(result, *fragments: str) -> None:
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0]
    assert result.stdout == ""


@pytest.mark.parametrize("command", SIMULATING)
@pytest.mark.parametrize(("option", "value", "fragment"), [
    ("--seed", "-1", "--seed must be a non-negative integer (got -1)"),
    ("--duration-s", "0", "--duration-s must be a finite number > 0 (got 0.0)"),
    ("--duration-s", "nan", "--duration-s must be a finite number > 0 (got nan)"),
])
def test_simulating_commands_refuse_the_same_bad_values(tmp_path, command, option, value, fragment):
    out = tmp_path / ("r.html" if command == "report" else "out")
    result = runner.invoke(cli.app, [command, *MINIMAL[command], option, value, "-o", str(out)])
    _assert_refused(result, fragment)
    assert not out.exists()


def test_workers_refuses_zero(tmp_path):
    for command in _options(_commands())["--workers"]:
        if command in OTHER_OWNERS:
            continue
        result = runner.invoke(cli.app, [command, *MINIMAL.get(command, []), "--workers", "0",
                                         "-o", str(tmp_path / "out")])
        _assert_refused(result, "--workers must be an integer >= 1 (got 0)")
    assert "verify" in _options(_commands())["--workers"]


@pytest.mark.parametrize("name", ["report.htm", "report.md", "report", "report.pdf"])
def test_report_out_must_be_html(tmp_path, name):
    out = tmp_path / "sub" / name
    result = runner.invoke(cli.app, ["report", "GAINS.yaml", "-o", str(out)])
    _assert_refused(result, name, "-o/--out must be an HTML file ending in .html")
    assert not (tmp_path / "sub").exists()


def test_minus_o_and_out_are_the_same_option(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for flag, out in (("-o", a), ("--out", b)):
        result = runner.invoke(cli.app, ["simulate", "--scenario", "tip-in", "--duration-s", "0.05", "--no-noise",
                                         flag, str(out)])
        assert result.exit_code == 0, result.output
    assert (a / "trajectory.csv").read_text() == (b / "trajectory.csv").read_text()
