"""The parameter box: its intervals, the per-mode vertex models (against CasADi), the ZOH remainder bound (against
the measured non-affinity), the gain file's section and its check (red on tampering), the Monte Carlo's draws."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from hybridcert.certificates import parameter_box as pb
from hybridcert.certificates.check import check_gain_file
from hybridcert.certificates.closed_form import observer_mode_matrices
from hybridcert.certificates.verification.montecarlo import (
    OUTSIDE_FACTOR,
    PERTURBED,
    draw_intervals,
    draw_runs,
)
from hybridcert.models.automaton import MODES
from hybridcert.models.mode_models import mode_models
from hybridcert.models.parameters import load_params
from hybridcert.observer.gainfile import GainDocument
from hybridcert.synthesis.spec import SpecError, default_spec, load_spec
from tests.support import default_gain_dict, default_gain_document

T_S = 1e-3
TYRE_SPEED = default_spec().tyre_speed_m_s
SCALES = [0.5, 0.05, 0.1, 5.0, 5.0]  # the default error_scale in the observer's state order


def _params() -> dict:
    return load_params().to_dict()


def _models() -> pb.BoxModels:
    return pb.vertex_models(_params(), default_spec().uncertainty, SCALES, T_S, tyre_speed_m_s=TYRE_SPEED)


# ------------------------------------------------------------------------------------------------- the box


def test_default_box_is_the_monte_carlos_twelve_parameters_at_ten_percent():
    box = pb.resolve_box(_params(), default_spec().uncertainty)
    assert [b.name for b in box] == [f"{g}.{k}" for g, k in PERTURBED]
    p = _params()
    for b in box:
        g, k = b.name.split(".")
        assert (b.lower, b.upper) == (p[g][k] * 0.9, p[g][k] * 1.1)


def test_vertex_count_and_coordinates():
    models = _models()
    contact = ("1/tau", "1/J_m", "b_m", "k", "c", "1/J_w", "b_w", "m", "q")
    assert models.modes["positive_contact"].coordinates == contact
    assert models.modes["traverse"].coordinates == ("1/tau", "1/J_m", "b_m", "1/J_w", "b_w", "m", "q")
    assert [len(models.modes[m].vertices) for m in pb.MODE_LABELS] == [512, 128, 512]
    lo, hi = models.coordinate_ranges["1/J_m"]
    assert lo == pytest.approx(1 / (1.1 * _params()["motor"]["inertia_kg_m2"]), rel=1e-15)
    assert hi == pytest.approx(1 / (0.9 * _params()["motor"]["inertia_kg_m2"]), rel=1e-15)
    g_lo, g_hi = models.runtime_ranges["T_hb_N_m_per_Pa"]
    assert g_hi / g_lo == pytest.approx(1.1 / 0.9, rel=1e-12)  # the brake gain is linear in the pad friction


def _casadi_sampled(params: dict, mode_label: str) -> tuple[np.ndarray, np.ndarray]:
    """The ZOH of the CasADi observer-coordinate model, scaled as the gain file (the synthesis' own path)."""
    models = mode_models(load_params().with_overrides(params), "observer", tyre_speed_m_s=TYRE_SPEED)
    mode = next(m for m in MODES if m.label == mode_label)
    sysd = models[mode].sampled(T_S)
    n_u = models[mode].n_u
    s = np.asarray(SCALES)
    A, B = np.asarray(sysd.A), np.asarray(sysd.B)[:, :n_u]
    return A * s[None, :] / s[:, None], B / s[:, None]


def _vertices_against_casadi(stride: int) -> None:
    models = _models()
    for label in pb.MODE_LABELS:
        mv = models.modes[label]
        corners = pb.vertex_parameters(_params(), models.box, mv.coordinates)
        picks = sorted({0, len(corners) - 1, *range(0, len(corners), stride)})
        for v in picks:
            A_ref, B_ref = _casadi_sampled(corners[v], label)
            A, B = mv.vertices[v]
            np.testing.assert_allclose(A, A_ref, rtol=0, atol=1e-9 * max(1.0, np.abs(A_ref).max()))
            np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-9 * max(1.0, np.abs(B_ref).max()))


