"""Simulation-based verification: the measuring functions by hand, verdicts on the nominal tip-out, a broken gain
file, the output files and the ``hybridcert verify`` exit codes."""

from __future__ import annotations

import copy
import functools
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.base import HybridcertInputError
from hybridcert.certificates.verification import metrics as mx
from hybridcert.certificates.verification import verify as vf
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure, sample_indices
from hybridcert.models.simulate import simulate
from hybridcert.observer.gains import gains_from_document
from hybridcert.observer.runtime import HybridStateObserver
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_plant, default_gain_dict

runner = CliRunner()
DELTA_S = 0.010  # the default spec's detection delay
TS = 0.001


def _doc() -> dict:
    return default_gain_dict()


@functools.cache
def _verified(scenario: str, noise: bool, seed: int = 0) -> vf.VerificationResult:
    return vf.verify(_doc(), load_params(), get_scenario(scenario), noise=noise, seed=seed,
                     plant=cached_plant("default"))


@functools.cache
def _independent(scenario: str, noise: bool, seed: int = 0):
    """The pipeline run by hand: truth, measurements, runtime observer output."""
    p = load_params()
    r = simulate(cached_plant("default"), get_scenario(scenario))
    m = measure(r, p.sensors, seed=seed, noise=noise)
    out = HybridStateObserver(gains_from_document(_doc())).run(m.columns)
    return r, m, out


def _run_of(doc, scenario: str, duration_s: float, noise: bool = False) -> vf.SampledRun:
    """The sampled run of ``doc``'s observer on the default plant (no judging)."""
    p = load_params()
    r = simulate(cached_plant("default"), get_scenario(scenario, duration_s=duration_s))
    m = measure(r, p.sensors, seed=0, noise=noise)
    observed, x_hat, _ = vf.run_observer(doc, m.columns)
    return vf.sample_run(r, m, p, doc, observed, x_hat)


def _scaled_sigma(doc: dict, factor: float, *, records: bool, modes: bool) -> dict:
    bad = copy.deepcopy(doc)
    if modes:
        for entry in bad["modes"].values():
            entry["detection_discrete"]["sigma"] *= factor
    if records:
        for rec in bad["certificates"]:
            if rec["time"] == "discrete" and "sigma" in rec["data"]:
                rec["data"]["sigma"] *= factor
                rec["rhs"] *= factor
    return bad


# --------------------------------------------------------------------------------------------- measuring by hand


def test_collapse_removes_repeats():
    assert mx.collapse(["a", "a", "b", "b", "b", "a"]) == ["a", "b", "a"]
    assert mx.collapse([]) == []


def test_identification_late_early_carried_missed_and_wrong_side():
    t = np.arange(20) * 1.0
    P, T, N = "positive_contact", "traverse", "negative_contact"
    #            0  1  2  3  4  5  6  7  8  9 10 11 12 13 14 15 16 17 18 19
    hat = np.array([P, P, P, P, P, T, T, T, P, P, T, T, T, T, T, T, T, T, N, N], dtype=object)
    # true: traverse at 2.5 (late, seen at 5), positive at 7.6 (identified at 8), traverse at 9.2 (estimate at 10),
    # negative at 13.5 (never during its stay [13.5, 15.5)), traverse at 15.5 (carried over since 10),
    # negative at 18.2 (estimated switch at 18: early)
    times = [2.5, 7.6, 9.2, 13.5, 15.5, 18.2]
    targets = [T, P, T, N, T, N]
    ids = mx.identify_transitions(t, hat, times, targets, end_s=20.0)
    got = [(i.identified_at_s, i.delay_s, i.carried_over) for i in ids]
    assert got[0] == (5.0, 2.5, False)
    assert got[1] == (8.0, pytest.approx(0.4), False)
    assert got[2] == (10.0, pytest.approx(0.8), False)
    assert got[3] == (None, None, False)
    assert got[4] == (16.0, pytest.approx(0.5), True)  # the estimate never left the traverse
    assert got[5] == (18.0, pytest.approx(-0.2), False) and ids[5].early
    side = mx.identify_transitions(t, np.array([P] * 10 + [N] * 10, dtype=object), [5.0], [P], end_s=20.0)
    assert side[0].wrong_side_samples == 10 and side[0].carried_over and side[0].delay_s == 0.0


