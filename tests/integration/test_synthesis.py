"""Synthesis end to end: the default plant and other valid parameter files, the gain file, check, tampering."""

from __future__ import annotations

import copy
import functools
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose
from typer.testing import CliRunner

import hybridcert.certificates.band as band_module
import hybridcert.cli as cli
from hybridcert.certificates import bounds
from hybridcert.certificates.check import check_gain_file
from hybridcert.certificates.closed_form import observer_mode_matrices
from hybridcert.models.automaton import MODES
from hybridcert.models.mode_models import mode_models
from hybridcert.models.parameters import load_params
from hybridcert.observer.gainfile import read_gain_document
from hybridcert.synthesis import design as dz
from hybridcert.synthesis.gainfile import band_warning, synthesize, write_gain_file
from hybridcert.synthesis.spec import load_spec
from tests.support import default_synthesis

VARIANTS = {
    "default": {},
    "one_shaft": {"driveline": {"half_shaft_count": 1}},
    "zero_damping": {"driveline": {"half_shaft_damping_N_m_s_per_rad": 0.0}},
}


@functools.cache
def synthesized(variant: str):
    return synthesize(load_params().with_overrides(VARIANTS[variant]), load_spec())


@pytest.mark.parametrize("variant", VARIANTS)
def test_valid_plants_synthesize_and_check(variant):
    result = synthesized(variant)
    assert result.failures == ()
    results = check_gain_file(copy.deepcopy(result.document))
    assert all(r.holds for r in results), [r.id for r in results if not r.holds]
    kinds = {r.kind for r in results}
    assert kinds == {"model_consistency", "runtime_consistency", "record_set", "decay", "threshold", "detection_delay",
                     "dwell_time", "error_band", "motor_inertia", "motor_inertia_decay"}
    # every record's stored verdict is what the checker finds
    for r in results:
        if r.stored_holds is not None:
            assert r.stored_holds == r.holds


@pytest.mark.parametrize("variant", VARIANTS)
def test_closed_form_equals_casadi_models(variant):
    p = load_params().with_overrides(VARIANTS[variant])
    ref = observer_mode_matrices(p.to_dict())
    for mode, m in mode_models(p, "observer").items():
        for key in ("A", "B", "C", "F"):
            assert_allclose(getattr(m, key), ref[mode.label][key], rtol=1e-12, atol=1e-12)


def test_gain_file_contents(tmp_path):
    doc = synthesized("default").document
    path = tmp_path / "gains.yaml"
    write_gain_file(path, doc)
    loaded = read_gain_document(path).to_dict()
    prov = loaded["provenance"]
    assert prov["solver"] == "CLARABEL" and prov["packages"]["cvxpy"] != "not installed"
    assert prov["parameters_sha256"] == load_params().content_hash()
    assert loaded["sample_time_s"] == 0.001
    assert set(loaded["modes"]) == {m.label for m in MODES}
    spec = loaded["spec"]
    assert spec["detection_delay_s"] == 0.010 and spec["min_dwell_s"] == 0.020
    # the traverse's generator lives on [T_m, omega_m, omega_w, T_load]: T_hs is supplied by the automaton
    assert loaded["modes"]["traverse"]["observable_states"] == ["T_m_N_m", "omega_m_rad_s", "omega_w_rad_s",
                                                                "T_load_N_m"]
    assert len(loaded["modes"]["positive_contact"]["observable_states"]) == 5
    analysis = loaded["analysis"]
    assert "paper" in json.dumps(analysis) and "observer" in json.dumps(analysis)
    # written atomically: no temporary left beside it
    assert [p.name for p in tmp_path.iterdir()] == ["gains.yaml"]
    assert all(r.holds for r in check_gain_file(loaded))


def test_gains_are_those_the_records_certify():
    doc = synthesized("default").document
    for rec in doc["certificates"]:
        if rec["kind"] == "decay" and "detection" in rec["id"]:
            time = rec["time"]
            stored = doc["modes"][rec["mode"]][f"detection_{time}"]
            assert_allclose(np.array(stored["L"]), np.array(rec["data"]["gain"]), rtol=0, atol=0)


