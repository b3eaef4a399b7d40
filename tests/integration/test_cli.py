"""The ``hybridcert`` command line: ``model`` output against the models package, ``simulate`` output files, and the
bad-input contract (one ``error:`` line on stderr, exit code 2, no traceback, no output file)."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose
from rich.console import Console
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.certificates.report.figures import plotted_rows
from hybridcert.models.automaton import MODES, Mode
from hybridcert.models.mode_models import mode_models
from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.simulate import simulate
from hybridcert.models.trajectory_io import TRAJECTORY_COLUMNS
from hybridcert.synthesis.spec import load_spec

CONTRACT_TRAJECTORY_COLUMNS = [
    "t_s", "mode", "T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "theta_d_rad", "theta_b_rad",
    "T_hs_N_m", "p_FW_Pa", "T_hb_N_m", "v_m_s",
]
MEASUREMENT_COLUMNS = ["t_s", "T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa"]
PARAMETER_GROUPS = {"motor", "driveline", "wheel", "vehicle", "tyre", "brake", "sensors"}
TIP_IN_SHORT = ["simulate", "--scenario", "tip-in", "--duration-s", "1.5"]
"""Tip-in cut at 1.5 s: negative contact, a traverse starting near 1.06 s, then positive contact."""

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(cli.app, list(args))


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def files_in(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def assert_one_error_line(result, *fragments: str) -> None:
    """Exit code 2, exactly one stderr line ``error: ...`` naming every fragment, nothing else, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert "Traceback" not in result.stderr + result.stdout
    assert result.stdout == ""
    assert result.exception is None or isinstance(result.exception, SystemExit)


# ---------------------------------------------------------------------------------------------------------------
# the program


def test_help_lists_commands():
    result = invoke("--help")
    assert result.exit_code == 0
    assert "model" in result.stdout and "simulate" in result.stdout


def test_console_script_and_python_m():
    script = Path(sys.executable).with_name("hybridcert")
    assert script.exists(), f"console script missing: {script}"
    for command in ([str(script), "--help"], [sys.executable, "-m", "hybridcert", "--help"]):
        done = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
        assert done.returncode == 0, done.stderr
        assert "simulate" in done.stdout and "model" in done.stdout


def test_coordinate_choices_follow_mode_models():
    from hybridcert.models.mode_models import COORDINATES

    assert cli.COORDINATE_CHOICES == (*COORDINATES, "both")


def test_light_option_constants_follow_their_modules():
    """The help texts and defaults the CLI declares without importing the modules that own them."""
    from hybridcert.cmd_replay import DEFAULT_GAP_STEPS
    from hybridcert.models.scenarios import SCENARIOS
    from hybridcert.observer import mdf

    assert cli.SCENARIO_NAMES == tuple(sorted(SCENARIOS))
    assert DEFAULT_GAP_STEPS == mdf.DEFAULT_GAP_STEPS


# Loaded by no part of `hybridcert check`. pydantic itself is not listed: Typer (0.29) coerces every command
# parameter through a pydantic TypeAdapter, so any command loads it; hybridcert's own pydantic schema is listed.
CHECK_NEVER_IMPORTS = ("casadi", "cvxpy", "matplotlib", "rich.progress", "control",
                       "hybridcert.models.parameters", "hybridcert.models.scenarios", "hybridcert.observer.codegen",
                       "hybridcert.observer.mdf", "hybridcert.synthesis", "hybridcert.certificates.report")


