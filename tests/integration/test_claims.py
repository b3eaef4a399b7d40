"""The dwell-time claims say what is shown: a per-cycle contraction rho <= e^(-lambda_req D) over each stay of at
least D, and inside a stay the steady gains' contraction r per sample in the common P (rate -ln(r) / T_s), never a
convergence at lambda_req. The record's statement, ``hybridcert synthesize`` and the report give the same numbers,
and the in-stay rate is recomputed here from the gain file's arrays."""

from __future__ import annotations

import functools
import math
import re

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.certificates.report.sections import certificate_section
from tests.support import default_synthesis

NUM = r"([-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)"
CYCLE = (r"per-cycle contraction rho = (?:[^=;]*= )?" + NUM + r" <= e\^\(-lambda_req D\) = " + NUM
         + r" over each stay of at least D")
IN_STAY = r"inside a stay the error contracts by r = " + NUM + r" per sample \(" + NUM + r" 1/s\) in P"
FALSE_CLAIMS = ("converges at", "converge at", "at lambda_req", "at λ_req", "at 50 1/s", "at 50/s")


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def _p_norm_contraction(A: np.ndarray, C: np.ndarray, G: np.ndarray, P: np.ndarray) -> float:
    """||P^1/2 (A - G C) P^-1/2||_2, with the square roots from P's eigendecomposition."""
    w, V = np.linalg.eigh((P + P.T) / 2)
    S, R = V @ np.diag(np.sqrt(w)) @ V.T, V @ np.diag(1 / np.sqrt(w)) @ V.T
    return float(np.linalg.norm(S @ (A - G @ C) @ R, 2))


def _dwell_record():
    return next(c for c in default_synthesis().gains.certificates if c.id == "dwell_time/discrete")


def _in_stay_from_record_data(data: dict) -> float:
    """The largest per-sample contraction of the record's steady (and loaded) gains in W^T P W."""
    P = np.asarray(data["P"], dtype=float)
    values = []
    for b in data["blocks"]:
        W = np.asarray(b["W"], dtype=float)
        for key in ("gain", "loaded_gain"):
            if b.get(key) is not None:
                values.append(_p_norm_contraction(np.asarray(b["A"], dtype=float), np.asarray(b["C"], dtype=float),
                                                  np.asarray(b[key], dtype=float), W.T @ P @ W))
    return max(values)


def _in_stay_from_gain_file(doc: dict) -> float:
    """The same from the runtime arrays: estimation.discrete.P and each mode's estimation_discrete A, C, G
    (and G_loaded), restricted to the mode's observable subspace W."""
    P = np.asarray(doc["estimation"]["discrete"]["P"], dtype=float)
    values = []
    for mode in doc["modes"].values():
        W = np.asarray(mode["observable_basis"], dtype=float)
        est = mode["estimation_discrete"]
        A_o = W.T @ np.asarray(est["A"], dtype=float) @ W
        C_o = np.asarray(est["C"], dtype=float) @ W
        for key in ("G", "G_loaded"):
            if est.get(key) is not None:
                values.append(_p_norm_contraction(A_o, C_o, W.T @ np.asarray(est[key], dtype=float), W.T @ P @ W))
    return max(values)


@functools.cache
def _cli_run(tmp: str) -> tuple[str, dict]:
    out = f"{tmp}/gains.yaml"
    result = CliRunner().invoke(cli.app, ["synthesize", "-o", out])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    with open(out, encoding="utf-8") as f:
        return " ".join(result.stdout.split()), yaml.safe_load(f)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory) -> tuple[str, dict]:
    return _cli_run(str(tmp_path_factory.mktemp("claims")))


def test_dwell_statement_gives_rho_and_the_in_stay_rate_not_a_rate_of_lambda_req():
    rec = _dwell_record()
    data, s = rec.data, rec.statement
    m = re.search(CYCLE, s)
    assert m, s
    assert _rel(float(m[1]), rec.lhs) <= 1e-5 and _rel(float(m[2]), rec.rhs) <= 1e-5
    spec = default_synthesis().gains.spec
    assert rec.rhs == data["rho_required"] == pytest.approx(math.exp(-spec.convergence_rate_per_s * spec.min_dwell_s),
                                                            rel=1e-12)
    m = re.search(IN_STAY, s)
    assert m, s
    r = _in_stay_from_record_data(data)
    assert 0 < r < 1 and r <= data["contraction"] * (1 + 1e-12)
    assert _rel(float(m[1]), r) <= 1e-5
    assert _rel(float(m[2]), -math.log(r) / data["sample_time_s"]) <= 1e-6
    assert float(m[2]) < spec.convergence_rate_per_s  # the in-stay rate is not lambda_req: stays are unbounded
    lowered = s.lower()
    for phrase in FALSE_CLAIMS:
        assert phrase not in lowered, phrase


def test_estimation_decay_statements_give_their_own_contraction_and_the_cycle():
    records = [c for c in default_synthesis().gains.certificates if c.kind == "decay"
               and c.id.startswith(("decay/estimation/discrete", "decay/estimation_loaded/discrete"))]
    assert len(records) == 6
    dwell = _dwell_record()
    for rec in records:
        m = re.search(IN_STAY, rec.statement)
        assert m, rec.statement
        assert _rel(float(m[1]), rec.lhs) <= 1e-5
        assert _rel(float(m[2]), -math.log(rec.lhs) / dwell.data["sample_time_s"]) <= 1e-6
        c = re.search(CYCLE, rec.statement)
        assert c and _rel(float(c[1]), dwell.lhs) <= 1e-5 and _rel(float(c[2]), dwell.rhs) <= 1e-5, rec.statement
        for phrase in FALSE_CLAIMS:
            assert phrase not in rec.statement.lower(), (rec.id, phrase)


def test_synthesize_prints_the_statement_numbers(cli_run):
    out, _ = cli_run
    line = out[out.index("dwell time (discrete):"):]
    statement = _dwell_record().statement
    for pattern in (CYCLE, IN_STAY):
        printed, stated = re.search(pattern, line), re.search(pattern, statement)
        assert printed and stated, (pattern, line)
        assert printed.groups() == stated.groups()
    for phrase in FALSE_CLAIMS:
        assert phrase not in line.lower(), phrase


def test_printed_in_stay_rate_is_the_slowest_steady_gain_of_the_gain_file(cli_run):
    out, doc = cli_run
    m = re.search(IN_STAY, out)
    assert m, out
    r = _in_stay_from_gain_file(doc)
    assert _rel(float(m[2]), -math.log(r) / doc["sample_time_s"]) <= 1e-6
    rec = next(c for c in doc["certificates"] if c["id"] == "dwell_time/discrete")
    assert r == pytest.approx(_in_stay_from_record_data(rec["data"]), rel=1e-12)
    c = re.search(CYCLE, out)
    assert _rel(float(c[1]), doc["estimation"]["discrete"]["rho"]) <= 1e-5
    assert _rel(float(c[2]), doc["estimation"]["discrete"]["rho_required"]) <= 1e-5


def test_report_shows_the_same_numbers():
    gains = default_synthesis().gains
    rows = {r["id"]: r for r in certificate_section(gains, [])["dwell"]}
    row, rec = rows["dwell_time/discrete"], _dwell_record()
    printed = re.search(IN_STAY, rec.statement)
    assert row["rho"] == f"{rec.lhs:.6g}" and row["rho_required"] == f"{rec.rhs:.6g}" and row["relation"] == "≤"
    assert row["in_stay"] == f"r = {printed[1]} per sample" and row["rate"] == printed[2]