def test_windows_convergence_time_and_decay_fit():
    t = np.arange(100) * TS
    idx = mx.samples_after(t, 0.0123, DELTA_S, 0.05, TS)  # first sample 0.013, + 10 samples
    assert idx[0] == 23 and idx[-1] == 49
    mask = mx.excluded_mask(t, 0.005, [0.02, 0.0305], 0.003)
    assert_allclose(t[mask], [0, 0.001, 0.002, 0.003, 0.004, 0.02, 0.021, 0.022, 0.031, 0.032, 0.033])
    err = np.where(t < 0.0304, 10.0, 0.1)
    err[60] = 5.0
    assert mx.convergence_time(t, err, 0.0, 0.08, 1.0) == pytest.approx(0.061)
    assert mx.convergence_time(t, err, 0.061, 0.08, 1.0) == 0.0
    assert mx.convergence_time(t, err, 0.0, 0.029, 1.0) is None
    rate = 80.0
    norm = np.where(t < 0.01, 0.0, 30 * np.exp(-rate * (t - 0.01)))
    fit = mx.fit_decay_rate(t, norm, 0.0, 0.1, fall_factor=math.e**2)
    assert fit.peak_time_s == pytest.approx(0.01) and fit.fell
    assert fit.rate_per_s == pytest.approx(rate, rel=1e-9)
    assert fit.fall_time_s == pytest.approx(0.025)  # first sample with 80 t >= 2


def test_generator_recursion_matches_the_runtime_residuals():
    res = _verified("tip-out", False)
    assert max(res.observer["residual_recursion_rel_diff"].values()) < 1e-9


# --------------------------------------------------------------------------------------------- nominal tip-out


def test_tip_out_mode_sequences_and_identification_delays_by_hand():
    res = _verified("tip-out", False)
    m = res.metrics
    expected = ["positive_contact", "traverse", "negative_contact"]
    assert m["mode_sequence_true"] == expected
    assert m["mode_sequence_estimated"] == expected
    r, meas, out = _independent("tip-out", False)
    t, hat = meas.t_s, out["mode_hat"]
    by_hand = []
    for s in r.switches:
        k = int(np.flatnonzero((t >= s.time_s) & (hat == s.target.label))[0])
        assert hat[k - 1] != s.target.label  # a switch (not carried over)
        by_hand.append(t[k] - s.time_s)
    assert len(m["detection_delays_s"]) == 2
    assert all(d is not None and 0 <= d < 0.05 for d in m["detection_delays_s"])
    assert_allclose(m["detection_delays_s"], by_hand, rtol=0, atol=1e-12)


def test_tip_out_detection_delay_residuals_and_envelope():
    res = _verified("tip-out", False)
    r, meas, out = _independent("tip-out", False)
    t = meas.t_s
    sw = r.switches
    sigma_t = gains_from_document(_doc()).modes["traverse"].detection_discrete.sigma
    # Prop. 1 in the traverse [t_1, t_2): from 10 samples after the first sample at t_1, to before t_2
    k0 = int(np.searchsorted(t, sw[0].time_s))
    window = (np.arange(t.size) >= k0 + 10) & (t < sw[1].time_s)
    rec = res.verdict("detection_delay/discrete/traverse")
    assert rec.measured == pytest.approx(np.max(out["residual_traverse"][window]), rel=1e-12)
    assert rec.bound == pytest.approx(sigma_t, rel=1e-12)
    assert rec.verdict == vf.HOLDS
    for mode in ("negative_contact", "traverse", "positive_contact"):
        c = res.verdict(f"detection_delay/discrete/{mode}")
        envelope = [a for a in c.assumptions if a.name.startswith("envelope.")]
        assert len(envelope) == 7 and all(a.holds for a in envelope), envelope
        assert c.verdict == vf.HOLDS
    twist = res.metrics["envelope_measured"]["twist_rate_rad_s"]
    i = load_params().driveline.gear_ratio
    assert twist == pytest.approx(np.max(np.abs(r.state("omega_m") / i - r.state("omega_w"))), rel=1e-12)
    assert res.passed and not res.violated