def test_check_command_imports_stay_light(gain_file):
    probe = ("import sys, runpy; sys.argv = ['hybridcert', 'check', sys.argv[1]];\n"
             "try:\n    runpy.run_module('hybridcert', run_name='__main__')\n"
             "except SystemExit as e:\n    code = e.code\n"
             "print('LOADED', *sorted(m for m in sys.argv[2:] if m in sys.modules), file=sys.stderr); sys.exit(code)")
    res = subprocess.run([sys.executable, "-c", probe, str(gain_file), *CHECK_NEVER_IMPORTS],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "hold" in res.stdout
    assert res.stderr.strip().splitlines()[-1] == "LOADED"


def test_typer_usage_error_exits_2():
    result = invoke("simulate", "--out", "x")  # --scenario missing
    assert result.exit_code == 2


# ---------------------------------------------------------------------------------------------------------------
# model


@pytest.fixture(scope="module")
def reference_models():
    """The printed observer coordinates use the default spec's load model: the tyre at 40 km/h."""
    params = load_params()
    return params, {"paper": mode_models(params, "paper"),
                    "observer": mode_models(params, "observer", tyre_speed_m_s=load_spec().tyre_speed_m_s)}


def _check_model_document(doc: dict, reference_models) -> None:
    params, models = reference_models
    assert doc["parameters"] == params.to_dict()
    assert doc["parameters_sha256"] == params.content_hash()
    assert set(doc["automaton"]["modes"]) == {m.label for m in MODES}
    assert set(doc["modes"]) == {m.label for m in MODES}
    for mode in MODES:
        for coords in ("paper", "observer"):
            printed, ref = doc["modes"][mode.label][coords], models[coords][mode]
            for letter in "ABCF":
                assert_allclose(np.array(printed[letter]), getattr(ref, letter), rtol=1e-15, atol=0)
            assert printed["state_names"] == list(ref.state_names)
            assert printed["input_names"] == list(ref.input_names)
            assert printed["output_names"] == list(ref.output_names)
            assert printed["disturbance_names"] == list(ref.disturbance_names)


def test_model_json_matches_mode_models(reference_models):
    result = invoke("model", "--format", "json")
    assert result.exit_code == 0, result.stderr
    doc = json.loads(result.stdout)
    A = np.array(doc["modes"]["positive_contact"]["paper"]["A"])
    _, models = reference_models
    assert_allclose(A, models["paper"][Mode.POSITIVE_CONTACT].A, rtol=1e-15, atol=0)
    assert A.shape == (6, 6)
    _check_model_document(doc, reference_models)


def test_model_yaml_is_default_and_parses(reference_models):
    result = invoke("model")
    assert result.exit_code == 0, result.stderr
    doc = yaml.safe_load(result.stdout)
    _check_model_document(doc, reference_models)


def test_model_one_coordinate_set_and_partial_params(tmp_path, reference_models):
    path = tmp_path / "heavy_rotor.yaml"
    path.write_text("motor:\n  inertia_kg_m2: 0.1\n")
    result = invoke("model", "--params", str(path), "--coordinates", "paper", "--format", "json")
    assert result.exit_code == 0, result.stderr
    doc = json.loads(result.stdout)
    assert doc["parameters"]["motor"]["inertia_kg_m2"] == 0.1
    assert set(doc["modes"]["traverse"]) == {"paper"}
    expected = mode_models(load_params(path), "paper")[Mode.TRAVERSE].A
    assert_allclose(np.array(doc["modes"]["traverse"]["paper"]["A"]), expected, rtol=1e-15, atol=0)
    _, models = reference_models
    assert not np.allclose(expected, models["paper"][Mode.TRAVERSE].A)  # the file did change the model


def test_model_schema_is_json_with_the_seven_groups():
    result = invoke("model", "--schema")
    assert result.exit_code == 0, result.stderr
    schema = json.loads(result.stdout)
    assert set(schema["properties"]) == PARAMETER_GROUPS
    assert set(schema["required"]) == PARAMETER_GROUPS


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (("--format", "xml"), ("--format", "xml")),
        (("--coordinates", "polar"), ("--coordinates", "polar")),
        (("--params", "no_such_file.yaml"), ("no_such_file.yaml",)),
    ],
)
def test_model_bad_input(args, fragments):
    assert_one_error_line(invoke("model", *args), *fragments)


# ---------------------------------------------------------------------------------------------------------------
# simulate


@pytest.fixture(scope="module")
def tip_in_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tip_in") / "run"  # does not exist yet: simulate creates it
    result = invoke(*TIP_IN_SHORT, "--seed", "7", "--out", str(out))
    assert result.exit_code == 0, (result.stdout, result.stderr)
    return out, result


def test_simulate_writes_the_three_files(tip_in_run):
    out, result = tip_in_run
    assert files_in(out) == ["measurements.csv", "trajectory.csv", "trajectory.png"]
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert result.stderr == ""  # no progress bar when not on a terminal
    assert "\x1b[" not in result.stdout  # no terminal escapes into a pipe


