"""Parameter files: defaults reproduce Table I, partial overrides, and one clear error per bad value."""

from __future__ import annotations

import math

import pytest

from hybridcert.models.errors import ParameterError
from hybridcert.models.parameters import default_params, load_params, params_json_schema

TABLE_I = {
    ("motor", "peak_power_W"): 45000,
    ("motor", "max_torque_N_m"): 144,
    ("vehicle", "mass_kg"): 1360,
    ("vehicle", "wheelbase_m"): 2.5,
    ("vehicle", "drag_coefficient"): 0.32,
    ("wheel", "radius_m"): 0.295,
    ("driveline", "gear_ratio"): 7.881,
    ("driveline", "efficiency"): 0.96,
    ("motor", "time_constant_s"): 0.05,
}


def test_defaults_reproduce_table_one():
    p = default_params().to_dict()
    for (group, key), value in TABLE_I.items():
        assert p[group][key] == value, f"{group}.{key}"
    assert p["driveline"]["half_shaft_count"] == 2
    assert p["sensors"]["sample_time_s"] == 0.001
    # realistic sensor noise, not zero (docs/design.md §2)
    assert p["sensors"]["omega_w_noise_std_rad_s"] > 0 and p["sensors"]["T_m_noise_std_N_m"] > 0


def test_partial_file_overrides_key_by_key(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("driveline:\n  half_shaft_count: 1\n  half_shaft_damping_N_m_s_per_rad: 0\n")
    p = load_params(f)
    assert p.driveline.half_shaft_count == 1
    assert p.driveline.half_shaft_damping_N_m_s_per_rad == 0.0
    assert p.driveline.gear_ratio == 7.881  # untouched keys keep the default
    assert p.content_hash() != default_params().content_hash()


def test_empty_file_is_the_default(tmp_path):
    f = tmp_path / "empty.yaml"
    f.write_text("")
    assert load_params(f) == default_params()


BAD = [
    ("motor:\n  foo: 1\n", "unknown key 'motor.foo'"),
    ("gearbox:\n  ratio: 3\n", "unknown key 'gearbox'"),
    ("motor:\n  inertia_kg_m2: -1\n", "motor.inertia_kg_m2"),
    ("motor:\n  time_constant_s: 0\n", "motor.time_constant_s"),
    ("driveline:\n  half_shaft_stiffness_N_m_per_rad: .nan\n", "driveline.half_shaft_stiffness_N_m_per_rad"),
    ("vehicle:\n  mass_kg: .inf\n", "vehicle.mass_kg"),
    ("driveline:\n  half_shaft_count: 1.5\n", "driveline.half_shaft_count"),
    ("driveline:\n  half_shaft_count: 0\n", "driveline.half_shaft_count"),
    ("driveline:\n  efficiency: 1.2\n", "driveline.efficiency"),
    ("driveline:\n  half_shaft_damping_N_m_s_per_rad: -0.1\n", "driveline.half_shaft_damping_N_m_s_per_rad"),
    ("driveline:\n  backlash_half_gap_rad: -0.01\n", "driveline.backlash_half_gap_rad"),
    ("motor: 3\n", "'motor' must be a mapping"),
    ("motor:\n  inertia_kg_m2: [1, 2\n", "not valid YAML"),
    ("- 1\n- 2\n", "top level must be a mapping"),
    ("wheel:\n  radius_m: abc\n", "wheel.radius_m"),
]


@pytest.mark.parametrize(("text", "expected"), BAD)
def test_bad_values_name_the_file_and_field(tmp_path, text, expected):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ParameterError) as err:
        load_params(f)
    msg = str(err.value)
    assert expected in msg
    assert str(f) in msg
    assert "\n" not in msg


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_params(tmp_path / "nope.yaml")


def test_nan_message_says_finite(tmp_path):
    f = tmp_path / "nan.yaml"
    f.write_text("wheel:\n  inertia_kg_m2: .nan\n")
    with pytest.raises(ParameterError, match="finite"):
        load_params(f)


def test_json_schema_lists_groups_and_units():
    schema = params_json_schema()
    assert set(schema["required"]) == {"motor", "driveline", "wheel", "vehicle", "tyre", "brake", "sensors"}
    motor = schema["$defs"]["MotorParams"]["properties"]
    assert motor["inertia_kg_m2"]["exclusiveMinimum"] == 0
    assert not math.isnan(default_params().brake.valve_area_m2)
