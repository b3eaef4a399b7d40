"""The README's short tour, run as written: every command of its block, in its order, in a temporary copy of the
files it reads, exits as marked (``# exit N`` at the start of its comment; else 0), and a few of its outputs are
what the tour says they are. ``.venv/bin/hybridcert`` runs as ``sys.executable -m hybridcert``.

The examples it reads (``examples/``) are copies of files kept elsewhere, held equal to them here."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from hybridcert.observer import c_engine

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
PROGRAM = ".venv/bin/hybridcert"
OUT = "out/tour/"
TIMEOUT_S = 900


@dataclass(frozen=True)
class TourCommand:
    line: str
    argv: tuple[str, ...]
    expected_exit: int

    @property
    def inputs(self) -> list[str]:
        """The arguments that name a file or folder of the repository (everything else is written below OUT)."""
        return [a for a in self.argv[1:] if not a.startswith(("-", OUT)) and "/" in a]


@dataclass(frozen=True)
class TourRun:
    command: TourCommand
    returncode: int | None  # None: not run (the C step without a compiler)
    stdout: str
    stderr: str


def tour_commands(text: str) -> list[TourCommand]:
    """The commands of the ```sh block under '## A short tour' (a trailing backslash continues a line)."""
    section = text.split("\n## A short tour\n", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"^```sh\n(.*?)^```", section, re.S | re.M)
    assert block, "README.md: no ```sh block in 'A short tour'"
    commands = []
    for line in block[1].replace("\\\n", " ").splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        comment = re.search(r"\s#\s*(.*)$", line)
        marked = re.match(r"exit (\d+)\b", comment[1]) if comment else None
        commands.append(TourCommand(line.strip(), tuple(shlex.split(line, comments=True)),
                                    int(marked[1]) if marked else 0))
    return commands


COMMANDS = tour_commands(README.read_text(encoding="utf-8"))


def _tail(text: str, lines: int = 12) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