def test_trajectory_csv_has_design_columns_and_mode_names(tip_in_run):
    out, _ = tip_in_run
    header, rows = read_csv(out / "trajectory.csv")
    assert header == CONTRACT_TRAJECTORY_COLUMNS == list(TRAJECTORY_COLUMNS)
    t = np.array([float(r[0]) for r in rows])
    modes = [r[1] for r in rows]
    assert set(modes) == {m.label for m in MODES}
    assert np.all(np.diff(t) >= 0)
    assert_allclose(t[-1], 1.5, rtol=0, atol=1e-12)
    # the traverse starts near 1.06 s, at an inserted switching instant between samples
    first_traverse = t[modes.index("traverse")]
    assert 1.0 < first_traverse < 1.1
    off_grid = np.abs(t / 1e-3 - np.round(t / 1e-3)) > 1e-6
    assert off_grid.sum() >= 2  # the two switches
    assert modes[0] == "negative_contact" and modes[-1] == "positive_contact"


def test_measurements_csv_is_sampled(tip_in_run):
    out, _ = tip_in_run
    header, rows = read_csv(out / "measurements.csv")
    assert header == MEASUREMENT_COLUMNS
    t = np.array([float(r[0]) for r in rows])
    assert_allclose(np.diff(t), 1e-3, rtol=1e-9)
    assert len(rows) == 1501


def test_simulate_prints_timeline_and_summary(tip_in_run):
    _, result = tip_in_run
    out = result.stdout
    for label in ("negative_contact", "traverse", "positive_contact"):
        assert label in out
    assert "duration [ms]" in out
    assert "tip-in" in out.splitlines()[-1] and "1.500 s" in out.splitlines()[-1]


def test_no_noise_measurements_equal_sampled_truth(tmp_path):
    out = tmp_path / "clean"
    result = invoke("simulate", "--scenario", "tip-in", "--duration-s", "0.05", "--no-noise",
                    "--set", "regen_torque_N_m=-10", "--out", str(out))
    assert result.exit_code == 0, result.stderr
    _, truth = read_csv(out / "trajectory.csv")
    _, meas = read_csv(out / "measurements.csv")
    truth_by_t = {r[0]: r for r in truth}
    for row in meas:
        ref = truth_by_t[row[0]]
        assert_allclose(float(row[3]), float(ref[4]), rtol=1e-9)  # omega_m
        assert_allclose(float(row[2]), float(ref[3]), rtol=1e-9)  # T_m
    assert_allclose(float(truth[0][2]), -10.0)  # the --set override reached the scenario


def test_seed_makes_noise_reproducible(tmp_path):
    runs = []
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        result = invoke("simulate", "--scenario", "tip-in", "--duration-s", "0.05", "--seed", seed,
                        "--out", str(tmp_path / name))
        assert result.exit_code == 0, result.stderr
        runs.append((tmp_path / name / "measurements.csv").read_text())
    assert runs[0] == runs[1] != runs[2]


BAD_PARAMETER_FILES = {
    "broken YAML": ("broken.yaml", "motor: [1, 2\n", ("broken.yaml", "YAML")),
    "unknown key": ("unknown.yaml", "motor:\n  foo: 1\n", ("unknown.yaml", "unknown key", "motor.foo")),
    "negative inertia": ("negative.yaml", "motor:\n  inertia_kg_m2: -0.05\n", ("motor.inertia_kg_m2",)),
    "NaN stiffness": (
        "nan.yaml", "driveline:\n  half_shaft_stiffness_N_m_per_rad: .nan\n",
        ("driveline.half_shaft_stiffness_N_m_per_rad", "finite"),
    ),
    "fractional shaft count": ("count.yaml", "driveline:\n  half_shaft_count: 1.5\n",
                               ("driveline.half_shaft_count",)),
}