def test_vertex_models_are_the_casadi_models_at_the_corners():
    _vertices_against_casadi(stride=37)  # 16 corners per contact mode, 5 in the traverse, the first and last


@pytest.mark.slow
def test_every_vertex_model_is_the_casadi_model_at_its_corner():
    _vertices_against_casadi(stride=1)


def test_vertex_corners_are_corners_of_the_parameter_box():
    models = _models()
    corners = pb.vertex_parameters(_params(), models.box, models.modes["positive_contact"].coordinates)
    for p in corners[:7] + corners[-3:]:
        for b in models.box:
            g, k = b.name.split(".")
            if b.name in ("driveline.backlash_half_gap_rad", "brake.pad_friction_coefficient"):
                assert p[g][k] == b.nominal  # no per-mode matrix: no vertex
            else:
                assert p[g][k] in (b.lower, b.upper)


def test_continuous_models_are_exactly_multilinear_in_the_coordinates():
    """The convex combination of the continuous vertex models is the continuous model at every interior point."""
    models = _models()
    rng = np.random.default_rng(np.random.SeedSequence(11))
    for label in pb.MODE_LABELS:
        mv = models.modes[label]
        ranges = [models.coordinate_ranges[c] for c in mv.coordinates]
        A_v = np.stack([a for a, _ in mv.continuous])
        for _ in range(20):
            lam = rng.uniform(0, 1, len(ranges))
            theta = [lo + x * (hi - lo) for x, (lo, hi) in zip(lam, ranges, strict=True)]
            p = pb.parameters_at(_params(), models.box, mv.coordinates, theta, TYRE_SPEED)
            A = observer_mode_matrices(p, TYRE_SPEED)[label]["A"]
            np.testing.assert_allclose(np.tensordot(pb.tensor_weights(lam), A_v, axes=1), A, rtol=0,
                                       atol=1e-12 * np.abs(A).max())


def test_remainder_bounds_the_measured_nonaffinity():
    models = _models()
    for label in pb.MODE_LABELS:
        mv = models.modes[label]
        measured, entries = pb.measured_nonaffinity(_params(), models, label, SCALES, T_S,
                                                    tyre_speed_m_s=TYRE_SPEED, points=200, seed=0)
        # the centre of the box, where each 1-D interpolation error lambda (1 - lambda) / 2 is largest
        centre = [0.5 * (lo + hi) for lo, hi in (models.coordinate_ranges[c] for c in mv.coordinates)]
        p = pb.parameters_at(_params(), models.box, mv.coordinates, centre, TYRE_SPEED)
        m = observer_mode_matrices(p, TYRE_SPEED)[label]
        A, B = pb.zoh_scaled(m["A"], m["B"], np.asarray(SCALES), T_S)
        Ai, Bi = mv.interpolated([0.5] * len(centre))
        E = np.hstack([A - Ai, B - Bi])
        bound = np.hstack([mv.remainder_A, mv.remainder_B])
        assert np.all(entries <= bound) and np.all(np.abs(E) <= bound)  # entry by entry
        seen = max(measured, float(np.linalg.norm(E, 2)))
        assert seen > 0
        assert mv.remainder >= seen  # the 2-norm bound
        assert mv.remainder <= 3 * seen  # proven, and within a factor 3 of what 200 points and the centre show
        big = entries > 1e-3 * entries.max()  # entrywise: within a factor 8 where the error is not negligible
        assert np.all(bound[big] <= 8 * entries[big])
    assert models.modes["positive_contact"].remainder == pytest.approx(0.0214982, rel=1e-5)
    assert models.modes["traverse"].remainder == pytest.approx(0.0120431, rel=1e-5)


