"""The parameter box through the command line: synthesize refuses a bad box, check shows and re-checks it (red on a
tampered vertex, the other car inside or outside it), verify knows it, and the Monte Carlo draws inside it and,
with --outside, a share of the runs beyond it."""

from __future__ import annotations

import json

import pytest
import yaml
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import default_gain_dict

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(cli.app, list(args))


@pytest.fixture(scope="module")
def gain_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("box") / "gains.yaml"
    write_gain_file(path, default_gain_dict())
    return path


def test_synthesize_refuses_a_box_without_the_nominal_value(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text("uncertainty:\n  motor:\n    inertia_kg_m2: [0.06, 0.07]\n")
    result = _run("synthesize", "--spec", str(spec), "-o", str(tmp_path / "g.yaml"))
    assert result.exit_code == 2, result.output
    assert result.stderr.count("error:") == 1 and len(result.stderr.strip().splitlines()) == 1
    assert "uncertainty.motor.inertia_kg_m2" in result.stderr and "nominal value 0.05" in result.stderr
    assert not (tmp_path / "g.yaml").exists()
    spec.write_text("uncertainty:\n  driveline:\n    gear_ratio: 0.1\n")
    result = _run("synthesize", "--spec", str(spec), "-o", str(tmp_path / "g.yaml"))
    assert result.exit_code == 2 and "uncertainty.driveline.gear_ratio" in result.stderr


def test_check_shows_the_box_and_fails_on_a_tampered_interval(gain_file, tmp_path):
    ok = _run("check", str(gain_file), "--json")
    assert ok.exit_code == 0, ok.output
    rows = {r["id"]: r for r in json.loads(ok.stdout)["results"]}
    assert rows["parameter_box/vertices"]["holds"]
    d = yaml.load(gain_file.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    d["parameter_box"]["box"]["motor.inertia_kg_m2"][1] *= 1.001
    bad = tmp_path / "tampered.yaml"
    write_gain_file(bad, d)
    red = _run("check", str(bad))
    assert red.exit_code == 1
    assert "FAILED parameter_box/vertices" in red.stdout and "parameter_box.box.motor.inertia_kg_m2" in red.stdout


@pytest.mark.parametrize("edit, also", [
    (lambda d: d["error_band"]["robust"]["band_N_m"]["positive_contact"].__setitem__(-1, 0.9 * d["error_band"][
        "robust"]["band_N_m"]["positive_contact"][-1]), ()),
    (lambda d: d["error_band"]["robust"]["parameter_forcing"]["amplitudes"].__setitem__("wheel", 1.0), ()),
    (lambda d: d["spec"]["envelope"].__setitem__("motor_acceleration_rad_s2", 750.0), None),
    (lambda d: d["parameter_box"]["box"]["wheel.inertia_kg_m2"].__setitem__(1, 1.2), ("parameter_box/vertices",)),
    (lambda d: d["error_band"].pop("robust"), ()),
], ids=["band entry", "amplitude", "envelope", "box", "removed"])
def test_check_holds_the_robust_band_against_the_box_and_the_envelope(gain_file, tmp_path, edit, also):
    """The band over the box is rebuilt from the stored box and the envelope: an edit of it, of an envelope key
    it reads, or of the box turns its own record red, and the nominal band stays green (a changed envelope is the
    spec every record states: theirs go red too)."""
    d = yaml.load(gain_file.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    edit(d)
    bad = tmp_path / "tampered.yaml"
    write_gain_file(bad, d)
    red = _run("check", str(bad), "--json")
    assert red.exit_code == 1
    failed = {r["id"] for r in json.loads(red.stdout)["results"] if not r["holds"]}
    if also is None:
        assert "error_band/robust" in failed and "error_band/discrete" not in failed
    else:
        assert failed == {"error_band/robust", *also}


def test_check_params_says_whether_the_other_car_is_in_the_box(gain_file, tmp_path):
    inside = tmp_path / "inside.yaml"
    inside.write_text("motor:\n  inertia_kg_m2: 0.054\n")
    outside = tmp_path / "outside.yaml"
    outside.write_text("motor:\n  inertia_kg_m2: 0.06\n")
    a = _run("check", str(gain_file), "--params", str(inside))
    assert a.exit_code == 1  # the models are not the file's (an equality test), but the car is in the box
    assert "FAILED parameter_box/parameters" not in a.stdout and "FAILED model_consistency/" in a.stdout
    b = _run("check", str(gain_file), "--params", str(outside))
    assert b.exit_code == 1
    text = " ".join(b.stdout.split())
    assert "FAILED parameter_box/parameters: the given parameters are outside the certified box: " \
           "motor.inertia_kg_m2 = 0.06 not in [0.045, 0.055]" in text


def test_verify_outside_the_box_names_the_parameter(gain_file, tmp_path):
    result = _run("verify", str(gain_file), "--scenario", "tip-in", "--duration-s", "1.5", "--no-noise",
                  "--set", "motor.inertia_kg_m2=0.06", "-o", str(tmp_path / "v"))
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "v" / "verification.json").read_text())
    certified = [c for c in doc["certificates"] if c["certified"]]
    independent = [c for c in certified if c["details"].get("plant_independent")]
    for c in independent:  # the observer's own recursions, measured on its two copies: the plant does not enter
        assert c["verdict"] in ("holds", "not judged") and "plant_parameters_in_box" not in {
            x["name"] for x in c["assumptions"]}
    assert independent and len(independent) < len(certified)
    robust = next(c for c in certified if c["id"] == "error_band/robust")
    a = {x["name"]: x for x in robust["assumptions"]}
    # the band over the box: the plant's parameters may differ from the file's, but not leave the box
    assert robust["verdict"] == "assumption not met" and "plant_parameters_equal_gain_file" not in a
    assert not a["plant_parameters_in_box"]["holds"] and a["gain_file_consistency"]["holds"]
    assert "parameter motor.inertia_kg_m2 = 0.06 not in [0.045, 0.055] outside the certified box" in robust["note"]
    assert robust["details"]["measured_verdict"] != "violated"
    for c in (c for c in certified if not c["details"].get("plant_independent") and c is not robust):
        assert c["verdict"] == "assumption not met"
        a = {x["name"]: x for x in c["assumptions"]}
        assert not a["plant_parameters_in_box"]["holds"] and a["plant_parameters_in_box"]["measured"] == \
            pytest.approx(2.0)  # 0.06 is two half-widths from the centre 0.05
        assert not a["plant_parameters_equal_gain_file"]["holds"]  # unchanged meaning
        assert "parameter motor.inertia_kg_m2 = 0.06 not in [0.045, 0.055] outside the certified box" in c["note"]
    inside = _run("verify", str(gain_file), "--scenario", "tip-in", "--duration-s", "1.5", "--no-noise",
                  "--set", "motor.inertia_kg_m2=0.054", "-o", str(tmp_path / "w"))
    assert inside.exit_code == 0, inside.output
    doc = json.loads((tmp_path / "w" / "verification.json").read_text())
    robust = next(c for c in doc["certificates"] if c["id"] == "error_band/robust")
    assert robust["verdict"] == "holds", robust["note"]  # a plant inside the box is covered
    for c in (c for c in doc["certificates"] if c["certified"] and not c["details"].get("plant_independent")
              and c["id"] != "error_band/robust"):
        a = {x["name"]: x for x in c["assumptions"]}
        assert a["plant_parameters_in_box"]["holds"] and not a["plant_parameters_equal_gain_file"]["holds"]
        assert "outside the certified box" not in c["note"]


def test_monte_carlo_inside_and_outside_the_box(gain_file, tmp_path):
    out = tmp_path / "mc"
    result = _run("verify", str(gain_file), "--scenario", "tip-in", "--duration-s", "1.5", "--monte-carlo", "4",
                  "--outside", "0.5", "--workers", "1", "--seed", "0", "-o", str(out))
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "monte_carlo.json").read_text())
    assert summary["draw"]["source"] == "the gain file's parameter box (12 parameters)"
    assert summary["draw"]["runs_drawn_outside"] == [1, 3] and summary["fraction"] == 0.1
    box = summary["parameter_box"]
    assert (box["runs_inside"], box["runs_outside"], box["drawn_outside"]) == (2, 2, 2)
    for r in summary["per_run"]:
        unmet = {a for names in r["assumptions_not_met"].values() for a in names}
        assert "plant_parameters_equal_gain_file" in unmet  # every perturbed run, as before
        if r["index"] in (1, 3):
            assert not r["inside_box"] and r["outside_parameters"] == [r["drawn_outside"]]
            assert r["box_excursion"] == pytest.approx(1.5)
            assert "plant_parameters_in_box" in unmet
            assert all("plant_parameters_in_box" in names for names in r["assumptions_not_met"].values())
            assert r["verdicts"]["error_band/robust"] == "assumption not met"
        else:
            assert r["inside_box"] and r["outside_parameters"] == [] and r["drawn_outside"] is None
            assert r["box_excursion"] <= 1 and "plant_parameters_in_box" not in unmet
            assert r["verdicts"]["error_band/robust"] == "holds"  # covered, every other record is not
    assert box["outside"]["assumptions_not_met_runs"]["plant_parameters_in_box"] == 2
    assert "plant_parameters_in_box" not in box["inside"]["assumptions_not_met_runs"]
    text = " ".join(result.stdout.split())
    assert "parameter box of the gain file: 2 of 4 runs inside" in text
    assert "plant_parameters_in_box 50.0 %" in text


def test_monte_carlo_options_are_checked(gain_file, tmp_path):
    for args, needle in ((("--outside", "1.5"), "--outside must be in [0, 1] (got 1.5)"),
                         (("--fraction", "1.0"), "--fraction must be in [0, 1) (got 1.0)")):
        result = _run("verify", str(gain_file), "--scenario", "tip-in", "--monte-carlo", "2", *args,
                      "-o", str(tmp_path / "x"))
        assert result.exit_code == 2 and result.stderr.count("error:") == 1 and needle in result.stderr
    assert not (tmp_path / "x").exists()