def test_tip_out_metrics_by_hand():
    res = _verified("tip-out", False)
    r, meas, out = _independent("tip-out", False)
    t = meas.t_s
    T_hs = r.signal("T_hs")[sample_indices(r, TS)]
    err = np.abs(out["T_hs_hat_N_m"] - T_hs)
    keep = t >= 0.5
    for s in r.switches:
        keep &= ~((t >= s.time_s) & (t < s.time_s + 0.015))
    m = res.metrics
    assert m["T_hs_max_error_fraction_of_peak"] == pytest.approx(np.max(err[keep]) / np.max(np.abs(T_hs)), rel=1e-12)
    assert m["T_hs_rms_error_N_m"] == pytest.approx(np.sqrt(np.mean(err[keep] ** 2)), rel=1e-12)
    assert m["excluded_windows"]["startup_s"] == [0.0, 0.5]
    # dwell-time verdict: every switch identified at any time, the new stay lasting D - Delta after it (the run's
    # last stay, ended by the run, is not judged), the windows' torques within the envelope's
    dwell = res.verdict("dwell_time/discrete")
    left = next(a for a in dwell.assumptions if a.name == "stay_left_after_identification_s")
    ended = res.transitions[:-1]
    assert left.measured == pytest.approx(min(t["stay_end_s"] - max(t["identified_at_s"], t["time_s"])
                                              for t in ended))
    assert left.holds == (left.measured >= 0.010 - 1e-12)
    i_hs = list(r.signal("T_hs")[sample_indices(r, TS)])
    impact = next(t for t in res.transitions if t["kind"] == "traverse -> contact")
    k0, k1 = int(np.searchsorted(t, impact["time_s"])), int(np.searchsorted(t, impact["identified_at_s"]))
    torque = next(a for a in dwell.assumptions if a.name == "envelope.entry_window_torque_N_m")
    assert torque.measured == pytest.approx(max(abs(v) for v in i_hs[k0:k1 + 1]), rel=1e-12)
    assert dwell.measured <= dwell.bound  # the ultimate bound Z is far above what simulation shows


def test_distinguishability_is_measured_not_certified():
    res = _verified("tip-out", False)
    d = [c for c in res.certificates if c.kind == "distinguishability"]
    assert {c.mode for c in d} == {"negative_contact", "traverse", "positive_contact"}
    assert all(not c.certified and 0.0 <= c.measured <= 1.0 for c in d)
    _, meas, out = _independent("tip-out", False)
    # in the traverse the contact generator's residual is compared with the contact sigma
    trav = res.verdict("distinguishability/discrete/traverse")
    sigma_c = gains_from_document(_doc()).modes["positive_contact"].detection_discrete.sigma
    entry = trav.details["entries"][0]
    k0 = int(np.searchsorted(meas.t_s, entry["time_s"])) + 10
    k_end = k0 + entry["samples"]
    assert trav.measured == pytest.approx(np.mean(out["residual_contact"][k0:k_end] > sigma_c), abs=1e-12)


def test_continuous_records_are_listed_not_verified():
    res = _verified("tip-out", False)
    continuous = [r["id"] for r in _doc()["certificates"] if r["time"] == "continuous"]
    assert sorted(s["id"] for s in res.not_verified) == sorted(continuous)
    discrete = {r["id"] for r in _doc()["certificates"] if r["time"] == "discrete"}
    inertia = {f"motor_inertia/decay/{label}" for label in _doc()["motor_inertia"]["P"]}  # the section's decay
    bands = {"error_band/discrete", "error_band/robust"}  # the band for the file's parameters, and over the box
    assert {c.id for c in res.certificates if c.certified} == discrete | bands | inertia


# --------------------------------------------------------------------------------------------- broken gain files


def test_sigma_scaled_down_violates_detection_delay():
    """The judge alone says violated; verify, whose re-check finds sigma uncertified, says assumption not met."""
    bad = _scaled_sigma(_doc(), 1e-4, records=True, modes=True)
    res = vf.verify(bad, load_params(), get_scenario("tip-out", duration_s=3.5), noise=False, seed=0,
                    plant=cached_plant("default"))
    rec = res.verdict("detection_delay/discrete/traverse")
    assert rec.verdict == vf.ASSUMPTION_NOT_MET and rec.measured > rec.bound
    assert [a.name for a in rec.failed_assumptions] == ["recheck"]
    assert rec.details["measured_verdict"] == vf.VIOLATED
    assert res.passed and not res.passed_strict
    # the judges alone (no re-check): violated, every measured assumption met
    doc = vf.observer_gains_for(bad, load_params())
    certs = vf.evaluate(doc, _run_of(doc, "tip-out", 3.5))[0]
    judged = next(c for c in certs if c.id == "detection_delay/discrete/traverse")
    assert judged.verdict == vf.VIOLATED and all(a.holds for a in judged.assumptions)


def test_runtime_sigma_differing_from_the_record_is_an_assumption_not_met():
    bad = _scaled_sigma(_doc(), 1e-3, records=False, modes=True)
    res = vf.verify(bad, load_params(), get_scenario("tip-out", duration_s=3.5), noise=False, seed=0,
                    plant=cached_plant("default"))
    rec = res.verdict("detection_delay/discrete/negative_contact")
    assert rec.verdict == vf.ASSUMPTION_NOT_MET
    assert "runtime_runs_record" in [a.name for a in rec.failed_assumptions]