def test_mismatches_are_the_vertex_models_less_the_nominal():
    models = _models()
    mv = models.modes["traverse"]
    m = observer_mode_matrices(_params(), TYRE_SPEED)["traverse"]
    A0, B0 = pb.zoh_scaled(m["A"], m["B"], np.asarray(SCALES), T_S)
    np.testing.assert_array_equal(mv.nominal[0], A0)
    for (dA, dB), (A, B) in zip(mv.mismatches(), mv.vertices, strict=True):
        np.testing.assert_array_equal(dA, A - A0)
        np.testing.assert_array_equal(dB, B - B0)
    # what the polytope leaves out is small against the mismatch it describes
    worst = np.max(np.abs(np.stack([dA for dA, _ in mv.mismatches()])), axis=0)
    assert np.all(mv.remainder_A <= 0.2 * worst + 1e-13)


@pytest.mark.parametrize(("uncertainty", "message"), [
    ({"driveline": {"gear_ratio": 0.1}}, "uncertainty.driveline.gear_ratio: not a parameter the box supports"),
    ({"motor": {"inertia_kg_m2": [0.06, 0.07]}}, "does not contain the nominal value 0.05"),
    ({"motor": {"inertia_kg_m2": 1.0}}, "uncertainty.motor.inertia_kg_m2: a fraction must be in [0, 1)"),
    ({"driveline": {"efficiency": 0.1}}, "uncertainty.driveline.efficiency: the box reaches 1.056"),
    ({"motor": {"inertia_kg_m2": [0.05, 0.04]}}, "lower <= upper"),
    ({"motor": {"inertia_kg_m2": "wide"}}, "expected a fraction in [0, 1) or [lower, upper]"),
])
def test_bad_boxes_are_one_line_errors_naming_the_field(uncertainty, message):
    with pytest.raises(pb.ParameterBoxError) as err:
        pb.resolve_box(_params(), uncertainty)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_spec_uncertainty_validation(tmp_path):
    f = tmp_path / "spec.yaml"
    f.write_text("uncertainty:\n  motor:\n    inertia_kg_m2: [0.045, 0.06]\n  tyre:\n    C: 0.05\n")
    spec = load_spec(f)
    assert spec.uncertainty.motor.inertia_kg_m2 == (0.045, 0.06)
    assert spec.uncertainty.motor.time_constant_s == 0.10  # the default's other entries stay
    box = {b.name: b for b in pb.resolve_box(_params(), spec.uncertainty)}
    assert (box["motor.inertia_kg_m2"].lower, box["motor.inertia_kg_m2"].upper) == (0.045, 0.06)
    assert "tyre.C" in box
    f.write_text("uncertainty:\n  motor:\n    inertia_kg_m2: 1.5\n")
    with pytest.raises(SpecError, match=r"uncertainty\.motor\.inertia_kg_m2: .*fraction must be in \[0, 1\)"):
        load_spec(f)
    f.write_text("uncertainty:\n  wheel:\n    radius_m: 0.1\n")
    with pytest.raises(SpecError, match=r"unknown key 'uncertainty\.wheel\.radius_m'"):
        load_spec(f)
    f.write_text("uncertainty: null\n")
    assert load_spec(f).uncertainty is None
    assert pb.resolve_box(_params(), None) == ()


def test_absolute_interval_and_extra_parameters_change_the_vertices():
    unc = default_spec().uncertainty.model_dump()
    unc["driveline"]["efficiency"] = [0.9, 0.97]
    unc["tyre"]["slip_speed_floor_m_s"] = 0.2
    models = pb.vertex_models(_params(), unc, SCALES, T_S, tyre_speed_m_s=TYRE_SPEED)
    assert "1/eta" in models.modes["positive_contact"].coordinates
    assert "1/eta" not in models.modes["traverse"].coordinates
    assert len(models.modes["positive_contact"].vertices) == 1024
    measured, entries = pb.measured_nonaffinity(_params(), models, "positive_contact", SCALES, T_S,
                                                tyre_speed_m_s=TYRE_SPEED, points=50, seed=1)
    mv = models.modes["positive_contact"]
    assert mv.remainder >= measured and np.all(entries <= np.hstack([mv.remainder_A, mv.remainder_B]))
    # the constant-load model has no tyre row: the mass and tyre make no vertices
    const = pb.vertex_models(_params(), unc, SCALES, T_S, tyre_speed_m_s=None)
    assert not {"m", "f", "q"} & set(const.modes["traverse"].coordinates)


