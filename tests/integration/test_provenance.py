"""Provenance: verify, compare and the Monte Carlo name their gain file by the SHA-256 of its bytes; report refuses
to mix a folder from another gain file, and a run with a non-finite sample, each in one ``error:`` line."""

from __future__ import annotations

import hashlib
import json
import shutil

import pytest
from typer.testing import CliRunner

import hybridcert.cli as cli

runner = CliRunner()
SHORT = ["--scenario", "tip-out", "--duration-s", "3.5", "--no-noise"]


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def folders(gain_file, tmp_path_factory):
    root = tmp_path_factory.mktemp("provenance")
    for command, name in (("verify", "v"), ("compare", "c")):
        result = runner.invoke(cli.app, [command, str(gain_file), *SHORT, "-o", str(root / name)])
        assert result.exit_code == 0, result.output
    other = root / "other.yaml"  # the same gains, other bytes: another gain file
    other.write_bytes(gain_file.read_bytes() + b"# edited\n")
    return {"root": root, "v": root / "v", "c": root / "c", "other": other}


def _refused(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert "Traceback" not in result.output


def test_every_output_names_its_gain_file(gain_file, folders):
    sha = _sha(gain_file)
    assert json.loads((folders["v"] / "verification.json").read_text())["gain_file_sha256"] == sha
    assert json.loads((folders["c"] / "compare.json").read_text())["gain_file_sha256"] == sha
    assert sha != _sha(folders["other"])


@pytest.mark.parametrize("which", ["v", "c"])
def test_report_refuses_a_folder_of_another_gain_file(gain_file, folders, tmp_path, which):
    out = tmp_path / "r" / "report.html"
    other = folders["other"]
    if which == "v":
        args = ["report", str(other), "--verification", str(folders["v"]), "-o", str(out)]
        named = str(folders["v"] / "verification.json")
    else:
        own = tmp_path / "v_other"
        done = runner.invoke(cli.app, ["verify", str(other), *SHORT, "-o", str(own)])
        assert done.exit_code == 0, done.output
        args = ["report", str(other), "--verification", str(own), "--compare", str(folders["c"]), "-o", str(out)]
        named = str(folders["c"] / "compare.json")
    result = runner.invoke(cli.app, args)
    _refused(result, named, str(other), _sha(gain_file)[:12], _sha(other)[:12])
    assert not (tmp_path / "r").exists()


def test_report_takes_folders_of_its_own_gain_file(gain_file, folders, tmp_path):
    out = tmp_path / "report.html"
    result = runner.invoke(cli.app, ["report", str(gain_file), "--verification", str(folders["v"]),
                                     "--compare", str(folders["c"]), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert out.exists() and (tmp_path / "report.md").exists()
    assert "note:" not in result.stderr  # both folders name the gain file


@pytest.mark.parametrize(("column", "value"), [("residual_contact", "inf"), ("T_hs_hat_N_m", "nan")])
def test_report_names_the_first_non_finite_sample(gain_file, folders, tmp_path, column, value):
    bad = tmp_path / "diverged"
    shutil.copytree(folders["v"], bad)
    lines = (bad / "estimates.csv").read_text().splitlines()
    header = lines[0].split(",")
    k = 1200  # sample 1200 (row 1201 of the file) and every later one
    for row in range(k + 1, len(lines)):
        cells = lines[row].split(",")
        cells[header.index(column)] = value
        lines[row] = ",".join(cells)
    (bad / "estimates.csv").write_text("\n".join(lines) + "\n")
    t = float(lines[k + 1].split(",")[0])
    out = tmp_path / "r" / "report.html"
    result = runner.invoke(cli.app, ["report", str(gain_file), "--verification", str(bad), "-o", str(out)])
    _refused(result, str(bad), f"{column} is {value} at sample {k} (t = {t:.6g} s)")
    assert "Axis limits" not in result.output
    assert not (tmp_path / "r").exists()