def test_sample_time_mismatch_is_bad_input():
    params = load_params().with_overrides({"sensors": {"sample_time_s": 0.002}})
    with pytest.raises(HybridcertInputError, match="sample time"):
        vf.verify(_doc(), params, get_scenario("tip-out"), noise=False, seed=0)


# --------------------------------------------------------------------------------------------- output files


def test_written_json_and_csv(tmp_path):
    res = _verified("tip-out", False)
    out = tmp_path / "run"
    vf.write_verification(out, res)
    assert sorted(p.name for p in out.iterdir()) == ["estimates.csv", "verification.json"]
    doc = json.loads((out / "verification.json").read_text())
    for key in ("certificates", "metrics", "scenario", "noise", "seed", "gain_file", "not_verified", "transitions"):
        assert key in doc
    assert doc["scenario"]["name"] == "tip-out" and doc["noise"] is False and doc["seed"] == 0
    assert doc["gain_file"]["parameters_sha256"] == _doc()["provenance"]["parameters_sha256"]
    assert doc["gain_file"]["plant_parameters_equal_gain_file"] is True
    for c in doc["certificates"]:
        assert {"id", "kind", "verdict", "measured", "bound", "assumptions", "note"} <= set(c)
        assert c["verdict"] in vf.VERDICTS
    for key in ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m", "theta_b_max_error_rad",
                "convergence_time_s", "detection_delays_s", "mode_sequence_true", "mode_sequence_estimated"):
        assert key in doc["metrics"]
    lines = (out / "estimates.csv").read_text().splitlines()
    assert lines[0].split(",") == list(vf.ESTIMATE_COLUMNS)
    assert len(lines) == 1 + res.series["t_s"].size
    row = lines[1].split(",")
    assert row[1] == "positive_contact" and float(row[0]) == 0.0


def test_nothing_is_written_on_error(tmp_path, monkeypatch):
    res = _verified("tip-out", False)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(HybridcertInputError):
        vf.write_verification(blocker, res)
    with pytest.raises(HybridcertInputError):
        vf.write_verification(blocker / "sub", res)
    assert not (blocker / "sub").exists()

    def boom(series):
        raise RuntimeError("render failed")

    monkeypatch.setattr(vf, "estimates_csv_text", boom)
    with pytest.raises(RuntimeError):
        vf.write_verification(tmp_path / "new", res)
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------------------------- the command


@pytest.fixture(scope="module")
def gain_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gains")
    good, bad = folder / "gains.yaml", folder / "bad.yaml"
    write_gain_file(good, _doc())
    write_gain_file(bad, _scaled_sigma(_doc(), 1e-4, records=True, modes=True))
    return good, bad


def _cli(*args: str):
    return runner.invoke(cli.app, ["verify", *args])


def test_cli_exit_0_when_nothing_is_violated(gain_files, tmp_path):
    good, _ = gain_files
    result = _cli(str(good), "--scenario", "tip-out", "--no-noise", "--duration-s", "3.5", "--out", str(tmp_path))
    assert result.exit_code == 0, result.stdout + result.stderr
    assert "detection_delay/discrete/traverse" in result.stdout
    assert "positive_contact -> traverse -> negative_contact" in result.stdout
    assert (tmp_path / "verification.json").exists() and (tmp_path / "estimates.csv").exists()


def test_cli_exit_1_when_a_certificate_is_violated(gain_files, tmp_path, monkeypatch):
    good, _ = gain_files

    def broken_promise(ev, record):  # a judge whose promise failed with every assumption met
        v = vf.JUDGES_DEFAULT["detection_delay"](ev, record)
        return vf.CertificateVerdict(**{**v.__dict__, "verdict": vf.VIOLATED})

    monkeypatch.setitem(vf.JUDGES, "detection_delay", broken_promise)
    result = _cli(str(good), "--scenario", "tip-out", "--no-noise", "--duration-s", "3.5", "--out", str(tmp_path))
    assert result.exit_code == 1, result.stdout + result.stderr
    assert "VIOLATED detection_delay/discrete/" in result.stdout
    assert json.loads((tmp_path / "verification.json").read_text())["passed"] is False


def test_cli_assumption_not_met_exits_0_and_1_with_strict(gain_files, tmp_path):
    _, bad = gain_files  # sigma scaled down: the re-check fails the threshold and detection-delay records
    args = ["--scenario", "tip-out", "--no-noise", "--duration-s", "3.5"]
    result = _cli(str(bad), *args, "--out", str(tmp_path / "a"))
    assert result.exit_code == 0, result.stdout + result.stderr
    assert "ASSUMPTION NOT MET detection_delay/discrete/traverse: its re-check fails" in result.stdout
    strict = _cli(str(bad), *args, "--strict", "--out", str(tmp_path / "b"))
    assert strict.exit_code == 1, strict.stdout + strict.stderr
    assert "--strict:" in strict.stdout
    assert json.loads((tmp_path / "b" / "verification.json").read_text())["passed_strict"] is False