@pytest.mark.parametrize("case", sorted(BAD_PARAMETER_FILES))
def test_simulate_bad_parameter_file(tmp_path, case):
    name, text, fragments = BAD_PARAMETER_FILES[case]
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out"
    assert_one_error_line(invoke(*TIP_IN_SHORT, "--params", str(path), "--out", str(out)), *fragments)
    assert files_in(out) == []
    assert_one_error_line(invoke("model", "--params", str(path)), *fragments)


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (("--scenario", "tip-in", "--params", "missing_params.yaml"), ("missing_params.yaml", "not found")),
        (("--scenario", "no-such-scenario"), ("no-such-scenario", "unknown scenario")),
        (("--scenario", "tip-in", "--set", "tip_in_time_s"), ("--set", "key=value")),
        (("--scenario", "tip-in", "--set", "tip_in_time_s=soon"), ("tip_in_time_s", "number")),
        (("--scenario", "tip-in", "--set", "pedal_N=1"), ("unknown setting", "pedal_N")),
        (("--scenario", "tip-in", "--set", "tip_in_time_s=nan"), ("tip_in_time_s", "finite")),
        (("--scenario", "tip-in", "--duration-s", "nan"), ("--duration-s",)),
        (("--scenario", "tip-in", "--duration-s", "0"), ("--duration-s",)),
        (("--scenario", "tip-in", "--seed", "-1"), ("--seed",)),
    ],
)
def test_simulate_bad_arguments(tmp_path, args, fragments):
    out = tmp_path / "out"
    assert_one_error_line(invoke("simulate", *args, "--out", str(out)), *fragments)
    assert files_in(out) == []


def test_out_must_be_a_folder(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("keep")
    assert_one_error_line(invoke(*TIP_IN_SHORT, "--out", str(target)), "a_file")
    assert target.read_text() == "keep"


def test_failure_while_writing_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    out = tmp_path / "existing"
    out.mkdir()
    (out / "trajectory.csv").write_text("old run\n")

    def broken_writer(path, measurements):
        Path(path).write_text("partial")
        raise OSError(28, "No space left on device")


    from hybridcert.models import trajectory_io

    monkeypatch.setattr(trajectory_io, "write_measurements_csv", broken_writer)
    args = ("simulate", "--scenario", "tip-in", "--duration-s", "0.05")
    assert_one_error_line(invoke(*args, "--out", str(out)), "existing", "No space left")
    assert files_in(out) == ["trajectory.csv"]
    assert (out / "trajectory.csv").read_text() == "old run\n"

    fresh = tmp_path / "new" / "deeper"
    assert_one_error_line(invoke(*args, "--out", str(fresh)), "deeper")
    assert not (tmp_path / "new").exists()  # the folders it created are gone too


# ---------------------------------------------------------------------------------------------------------------
# helpers of simulate


@pytest.fixture(scope="module")
def square_wave_result():
    """Repeated tip-in/out for 3 s: a dozen mode stays."""
    return simulate(build_plant(load_params()), get_scenario("tip-in-out", duration_s=3.0))


@pytest.mark.parametrize("terminal", [True, False])
def test_progress_bar_only_on_a_terminal(terminal):
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=terminal, width=80)
    with cli.SimulationProgress(console, total_s=2.0, show_after_s=0.0) as progress:
        for t in np.linspace(0.0, 2.0, 5):
            progress(float(t))
    assert ("simulating" in buffer.getvalue()) is terminal
    if not terminal:
        assert buffer.getvalue() == ""


def test_timeline_table_elides_the_middle_of_long_runs(square_wave_result):
    stays = square_wave_result.mode_timeline()
    assert len(stays) > 6
    buffer = io.StringIO()
    Console(file=buffer, width=120).print(cli.timeline_table(square_wave_result, max_rows=4))
    text = buffer.getvalue()
    assert f"({len(stays) - 4} stays not shown)" in text
    assert f"{stays[0][1]:.6f}" in text and f"{stays[-1][0]:.6f}" in text


def test_plot_thinning_keeps_every_switch(square_wave_result):
    result = square_wave_result
    rows = plotted_rows(result, max_points=500)
    assert rows.size < 600
    assert set(np.flatnonzero(~result.on_grid)) <= set(rows)
    assert rows[0] == 0 and rows[-1] == result.t_s.size - 1
    assert_allclose(plotted_rows(result, max_points=10**9), np.arange(result.t_s.size))


