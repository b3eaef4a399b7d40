"""``verify --require`` says no: the default gains on another car miss a T_hs accuracy the bundled car meets; the
Monte Carlo names the assumptions not met per run and prints percentages; every output names its gain file."""

from __future__ import annotations

import hashlib
import json

import pytest
from typer.testing import CliRunner

import hybridcert.cli as cli

runner = CliRunner()

OTHER_CAR = """\
motor:
  inertia_kg_m2: 0.08
driveline:
  gear_ratio: 7.5
  backlash_half_gap_rad: 0.05
  half_shaft_stiffness_N_m_per_rad: 8000
vehicle:
  mass_kg: 2100
"""


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _row(text: str, label: str) -> str:
    return next(line for line in text.splitlines() if f" {label} " in line)


@pytest.fixture(scope="module")
def other_car(tmp_path_factory):
    path = tmp_path_factory.mktemp("cars") / "other_car.yaml"
    path.write_text(OTHER_CAR)
    return path


def test_another_car_misses_the_T_hs_requirement(gain_file, other_car, tmp_path):
    out = tmp_path / "other"
    result = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--params", str(other_car),
                                     "--require", "T_hs_error=2%", "--require", "mode_sequence=exact", "-o", str(out)])
    assert result.exit_code == 1, result.output
    doc = json.loads((out / "verification.json").read_text())
    t_hs, seq = doc["requirements"]
    assert t_hs["key"] == "T_hs_error" and t_hs["limit"] == 0.02 and t_hs["met"] is False
    assert t_hs["measured"] == doc["metrics"]["T_hs_max_error_fraction_of_peak"] > 0.2  # 44 % of peak
    assert seq["met"] is (doc["metrics"]["mode_sequence_true"] == doc["metrics"]["mode_sequence_estimated"])
    assert doc["passed"] is False and doc["requirements_met"] is False
    assert doc["certificates_passed"] is True  # no certificate is violated: their assumptions are not met
    assert doc["gain_file_sha256"] == _sha(gain_file)
    row = _row(result.stdout, "T_hs_error=2%")
    assert "NOT MET" in row and f"{100 * t_hs['measured']:.3g} %" in row
    why = next(line for line in result.stdout.splitlines() if line.startswith("REQUIREMENT NOT MET T_hs_error=2%"))
    assert f"of peak |T_hs| {doc['metrics']['T_hs_peak_N_m']:.4g} N m (> 2 %)" in why


def test_the_bundled_car_meets_it(gain_file, tmp_path):
    out = tmp_path / "own"
    result = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--require", "T_hs_error=2%",
                                     "--require", "identification_delay=spec", "--require", "certificates=hold",
                                     "-o", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "verification.json").read_text())
    by_key = {r["key"]: r for r in doc["requirements"]}
    assert by_key["T_hs_error"]["met"] and by_key["T_hs_error"]["measured"] < 0.02
    delays = [t["identification_delay_s"] for t in doc["transitions"]]
    assert by_key["identification_delay"]["limit"] == 0.010
    assert by_key["identification_delay"]["measured"] == pytest.approx(max(abs(d) for d in delays))
    assert by_key["certificates"]["met"] and doc["verdict_counts"]["violated"] == 0
    assert doc["passed"] is True and doc["gain_file_sha256"] == _sha(gain_file)
    assert "NOT MET" not in result.stdout and "met" in _row(result.stdout, "T_hs_error=2%")


def test_without_require_nothing_changes(gain_file, tmp_path):
    result = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--duration-s", "3.5",
                                     "--no-noise", "-o", str(tmp_path)])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "verification.json").read_text())
    assert doc["requirements"] == [] and doc["passed"] is doc["certificates_passed"] is True
    assert "requirements" not in result.stdout