def test_cli_too_short_a_run_is_not_judged_and_exits_0(gain_files, tmp_path):
    good, _ = gain_files
    result = _cli(str(good), "--scenario", "tip-out", "--duration-s", "0.1", "--out", str(tmp_path))
    assert result.exit_code == 0, result.stdout + result.stderr
    doc = json.loads((tmp_path / "verification.json").read_text())
    by_id = {c["id"]: c for c in doc["certificates"]}
    for cid in ("dwell_time/discrete", "detection_delay/discrete/traverse", "decay/estimation/discrete/traverse",
                "threshold/discrete/negative_contact"):
        assert by_id[cid]["verdict"] == vf.NOT_JUDGED and by_id[cid]["note"].startswith("not judged: ")
    assert not any(c["verdict"] == vf.VIOLATED for c in doc["certificates"] if c["certified"])
    assert doc["verdict_counts"]["not judged"] >= 12
    assert "not judged" in result.stdout
    assert _cli(str(good), "--scenario", "tip-out", "--duration-s", "0.1", "--strict",
                "--out", str(tmp_path / "s")).exit_code == 1


@pytest.mark.parametrize(("args", "fragment"), [
    (["missing.yaml", "--scenario", "tip-out"], "gain file not found"),
    (["GOOD", "--scenario", "no-such"], "unknown scenario"),
    (["GOOD", "--scenario", "tip-out", "--duration-s", "-1"], "--duration-s"),
    (["GOOD", "--scenario", "tip-out", "--seed", "-3"], "--seed"),
    (["GOOD", "--scenario", "tip-out", "--params", "missing-params.yaml"], "parameter file not found"),
])
def test_cli_exit_2_on_bad_input(gain_files, tmp_path, args, fragment):
    good, _ = gain_files
    out = tmp_path / "out"
    args = [str(good) if a == "GOOD" else str(tmp_path / a) if a.endswith(".yaml") else a for a in args]
    result = _cli(*args, "--out", str(out))
    assert result.exit_code == 2, result.stdout + result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_cli_malformed_gain_file_is_bad_input(tmp_path):
    bad = tmp_path / "g.yaml"
    bad.write_text("schema_version: 1\nmodes: {}\ncertificates: []\n")
    result = _cli(str(bad), "--scenario", "tip-out", "--out", str(tmp_path / "out"))
    assert result.exit_code == 2, result.stdout + result.stderr
    assert len(result.stderr.splitlines()) == 1 and result.stderr.startswith("error: ")
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------- with noise


@pytest.mark.slow
def test_noisy_runs_meet_the_noise_assumption_and_record_the_seed():
    for scenario in ("tip-out", "sine"):
        res = _verified(scenario, True, 3)
        assert res.seed == 3 and res.noise
        rec = res.verdict("detection_delay/discrete/traverse")
        noise = next(a for a in rec.assumptions if a.name == "noise_radius")
        r, meas, _ = _independent(scenario, True, 3)
        rows = sample_indices(r, TS)
        scale = _doc()["scaling"]["outputs"]
        by_hand = np.sqrt(sum(((meas.columns[c] - r.state(s)[rows]) / scale[c]) ** 2 for c, s in (
            ("T_m_N_m", "T_m"), ("omega_m_rad_s", "omega_m"), ("omega_w_rad_s", "omega_w"))))
        assert noise.measured == pytest.approx(np.max(by_hand), rel=1e-12)
        assert noise.holds and 0 < noise.measured < noise.bound
        assert res.metrics["mode_sequence_true"][0] == "positive_contact"
        assert res.metrics["mode_sequence_true"][-1] == "negative_contact"
        assert not res.violated


# --------------------------------------------------------------------------------------------- verdicts that can fail