def _record(doc, rid):
    return next(r for r in doc["certificates"] if r["id"] == rid)


def test_zeroed_gain_turns_check_red():
    doc = copy.deepcopy(synthesized("default").document)
    rec = _record(doc, "decay/detection/discrete/positive_contact")
    rec["data"]["gain"] = (0.0 * np.array(rec["data"]["gain"])).tolist()
    failed = {r.id for r in check_gain_file(doc) if not r.holds}
    assert "decay/detection/discrete/positive_contact" in failed


def test_edited_record_matrix_is_caught_by_the_link_to_the_models():
    doc = copy.deepcopy(synthesized("default").document)
    rec = _record(doc, "detection_delay/continuous/traverse")
    A = np.array(rec["data"]["A"])
    A[1, 1] -= 5.0  # a more stable model would make the inequality easier
    rec["data"]["A"] = A.tolist()
    results = {r.id: r for r in check_gain_file(doc)}
    assert not results["detection_delay/continuous/traverse"].holds
    assert "data.A (from modes.traverse.detection_continuous.A)" in results["detection_delay/continuous/traverse"].note
    # the same edit of the runtime's array: the model link names it, and every record about it fails
    doc = copy.deepcopy(synthesized("default").document)
    doc["modes"]["traverse"]["detection_continuous"]["A"] = A.tolist()
    results = {r.id: r for r in check_gain_file(doc)}
    assert "modes.traverse.detection_continuous.A" in results["runtime_consistency/traverse"].note
    assert not results["runtime_consistency/traverse"].holds
    assert not results["detection_delay/continuous/traverse"].holds


def test_records_are_recomputed_from_the_runtime_arrays_not_their_copies():
    """A zero gain written consistently into the runtime array and every copy: the inequality itself fails."""
    doc = copy.deepcopy(synthesized("default").document)
    L = doc["modes"]["positive_contact"]["detection_discrete"]["L"]
    zero = (0.0 * np.array(L)).tolist()
    doc["modes"]["positive_contact"]["detection_discrete"]["L"] = zero
    for rid in ("decay/detection/discrete/positive_contact", "threshold/discrete/positive_contact",
                "detection_delay/discrete/positive_contact"):
        _record(doc, rid)["data"]["gain"] = copy.deepcopy(zero)
    results = {r.id: r for r in check_gain_file(doc)}
    decay = results["decay/detection/discrete/positive_contact"]
    assert not decay.holds and "differs" not in decay.note
    assert decay.lhs > decay.rhs  # the open loop does not contract at the claimed r


def test_changed_parameter_turns_check_red():
    doc = copy.deepcopy(synthesized("default").document)
    doc["parameters"]["driveline"]["half_shaft_stiffness_N_m_per_rad"] = 9000.0
    failed = {r.id for r in check_gain_file(doc) if not r.holds}
    assert {"model_consistency/positive_contact", "model_consistency/negative_contact"} <= failed
    assert "model_consistency/traverse" not in failed  # the gap does not see the stiffness
    other = load_params().with_overrides({"wheel": {"inertia_kg_m2": 1.2}}).to_dict()
    failed = {r.id for r in check_gain_file(synthesized("default").document, other) if not r.holds}
    assert {"model_consistency/traverse", "model_consistency/positive_contact"} <= failed


