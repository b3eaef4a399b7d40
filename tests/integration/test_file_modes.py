"""Every file the tools write is an ordinary file: mode 0644 under umask 022, like any other program's output."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.base import atomic_write, file_mode

runner = CliRunner()


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def _modes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode) for p in folder.rglob("*") if p.is_file()}


def test_atomic_write_follows_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        with atomic_write(tmp_path / "a.txt") as handle:
            handle.write("x")
        assert file_mode() == 0o640
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640


def test_every_command_writes_0644(tmp_path, umask_022):
    gains = tmp_path / "gains.yaml"
    steps = [
        ("synthesize", "-o", str(gains)),
        ("simulate", "--scenario", "tip-out", "--duration-s", "3.3", "--out", str(tmp_path / "sim")),
        ("verify", str(gains), "--scenario", "tip-out", "--duration-s", "3.3", "--out", str(tmp_path / "verify")),
        ("replay", str(gains), "--log", str(tmp_path / "sim" / "measurements.csv"), "--out",
         str(tmp_path / "replay")),
        ("verify", str(gains), "--scenario", "tip-out", "--duration-s", "3.3", "--monte-carlo", "2", "--workers", "1",
         "--out", str(tmp_path / "mc")),
        ("compare", str(gains), "--scenario", "tip-out", "--out", str(tmp_path / "compare")),
        ("report", str(gains), "--compare", str(tmp_path / "compare"), "--out", str(tmp_path / "report.html")),
        ("codegen", str(gains), "--out", str(tmp_path / "c")),
    ]
    for args in steps:
        result = runner.invoke(cli.app, list(args))
        assert result.exit_code in (0, 1), (args, result.output)
    modes = _modes(tmp_path)
    written = {name for name in modes if not name.startswith("c/") or name.endswith((".c", ".h"))}
    assert {"gains.yaml", "sim/trajectory.csv", "verify/verification.json", "verify/estimates.csv",
            "replay/estimates.csv", "mc/monte_carlo.json", "compare/compare.json", "report.html",
            "report.md"} <= written
    assert len([n for n in written if n.startswith("c/")]) >= 2
    wrong = {name: oct(mode) for name, mode in modes.items() if name in written and mode != 0o644}
    assert wrong == {}