def test_nominal_tip_out_records_hold_or_are_not_judged():
    res = _verified("tip-out", False)
    certified = [c for c in res.certificates if c.certified]
    assert {c.verdict for c in certified} <= {vf.HOLDS, vf.NOT_JUDGED}, [(c.id, c.verdict) for c in certified]
    assert res.verdict("detection_delay/discrete/traverse").verdict == vf.HOLDS
    assert res.verdict("dwell_time/discrete").verdict == vf.HOLDS
    assert res.preconditions["global_failures"] == [] and res.preconditions["record_failures"] == []
    for c in certified:
        names = [a.name for a in c.assumptions]
        if c.details.get("plant_independent"):  # a decay measured on the two observer copies: the observer alone
            assert {"recheck", "gain_file_consistency"} <= set(names)
            assert not {"plant_parameters_equal_gain_file", "noise_radius"} & set(names)
        elif c.details.get("robust"):  # the band over the box: any plant inside it
            assert {"recheck", "gain_file_consistency", "plant_parameters_in_box"} <= set(names)
            assert "plant_parameters_equal_gain_file" not in names
        else:
            assert {"recheck", "model_and_runtime_consistency", "plant_parameters_equal_gain_file"} <= set(names)


def test_decay_fit_on_the_nominal_tip_out_recovers_at_least_the_certified_rate():
    rec = _verified("tip-out", False).verdict("decay/detection/discrete/positive_contact")
    assert rec.verdict == vf.HOLDS
    d = rec.details
    fits = [f for f in d["decay_fits"] if f["long_enough"]]
    assert fits and all(f["samples"] >= d["decay_min_samples"] for f in fits)
    worst_fit = min(f["rate_per_s"] for f in fits)
    assert worst_fit >= d["certified_rate_per_s"] > d["allowed_rate_per_s"]  # fitted 1386/s >= 1181/s > allowed
    assert d["fitted_contraction_worst"] <= d["certified_contraction"]
    assert d["allowed_rate_per_s"] == pytest.approx(
        -math.log(d["certified_contraction"] + (1 - d["certified_contraction"]) / 10) / TS)
    # measured and bound: the two observer copies' slowest step against the certified rate
    assert rec.bound == pytest.approx(d["certified_rate_per_s"])
    assert rec.measured == pytest.approx(-math.log(d["twin_worst_ratio"]) / TS) and rec.measured >= rec.bound


def test_contraction_fit_by_hand():
    t = np.arange(60) * TS
    norm = np.where(t < 0.005, 1e-3, 50 * 0.3 ** ((t - 0.005) / TS) + 1e-3)
    fit = mx.fit_contraction(t, norm, 0.0, 0.06, TS, floor_factor=10, min_samples=4)
    assert fit.peak_time_s == pytest.approx(0.005) and fit.long_enough
    assert fit.floor == pytest.approx(1e-3)
    assert fit.contraction_per_sample == pytest.approx(0.3, rel=0.05)
    assert all(norm[5:5 + fit.samples] > 10 * fit.floor)
    short = mx.fit_contraction(t, norm, 0.0, 0.06, TS, floor_factor=10, min_samples=4, floor=5.0)
    assert not short.long_enough and short.rate_per_s is None  # only 50, 15 above 50: too few samples


def test_a_decay_claim_faster_than_the_runtime_is_violated_by_the_judge():
    """The decay judge fails a record whose contraction the measured error does not reach (no re-check here)."""
    bad = _doc()
    rec = next(r for r in bad["certificates"] if r["id"] == "decay/detection/discrete/positive_contact")
    rec["data"]["contraction"] = 0.1  # the runtime's generator contracts by ~0.25 per sample
    doc = vf.observer_gains_for(bad, load_params())
    certs = vf.evaluate(doc, _run_of(doc, "tip-out", 3.5))[0]
    judged = next(c for c in certs if c.id == rec["id"])
    assert judged.verdict == vf.VIOLATED and judged.measured < judged.bound
    res = vf.verify(bad, load_params(), get_scenario("tip-out", duration_s=3.5), noise=False, seed=0,
                    plant=cached_plant("default"))
    full = res.verdict(rec["id"])  # the re-check fails the claim too: not owed, the measurement kept
    assert full.verdict == vf.ASSUMPTION_NOT_MET and full.details["measured_verdict"] == vf.VIOLATED


def _broken(change) -> vf.VerificationResult:
    bad = _doc()
    change(bad)
    return vf.verify(bad, load_params(), get_scenario("tip-out", duration_s=3.5), noise=False, seed=0,
                     plant=cached_plant("default"))


def _runtime_mismatch(c: vf.CertificateVerdict) -> str:
    return next(a.how for a in c.failed_assumptions if a.name == "runtime_runs_record")


def test_entry_gains_removed_are_not_what_the_dwell_time_record_certifies():
    def drop(doc):
        for entry in doc["modes"].values():
            entry["estimation_discrete"].pop("G_entry", None)

    res = _broken(drop)
    dwell = res.verdict("dwell_time/discrete")
    assert dwell.verdict == vf.ASSUMPTION_NOT_MET
    assert "G_entry: the runtime runs 0 entry gains, the record certifies 10" in _runtime_mismatch(dwell)
    assert not res.passed_strict


