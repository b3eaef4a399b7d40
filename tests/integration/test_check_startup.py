"""``hybridcert check`` as a command: what it imports, and its plain path (no Typer parsing) against the Typer
program, output for output."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hybridcert.cli import _plain_check

HEAVY = ("pydantic", "rich", "scipy", "cvxpy", "casadi", "control", "matplotlib", "jinja2")
"""Packages a check of the default gain file with ``--json`` must not import."""

PLAIN = "import sys\nfrom hybridcert.cli import main\nsys.argv[0] = 'hybridcert'\nmain()\n"
TYPER = "import sys\nfrom hybridcert.cli import app\nsys.argv[0] = 'hybridcert'\napp()\n"
IMPORTS = (
    "import sys\n"
    "from hybridcert.cli import main\n"
    "sys.argv[0] = 'hybridcert'\n"
    "try:\n"
    "    main()\n"
    "except SystemExit as stop:\n"
    "    assert not stop.code, stop.code\n"
    f"print('heavy:', sorted({{m.split('.')[0] for m in sys.modules}} & {set(HEAVY)!r}), file=sys.stderr)\n"
)

ENV = {**os.environ, "COLUMNS": "120"}


def _run(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300,
                          env=ENV)


def _heavy(done: subprocess.CompletedProcess) -> list[str]:
    assert done.returncode == 0, done.stderr
    line = next(ln for ln in done.stderr.splitlines() if ln.startswith("heavy:"))
    return yaml.safe_load(line.removeprefix("heavy:"))


def test_check_json_imports_no_pydantic_rich_or_scipy(gain_file):
    done = _run(IMPORTS, "check", str(gain_file), "--json")
    assert _heavy(done) == []
    assert '"all_hold": true' in done.stdout


def test_check_table_imports_rich_alone(gain_file):
    done = _run(IMPORTS, "check", str(gain_file))
    assert _heavy(done) == ["rich"]
    assert re.search(r"^(\d+) of \1 hold$", done.stdout, re.MULTILINE)


@pytest.fixture(scope="module")
def tampered(gain_file, tmp_path_factory):
    """The default gain file with the traverse generator's L[0][0] x20 (check fails: exit 1)."""
    doc = yaml.safe_load(gain_file.read_text())
    doc["modes"]["traverse"]["detection_discrete"]["L"][0][0] *= 20.0
    path = tmp_path_factory.mktemp("tampered") / "gains.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _cases(gain_file: Path, tampered: Path, tmp: Path) -> list[list[str]]:
    params = Path(__file__).resolve().parents[2] / "models" / "params" / "ev_powertrain.yaml"
    return [
        ["check", str(gain_file)],
        ["check", str(gain_file), "--json"],
        ["check", "--json", str(gain_file)],
        ["check", str(tampered)],
        ["check", str(tampered), "--json"],
        ["check", str(tmp / "missing.yaml")],
        ["check", str(gain_file), "--junit", str(tmp / "check.txt")],
        ["check", str(gain_file), f"--junit={tmp / 'check.xml'}", "--json"],
        ["check", str(gain_file), "--params", str(params), "--json"],
        ["check", str(gain_file), "--params", str(tmp / "missing_params.yaml")],
        ["check", str(gain_file), "--params", "-missing_params.yaml"],
    ]


def test_the_plain_path_is_the_typer_program(gain_file, tampered, tmp_path):
    for args in _cases(gain_file, tampered, tmp_path):
        assert _plain_check(args) is not None, args
        plain, typer = _run(PLAIN, *args), _run(TYPER, *args)
        assert (plain.returncode, plain.stdout, plain.stderr) == (typer.returncode, typer.stdout, typer.stderr), args


@pytest.mark.parametrize("args", [
    [],
    ["check"],
    ["check", "--help"],
    ["check", "a.yaml", "b.yaml"],
    ["check", "a.yaml", "--json", "--json"],
    ["check", "a.yaml", "--params"],
    ["check", "a.yaml", "--params", "p.yaml", "--params", "q.yaml"],
    ["check", "a.yaml", "--jsn"],
    ["check", "--", "a.yaml"],
    ["check", "-"],
    ["check", ""],
    ["--version"],
    ["verify", "a.yaml"],
])
def test_other_command_lines_go_through_typer(args):
    assert _plain_check(args) is None


def test_plain_arguments():
    assert _plain_check(["check", "a.yaml", "--params=p.yaml", "--json", "--junit", "c.xml"]) == {
        "gain_file": Path("a.yaml"), "params_file": Path("p.yaml"), "as_json": True, "junit": Path("c.xml")}
    assert _plain_check(["check", "--junit", "-c.xml", "a.yaml"]) == {"gain_file": Path("a.yaml"),
                                                                     "junit": Path("-c.xml")}


def test_an_unreadable_file_goes_through_typer(tmp_path):
    path = tmp_path / "gains.yaml"
    path.write_text("{}")
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):  # root reads every file
            pytest.skip("this user can read a file of mode 000")
        assert _plain_check(["check", str(path)]) is None
    finally:
        path.chmod(0o600)
