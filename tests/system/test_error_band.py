"""verify against the T_hs error band: every sample inside on the nominal plant (tip-out and sine, with noise),
the certified bound within 20x of the largest error, the terms beside their measured counterparts, the std's
calibration; and a band that is too narrow is judged violated at the sample it fails."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from hybridcert.certificates.verification import verify as vf
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from tests.support import cached_plant, default_gain_document


@functools.cache
def _verified(scenario: str) -> vf.VerificationResult:
    return vf.verify(default_gain_document(), load_params(), get_scenario(scenario), noise=True, seed=0,
                     plant=cached_plant("default"))


@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
def test_every_sample_is_inside_the_band(scenario):
    res = _verified(scenario)
    band = res.verdict("error_band/discrete")
    d = band.details
    assert d["coverage"]["band_fraction_inside"] == 1.0
    certified, measured = d["bounds"]["T_hs_error_N_m"]["certified"], d["bounds"]["T_hs_error_N_m"]["measured_max"]
    assert certified == pytest.approx(max(max(v) for v in default_gain_document().error_band.band_N_m.values()))
    # within 20x of the worst error over 200 seeds (10.5 tip-out, 16.2 sine: docs/certificates.md); one seed's worst
    # error is smaller on the sine (26.7 N m against 40.7 over 200 seeds)
    assert 1.0 < certified / measured <= (20.0 if scenario == "tip-out" else 30.0)
    # the band column and its verdict agree with the series
    s = res.series
    err = np.abs(s["T_hs_N_m"] - s["T_hs_hat_N_m"])
    assert np.all(err <= s["T_hs_band_N_m"])
    assert measured == pytest.approx(float(np.max(err[s["t_s"] >= res.options.startup_s])))
    # every term is at or above its measured counterpart
    for row in d["terms"]:
        if row["measured_N_m"] is not None:
            assert row["certified_N_m"] >= row["measured_N_m"], row
    # the std: 99.5 % within 3 std on one seed already, and the 3-std band not wider than twice the 99.7th percentile
    cov = d["coverage"]
    assert cov["std3_fraction_inside"] >= 0.995
    assert cov["std3_median_N_m"] <= 2.0 * cov["abs_error_p99_7_N_m"]
    # every assumption is met: the noisy sine's first lash opening, identified after Delta (19.3 ms), is covered by
    # the loss window, whose torque stays far below the envelope's and whose traverse lasts long after it
    assert band.verdict == "holds", [a for a in band.assumptions if not a.holds]
    by_name = {a.name: a for a in band.assumptions}
    delays = [t["identification_delay_s"] for t in res.transitions if t["kind"] == "contact -> traverse"]
    late = max(delays) > default_gain_document().spec.detection_delay_s
    assert late == (scenario == "sine")
    torque = by_name["envelope.loss_window_torque_N_m"]
    assert 0.0 < torque.measured < 0.5 * torque.bound
    left = by_name["stay_left_after_identification_s"]
    assert left.measured >= 2.0 * left.bound
    dwell = res.verdict("dwell_time/discrete")
    assert dwell.verdict == "holds", [a for a in dwell.assumptions if not a.holds]
    # the mechanism of each identified transition is named
    assert all(t["mechanism"] for t in res.transitions)


def test_a_band_too_narrow_is_violated_where_it_fails():
    doc = default_gain_document()
    params = load_params()
    scenario = get_scenario("tip-out")
    result = simulate(cached_plant("default"), scenario)
    m = measure(result, params.sensors, seed=0, noise=False)
    observed, x_hat, _ = vf.run_observer(doc, m.columns)
    run = vf.sample_run(result, m, params, doc, observed, x_hat)
    verdicts, *_ = vf.evaluate(doc, run)
    ok = next(v for v in verdicts if v.id == "error_band/discrete")
    assert ok.verdict == "holds"
    assert next(v for v in verdicts if v.id == "error_band/robust").verdict == "holds"
    err = np.abs(run.x_true[:, doc.state_index("T_hs_N_m")] - run.T_hs_hat)
    # the runtime outputs the band over the box; the nominal band is the same runtime's without the box's tables
    assert np.all(run.T_hs_band >= run.T_hs_band_nominal) and np.max(run.T_hs_band - run.T_hs_band_nominal) > 100
    for record, key in (("error_band/discrete", "T_hs_band_nominal"), ("error_band/robust", "T_hs_band")):
        narrow = replace(run, **{key: getattr(run, key) * 0.01})
        verdicts, *_ = vf.evaluate(doc, narrow)
        bad = next(v for v in verdicts if v.id == record)
        assert bad.verdict == "violated", record
        k = int(np.argmax(err - getattr(narrow, key)))
        assert bad.details["first_outside_s"] == pytest.approx(float(run.t_s[k]))
        assert bad.details["coverage"]["band_fraction_inside"] < 1.0
        other = next(v for v in verdicts if v.id != record and v.id.startswith("error_band/"))
        assert other.verdict == "holds"  # each record reads its own band