def test_traverse_estimator_running_the_contact_model_is_an_assumption_not_met():
    def swap(doc):
        doc["modes"]["traverse"]["estimation_discrete"]["A"] = copy.deepcopy(
            doc["modes"]["positive_contact"]["estimation_discrete"]["A"])

    res = _broken(swap)
    for cid in ("decay/estimation/discrete/traverse", "decay/estimation_loaded/discrete/traverse",
                "dwell_time/discrete"):
        c = res.verdict(cid)
        assert c.verdict == vf.ASSUMPTION_NOT_MET, cid
        assert "modes.traverse.estimation_discrete.A" in _runtime_mismatch(c)


def test_shaft_damping_times_ten_in_the_runtime_constants_is_an_assumption_not_met():
    def damp(doc):
        doc["runtime"]["half_shaft_damping_N_m_s_per_rad"] *= 10

    res = _broken(damp)
    certified = [c for c in res.certificates if c.certified]
    assert all(c.verdict == vf.ASSUMPTION_NOT_MET for c in certified)
    ids = [f["id"] for f in res.preconditions["global_failures"]]
    assert "runtime_constants/runtime.half_shaft_damping_N_m_s_per_rad" in ids
    for c in certified:  # the plant is the file's: the runtime constant is the file's inconsistency with itself
        failed = [a.name for a in c.failed_assumptions]
        assert ("gain_file_consistency" if c.details.get("plant_independent") or c.details.get("robust")
                else "model_and_runtime_consistency") in failed, c.id


def test_shaft_damping_times_ten_in_the_gain_files_parameters_is_an_assumption_not_met():
    def damp(doc):
        doc["runtime"]["half_shaft_damping_N_m_s_per_rad"] *= 10
        doc["parameters"]["driveline"]["half_shaft_damping_N_m_s_per_rad"] *= 10

    res = _broken(damp)  # the simulated plant is the nominal one: its parameters are not the file's
    for c in (c for c in res.certificates if c.certified):
        if c.details.get("plant_independent"):  # the observer's own recursion: the plant is not blamed
            assert "plant parameters differ" not in c.note, c.id
            # the file is not consistent with itself (its motor inertia section was built for the other damping)
            assert c.verdict == vf.ASSUMPTION_NOT_MET and "motor_inertia/models" in c.note, c.id
            assert [a.name for a in c.failed_assumptions] == ["gain_file_consistency"]
            continue
        assert c.verdict == vf.ASSUMPTION_NOT_MET
        if c.details.get("robust"):  # its band and the box were built for the other damping: the file is wrong
            assert {a.name for a in c.failed_assumptions} == {"recheck", "gain_file_consistency"}, c.note
            assert "parameter_box/vertices" in c.note and "plant parameters differ" not in c.note
            continue
        assert "driveline.half_shaft_damping_N_m_s_per_rad 300 -> 30 (-90 %)" in c.note
        assert "measured_verdict" in c.details


def test_a_perturbed_plant_is_an_assumption_not_met_naming_the_parameter():
    params = load_params().with_overrides({"wheel": {"inertia_kg_m2": load_params().wheel.inertia_kg_m2 * 1.05}})
    res = vf.verify(_doc(), params, get_scenario("tip-out", duration_s=3.5), noise=False, seed=0)
    assert not res.parameters_match
    assert [d["name"] for d in res.preconditions["plant_parameter_differences"]] == ["wheel.inertia_kg_m2"]
    independent = [c for c in res.certificates if c.certified and c.details.get("plant_independent")]
    assert {c.id for c in independent} >= {"decay/detection/discrete/positive_contact",
                                            "motor_inertia/decay/positive_contact"}
    for c in independent:  # the decay of the observer's own recursions, measured on its two copies: no plant in it
        assert c.verdict in (vf.HOLDS, vf.NOT_JUDGED), c.id
        assert "plant_parameters_equal_gain_file" not in [a.name for a in c.assumptions]
    assert sum(c.verdict == vf.HOLDS for c in independent) >= 4
    robust = res.verdict("error_band/robust")  # the plant is inside the box: the band over it is judged
    assert robust.verdict == vf.HOLDS and "plant_parameters_equal_gain_file" not in [a.name for a in
                                                                                     robust.assumptions]
    for c in (c for c in res.certificates if c.certified and not c.details.get("plant_independent")
              and c is not robust):
        assert c.verdict == vf.ASSUMPTION_NOT_MET, c.id
        assert "plant parameters differ from the gain file's: wheel.inertia_kg_m2" in c.note and "(+5 %)" in c.note
        assert c.details["measured_verdict"] in (vf.HOLDS, vf.VIOLATED, vf.NOT_JUDGED)
    dwell = res.verdict("dwell_time/discrete")
    unmet = next(a for a in dwell.failed_assumptions if a.name == "plant_parameters_equal_gain_file")
    assert unmet.measured == pytest.approx(0.05)