# ---------------------------------------------------------------------------------------------------------------
# model --analysis, progress of long work


def test_model_analysis_prints_its_table_and_the_document_only_on_request():
    table = invoke("model", "--analysis")
    assert table.exit_code == 0, table.stderr
    assert "structural analysis (PBH per mode)" in table.stdout and table.stderr == ""
    assert len(table.stdout.splitlines()) < 40  # the table, not the ~850 lines of the document
    with pytest.raises(json.JSONDecodeError):
        json.loads(table.stdout)
    document = invoke("model", "--analysis", "--format", "json")
    assert document.exit_code == 0, document.stderr
    doc = json.loads(document.stdout)  # stdout: the document alone
    assert {"analysis", "modes", "parameters"} <= set(doc)
    assert "structural analysis (PBH per mode)" in document.stderr  # the human table beside it
    assert set(doc["analysis"]["coordinates"]) == {"paper", "observer"}
    rows = [line for line in table.stdout.splitlines() if line.startswith("│ ")]
    assert len(rows) >= 6  # three modes in two coordinate sets (a long row wraps onto a second line)
    observer_rows = [r for r in rows if " observer " in r]
    assert [r.split("│")[3].strip() for r in observer_rows] == ["5/5", "4/5", "5/5"]  # T_hs unobservable in the gap


def test_work_progress_prints_a_line_per_tenth_when_piped():
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=False, width=200)
    with cli.WorkProgress("Monte Carlo", 200, unit="runs", console=console) as progress:
        for done in range(1, 201):
            progress.update(done)
    lines = buffer.getvalue().splitlines()
    assert [line.split(",")[0] for line in lines] == [f"Monte Carlo: {20 * k}/200 runs ({10 * k} %)"
                                                      for k in range(1, 11)]
    small = io.StringIO()
    with cli.WorkProgress("report", 3, unit="steps", console=Console(file=small, width=200)) as progress:
        progress.update(1, "verifying sine")
        progress.update(1, "verifying sine")  # the same count again: no second line
        progress.update(3)
    assert [line.split(",")[0] for line in small.getvalue().splitlines()] == ["report: 1/3 steps (33 %)",
                                                                             "report: 3/3 steps (100 %)"]
    assert small.getvalue().splitlines()[0].endswith("; verifying sine")


def test_work_progress_is_a_bar_on_a_terminal():
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=True, width=100)
    with cli.WorkProgress("Monte Carlo", 10, console=console) as progress:
        for done in range(1, 11):
            progress.update(done)
    assert "Monte Carlo" in buffer.getvalue() and "runs (" not in buffer.getvalue()


@pytest.mark.parametrize(("items", "settings", "overrides"), [
    (["tip_in_time_s=1.2"], {"tip_in_time_s": 1.2}, {}),
    (["driveline.gear_ratio=7.5", "vehicle.mass_kg=2100", "regen_torque_N_m=-40"], {"regen_torque_N_m": -40.0},
     {"driveline": {"gear_ratio": 7.5}, "vehicle": {"mass_kg": 2100.0}}),
])
def test_set_splits_scenario_settings_from_parameters(items, settings, overrides):
    assert cli.split_settings(items) == (settings, overrides)


def test_set_parameter_override_reaches_the_simulated_car(tmp_path):
    out = tmp_path / "heavy"
    result = invoke("simulate", "--scenario", "tip-in", "--duration-s", "0.05", "--no-noise",
                    "--set", "driveline.backlash_half_gap_rad=0.05", "-o", str(out))
    assert result.exit_code == 0, result.stderr
    _, truth = read_csv(out / "trajectory.csv")
    assert_allclose(float(truth[0][7]), -0.05)  # theta_b starts at the negative flank of the wider lash
    assert_one_error_line(invoke("simulate", "--scenario", "tip-in", "--set", "driveline.gear=7", "-o",
                                 str(tmp_path / "bad")), "driveline.gear")
    assert_one_error_line(invoke("simulate", "--scenario", "tip-in", "--set", "a.b.c=1", "-o",
                                 str(tmp_path / "bad")), "--set a.b.c")
    assert files_in(tmp_path / "bad") == []