# ------------------------------------------------------------------------------------- the gain file and check


def _box_result(doc: dict | GainDocument, parameters: dict | None = None) -> dict:
    results = check_gain_file(doc, parameters)
    return {r.id: r for r in results if r.id.startswith("parameter_box/")}


def _with_vertices() -> dict:
    """The default gain file with its box's vertex data kept (synthesis leaves them out by default)."""
    d = copy.deepcopy(default_gain_dict())
    doc = default_gain_document()
    d["parameter_box"] = pb.document_section(doc, doc.parameter_box.uncertainty, with_vertices=True)
    return d


def test_gain_file_stores_the_box_and_check_rebuilds_it():
    doc = default_gain_document()
    section = doc.parameter_box
    assert section is not None
    assert list(section.box) == [f"{g}.{k}" for g, k in PERTURBED]
    assert section.A is None and not section.has_vertices  # no vertex data by default: nothing runtime reads them
    assert "uncertainty" not in doc.spec.to_dict()  # the spec section is unchanged; the box is its own section
    result = _box_result(doc)
    assert list(result) == [pb.VERTICES_ID]
    assert result[pb.VERTICES_ID].holds, result[pb.VERTICES_ID].note
    # with the vertex data kept, check rebuilds every vertex model too
    full = GainDocument.from_dict(_with_vertices())
    section = full.parameter_box
    assert [len(section.A[m]) for m in pb.MODE_LABELS] == [512, 128, 512]
    assert section.remainder["traverse"] == pytest.approx(0.0120431, rel=1e-5)
    models = _models()
    np.testing.assert_array_equal(section.A["positive_contact"][5], models.modes["positive_contact"].vertices[5][0])
    result = _box_result(full)
    assert result[pb.VERTICES_ID].holds, result[pb.VERTICES_ID].note


def _tampered(edit, vertices: bool = False) -> dict:
    d = _with_vertices() if vertices else copy.deepcopy(default_gain_dict())
    edit(d["parameter_box"])
    return d


@pytest.mark.parametrize("name", ["interval", "uncertainty", "vertex A", "vertex B", "remainder", "remainder entry",
                                  "added parameter", "coordinates", "runtime range"])
def test_tampering_with_the_box_turns_check_red(name):
    def edit(box: dict) -> None:
        if name == "interval":
            box["box"]["motor.inertia_kg_m2"][1] *= 1.5
        elif name == "uncertainty":
            box["uncertainty"]["motor"]["inertia_kg_m2"] = 0.2
        elif name == "vertex A":
            box["A"]["positive_contact"][300][3][1] *= 1.0 + 1e-9
        elif name == "vertex B":
            box["B"]["traverse"][7][2][1] *= 1.01
        elif name == "remainder":
            box["remainder"]["negative_contact"] *= 0.5
        elif name == "remainder entry":
            box["remainder_A"]["traverse"][4][4] *= 0.5
        elif name == "added parameter":
            box["box"]["driveline.gear_ratio"] = [7.0, 9.0]
        elif name == "coordinates":
            box["mode_coordinates"]["traverse"] = list(reversed(box["mode_coordinates"]["traverse"]))
        elif name == "runtime range":
            box["runtime_ranges"]["T_hb_N_m_per_Pa"][1] *= 2

    vertex_data = name in ("vertex A", "vertex B", "remainder", "remainder entry")
    r = _box_result(_tampered(edit, vertices=vertex_data))[pb.VERTICES_ID]
    assert not r.holds and r.lhs >= 1
    assert "parameter_box." in r.note