def test_how_far_the_plant_had_gone_when_each_transition_was_identified():
    """Per transition: the relative speed at the transition, the lash opened (leaving contact) or |T_hs| (entering
    it) at the identification, recomputed here from the simulated truth."""
    res = _verified("sine", False)
    r, m, _ = _independent("sine", False)
    rows = sample_indices(r, TS)
    theta = r.state("theta_b")[rows]
    T_hs = r.signal("T_hs")[rows]
    rel = r.state("omega_m")[rows] / 7.881 - r.state("omega_w")[rows]
    t = np.asarray(m.columns["t_s"])
    for tr in res.transitions:
        k0 = int(np.searchsorted(t, tr["time_s"] - 1e-12))
        k_id = int(np.searchsorted(t, tr["identified_at_s"] - 1e-12))
        assert tr["relative_speed_at_transition_rad_s"] == pytest.approx(abs(rel[k0]), rel=1e-9)
        if tr["target"] == "traverse":
            assert tr["lash_opened_at_identification_rad"] == pytest.approx(abs(theta[k_id] - theta[k0]), rel=1e-9)
            assert tr["lash_opened_torque_equivalent_N_m"] == pytest.approx(
                8000.0 * tr["lash_opened_at_identification_rad"])
        else:
            assert tr["T_hs_at_identification_N_m"] == pytest.approx(abs(T_hs[k_id]), rel=1e-9, abs=1e-12)
    first = res.transitions[0]  # the sine's slow first crossing: the lash opens at a few mrad/s
    assert first["target"] == "traverse" and first["relative_speed_at_transition_rad_s"] < 0.01
    per_kind = res.metrics["identification"]["per_kind"]
    assert per_kind["contact -> traverse"]["max_lash_opened_at_identification_rad"] == max(
        tr["lash_opened_at_identification_rad"] for tr in res.transitions if tr["target"] == "traverse")
    assert "max_T_hs_at_identification_N_m" in per_kind["traverse -> contact"]


def test_a_dwell_time_bound_below_the_measured_error_is_violated_by_the_judge():
    """The dwell-time judge fails a record whose ultimate bound the measured error exceeds (no re-check here): the
    verdict follows the measurement, it is not kept by default."""
    bad = _doc()
    rec = next(r for r in bad["certificates"] if r["id"] == "dwell_time/discrete")
    doc = vf.observer_gains_for(bad, load_params())
    run = _run_of(doc, "tip-out", 3.5)
    good = next(c for c in vf.evaluate(doc, run)[0] if c.id == rec["id"])
    assert good.verdict == vf.HOLDS and 0 < good.measured < good.bound
    rec["data"]["ultimate_bound"] = 0.5 * good.measured
    doc = vf.observer_gains_for(bad, load_params())
    judged = next(c for c in vf.evaluate(doc, run)[0] if c.id == rec["id"])
    assert judged.verdict == vf.VIOLATED
    assert judged.measured == pytest.approx(good.measured) and judged.bound == pytest.approx(0.5 * good.measured)


def test_a_switch_identified_after_delta_is_covered_by_its_window_torque():
    """The noisy sine's first opening, identified 19.3 ms late (Delta = 10 ms): the discrete dwell-time record
    covers every switch identified at any time, and holds; its assumptions name the windows' torques and the stay
    left after each identification, not the delay."""
    res = _verified("sine", True)
    dwell = res.verdict("dwell_time/discrete")
    assert dwell.verdict == vf.HOLDS, dwell.failed_assumptions
    late = [t for t in res.transitions if t["identification_delay_s"] > DELTA_S]
    assert late and all(t["kind"] == "contact -> traverse" for t in late)
    names = {a.name for a in dwell.assumptions}
    assert {"stay_left_after_identification_s", "envelope.loss_window_torque_N_m",
            "envelope.entry_window_torque_N_m"} <= names
    assert "identified_within_delta" not in names
    per_kind = res.metrics["identification"]["per_kind"]
    assert per_kind["contact -> traverse"]["max_window_torque_N_m"] < 0.5 * 60.0
    assert per_kind["traverse -> contact"]["max_window_torque_N_m"] < 0.5 * 150.0