@pytest.fixture(scope="module")
def tour(tmp_path_factory) -> tuple[Path, list[TourRun]]:
    """Every tour command run in order in a fresh folder holding copies of the repository files the tour names."""
    work = tmp_path_factory.mktemp("tour")
    for name in sorted({i for c in COMMANDS for i in c.inputs}):
        source, target = ROOT / name, work / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, dirs_exist_ok=True)
        else:
            shutil.copy2(source, target)
    env = {**os.environ, "HYBRIDCERT_CACHE_DIR": str(work / ".cache"), "COLUMNS": "200"}
    runs = []
    for command in COMMANDS:
        if "--engine" in command.argv and c_engine.find_compiler() is None:
            runs.append(TourRun(command, None, "", "no C compiler"))
            continue
        done = subprocess.run([sys.executable, "-m", "hybridcert", *command.argv[1:]], cwd=work, env=env,
                              capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
        runs.append(TourRun(command, done.returncode, done.stdout, done.stderr))
    return work, runs


def _run(runs: list[TourRun], name: str, *fragments: str) -> TourRun:
    """The one run of the command ``name`` whose line holds every fragment."""
    found = [r for r in runs if r.command.argv[1] == name and all(f in r.command.line for f in fragments)]
    assert len(found) == 1, (name, fragments, [r.command.line for r in found])
    assert found[0].returncode is not None, f"not run: {found[0].command.line}"
    return found[0]


def _estimates(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _mode_sequence(rows: list[dict[str, str]]) -> list[str]:
    modes: list[str] = []
    for row in rows:
        if not modes or modes[-1] != row["mode_hat"]:
            modes.append(row["mode_hat"])
    return modes


# ---------------------------------------------------------------------------------------------------------------
# the block itself (fast)


def test_the_tour_is_hybridcert_commands_on_shipped_files_writing_below_out():
    assert len(COMMANDS) >= 20
    for command in COMMANDS:
        assert command.argv[0] == PROGRAM and len(command.argv) > 1, command.line
        for name in command.inputs:
            assert (ROOT / name).exists(), f"the tour reads {name}, which is not in the repository: {command.line}"
            assert not name.startswith("out/"), command.line
        for option in ("-o", "--out", "--junit"):
            if option in command.argv:
                assert command.argv[command.argv.index(option) + 1].startswith(OUT), command.line
    assert [c.expected_exit for c in COMMANDS].count(1) >= 2  # a check on another car, a failed requirement
    assert {c.expected_exit for c in COMMANDS} <= {0, 1}


def test_each_input_is_written_before_it_is_read():
    written: set[str] = set()
    for command in COMMANDS:
        for arg in command.argv[1:]:
            if arg.startswith(OUT) and arg not in written and not any(arg.startswith(w + "/") for w in written):
                previous = command.argv[command.argv.index(arg) - 1]
                assert previous in ("-o", "--out", "--junit"), f"{arg} is read before it is written: {command.line}"
                written.add(arg)


def test_the_examples_copied_from_elsewhere_equal_their_originals():
    def data(path: str):
        return yaml.safe_load((ROOT / path).read_text(encoding="utf-8"))

    assert data("examples/my_car.yaml") == data("examples/cars/city_car_large_lash.yaml")
    assert data("examples/suv.yaml") == data("docs/examples/suv.yaml")
    assert data("examples/spec.yaml") == data("docs/examples/suv_spec.yaml")
    sizes = sum((ROOT / "examples" / name).stat().st_size for name in ("drive.mf4", "drive.csv", "bus.mf4"))
    assert sizes < 1_000_000


# ---------------------------------------------------------------------------------------------------------------
# the tour, run


@pytest.mark.slow
def test_every_command_exits_as_marked(tour):
    _, runs = tour
    wrong = [f"{r.command.line}\n  exit {r.returncode}, expected {r.command.expected_exit}\n{_tail(r.stderr)}"
             for r in runs if r.returncode is not None and r.returncode != r.command.expected_exit]
    assert not wrong, "\n\n".join(wrong)


@pytest.mark.slow
def test_the_outputs_are_what_the_tour_says(tour):
    work, runs = tour
    out = work / "out" / "tour"

    # a check on another car fails on the car's models and constants; the SUV's own gains hold on the SUV
    red = _run(runs, "check", "my_car.yaml")
    assert "FAILED model_consistency/runtime_constants" in red.stdout and red.returncode == 1
    assert re.search(r"^(\d+) of \1 hold$", _run(runs, "check", "suv-gains.yaml").stdout, re.M)
    cases = ET.parse(out / "check.xml").getroot().iter("testcase")
    assert sum(1 for _ in cases) >= 20

    # the default car's gains miss the requirement on the SUV, and verification.json says why
    suv = json.loads((out / "v-suv" / "verification.json").read_text())
    assert suv["requirements_met"] is False and suv["passed"] is False
    assert [r["key"] for r in suv["requirements"]] == ["T_hs_error"]
    monte_carlo = json.loads((out / "mc" / "monte_carlo.json").read_text())
    line = _run(runs, "verify", "--monte-carlo").command.argv
    assert monte_carlo["runs"] == len(monte_carlo["per_run"]) == int(line[line.index("--monte-carlo") + 1])
    assert monte_carlo["failed_runs"] == []

    # every estimates file has the error band; the three example logs give the tip-out's mode sequence
    tip_out = ["positive_contact", "traverse", "negative_contact"]
    for folder in ("replay", "replay-mdf", "replay-csv", "replay-bus", "replay-c", "v-tip-out"):
        path = out / folder / "estimates.csv"
        if folder == "replay-c" and not path.exists():
            assert c_engine.find_compiler() is None
            continue
        columns, rows = _estimates(path)
        assert "T_hs_band_N_m" in columns and "T_hs_std_N_m" in columns, (folder, columns)
        band = [float(r["T_hs_band_N_m"]) for r in rows]
        assert min(band) >= 0 and max(band) < math.inf and max(band) > 0, folder  # 0 where the gap is certain
        if folder in ("replay-mdf", "replay-csv", "replay-bus"):
            assert _mode_sequence(rows) == tip_out, folder
            assert 1.0 < float(next(r["t_s"] for r in rows if r["mode_hat"] == "traverse")) < 1.2, folder

    # the bus logs: the truck's J1939 signals, and the example's own, decoded by their DBCs
    truck = _run(runs, "channels", "00000012-00000001.MF4")
    assert "EngineSpeed" in truck.stdout and "WheelBasedVehicleSpeed" in truck.stdout
    ours = _run(runs, "channels", "bus.mf4")
    for name in ("MotorTorqueRequest", "MotorTorque", "MotorSpeed", "WheelSpeedFL", "BrakePressureFL"):
        assert re.search(rf"\b{name}\b", ours.stdout), name

    for name in ("trajectory.csv", "measurements.csv", "trajectory.png"):
        assert (out / "tip-out" / name).stat().st_size > 0 and (out / "sine" / name).stat().st_size > 0
    assert (out / "compare" / "compare.json").exists()
    assert (out / "report.html").read_text(encoding="utf-8").lstrip().lower().startswith("<!doctype html")
    assert (out / "report.md").exists()