def test_a_file_without_a_box_covers_its_own_parameters_only():
    d = default_gain_dict()
    del d["parameter_box"]
    r = _box_result(d)
    assert r[pb.VERTICES_ID].holds and "its own parameters only" in r[pb.VERTICES_ID].note
    p = _params()
    p["motor"]["inertia_kg_m2"] *= 1.01
    inside = _box_result(d, p)[pb.PARAMETERS_ID]
    assert not inside.holds and math.isinf(inside.lhs) and "motor.inertia_kg_m2" in inside.note


def test_given_parameters_inside_and_outside_the_box():
    doc = default_gain_document()
    p = _params()
    assert _box_result(doc, p)[pb.PARAMETERS_ID].holds  # the nominal car
    p["motor"]["inertia_kg_m2"] *= 1.09
    p["tyre"]["B"] *= 0.95
    r = _box_result(doc, p)[pb.PARAMETERS_ID]
    assert r.holds and r.lhs == pytest.approx(0.9, rel=1e-9)  # 9 % of a 10 % half-width
    p["motor"]["inertia_kg_m2"] = load_params().motor.inertia_kg_m2 * 1.15
    r = _box_result(doc, p)[pb.PARAMETERS_ID]
    assert not r.holds and r.lhs == pytest.approx(1.5, rel=1e-9)
    assert "outside the certified box: motor.inertia_kg_m2 = 0.0575 not in [0.045, 0.055]" in r.note
    q = _params()
    q["driveline"]["gear_ratio"] *= 1.01  # not in the box at all
    r = _box_result(doc, q)[pb.PARAMETERS_ID]
    assert not r.holds and "driveline.gear_ratio" in r.note and "not in the box" in r.note


# ------------------------------------------------------------------------------------------ the Monte Carlo


def test_box_draws_are_the_former_fraction_draws():
    """Drawn in the default box, run k is bit for bit what +-10 % on the twelve parameters drew before."""
    base = load_params()
    intervals, source = draw_intervals(default_gain_document(), base)
    assert "parameter box" in source and len(intervals) == 12
    boxed = draw_runs(base, 6, None, seed=4, intervals=intervals)
    former = draw_runs(base, 6, 0.10, seed=4)
    assert [r.overrides for r in boxed] == [r.overrides for r in former]
    assert [r.noise_seed for r in boxed] == [r.noise_seed for r in former]
    assert draw_intervals(default_gain_document(), base, 0.05)[1].startswith("+-0.05")


def test_outside_draws_are_evenly_spread_seeded_and_beyond_the_box():
    base = load_params()
    doc = default_gain_document()
    intervals, _ = draw_intervals(doc, base)
    runs = draw_runs(base, 40, None, seed=0, intervals=intervals, outside=0.25)
    out = [r.index for r in runs if r.outside_parameter is not None]
    assert out == list(range(3, 40, 4))  # floor((k + 1) F) > floor(k F): exactly a quarter, evenly spread
    inside_runs = draw_runs(base, 40, None, seed=0, intervals=intervals)
    by = {b.name: b for b in intervals}
    nominal = base.to_dict()
    for r, plain in zip(runs, inside_runs, strict=True):
        assert r.noise_seed == plain.noise_seed  # the outside draw uses its own stream
        flags = pb.box_excursions(pb.stored_box(doc), doc.parameters.to_dict(),
                                  base.with_overrides(r.overrides).to_dict())
        outside = [e["name"] for e in flags if not e["inside"]]
        if r.outside_parameter is None:
            assert r.overrides == plain.overrides and outside == []
        else:
            assert outside == [r.outside_parameter]
            b = by[r.outside_parameter]
            value = r.overrides[b.group][b.key]
            assert abs(value - b.center) == pytest.approx(OUTSIDE_FACTOR * b.half_width, rel=1e-12)
            assert value != nominal[b.group][b.key]
    assert [r.overrides for r in draw_runs(base, 8, None, seed=0, intervals=intervals, outside=0.25)] == \
        [r.overrides for r in runs[:8]]  # run k does not depend on how many runs are drawn
    with pytest.raises(ValueError, match=r"outside must be in \[0, 1\]"):
        draw_runs(base, 2, None, seed=0, intervals=intervals, outside=1.5)
