"""``hybridcert check --junit FILE``: one JUnit test case per record and per consistency check, a failure naming
its inequality with lhs, rhs and margin; parsed with xml.etree."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET

import pytest
import yaml
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.certificates.check import check_gain_file
from hybridcert.junit import inequality_text
from hybridcert.observer.gainfile import read_gain_document

runner = CliRunner()


def _cases(root: ET.Element) -> dict[str, ET.Element]:
    cases = root.findall("./testsuite/testcase")
    names = [c.get("name") for c in cases]
    assert len(names) == len(set(names)), "a test case twice"
    return dict(zip(names, cases, strict=True))


def _junit(gain_path, tmp_path, *extra: str):
    xml_path = tmp_path / "check.xml"
    result = runner.invoke(cli.app, ["check", str(gain_path), "--junit", str(xml_path), *extra])
    return result, ET.parse(xml_path).getroot()


def test_a_passing_file_is_one_case_per_record_and_check(gain_file, tmp_path):
    result, root = _junit(gain_file, tmp_path)
    assert result.exit_code == 0, result.output
    doc = read_gain_document(gain_file)
    results = check_gain_file(doc)
    cases = _cases(root)
    assert set(cases) == {r.id for r in results} and len(cases) == len(results)
    suites = {s.get("name"): s for s in root.findall("testsuite")}
    records = suites["certificate records"].findall("testcase")
    assert sorted(c.get("name") for c in records) == sorted(r.id for r in doc.certificates)
    assert int(suites["certificate records"].get("tests")) == len(doc.certificates) == 29
    consistency = {c.get("name") for c in suites["consistency checks"].findall("testcase")}
    assert {"model_consistency/negative_contact", "model_consistency/traverse", "model_consistency/positive_contact",
            "model_consistency/load_rate_offset", "record_set/complete"} <= consistency
    assert root.get("tests") == str(len(results)) and root.get("failures") == "0"
    assert root.findall(".//failure") == []
    props = {p.get("name"): p.get("value") for p in suites["certificate records"].iter("property")}
    assert props["gain_file_sha256"] == hashlib.sha256(gain_file.read_bytes()).hexdigest()
    dwell = cases["dwell_time/discrete"]
    assert dwell.get("classname") == "hybridcert.check.dwell_time"
    assert dwell.find("system-out").text.startswith("lhs <= rhs - tolerance: ")


@pytest.fixture
def tampered(gain_file, tmp_path):
    """The default gain file with one runtime gain entry x20 (the traverse generator's L[0][0])."""
    doc = yaml.safe_load(gain_file.read_text())
    doc["modes"]["traverse"]["detection_discrete"]["L"][0][0] *= 20.0
    path = tmp_path / "tampered.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_tampered_gain_fails_the_cases_it_breaks(tampered, tmp_path):
    result, root = _junit(tampered, tmp_path)
    assert result.exit_code == 1, result.output
    doc = read_gain_document(tampered)
    results = {r.id: r for r in check_gain_file(doc)}
    failed = {rid for rid, r in results.items() if not r.holds}
    cases = _cases(root)
    assert set(cases) == set(results)
    failing_cases = {name for name, case in cases.items() if case.find("failure") is not None}
    assert failing_cases == failed
    assert "decay/detection/discrete/traverse" in failed  # the record about that gain
    assert root.get("failures") == str(len(failed))
    tolerance = {r.id: r.tolerance for r in doc.certificates}
    for rid in failed:
        failure = cases[rid].find("failure")
        r = results[rid]
        assert failure.get("message") == inequality_text(r, tolerance.get(rid))
        assert f"margin {r.margin:.6g}" in failure.get("message") and " fails " in failure.get("message")
        assert r.note in failure.text
    decay = cases["decay/detection/discrete/traverse"].find("failure").get("message")
    r = results["decay/detection/discrete/traverse"]
    assert decay.startswith(f"lhs <= rhs - tolerance: {r.lhs:.6g} <= {r.rhs:.6g} - ")


def test_junit_and_params_name_the_car(gain_file, tmp_path):
    car = tmp_path / "heavier.yaml"
    car.write_text("vehicle:\n  mass_kg: 1500\n")
    result, root = _junit(gain_file, tmp_path, "--params", str(car))
    assert result.exit_code == 1, result.output  # the car no longer matches the gains
    failed = {c.get("name") for c in root.iter("testcase") if c.find("failure") is not None}
    assert "model_consistency/load_rate_offset" in failed
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props["parameters"] == str(car)


@pytest.mark.parametrize("name", ["check.txt", "check"])
def test_junit_must_be_an_xml_file(gain_file, tmp_path, name):
    result = runner.invoke(cli.app, ["check", str(gain_file), "--junit", str(tmp_path / name)])
    assert result.exit_code == 2 and result.stderr.startswith("error: ") and result.stderr.count("\n") == 1
    assert "--junit must be a file ending in .xml" in result.stderr and not (tmp_path / name).exists()


def test_the_pre_commit_hook_checks_every_file(gain_file, tampered, tmp_path):
    from pathlib import Path

    from hybridcert import precommit

    hooks = yaml.safe_load((Path(__file__).resolve().parents[2] / ".pre-commit-hooks.yaml").read_text())
    hook = next(h for h in hooks if h["id"] == "hybridcert-check")
    assert hook["entry"] == "python -m hybridcert.precommit" and hook["language"] == "python"
    assert {"id", "name", "entry", "language", "files"} <= set(hook)
    assert precommit.split_arguments(["--params", "car.yaml", "a.yaml", "--junit=x.xml", "b.yml"]) == (
        {"--params": "car.yaml", "--junit": "x.xml"}, ["a.yaml", "b.yml"])
    junit = tmp_path / "hook.xml"
    assert precommit.main([str(gain_file), "--junit", str(junit)]) == 0
    assert precommit.main([str(gain_file), str(tampered), "--junit", str(junit)]) == 1  # the worst of the two
    passed = ET.parse(tmp_path / f"hook-{gain_file.stem}.xml").getroot()
    failed = ET.parse(tmp_path / "hook-tampered.xml").getroot()
    assert passed.get("failures") == "0" and int(failed.get("failures")) >= 1