def test_detection_delay_bound_holds_on_the_linear_error_dynamics():
    """Discrete Prop. 1 on the error recursion it assumes: forcing by a plant elsewhere within the envelope
    (random box corners), noise within n_bar, then the plant enters the mode: ||delta|| <= sigma after Delta."""
    p, spec = load_params(), load_spec()
    modes, scaling, _ = dz.scaled_modes(p, spec)
    n_bar = dz.noise_radius(p, spec, scaling)
    det = dz.design_detection(p, spec, modes, scaling, "discrete")
    rng = np.random.default_rng(5)
    n_delay = math.ceil(spec.detection_delay_s / spec.sample_time_s)
    for mode in (MODES[1], MODES[2]):
        d = det[mode]
        Acl = d.A - d.L @ d.C
        worst = 0.0
        for _ in range(20):
            e = np.zeros(d.A.shape[0])
            for _k in range(300):  # plant elsewhere: box-corner forcing from the stored mismatches
                m = d.mismatches[rng.integers(len(d.mismatches))]
                x = m["x_box"] * rng.choice([-1.0, 1.0], size=m["x_box"].size)
                u = m["u_box"] * rng.choice([-1.0, 1.0], size=m["u_box"].size)
                n = rng.normal(size=3)
                n *= n_bar / np.linalg.norm(n)
                e = Acl @ e + m["M"] @ x + m["N"] @ u - d.L @ n
            for k in range(60):  # plant in the mode: noise only
                n = rng.normal(size=3)
                n *= n_bar / np.linalg.norm(n)
                if k >= n_delay:
                    worst = max(worst, float(np.linalg.norm(d.C @ e + n)))
                e = Acl @ e - d.L @ n
        assert worst <= d.sigma
        assert worst > 0.05 * d.sigma  # the bound is conservative but not vacuous
        assert bounds.detection_delay_lhs(d.C, d.P, d.Z0_P, d.noise_floor, "discrete", d.rate,
                                          spec.detection_delay_s, spec.sample_time_s) == pytest.approx(d.lhs)


def test_discrete_noise_floor_is_a_peak_bound():
    """The l1 impulse-response floor bounds the residual under the worst sign-aligned noise we can construct."""
    p, spec = load_params(), load_spec()
    modes, scaling, _ = dz.scaled_modes(p, spec)
    n_bar = dz.noise_radius(p, spec, scaling)
    d = dz.design_detection(p, spec, modes, scaling, "discrete")[MODES[2]]
    Acl = d.A - d.L @ d.C
    K = 400
    # adversarial noise for output channel 1 at step K: n_k aligned with the sign of (C Acl^(K-1-k) (-L))[1, :]
    e = np.zeros(d.A.shape[0])
    ns = []
    for k in range(K):
        g = (d.C @ np.linalg.matrix_power(Acl, K - 1 - k) @ (-d.L))[1]
        n = n_bar * g / (np.linalg.norm(g) + 1e-300)
        ns.append(n)
        e = Acl @ e - d.L @ n
    delta = d.C @ e + n_bar * np.eye(3)[1]
    floor_noise_only = bounds.residual_noise_floor("discrete", Acl, d.C, d.L, d.F, d.P, d.rate, n_bar, 0.0)
    assert np.linalg.norm(delta) <= floor_noise_only
    assert np.linalg.norm(delta) >= 0.3 * floor_noise_only