def test_set_overrides_a_parameter_of_the_simulated_car(gain_file, tmp_path):
    result = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--duration-s", "3.5",
                                     "--set", "vehicle.mass_kg=1500", "-o", str(tmp_path)])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "verification.json").read_text())
    diffs = doc["preconditions"]["plant_parameter_differences"]
    assert [(d["name"], d["plant"]) for d in diffs] == [("vehicle.mass_kg", 1500.0)]
    bad = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--set", "vehicle.mass=1500",
                                  "-o", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and bad.stderr.count("error:") == 1 and "vehicle.mass" in bad.stderr
    assert not (tmp_path / "bad").exists()


def test_monte_carlo_names_the_assumptions_and_prints_percentages(gain_file, tmp_path):
    out = tmp_path / "mc"
    result = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--duration-s", "3.5",
                                     "--monte-carlo", "3", "--workers", "1", "--seed", "1",
                                     "--require", "T_hs_error=2%", "-o", str(out)])
    summary = json.loads((out / "monte_carlo.json").read_text())
    runs = summary["per_run"]
    met = [r["requirements_met"] for r in runs]
    assert result.exit_code == (0 if all(met) else 1), result.output
    # piped: one progress line per completed third (each run is 33 % of the work)
    progress = [line for line in result.stderr.splitlines() if line.startswith("Monte Carlo: ")]
    assert [line.split(",")[0] for line in progress] == ["Monte Carlo: 1/3 runs (33 %)",
                                                         "Monte Carlo: 2/3 runs (67 %)",
                                                         "Monte Carlo: 3/3 runs (100 %)"]
    for r in runs:  # a perturbed plant: every certified record misses the parameters' assumption, named per run
        assert set(r["assumptions_not_met"]) == {cid for cid, v in r["verdicts"].items() if v == "assumption not met"}
        assert all("plant_parameters_equal_gain_file" in names for names in r["assumptions_not_met"].values())
        assert r["requirements"][0]["met"] is (r["metrics"]["T_hs_max_error_fraction_of_peak"] <= 0.02)
    assert summary["assumptions_not_met_runs"]["plant_parameters_equal_gain_file"] == 3
    assert summary["requirements"] == [{"requirement": "T_hs_error=2%", "runs_met": sum(met), "runs": 3,
                                        "fraction_met": sum(met) / 3}]
    assert summary["gain_file_sha256"] == _sha(gain_file)
    worst = json.loads((out / "worst_run" / "verification.json").read_text())
    assert worst["gain_file_sha256"] == _sha(gain_file) and worst["requirements"][0]["key"] == "T_hs_error"
    text = " ".join(result.stdout.split())
    assert "plant_parameters_equal_gain_file 100.0 %" in text
    assert f"{100 * sum(met) / 3:.1f} %" in _row(result.stdout, "T_hs_error=2%")
    p95 = summary["percentiles"]["T_hs_max_error_fraction_of_peak"]["p95"]
    assert f"{100 * p95:.4g}" in _row(result.stdout, "T_hs max error [% of peak]")


def test_monte_carlo_runs_that_fail_are_a_failure(gain_file, tmp_path, monkeypatch):
    """Runs that could not be completed (an exception in the worker) exit 1 and are named, never a pass."""
    from concurrent.futures import ThreadPoolExecutor

    from hybridcert.certificates.verification import montecarlo

    failed = [{"index": k, "noise_seed": 10 + k, "overrides": {}, "error": "KeyError: 'broken'"} for k in range(2)]
    monkeypatch.setattr(montecarlo, "default_executor", lambda workers, scheduler: ThreadPoolExecutor(1))
    monkeypatch.setattr(montecarlo, "monte_carlo",
                        lambda *a, **k: montecarlo.summarise(failed, 1, 0.1, "tip-out"))
    result = runner.invoke(cli.app, ["verify", str(gain_file), "--scenario", "tip-out", "--monte-carlo", "2",
                                     "-o", str(tmp_path / "mc")])
    assert result.exit_code == 1, result.output
    assert "FAILED RUNS 2 of 2: run #0 (noise seed 10): KeyError: 'broken'" in " ".join(result.stdout.split())
    summary = json.loads((tmp_path / "mc" / "monte_carlo.json").read_text())
    assert [r["error"] for r in summary["failed_runs"]] == ["KeyError: 'broken'"] * 2
