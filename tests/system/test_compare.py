"""Baselines (verification.baselines) and ``hybridcert compare``: the IMM against a plain Kalman filter, the
backlash-blind KF against the certified observer in contact, the place/dlqe gain document, the comparison table and the
command's exit codes."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.base import HybridcertInputError
from hybridcert.certificates.verification import baselines as bl
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.observer.gains import MODE_LABELS, gains_from_document
from hybridcert.observer.runtime import HybridStateObserver
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_plant, cached_simulation, default_gain_dict

runner = CliRunner()

KF_VS_OBSERVER_CONTACT_ATOL_N_M = 0.05
"""Without noise, on the positive-contact stay of the tip-out (0.5 s to 2.95 s, peak about 217 N m), the single
contact-model KF and the certified observer both track T_hs to within 0.03 N m (measured: KF 0.007 N m, observer
0.021 N m at most). Both run the gain file's model with the tyre model's drag term, the known mean load rate d0;
without it the KF keeps a steady bias of -0.09 N m (the observer's was -0.29 N m), which this tolerance rejects."""


def _doc() -> dict:
    return default_gain_dict()


@functools.cache
def _comparison(scenario: str, noise: bool) -> bl.Comparison:
    return bl.compare(_doc(), load_params(), get_scenario(scenario), noise=noise, seed=0,
                      plant=cached_plant("default"))


def _random_model(rng: np.random.Generator, n: int = 3, m: int = 2, p: int = 2) -> bl.LinearModel:
    A = rng.normal(size=(n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    return bl.LinearModel(A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), 0.01 * np.eye(n), 0.1 * np.eye(p))


def test_imm_with_one_model_is_the_kalman_filter():
    rng = np.random.default_rng(np.random.SeedSequence(1))
    model = _random_model(rng)
    x0, P0 = rng.normal(size=3), np.eye(3)
    kf = bl.KalmanFilter(model, x0, P0)
    imm = bl.IMM([model], bl.markov_matrix(1, 0.3), x0, P0)
    for _ in range(200):
        u, y = rng.normal(size=2), rng.normal(size=2)
        x_kf = kf.step(u, y)
        x_imm, mu, _ = imm.step(u, y)
        assert_allclose(x_imm, x_kf, rtol=1e-12, atol=1e-12)
        assert_allclose(mu, [1.0], rtol=0, atol=0)
    assert_allclose(imm.P[0], kf.P, rtol=1e-12, atol=1e-12)


def test_imm_mode_probabilities_sum_to_one_and_pick_the_true_model():
    rng = np.random.default_rng(np.random.SeedSequence(2))
    a, b = _random_model(rng), _random_model(rng)
    Pi = bl.markov_matrix(2, 0.02)
    assert_allclose(Pi.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    imm = bl.IMM([a, b], Pi, np.zeros(3), np.eye(3))
    x = np.zeros(3)
    mus = []
    for k in range(400):
        true = a if k < 200 else b
        u = rng.normal(size=2)
        y = true.C @ x + rng.normal(scale=np.sqrt(0.1), size=2)
        _, mu, _ = imm.step(u, y)
        mus.append(mu)
        x = true.A @ x + true.B @ u + rng.normal(scale=0.1, size=3)
    mus = np.array(mus)
    assert np.all(mus >= 0)
    assert_allclose(mus.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.mean(mus[50:200, 0] > 0.5) > 0.9
    assert np.mean(mus[250:, 1] > 0.5) > 0.9


def test_markov_matrix_rejects_a_bad_probability():
    with pytest.raises(HybridcertInputError, match="switching_probability"):
        bl.markov_matrix(2, 1.5)


def test_single_kf_matches_the_certified_observer_in_contact():
    c = _comparison("tip-out", False)
    t = c.truth.t_s
    seg = (t >= 0.5) & (t < 2.95)
    assert set(c.truth.mode[seg]) == {"positive_contact"}
    kf, obs = c.runs["kf_contact"].T_hs_hat, c.runs["certified_observer"].T_hs_hat
    assert_allclose(kf[seg], obs[seg], rtol=0, atol=KF_VS_OBSERVER_CONTACT_ATOL_N_M)
    assert_allclose(kf[seg], c.truth.T_hs[seg], rtol=0, atol=KF_VS_OBSERVER_CONTACT_ATOL_N_M)


def test_tip_out_comparison_has_every_estimator_with_finite_numbers():
    c = _comparison("tip-out", False)
    assert [r["estimator"] for r in c.rows] == list(bl.ESTIMATORS)
    for r in c.rows:
        for key in ("T_hs_max_error_percent_of_peak", "T_hs_rms_error_N_m", "theta_b_max_error_rad",
                    "compute_us_per_sample", "identification_delay_mean_s"):
            assert math.isfinite(r[key]), (r["estimator"], key)
        if r["estimator"] == "kf_contact":  # it never names the traverse
            assert r["transitions_never_identified"] == 1 and r["identification_delay_worst_s"] == math.inf
            assert not r["mode_sequence_exact"]
        else:
            assert r["transitions_never_identified"] == 0
            assert math.isfinite(r["identification_delay_worst_s"])
    own = c.rows[0]
    assert own["mode_sequence_exact"] and own["theta_b_max_error_rad"] < 0.005
    # the same metric as the verifier reports for the same run
    from hybridcert.certificates.verification.verify import verify

    v = verify(_doc(), load_params(), get_scenario("tip-out"), noise=False, seed=0, plant=cached_plant("default"))
    assert_allclose(own["T_hs_max_error_percent_of_peak"], 100 * v.metrics["T_hs_max_error_fraction_of_peak"],
                    rtol=1e-9)
    assert_allclose(own["T_hs_rms_error_N_m"], v.metrics["T_hs_rms_error_N_m"], rtol=1e-9)
    assert_allclose(own["theta_b_max_error_rad"], v.metrics["theta_b_max_error_rad"], rtol=1e-9)
    assert own["identification_delays_s"] == v.metrics["detection_delays_s"]
    json.dumps(c.to_dict(), allow_nan=False)  # strict JSON (inf -> null)


def test_place_lqe_document_has_other_gains_that_the_runtime_runs():
    doc = _doc()
    params = load_params()
    alt = bl.place_lqe_document(doc, params)
    for label in MODE_LABELS:
        for family, key in (("detection_discrete", "L"), ("estimation_discrete", "G")):
            new = getattr(getattr(alt.modes[label], family), key)
            old = np.asarray(doc["modes"][label][family][key])
            assert new.shape == old.shape
            assert np.max(np.abs(new - old)) > 1e-3 * np.max(np.abs(old)), (label, key)
        det = alt.modes[label].detection_discrete
        assert max(abs(np.linalg.eigvals(det.A - det.L @ det.C))) < 1
        est = alt.modes[label].estimation_discrete
        assert max(abs(np.linalg.eigvals(est.A - est.G @ est.C))) < 1
    assert np.asarray(doc["modes"]["traverse"]["detection_discrete"]["L"]).shape == (4, 3)  # the input unchanged
    assert alt.provenance.baseline is not None  # marked: its certificates do not hold for these gains
    gains = gains_from_document(alt)
    cols = measure(cached_simulation("default", "tip-out"), params.sensors, seed=0, noise=False).columns
    out = HybridStateObserver(gains).run(cols)
    assert np.all(np.isfinite(out["T_hs_hat_N_m"]))
    assert "traverse" in set(out["mode_hat"])


@pytest.fixture(scope="module")
def gain_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("gains") / "gains.yaml"
    write_gain_file(path, _doc())
    return path


def test_cli_writes_json_csv_and_a_table(gain_file, tmp_path):
    out = tmp_path / "cmp"
    res = runner.invoke(cli.app, ["compare", str(gain_file), "--scenario", "tip-out", "--no-noise", "--out",
                                  str(out)])
    assert res.exit_code == 0, res.output
    assert "imm" in res.output and "kf_contact" in res.output and "place_lqe_observer" in res.output
    data = json.loads((out / "compare.json").read_text())
    assert [e["estimator"] for e in data["estimators"]] == list(bl.ESTIMATORS)
    assert data["noise"] is False and data["scenario"]["name"] == "tip-out"
    lines = (out / "compare.csv").read_text().splitlines()
    assert lines[0] == ",".join(bl.CSV_COLUMNS) and len(lines) == 1 + len(bl.ESTIMATORS)


@pytest.mark.parametrize(("args", "fragment"), [
    (["--scenario", "nope"], "unknown scenario"),
    (["--scenario", "tip-out", "--seed", "-1"], "--seed"),
])
def test_cli_exit_2_on_bad_input(gain_file, tmp_path, args, fragment):
    out = tmp_path / "cmp"
    res = runner.invoke(cli.app, ["compare", str(gain_file), *args, "--out", str(out)])
    assert res.exit_code == 2
    assert fragment in res.output and res.output.count("error:") == 1
    assert not out.exists()


def test_cli_exit_2_on_a_missing_or_malformed_gain_file(tmp_path):
    out = tmp_path / "cmp"
    res = runner.invoke(cli.app, ["compare", str(tmp_path / "none.yaml"), "--scenario", "tip-out", "--out", str(out)])
    assert res.exit_code == 2 and "gain file not found" in res.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\ncertificates: []\nmodes: {}\nparameters: {}\n")
    res = runner.invoke(cli.app, ["compare", str(bad), "--scenario", "tip-out", "--out", str(out)])
    assert res.exit_code == 2 and res.output.count("error:") == 1 and "Traceback" not in res.output
    assert not out.exists()
    a_file = tmp_path / "file"
    a_file.write_text("x")
    res = runner.invoke(cli.app, ["compare", str(bad), "--scenario", "tip-out", "--out", str(a_file)])
    assert res.exit_code == 2 and "must be a folder" in res.output