def test_impossible_delay_is_refused_with_a_reason(tmp_path):
    out = tmp_path / "g.yaml"
    res = subprocess.run([sys.executable, "-m", "hybridcert", "synthesize", "-o", str(out), "--delta-s", "1e-6"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert "Prop. 1 needs Delta >=" in lines[0] and "under cond(P) <=" in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_synthesize_then_check_and_tamper(tmp_path):
    gains = tmp_path / "gains.yaml"
    res = subprocess.run([sys.executable, "-m", "hybridcert", "synthesize", "-o", str(gains)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "dwell_time/discrete" in res.stdout
    probe = ("import sys, runpy; sys.argv = ['hybridcert', 'check', sys.argv[1], '--json'];\n"
             "try:\n    runpy.run_module('hybridcert', run_name='__main__')\n"
             "except SystemExit as e:\n    code = e.code\n"
             "print('IMPORTED', 'casadi' in sys.modules, 'cvxpy' in sys.modules, file=sys.stderr); sys.exit(code)")
    res = subprocess.run([sys.executable, "-c", probe, str(gains)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout[-2000:]
    assert "IMPORTED False False" in res.stderr  # check runs on numpy/scipy alone
    assert json.loads(res.stdout)["all_hold"] is True
    # a changed parameter file turns it red (exit 1)
    changed = tmp_path / "stiffer.yaml"
    changed.write_text("driveline:\n  half_shaft_stiffness_N_m_per_rad: 9000\n")
    res = subprocess.run([sys.executable, "-m", "hybridcert", "check", str(gains), "--params", str(changed)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "FAILED model_consistency/positive_contact" in res.stdout
    # an edited gain turns it red
    doc = yaml.safe_load(gains.read_text())
    L = doc["modes"]["traverse"]["detection_discrete"]["L"]
    doc["modes"]["traverse"]["detection_discrete"]["L"] = (0.0 * np.array(L)).tolist()
    for rec in doc["certificates"]:
        if rec["id"] == "decay/detection/discrete/traverse":
            rec["data"]["gain"] = (0.0 * np.array(rec["data"]["gain"])).tolist()
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    res = subprocess.run([sys.executable, "-m", "hybridcert", "check", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 1 and "FAILED decay/detection/discrete/traverse" in res.stdout
    # a gain that is not a matrix of the right shape is a malformed file: exit 2, one line naming the field
    doc["modes"]["traverse"]["detection_discrete"]["L"] = 0.0
    bad.write_text(yaml.safe_dump(doc))
    res = subprocess.run([sys.executable, "-m", "hybridcert", "check", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "modes.traverse.detection_discrete.L" in res.stderr
    # an unreadable file is exit 2, one line
    res = subprocess.run([sys.executable, "-m", "hybridcert", "check", str(tmp_path / "none.yaml")],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "not found" in res.stderr


def test_model_analysis_is_printed_and_structured():
    res = subprocess.run([sys.executable, "-m", "hybridcert", "model", "--analysis", "--format", "json"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    traverse = doc["analysis"]["coordinates"]["observer"]["traverse"]
    assert traverse["pbh"]["observability_rank"] == 4
    zero = [e for e in traverse["pbh"]["eigenvalues"] if not e["observable"]]
    assert len(zero) == 1 and zero[0]["eigenvalue"] == {"re": 0.0, "im": 0.0} and zero[0]["states"] == {"T_hs_N_m": 1.0}
    assert "positive_contact" in json.dumps(doc["analysis"]["indistinguishable_pairs"])
    assert "structural analysis" in res.stderr


def _refuse_band(doc):
    raise band_module.BandError("the entry boxes are not invariant under one cycle")


def test_a_band_that_cannot_be_certified_is_a_warning(monkeypatch, tmp_path):
    """No band certified: the file is written without it, the result and synthesize (on stderr) say why."""
    assert default_synthesis().warnings == () and default_synthesis().gains.error_band is not None
    monkeypatch.setattr(band_module, "error_band_data", _refuse_band)
    result = synthesize(load_params(), load_spec())
    reason = "the entry boxes are not invariant under one cycle"
    assert result.failures == () and result.gains.error_band is None
    assert result.warnings == (band_warning(reason),)
    assert "runtime outputs no certified T_hs band" in result.warnings[0]
    assert "check fails error_band/discrete" in result.warnings[0]
    out = tmp_path / "g.yaml"
    res = CliRunner().invoke(cli.app, ["synthesize", "-o", str(out)])
    assert res.exit_code == 0, res.output
    line = f"warning: {band_warning(reason)}"
    assert line in res.stderr.splitlines() and "warning: error band" not in res.stdout
    assert "error_band" not in yaml.safe_load(out.read_text())
    from hybridcert import api

    design = api.synthesize()  # the Python API passes the warning on
    assert design.warnings == (band_warning(reason),) and design.document.error_band is None
    assert api.Design.read(out).warnings == ()  # a design read from a file has none
