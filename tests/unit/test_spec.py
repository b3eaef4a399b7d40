"""The design spec: defaults, partial files, command-line overrides, one-line errors."""

from __future__ import annotations

import pytest

from hybridcert.synthesis.spec import SpecError, default_spec, load_spec


def test_defaults_are_the_documented_ones():
    s = default_spec()
    assert (s.sample_time_s, s.detection_delay_s, s.min_dwell_s) == (0.001, 0.010, 0.020)
    assert s.threshold_factor == 2.0 and s.threshold is None
    assert s.envelope.twist_rate_rad_s == 5.0


def test_partial_file_and_overrides(tmp_path):
    f = tmp_path / "spec.yaml"
    f.write_text("detection_delay_s: 0.012\nenvelope:\n  twist_rate_rad_s: 3.0\n")
    s = load_spec(f, min_dwell_s=0.03)
    assert s.detection_delay_s == 0.012 and s.min_dwell_s == 0.03
    assert s.envelope.twist_rate_rad_s == 3.0 and s.envelope.T_m_N_m == 144.0
    assert load_spec(f, detection_delay_s=0.015).detection_delay_s == 0.015  # the command line wins


@pytest.mark.parametrize(("text", "expected"), [
    ("detection_delay_s: -1\n", "detection_delay_s"),
    ("envelope:\n  twist_rate: 3\n", "unknown key 'envelope.twist_rate'"),
    ("lmi:\n  detection_cond_max: 0.5\n", "lmi.detection_cond_max"),
    ("threshold_factor: 1.0\n", "threshold_factor"),
    ("min_dwell_s: 0.005\n", "must exceed detection_delay_s"),
    ("[1, 2\n", "not valid YAML"),
])
def test_bad_spec_is_one_line_naming_the_field(tmp_path, text, expected):
    f = tmp_path / "bad_spec.yaml"
    f.write_text(text)
    with pytest.raises(SpecError) as err:
        load_spec(f)
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_missing_spec_file(tmp_path):
    with pytest.raises(SpecError, match="not found"):
        load_spec(tmp_path / "nope.yaml")
