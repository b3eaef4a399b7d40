"""The requirements of ``verify --require``: reading KEY=VALUE, and judging a verification document."""

from __future__ import annotations

import math

import pytest

from hybridcert.certificates.verification import requirements as rq


def _document(**metrics_overrides) -> dict:
    metrics = {"T_hs_max_error_fraction_of_peak": 0.015, "T_hs_max_error_N_m": 3.0, "T_hs_peak_N_m": 200.0,
               "T_hs_max_error_time_s": 3.29, "mode_sequence_true": ["positive_contact", "traverse",
                                                                      "negative_contact"],
               "mode_sequence_estimated": ["positive_contact", "traverse", "negative_contact"]}
    metrics.update(metrics_overrides)
    return {
        "metrics": metrics,
        "transitions": [
            {"time_s": 3.0875, "target": "traverse", "identification_delay_s": 0.0055, "early": False},
            {"time_s": 3.20, "target": "negative_contact", "identification_delay_s": 0.0017, "early": False},
        ],
        "certificates": [
            {"id": "dwell_time/discrete", "certified": True, "verdict": "holds", "assumptions": []},
            {"id": "decay/estimation/discrete/traverse", "certified": True, "verdict": "not judged",
             "assumptions": []},
            {"id": "distinguishability/discrete/traverse", "certified": False, "verdict": "violated",
             "assumptions": []},
        ],
    }


@pytest.mark.parametrize(("item", "key", "limit", "unit"), [
    ("T_hs_error=2%", "T_hs_error", 0.02, "fraction of peak"),
    ("T_hs_error = 0.5 %", "T_hs_error", 0.005, "fraction of peak"),
    ("T_hs_error=5Nm", "T_hs_error", 5.0, "N m"),
    ("T_hs_error=5 N m", "T_hs_error", 5.0, "N m"),
    ("identification_delay=10ms", "identification_delay", 0.010, "s"),
    ("identification_delay=0.02s", "identification_delay", 0.02, "s"),
    ("mode_sequence=exact", "mode_sequence", "exact", ""),
    ("certificates=hold", "certificates", "hold", ""),
    ("certificates=STRICT", "certificates", "strict", ""),
])
def test_parse(item, key, limit, unit):
    r = rq.parse_requirement(item)
    assert (r.key, r.unit) == (key, unit)
    assert r.limit == pytest.approx(limit) if isinstance(limit, float) else r.limit == limit


def test_identification_delay_spec_is_the_gain_files_delta():
    r = rq.parse_requirement("identification_delay=spec", spec_delay_s=0.010)
    assert r.limit == 0.010 and r.text == "spec (10 ms)"
    with pytest.raises(rq.RequirementError, match="states no detection_delay_s"):
        rq.parse_requirement("identification_delay=spec")


@pytest.mark.parametrize(("item", "fragment"), [
    ("T_hs_error", "expected KEY=VALUE"),
    ("T_hs_error=", "expected KEY=VALUE"),
    ("T_hs_error=2", "percentage of the peak"),
    ("T_hs_error=2kg", "percentage of the peak"),
    ("speed=1", "unknown requirement"),
    ("identification_delay=10", "a time with its unit"),
    ("mode_sequence=close", "the only value is 'exact'"),
    ("certificates=maybe", "expected one of hold, strict"),
])
def test_parse_refuses(item, fragment):
    with pytest.raises(rq.RequirementError, match=fragment):
        rq.parse_requirement(item)


def test_a_key_given_twice_is_refused():
    with pytest.raises(rq.RequirementError, match="given more than once"):
        rq.parse_requirements(["T_hs_error=2%", "T_hs_error=3%"])


def test_T_hs_error_percent_and_absolute():
    doc = _document()
    met = rq.evaluate(rq.parse_requirement("T_hs_error=2%"), doc)
    assert met.met and met.measured == 0.015 and met.measured_text == "1.5 %"
    assert "3 N m at t = 3.2900 s is 1.5 % of peak |T_hs| 200 N m (<= 2 %)" in met.note
    tight = rq.evaluate(rq.parse_requirement("T_hs_error=1%"), doc)
    assert not tight.met and "(> 1 %)" in tight.note
    assert rq.evaluate(rq.parse_requirement("T_hs_error=3Nm"), doc).met  # 3.0 <= 3: at the bound is met
    assert not rq.evaluate(rq.parse_requirement("T_hs_error=2.9Nm"), doc).met
    nothing = rq.evaluate(rq.parse_requirement("T_hs_error=2%"), _document(T_hs_max_error_fraction_of_peak=None))
    assert not nothing.met and nothing.measured is None


def test_mode_sequence_names_where_it_departs():
    doc = _document(mode_sequence_estimated=["positive_contact", "negative_contact"])
    r = rq.evaluate(rq.parse_requirement("mode_sequence=exact"), doc)
    assert not r.met and "at stay 2" in r.note
    assert rq.evaluate(rq.parse_requirement("mode_sequence=exact"), _document()).met


def test_identification_delay_worst_early_and_never():
    doc = _document()
    r = rq.evaluate(rq.parse_requirement("identification_delay=10ms"), doc)
    assert r.met and r.measured == pytest.approx(0.0055) and "into traverse" in r.note
    assert not rq.evaluate(rq.parse_requirement("identification_delay=5ms"), doc).met
    doc["transitions"][1].update(identification_delay_s=-0.0716, early=True)  # 71.6 ms early: wrong that long
    early = rq.evaluate(rq.parse_requirement("identification_delay=10ms"), doc)
    assert not early.met and early.measured == pytest.approx(0.0716) and "(early)" in early.note
    doc["transitions"][0]["identification_delay_s"] = None
    never = rq.evaluate(rq.parse_requirement("identification_delay=10ms"), doc)
    assert not never.met and never.measured == math.inf and never.measured_text == "never"
    assert "1 of 2 transitions never identified (first: into traverse at t = 3.0875 s)" in never.note
    assert never.to_dict()["measured"] is None  # strict JSON


def test_certificates_hold_and_strict():
    doc = _document()
    hold = rq.evaluate(rq.parse_requirement("certificates=hold"), doc)
    assert hold.met and hold.measured_text == "1 of 2 hold"  # the measured-only entry is not counted
    strict = rq.evaluate(rq.parse_requirement("certificates=strict"), doc)
    assert not strict.met and "decay/estimation/discrete/traverse not judged" in strict.note
    doc["certificates"][0].update(verdict="assumption not met",
                                  assumptions=[{"name": "plant_parameters_equal_gain_file", "holds": False},
                                               {"name": "noise_radius", "holds": True}])
    unmet = rq.evaluate(rq.parse_requirement("certificates=hold"), doc)
    assert not unmet.met
    assert "dwell_time/discrete assumption not met (plant_parameters_equal_gain_file)" in unmet.note


def test_evaluate_all_keeps_the_order_and_all_met():
    reqs = rq.parse_requirements(["mode_sequence=exact", "T_hs_error=1%"])
    judged = rq.evaluate_all(reqs, _document())
    assert [j.requirement.key for j in judged] == ["mode_sequence", "T_hs_error"]
    assert [j.met for j in judged] == [True, False] and not rq.all_met(judged)
    assert judged[1].to_dict() == {"key": "T_hs_error", "required": "1%", "limit": 0.01, "unit": "fraction of peak",
                                   "measured": 0.015, "measured_text": "1.5 %", "met": False,
                                   "note": judged[1].note}
